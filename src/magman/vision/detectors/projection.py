"""The thesis's detector: row and column projections filtered by the ball's secant mask.

Sec 4.1 (after [11]): classify every pixel by colour, sum the binary image along
rows and along columns, correlate each profile with the *secant mask* (the
pixels of a disc of the ball's radius in each row) and take the maxima as the
centre.  This matched filter for a disc of the right size is barely moved by
false positives spread along the image, and only lowered by holes in the ball.

Coarse to fine, as the lab's tracker: the same method on every
``coarse_step``-th pixel (1/64 of the work for a step of 8) finds the ball to a
few pixels, then full-resolution projections in a window around it.  The
integer peak is refined to sub-pixel (``subpixel``):

* ``"edge"`` (default): a least-squares (Coope) circle through the blob's
  *outer boundary* (first and last classified pixel of every row and column
  near the peak), refitted without the points farther than 1.5 px from it.
  Holes inside the ball (highlight, scraped paint: the main false negatives,
  Sec 4.5) never reach the boundary; spots indenting the limb are outliers.
  Mean error on rendered frames (15 mm ball, flat region, all effects):
  0.08 mm, against 0.12 mm ("filled"), 0.19 ("parabola"), 0.31 ("centroid");
* ``"filled"``: centroid of the blob with every row and column filled between
  its ends (holes do not matter, limb indentations do);
* ``"centroid"``: centroid of the raw profiles over the mask's support around
  the peak -- exact for a complete disc, whose profile is symmetric;
* ``"parabola"``: vertex of a parabola through the correlation at the peak and
  its two neighbours (the classic choice).

Confidence (0..1) = (fraction of the expected disc classified, out-of-frame
parts missing) x (1 - fraction of a thin ring just outside it classified): the
first drops for a partly hidden or cut ball, the second for a blob bigger than
one ball (two touching balls of one colour).  A ball is *found* when the
confidence reaches ``min_confidence`` and at most ``max_outside`` of its disc
lies outside the frame.  One compiled call per frame, no allocation in it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numba as nb
import numpy as np

from magman.params import ParameterError, check_range
from magman.vision.colour import ColourClassifier, check_image
from magman.vision.detectors.base import Detection, Detector
from magman.vision.detectors.classify import (
    classify_annulus,  # noqa: F401  (re-exported: defined here before the module split)
    classify_window,
    coarse_grid_size,
    coarse_labels,
)

SUBPIXEL_MODES = {"parabola": 0, "centroid": 1, "filled": 2, "edge": 3}

# Result row layout of the fine stage.
F_OK, F_U, F_V, F_R, F_AREA, F_RING, F_OUT, F_CONF = range(8)
N_FIELDS = 8


def _band_area(y: float, r: float) -> float:
    # integral_{-r}^{y} 2 sqrt(r^2 - t^2) dt, y clipped to [-r, r]
    y = min(max(y, -r), r)
    return y * math.sqrt(max(r * r - y * y, 0.0)) + r * r * math.asin(y / r) + 0.5 * math.pi * r * r


def secant_mask(radius_px: float) -> np.ndarray:
    """The secant-length mask of a disc of ``radius_px`` [px]: its area in each pixel row.

    Returns
    -------
    ndarray, shape (2K+1,)
        Entry k is the disc's area in the row band [k - K - 1/2, k - K + 1/2]
        [px^2] (its pixels in that row, sampled finely); the entries sum to pi r^2.
    """
    r = check_range("radius_px", radius_px, 0.5, 1e4)
    k = int(math.ceil(r + 0.5))
    return np.array([_band_area(i + 0.5, r) - _band_area(i - 0.5, r)
                     for i in range(-k, k + 1)])


# --- compiled kernels ----------------------------------------------------------------------------

@nb.njit(cache=True)
def profile_peak(p: np.ndarray, lo: int, hi: int, n: int, mask: np.ndarray, mode: int) -> float:
    """Sub-pixel position (float index, NaN if all zero) of the correlation peak of ``p[:n]``
    with ``mask`` among the centres lo..hi-1.

    ``mode`` 1: centroid of ``p`` over the mask's support around the integer
    peak; 0: vertex of the parabola through the peak and its neighbours.
    """
    k = (mask.shape[0] - 1) // 2
    lo = max(lo, 0)
    hi = min(hi, n)
    best = -1.0
    ib = -1
    for c in range(lo, hi):
        s = 0.0
        for j in range(max(0, c - k), min(n, c + k + 1)):
            s += p[j] * mask[j - c + k]
        if s > best:
            best = s
            ib = c
    if best <= 0.0:
        return math.nan
    if mode == 0:
        cm = 0.0
        cp = 0.0
        for j in range(max(0, ib - 1 - k), min(n, ib + k)):
            cm += p[j] * mask[j - ib + 1 + k]
        for j in range(max(0, ib + 1 - k), min(n, ib + k + 2)):
            cp += p[j] * mask[j - ib - 1 + k]
        den = cm - 2.0 * best + cp
        d = 0.0
        if den < 0.0:
            d = min(max(0.5 * (cm - cp) / den, -0.5), 0.5)
        return ib + d
    sw = 0.0
    sx = 0.0
    for j in range(max(0, ib - k), min(n, ib + k + 1)):
        sw += p[j]
        sx += p[j] * j
    return sx / sw


@nb.njit(cache=True, inline="always")
def _chord(u: float, r2: float, dy2: float) -> tuple[int, int]:
    # integer x with (x - u)^2 + dy2 <= r2; empty when b < a
    if dy2 > r2:
        return 1, 0
    hw = math.sqrt(r2 - dy2)
    return int(math.ceil(u - hw)), int(math.floor(u + hw))


@nb.njit(cache=True, inline="always")
def _seg_sum(buf: np.ndarray, i: int, a: int, b: int, lo: int, hi: int) -> tuple[int, int]:
    # sum of buf[i, a..b] clipped to columns lo..hi-1, and the clipped length
    a = max(a, lo)
    b = min(b, hi - 1)
    if b < a:
        return 0, 0
    s = 0
    ui = np.uint64(i)
    for j in range(np.uint64(a), np.uint64(b + 1)):
        s += buf[ui, j]
    return s, b - a + 1


@nb.njit(cache=True, inline="always")
def _ring_sum(buf: np.ndarray, i: int, u: float, rin2: float, rout2: float, dy2: float,
              x0: int, lo: int, hi: int) -> tuple[int, int]:
    # classified pixels and pixels of row i with rin^2 < d^2 <= rout^2
    oa, ob = _chord(u, rout2, dy2)
    if ob < oa:
        return 0, 0
    ia, ib = _chord(u, rin2, dy2)
    if ib < ia:  # the row misses the inner circle: one segment
        return _seg_sum(buf, i, oa - x0, ob - x0, lo, hi)
    s1, m1 = _seg_sum(buf, i, oa - x0, ia - 1 - x0, lo, hi)
    s2, m2 = _seg_sum(buf, i, ib + 1 - x0, ob - x0, lo, hi)
    return s1 + s2, m1 + m2


@nb.njit(cache=True)
def disc_support(buf: np.ndarray, window: tuple[int, int, int], u: float, v: float, r: float,
                 r_inner: float, frame: tuple[int, int], ring: float, out: np.ndarray,
                 row_step: int = 1) -> None:
    """Evidence for a disc of radius ``r`` at (u, v) in a classified window.

    ``window`` = (x0, y0, size) as for :func:`classify_window`; ``frame`` =
    (width, height) [px].  Counts are over every ``row_step``-th row (2 halves
    the work, the fractions' expectation unchanged).  Writes into ``out``:
    [F_AREA] fraction of the pixel centres with ``r_inner`` < distance <= r that
    are classified (the whole disc when r_inner < 0; pixels outside the frame
    count as missing), [F_RING] fraction of the in-frame, in-window pixels with
    r + 2 < distance <= r + 2 + ring that are classified, [F_OUT] fraction of
    the disc's pixels outside the frame, [F_R] the equivalent radius
    sqrt(n / pi) of the n classified pixels counted for F_AREA.
    """
    x0, y0, size = window
    width, height = frame
    r2 = r * r
    ri2 = r_inner * r_inner if r_inner > 0.0 else -1.0
    ra2 = (r + 2.0) * (r + 2.0)
    rb2 = (r + 2.0 + ring) * (r + 2.0 + ring)
    expected = 0
    full = 0
    in_frame = 0
    hit = 0
    ring_n = 0
    ring_hit = 0
    # columns of the window that are inside the frame, in window coordinates
    clo = max(0, -x0)
    chi = min(size, width - x0)
    ylo = int(math.floor(v - r - 2.0 - ring))
    yhi = int(math.ceil(v + r + 2.0 + ring))
    for y in range(ylo, yhi + 1, row_step):
        dy = y - v
        dy2 = dy * dy
        a, b = _chord(u, r2, dy2)
        if b >= a:
            full += b - a + 1
            expected += b - a + 1
            if 0 <= y < height:
                in_frame += max(min(b, width - 1) - max(a, 0) + 1, 0)
            ia, ib = _chord(u, ri2, dy2)
            if ib >= ia:
                expected -= ib - ia + 1
        i = y - y0
        if i < 0 or i >= size or y < 0 or y >= height:
            continue
        if b >= a:
            s, _ = _ring_sum(buf, i, u, ri2, r2, dy2, x0, clo, chi)
            hit += s
        s, m = _ring_sum(buf, i, u, ra2, rb2, dy2, x0, clo, chi)
        ring_hit += s
        ring_n += m
    out[F_AREA] = hit / expected if expected > 0 else 0.0
    out[F_RING] = ring_hit / ring_n if ring_n > 0 else 0.0
    out[F_OUT] = 1.0 - in_frame / full if full > 0 else 1.0
    out[F_R] = math.sqrt(hit / math.pi)


@nb.njit(cache=True)
def coope_fit(pts: np.ndarray, w: np.ndarray, n: int, u0: float, v0: float
              ) -> tuple[float, float, float]:
    """Least-squares circle through weighted points (Coope's linear fit): centre (u, v), radius.

    Minimises sum w_i (x_i^2 + y_i^2 + D x_i + E y_i + F)^2 in coordinates
    relative to (u0, v0) (conditioning); NaN if fewer than 3 weighted or
    collinear points.
    """
    sxx = 0.0
    sxy = 0.0
    syy = 0.0
    sx = 0.0
    sy = 0.0
    sw = 0.0
    tx = 0.0
    ty = 0.0
    tq = 0.0
    for i in range(n):
        wi = w[i]
        if wi <= 0.0:
            continue
        x = pts[i, 0] - u0
        y = pts[i, 1] - v0
        q = -(x * x + y * y) * wi
        sxx += wi * x * x
        sxy += wi * x * y
        syy += wi * y * y
        sx += wi * x
        sy += wi * y
        sw += wi
        tx += x * q
        ty += y * q
        tq += q
    if sw < 3.0:
        return math.nan, math.nan, math.nan
    # Cramer's rule on the symmetric normal equations [[sxx sxy sx] [sxy syy sy] [sx sy sw]]
    c00 = syy * sw - sy * sy
    c01 = sxy * sw - sy * sx
    c02 = sxy * sy - syy * sx
    det = sxx * c00 - sxy * c01 + sx * c02
    if abs(det) <= 1e-12 * (sxx + syy) * (sxx + syy) * sw:
        return math.nan, math.nan, math.nan
    d_ = (tx * c00 - sxy * (ty * sw - sy * tq) + sx * (ty * sy - syy * tq)) / det
    e_ = (sxx * (ty * sw - sy * tq) - tx * c01 + sx * (sxy * tq - ty * sx)) / det
    f_ = (sxx * (syy * tq - ty * sy) - sxy * (sxy * tq - ty * sx) + tx * c02) / det
    cu = -0.5 * d_
    cv = -0.5 * e_
    r2 = cu * cu + cv * cv - f_
    if r2 <= 0.0:
        return math.nan, math.nan, math.nan
    return u0 + cu, v0 + cv, math.sqrt(r2)


@nb.njit(cache=True)
def chord_ends(buf: np.ndarray, rows: np.ndarray, size: int, iu: int, iv: int, k: int,
               pts: np.ndarray) -> tuple[int, float, float, float, float]:
    """Outer boundary of the blob around (iu, iv): first and last pixel of every row and column.

    Rows and columns within ``k`` of the integer centre are scanned inwards
    from ``k`` away, so holes inside the blob never matter; ``rows`` holds each
    window row's classified count (empty ones are skipped).  Writes the end
    pixels into ``pts`` (window coordinates) and returns (n_points, u_rows,
    v_rows, u_cols, v_cols): the centroid of the blob with every row filled
    between its ends, and the same with columns filled.
    """
    n = 0
    jlo = max(iu - k, 0)
    jhi = min(iu + k, size - 1)
    ilo = max(iv - k, 0)
    ihi = min(iv + k, size - 1)
    sl = 0.0
    su = 0.0
    sv = 0.0
    umin = size
    umax = -1
    vmin = size
    vmax = -1
    for i in range(ilo, ihi + 1):
        if rows[i] <= 0.0:
            continue
        ui = np.uint64(i)
        a = jlo
        while a <= jhi and buf[ui, np.uint64(a)] == 0:
            a += 1
        if a > jhi:
            continue
        b = jhi
        while buf[ui, np.uint64(b)] == 0:
            b -= 1
        ln = b - a + 1.0
        sl += ln
        su += ln * 0.5 * (a + b)
        sv += ln * i
        pts[n, 0] = a
        pts[n, 1] = i
        pts[n + 1, 0] = b
        pts[n + 1, 1] = i
        n += 2
        umin = min(umin, a)
        umax = max(umax, b)
        vmin = min(vmin, i)
        vmax = i
    if sl <= 0.0:
        return 0, math.nan, math.nan, math.nan, math.nan
    u_r = su / sl
    v_r = sv / sl
    sl = 0.0
    su = 0.0
    sv = 0.0
    for j in range(umin, umax + 1):
        uj = np.uint64(j)
        a = vmin
        while a <= vmax and buf[np.uint64(a), uj] == 0:
            a += 1
        if a > vmax:
            continue
        b = vmax
        while buf[np.uint64(b), uj] == 0:
            b -= 1
        ln = b - a + 1.0
        sl += ln
        sv += ln * 0.5 * (a + b)
        su += ln * j
        pts[n, 0] = j
        pts[n, 1] = a
        pts[n + 1, 0] = j
        pts[n + 1, 1] = b
        n += 2
    return n, u_r, v_r, su / sl, sv / sl


@nb.njit(cache=True)
def edge_circle(pts: np.ndarray, w: np.ndarray, n: int, u0: float, v0: float, r: float,
                tol: float, first_tol: float) -> tuple[float, float, float, float, int]:
    """Coope circle through boundary points, fitted twice without the outliers.

    Starts from the circle of radius ``r`` at (u0, v0): points farther than
    ``first_tol`` px from it get weight 0 (limb indentations, stray pixels), the
    circle is fitted, and selection and fit are repeated with ``tol``.  Returns
    (u, v, radius, rms, n_inliers) of the second selection (inliers weight 1).
    """
    cu = u0
    cv = v0
    rad = r
    e2 = 0.0
    m = 0
    for lim in (first_tol, tol):
        e2 = 0.0
        m = 0
        for i in range(n):
            dx = pts[i, 0] - cu
            dy = pts[i, 1] - cv
            d = math.sqrt(dx * dx + dy * dy) - rad
            if -lim <= d <= lim:
                w[i] = 1.0
                e2 += d * d
                m += 1
            else:
                w[i] = 0.0
        cu, cv, rad = coope_fit(pts, w, n, cu, cv)
        if not math.isfinite(cu):
            return math.nan, math.nan, math.nan, math.nan, 0
    return cu, cv, rad, math.sqrt(e2 / m) if m > 0 else math.nan, m


@nb.njit(cache=True)
def window_projection(img: np.ndarray, lut: np.ndarray, bits: int, ball: tuple, uc: float,
                      vc: float, mode: int, min_fill: float, scratch: tuple, out: np.ndarray
                      ) -> None:
    """Full-resolution projection detection in a window centred near (uc, vc).

    ``ball`` = (label, half, r, mask): the ball's label, the window's half-size
    [px], the ball's radius [px] and its secant mask; ``scratch`` = (buf, pu,
    pv, pts, wts), the window buffers.

    The window is (2 half + 1)^2 pixels, the peak searched within ``half - K``
    of its centre (K the mask's half-length); a peak farther than half that
    margin re-centres the window once.  The peak is refined by ``mode``
    (SUBPIXEL_MODES).  Fills ``out`` (N_FIELDS): OK = 1 if a disc was located
    at all (confidence decides "found").
    """
    label, half, r, mask = ball
    buf, pu, pv, pts, wts = scratch
    size = 2 * half + 1
    k = (mask.shape[0] - 1) // 2
    margin = half - k
    h = img.shape[0]
    w = img.shape[1]
    out[:] = 0.0
    out[F_U] = math.nan
    out[F_V] = math.nan
    expect = math.pi * r * r
    pmode = mode if mode <= 1 else 0
    for _ in range(2):
        x0 = int(round(uc)) - half
        y0 = int(round(vc)) - half
        n = classify_window(img, lut, bits, label, (x0, y0, size), buf, pu, pv, True)
        if n < min_fill * expect:
            return
        u = profile_peak(pu, half - margin, half + margin + 1, size, mask, pmode)
        v = profile_peak(pv, half - margin, half + margin + 1, size, mask, pmode)
        if not (math.isfinite(u) and math.isfinite(v)):
            return
        moved = max(abs(u - half), abs(v - half))
        uc = x0 + u
        vc = y0 + v
        if moved <= 0.5 * margin:
            break
    if mode >= 2:
        # chords over the disc's extent plus room for motion blur (<= margin)
        reach = k + min(4, margin)
        npt, ur, vr, ucl, vcl = chord_ends(buf, pv, size, int(round(u)), int(round(v)), reach,
                                           pts)
        if npt == 0:
            return
        if mode == 2:
            u = 0.5 * (ur + ucl)
            v = 0.5 * (vr + vcl)
        else:
            eu, ev, _, _, m = edge_circle(pts, wts, npt, u, v, r - 0.5, 1.5, 4.5)
            if math.isfinite(eu) and m >= 8:
                u = eu
                v = ev
        uc = x0 + u
        vc = y0 + v
    out[F_OK] = 1.0
    out[F_U] = uc
    out[F_V] = vc
    disc_support(buf, (x0, y0, size), uc, vc, r, -1.0, (w, h), 3.0, out)
    out[F_CONF] = min(out[F_AREA], 1.0) * (1.0 - out[F_RING])


@nb.njit(cache=True)
def _coarse_profiles(grid: np.ndarray, cpu: np.ndarray, cpv: np.ndarray) -> None:
    # cpu[l, jj], cpv[l, ii]: counts of label l+1 on the coarse grid
    cpu[:, :] = 0.0
    cpv[:, :] = 0.0
    nl = cpu.shape[0]
    for ii in range(grid.shape[0]):
        for jj in range(grid.shape[1]):
            lab = grid[ii, jj]
            if 0 < lab <= nl:
                cpu[lab - 1, jj] += 1.0
                cpv[lab - 1, ii] += 1.0


@nb.njit(cache=True)
def _detect_projection(img: np.ndarray, table: tuple, coarse_table: tuple, balls: tuple,
                       opts: tuple, coarse: tuple, scratch: tuple, res: np.ndarray) -> None:
    # One call per frame: coarse projections of every label, then a fine window each.
    # table = (lut, bits), coarse_table = (clut, cbits): the classifier's tables;
    # balls = (labels, radii, halves, masks, cmasks); opts = (step, mode, min_fill);
    # coarse = (cpu, cpv, grid) and scratch (see window_projection): buffers.
    lut, bits = table
    clut, cbits = coarse_table
    labels, radii, halves, masks, cmasks = balls
    step, mode, min_fill = opts
    cpu, cpv, grid = coarse
    off = step // 2
    # the coarse pass reads the small table (cache-resident), the window the fine one
    coarse_labels(img, clut, cbits, step, grid)
    _coarse_profiles(grid, cpu, cpv)
    ny, nx = coarse_grid_size(img.shape[0], img.shape[1], step)
    for b in range(labels.shape[0]):
        res[b, :] = 0.0
        res[b, F_U] = math.nan
        res[b, F_V] = math.nan
        lab = labels[b]
        r = radii[b]
        cm = cmasks[b]
        cnt = 0.0
        for jj in range(nx):
            cnt += cpu[lab - 1, jj]
        # the grid samples a disc at about pi (r/step)^2 points
        if cnt < min_fill * math.pi * (r / step) ** 2:
            continue
        uc = off + step * profile_peak(cpu[lab - 1], 0, nx, nx, cm, 0)
        vc = off + step * profile_peak(cpv[lab - 1], 0, ny, ny, cm, 0)
        window_projection(img, lut, bits, (lab, halves[b], r, masks[b]), uc, vc, mode,
                          min_fill, scratch, res[b])


def _padded_masks(radii: Sequence[float]) -> tuple[np.ndarray, int]:
    ms = [secant_mask(r) for r in radii]
    k = max((len(m) - 1) // 2 for m in ms)
    out = np.zeros((len(ms), 2 * k + 1))
    for i, m in enumerate(ms):
        kk = (len(m) - 1) // 2
        out[i, k - kk:k + kk + 1] = m
    return out, k


def _check_step(coarse_step: int, radii: np.ndarray, subpixel: str) -> None:
    # the option checks ProjectionDetector and TrackingDetector share
    if isinstance(coarse_step, bool) or not isinstance(coarse_step, int) \
            or not 1 <= coarse_step <= 16:
        raise ParameterError(f"coarse_step must be an integer in 1..16, got {coarse_step!r}")
    if coarse_step > 0.5 * radii.min():
        raise ParameterError(f"coarse_step = {coarse_step} px is too coarse for a ball of "
                             f"radius {radii.min():g} px (needs <= radius / 2)")
    if subpixel not in SUBPIXEL_MODES:
        raise ParameterError(f"subpixel must be one of {sorted(SUBPIXEL_MODES)}, "
                             f"got {subpixel!r}")


class ProjectionDetector(Detector):
    """One ball per colour class, by the thesis's projection method (Sec 4.1).

    Parameters
    ----------
    classifier : ColourClassifier
    radius_px : float or sequence of float
        Expected apparent ball radius [px], one for all classes or one per class
        in ``colours``.
    colours : sequence of int, optional
        Class indices to look for (default: every class of the classifier); the
        i-th Detection is for ``colours[i]`` and carries ``label = colours[i]``.
    coarse_step : int, optional
        Pixel stride of the coarse pass (1 = the thesis's full-frame projections);
        default: half the smallest radius, at most 16.  The coarse pass reads the
        classifier's small table (``coarse_lut``), the window the fine one.
    margin_px : int, optional
        Window margin around the coarse estimate [px], at least coarse_step / 2
        (the coarse pass's worst error); default max(6, 5/8 coarse_step).
    subpixel : {"edge", "filled", "centroid", "parabola"}
        Sub-pixel refinement (module docstring).
    min_confidence : float
        Smallest confidence reported as found.
    max_outside : float
        Largest fraction of the disc allowed outside the frame.
    min_fill : float
        A class with fewer classified pixels than ``min_fill`` x the disc area is
        absent (no window work).
    """

    def __init__(self, classifier: ColourClassifier, radius_px: float | Sequence[float],
                 colours: Sequence[int] | None = None, coarse_step: int | None = None,
                 margin_px: int | None = None, subpixel: str = "edge", min_confidence: float = 0.6,
                 max_outside: float = 0.02, min_fill: float = 0.3) -> None:
        if not isinstance(classifier, ColourClassifier):
            raise ParameterError("classifier must be a ColourClassifier")
        colours = list(range(classifier.n_classes)) if colours is None else list(colours)
        for c in colours:
            if not 0 <= int(c) < classifier.n_classes:
                raise ParameterError(f"colour class {c} not in the classifier's "
                                     f"0..{classifier.n_classes - 1}")
        if len(set(colours)) != len(colours):
            raise ParameterError("ProjectionDetector finds one ball per colour; colours repeat "
                                 f"in {colours} (use TrackingDetector for same-coloured balls)")
        radii = np.broadcast_to(np.asarray(radius_px, dtype=float), (len(colours),)).copy()
        for r in radii:
            check_range("radius_px", r, 2.0, 200.0)
        if coarse_step is None:  # as coarse as the ball allows, at most 16 px
            coarse_step = int(min(16, max(1, math.floor(0.5 * radii.min()))))
        if margin_px is None:
            # the coarse peak is good to about a quarter of the step; a miss re-centres
            # the window once (window_projection), so 5/8 of the step is ample
            margin_px = max(6, math.ceil(0.625 * coarse_step))
        _check_step(coarse_step, radii, subpixel)
        if isinstance(margin_px, bool) or not isinstance(margin_px, int) \
                or 2 * margin_px < coarse_step:
            raise ParameterError(f"margin_px must be an integer >= coarse_step / 2, got "
                                 f"{margin_px!r}")
        self.min_confidence = check_range("min_confidence", min_confidence, 0.0, 1.0)
        self.max_outside = check_range("max_outside", max_outside, 0.0, 1.0)
        self.min_fill = check_range("min_fill", min_fill, 0.0, 1.0)
        self.classifier = classifier
        self.colours = tuple(int(c) for c in colours)
        self.radii = radii
        self.coarse_step = coarse_step
        self.margin_px = margin_px
        self.subpixel = subpixel
        self._labels = np.array([c + 1 for c in self.colours], dtype=np.int64)
        self._masks, k = _padded_masks(radii)
        self._cmasks, _ = _padded_masks(np.maximum(radii / coarse_step, 0.5))
        self._halves = np.array([int(math.ceil(r + 0.5)) + margin_px for r in radii], np.int64)
        size = 2 * int(self._halves.max()) + 1
        self._buf = np.zeros((size, size), np.uint8)
        self._pu = np.zeros(size)
        self._pv = np.zeros(size)
        self._pts = np.zeros((4 * size, 2))
        self._wts = np.zeros(4 * size)
        self._res = np.zeros((len(colours), N_FIELDS))
        self._shape: tuple[int, int] | None = None

    @property
    def n_balls(self) -> int:
        """One ball per colour class searched."""
        return len(self.colours)

    def _grid(self, shape: tuple[int, int]) -> None:
        if self._shape != shape:
            ny, nx = coarse_grid_size(shape[0], shape[1], self.coarse_step)
            nl = self.classifier.n_classes
            self._cpu = np.zeros((nl, nx))
            self._cpv = np.zeros((nl, ny))
            self._cgrid = np.zeros((ny, nx), np.uint8)
            self._shape = shape

    def detect(self, image: np.ndarray) -> list[Detection]:
        """One Detection per colour in ``colours`` (see the class docstring)."""
        image = check_image(image)
        self._grid(image.shape[:2])
        _detect_projection(image, (self.classifier.lut, self.classifier.bits),
                           (self.classifier.coarse_lut, self.classifier.coarse_bits),
                           (self._labels, self.radii, self._halves, self._masks, self._cmasks),
                           (self.coarse_step, SUBPIXEL_MODES[self.subpixel], self.min_fill),
                           (self._cpu, self._cpv, self._cgrid),
                           (self._buf, self._pu, self._pv, self._pts, self._wts), self._res)
        return [_to_detection(row, c, self.min_confidence, self.max_outside)
                for row, c in zip(self._res, self.colours, strict=True)]


def _to_detection(row: np.ndarray, label: int, min_conf: float, max_out: float) -> Detection:
    conf = float(row[F_CONF])
    if row[F_OK] > 0 and conf >= min_conf and row[F_OUT] <= max_out:
        return Detection.at(row[F_U], row[F_V], row[F_R], conf, label)
    return Detection.missing(label)
