"""Several balls, of different colours or of one colour, tracked from frame to frame.

Per ball the tracker keeps the last centre and the velocity [px/frame] and
looks only in a full-resolution window around the constant-velocity prediction
(a few thousand pixels instead of the frame's 307 200).  Balls lost (or never
seen) are searched on a coarse grid of every ``coarse_step``-th pixel, as the
lab's tracker does, then located in a window around the coarse hit.

Inside a window, a ball whose colour no ball near it shares is located as in
:mod:`.projection`; balls of one colour close enough to share a window are
separated on the window's *border pixels*: RANSAC over circles of the known
radius through pairs of them, centres near the prediction, then a Coope circle
fit to the inliers.  Balls located earlier in the frame are erased from later
windows, so each ball is claimed once.

Confidence: as in :mod:`.projection`, or for RANSAC min(fraction of the disc
classified, fraction of 32 angular sectors holding inlier border pixels), so a
half-hidden ball stays below the default threshold.  A ball keeps its index
while tracked; balls of one colour lost together may swap indices when found
again.  One compiled call per frame, in preallocated buffers.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numba as nb
import numpy as np

from magman.params import ParameterError, check_range
from magman.vision.colour import ColourClassifier, check_image
from magman.vision.detectors.base import BallSpec, Detection, Detector
from magman.vision.detectors.classify import (
    classify_annulus,
    classify_window,
    coarse_grid_size,
    coarse_labels,
)
from magman.vision.detectors.projection import (
    F_AREA,
    F_CONF,
    F_OK,
    F_OUT,
    F_R,
    F_RING,
    F_U,
    F_V,
    N_FIELDS,
    SUBPIXEL_MODES,
    _check_step,
    _padded_masks,
    chord_ends,
    disc_support,
    edge_circle,
    window_projection,
)

_SECTORS = 32


# --- compiled kernels ----------------------------------------------------------------------------

@nb.njit(cache=True)
def _xorshift(state: np.ndarray) -> int:
    # xorshift64*: deterministic, seeded per frame so a frame's result does not
    # depend on the history
    x = state[0]
    x ^= x >> np.uint64(12)
    x ^= x << np.uint64(25)
    x ^= x >> np.uint64(27)
    state[0] = x
    return (x * np.uint64(2685821657736338717)) >> np.uint64(11)


@nb.njit(cache=True)
def touch_window(img: np.ndarray, uc: float, vc: float, half: int) -> int:
    """Read one byte per cache line of the window around (uc, vc); returns their sum.

    Rows 1920 bytes apart (640 px frame) defeat the hardware prefetcher; these
    independent loads bring all windows' lines into the cache at once (the sum
    only keeps them from being optimised away).
    """
    h = img.shape[0]
    w = img.shape[1]
    x0 = max(int(round(uc)) - half, 0)
    x1 = min(int(round(uc)) + half + 1, w)
    y0 = max(int(round(vc)) - half, 0)
    y1 = min(int(round(vc)) + half + 1, h)
    s = 0
    for y in range(y0, y1):
        for x in range(x0, x1, 16):
            s += img[y, x, 0]
        s += img[y, x1 - 1, 2]
    return s


@nb.njit(cache=True)
def erase_disc(buf: np.ndarray, x0: int, y0: int, size: int, u: float, v: float,
               radius: float) -> None:
    """Zero the window pixels within ``radius`` of (u, v) (a ball already claimed)."""
    r2 = radius * radius
    ilo = max(int(math.floor(v - radius)) - y0, 0)
    ihi = min(int(math.ceil(v + radius)) - y0, size - 1)
    for i in range(ilo, ihi + 1):
        dy = y0 + i - v
        if dy * dy > r2:
            continue
        hw = math.sqrt(r2 - dy * dy)
        a = max(int(math.ceil(u - hw)) - x0, 0)
        b = min(int(math.floor(u + hw)) - x0, size - 1)
        for j in range(a, b + 1):
            buf[i, j] = 0


@nb.njit(cache=True)
def border_points(buf: np.ndarray, size: int, pts: np.ndarray) -> int:
    """Classified pixels with an unclassified 4-neighbour, in window coordinates.

    Neighbours outside the window are unknown and do not make a border.
    Returns the number of points written into ``pts`` (capped at its length).
    """
    cap = pts.shape[0]
    n = 0
    for i in range(size):
        for j in range(size):
            if buf[i, j] == 0:
                continue
            if ((i > 0 and buf[i - 1, j] == 0) or (i < size - 1 and buf[i + 1, j] == 0)
                    or (j > 0 and buf[i, j - 1] == 0) or (j < size - 1 and buf[i, j + 1] == 0)):
                if n < cap:
                    pts[n, 0] = j
                    pts[n, 1] = i
                    n += 1
    return n


@nb.njit(cache=True)
def ransac_circle(pts: np.ndarray, n: int, r: float, u0: float, v0: float, reach: float,
                  iters: int, tol: float, seed: int) -> tuple[float, float, int]:
    """Best circle of known radius ``r`` through pairs of points, centred within ``reach`` of
    (u0, v0): (u, v, score), score 0 if no admissible hypothesis was drawn.

    Two points at distance d (0.4 r <= d <= 2 r) give two centres on their
    bisector; a centre scores the points within ``tol`` of its circle.
    """
    state = np.empty(1, np.uint64)
    state[0] = np.uint64(seed) * np.uint64(0x9E3779B97F4A7C15) + np.uint64(1)
    best = 0
    bu = math.nan
    bv = math.nan
    reach2 = reach * reach
    lo2 = max(r - tol, 0.0) ** 2
    hi2 = (r + tol) ** 2
    if n < 3:
        return bu, bv, 0
    for _ in range(iters):
        i = _xorshift(state) % np.uint64(n)
        j = _xorshift(state) % np.uint64(n)
        dx = pts[j, 0] - pts[i, 0]
        dy = pts[j, 1] - pts[i, 1]
        d2 = dx * dx + dy * dy
        if d2 < 0.16 * r * r or d2 > 4.0 * r * r:
            continue
        d = math.sqrt(d2)
        hgt = math.sqrt(max(r * r - 0.25 * d2, 0.0))
        mu = 0.5 * (pts[i, 0] + pts[j, 0])
        mv = 0.5 * (pts[i, 1] + pts[j, 1])
        for sgn in (-1.0, 1.0):
            cu = mu - sgn * hgt * dy / d
            cv = mv + sgn * hgt * dx / d
            if (cu - u0) ** 2 + (cv - v0) ** 2 > reach2:
                continue
            score = 0
            for k in range(n):
                dx = pts[k, 0] - cu
                dy = pts[k, 1] - cv
                d2 = dx * dx + dy * dy
                if lo2 <= d2 <= hi2:
                    score += 1
            if score > best:
                best = score
                bu = cu
                bv = cv
    return bu, bv, best


@nb.njit(cache=True)
def sector_coverage(pts: np.ndarray, w: np.ndarray, n: int, u: float, v: float) -> float:
    """Fraction of 32 angular sectors around (u, v) that hold a point of positive weight."""
    occ = np.zeros(_SECTORS, np.uint8)
    for i in range(n):
        if w[i] > 0.0:
            a = math.atan2(pts[i, 1] - v, pts[i, 0] - u)
            s = int((a + math.pi) * (_SECTORS / (2.0 * math.pi))) % _SECTORS
            occ[s] = 1
    return occ.sum() / _SECTORS


@nb.njit(cache=True)
def window_ransac(img: np.ndarray, lut: np.ndarray, bits: int, ball: tuple, uc: float,
                  vc: float, ransac: tuple, erase: tuple, scratch: tuple, out: np.ndarray
                  ) -> None:
    """Locate one ball among same-coloured ones in the window around (uc, vc).

    ``ball``, ``scratch`` and ``out`` as for :func:`~.projection.window_projection`
    (mask unused); ``ransac`` = (reach, iters, tol) of :func:`ransac_circle`.
    The balls in ``erase`` = (erase_uv, erase_r, n_erase), already claimed, are
    removed from the window first (radii ``erase_r`` + 1.5 px).
    """
    label, half, r, _ = ball
    reach, iters, tol = ransac
    erase_uv, erase_r, n_erase = erase
    buf, pu, pv, pts, wts = scratch
    size = 2 * half + 1
    out[:] = 0.0
    out[F_U] = math.nan
    out[F_V] = math.nan
    x0 = int(round(uc)) - half
    y0 = int(round(vc)) - half
    n = classify_window(img, lut, bits, label, (x0, y0, size), buf, pu, pv, False)
    if n < 0.3 * math.pi * r * r:
        return
    for q in range(n_erase):
        erase_disc(buf, x0, y0, size, erase_uv[q, 0], erase_uv[q, 1], erase_r[q] + 1.5)
    npt = border_points(buf, size, pts)
    # border pixels are the outermost classified pixel centres: about half a
    # pixel inside the true edge
    rb = r - 0.5
    hu, hv, score = ransac_circle(pts, npt, rb, uc - x0, vc - y0, reach, iters, tol,
                                  x0 * 7919 + y0)
    if score < 8:
        return
    u, v, rf, _, m = edge_circle(pts, wts, npt, hu, hv, rb, tol, tol)
    if not math.isfinite(u) or m < 8 or abs(rf - rb) > 0.25 * r:
        return
    cov = sector_coverage(pts, wts, npt, u, v)
    uc = x0 + u
    vc = y0 + v
    out[F_OK] = 1.0
    out[F_U] = uc
    out[F_V] = vc
    disc_support(buf, (x0, y0, size), uc, vc, r, -1.0, (img.shape[1], img.shape[0]), 3.0, out)
    out[F_R] = rf + 0.5
    out[F_CONF] = min(min(out[F_AREA], 1.0), cov)


@nb.njit(cache=True)
def window_track(img: np.ndarray, lut: np.ndarray, bits: int, ball: tuple, uc: float,
                 vc: float, min_fill: float, e: float, scratch: tuple, out: np.ndarray) -> None:
    """Locate a ball near a good guess (uc, vc): outer boundary of the blob, circle fit.

    ``ball``, ``scratch`` and ``out`` as for :func:`~.projection.window_projection`
    (mask unused).  The tracker's fast path: no correlation (the prediction
    places the disc inside the window); the filled blob's centroid from its
    outer boundary starts :func:`edge_circle`.

    With ``e`` > 0 the guess is trusted to within e px: only the ring
    r - e - 1.5 < d <= r + e + 3 is classified (:func:`classify_annulus`:
    outline and confidence ring r + 2 .. r + 5), and confidence rests on the
    band r - e - 1.5 .. r.  A fit farther than e - 0.5 px from the guess (with
    e <= 0: a third of the margin) re-centres the window, classified in full.
    """
    label, half, r, _ = ball
    buf, pu, pv, pts, wts = scratch
    size = 2 * half + 1
    k = int(math.ceil(r + 0.5))
    margin = half - k
    out[:] = 0.0
    out[F_U] = math.nan
    out[F_V] = math.nan
    u = math.nan
    v = math.nan
    rf = math.nan
    x0 = 0
    y0 = 0
    r_in = -1.0
    for it in range(2):
        x0 = int(round(uc)) - half
        y0 = int(round(vc)) - half
        band = it == 0 and e > 0.0 and r - e - 1.5 > 0.25 * r and e + 3.0 <= margin + k - r
        if band:
            r_in = r - e - 1.5
            n = classify_annulus(img, lut, bits, label, (x0, y0, size), r_in, r + e + 3.0, buf,
                                 pv)
            expect = math.pi * (r * r - r_in * r_in)
        else:
            r_in = -1.0
            n = classify_window(img, lut, bits, label, (x0, y0, size), buf, pu, pv, False)
            expect = math.pi * r * r
        if n < min_fill * expect:
            return
        npt, ur, vr, ucl, vcl = chord_ends(buf, pv, size, half, half, half, pts)
        if npt == 0:
            return
        u0 = 0.5 * (ur + ucl)
        v0 = 0.5 * (vr + vcl)
        u, v, rf, _, m = edge_circle(pts, wts, npt, u0, v0, r - 0.5, 1.5, 4.5)
        if not math.isfinite(u) or m < 8:
            u = u0
            v = v0
            rf = r - 0.5
        moved = math.hypot(u - half, v - half)
        uc = x0 + u
        vc = y0 + v
        if moved <= (e - 0.5 if band else margin / 3.0):
            break
    out[F_OK] = 1.0
    out[F_U] = uc
    out[F_V] = vc
    disc_support(buf, (x0, y0, size), uc, vc, r, r_in, (img.shape[1], img.shape[0]), 3.0, out,
                 2)
    # boundary pixels lie about half a pixel inside the edge
    out[F_R] = rf + 0.5
    out[F_CONF] = min(out[F_AREA], 1.0) * (1.0 - out[F_RING])


@nb.njit(cache=True)
def _grid_erase(grid: np.ndarray, step: int, u: float, v: float, radius: float) -> None:
    # clear grid cells whose pixel lies within radius of (u, v)
    off = step // 2
    ny, nx = grid.shape
    ilo = max(int(math.ceil((v - radius - off) / step)), 0)
    ihi = min(int(math.floor((v + radius - off) / step)), ny - 1)
    jlo = max(int(math.ceil((u - radius - off) / step)), 0)
    jhi = min(int(math.floor((u + radius - off) / step)), nx - 1)
    r2 = radius * radius
    for ii in range(ilo, ihi + 1):
        dy = off + ii * step - v
        for jj in range(jlo, jhi + 1):
            dx = off + jj * step - u
            if dx * dx + dy * dy <= r2:
                grid[ii, jj] = 0


@nb.njit(cache=True)
def _grid_best(grid: np.ndarray, label: int, rc: float, pref: np.ndarray
               ) -> tuple[int, int, float]:
    # cell of ``label`` whose disc of radius rc cells holds most cells of ``label``
    ny, nx = grid.shape
    for ii in range(ny):
        pref[ii, 0] = 0
        for jj in range(nx):
            pref[ii, jj + 1] = pref[ii, jj] + (1 if grid[ii, jj] == label else 0)
    kr = int(math.floor(rc))
    best = 0.0
    bi = -1
    bj = -1
    for ii in range(ny):
        if pref[ii, nx] == 0:
            continue
        for jj in range(nx):
            if grid[ii, jj] != label:
                continue
            s = 0
            for dd in range(-kr, kr + 1):
                y = ii + dd
                if y < 0 or y >= ny:
                    continue
                hw = int(math.floor(math.sqrt(max(rc * rc - dd * dd, 0.0))))
                a = max(jj - hw, 0)
                b = min(jj + hw + 1, nx)
                s += pref[y, b] - pref[y, a]
            if s > best:
                best = s
                bi = ii
                bj = jj
    return bi, bj, best


@nb.njit(cache=True)
def _disc_cells(rc: float) -> float:
    kr = int(math.floor(rc))
    s = 0
    for dd in range(-kr, kr + 1):
        s += 2 * int(math.floor(math.sqrt(max(rc * rc - dd * dd, 0.0)))) + 1
    return float(s)


@nb.njit(cache=True)
def _accept(row: np.ndarray, min_conf: float, max_out: float) -> bool:
    return row[F_OK] > 0.0 and row[F_CONF] >= min_conf and row[F_OUT] <= max_out


@nb.njit(cache=True)
def _fine(img, table, b, guess, balls, opts, seen, work, res, force_ransac):
    # Fine stage for ball b near guess = (uc, vc, e) (e: see window_track).  Same-coloured
    # balls already found in this frame are erased; if another same-coloured ball is
    # expected nearby and not yet found, use RANSAC on the border pixels, otherwise
    # projections.  table = (lut, bits); balls = (labels, radii, halves, masks, group);
    # opts = (mode, min_fill, reach, iters, tol); seen = (known, found, pos_now);
    # work = (buf, pu, pv, pts, wts, erase_uv, erase_r).
    lut, bits = table
    uc, vc, e = guess
    labels, radii, halves, masks, group = balls
    mode, min_fill, reach, iters, tol = opts
    known, found, pos_now = seen
    buf, pu, pv, pts, wts, erase_uv, erase_r = work
    scratch = (buf, pu, pv, pts, wts)
    lab = labels[b]
    r = radii[b]
    half = halves[b]
    ne = 0
    conflict = force_ransac
    if group[b] > 1:
        for b2 in range(labels.shape[0]):
            if b2 == b or labels[b2] != lab or known[b2] == 0:
                continue
            d = math.hypot(pos_now[b2, 0] - uc, pos_now[b2, 1] - vc)
            if d > 1.5 * half + radii[b2] + 2.0:
                continue
            if found[b2]:
                erase_uv[ne, 0] = pos_now[b2, 0]
                erase_uv[ne, 1] = pos_now[b2, 1]
                erase_r[ne] = radii[b2]
                ne += 1
            else:
                conflict = True
    ball = (lab, half, r, masks[b])
    if conflict or ne > 0:
        window_ransac(img, lut, bits, ball, uc, vc, (reach, iters, tol),
                      (erase_uv, erase_r, ne), scratch, res[b])
    elif mode == 3:
        window_track(img, lut, bits, ball, uc, vc, min_fill, e, scratch, res[b])
    else:
        window_projection(img, lut, bits, ball, uc, vc, mode, min_fill, scratch, res[b])


@nb.njit(cache=True)
def _track_frame(img, table, balls, opts, track, seen, work, grids, res):
    # One frame: windows around the predictions, then a coarse search for the rest.
    # table, balls, seen, work: see _fine; opts = (step, mode, min_fill, min_conf,
    # max_out, reach, iters, tol, search_tries); track = (pos, vel, tracked, innov),
    # the tracks; grids = (grid, pref), the coarse search's buffers.
    lut, bits = table
    labels, radii, halves, masks, group = balls
    step, mode, min_fill, min_conf, max_out, reach, iters, tol, search_tries = opts
    pos, vel, tracked, innov = track
    known, found, pos_now = seen
    grid, pref = grids
    nball = labels.shape[0]
    # predictions of tracked balls; `known` marks balls with a position this frame
    for b in range(nball):
        found[b] = False
        res[b, :] = 0.0
        res[b, F_U] = math.nan
        res[b, F_V] = math.nan
        if tracked[b]:
            pos_now[b, 0] = pos[b, 0] + vel[b, 0]
            pos_now[b, 1] = pos[b, 1] + vel[b, 1]
            known[b] = 1
        else:
            known[b] = 0
    touched = 0
    for b in range(nball):
        if tracked[b]:
            touched += touch_window(img, pos_now[b, 0], pos_now[b, 1], halves[b])
    # 1. windows around the predictions; a prediction is trusted to within 1.5 x
    # the last innovation + 1.5 px (at least 2.5 px, at most the margin)
    for b in range(nball):
        if not tracked[b]:
            continue
        e = min(max(1.5 * innov[b] + 1.5, 2.5), reach) if innov[b] >= 0.0 else 0.0
        _fine(img, table, b, (pos_now[b, 0], pos_now[b, 1], e), balls,
              (mode, min_fill, reach, iters, tol), seen, work, res, False)
        if _accept(res[b], min_conf, max_out):
            found[b] = True
            innov[b] = math.hypot(res[b, F_U] - pos_now[b, 0], res[b, F_V] - pos_now[b, 1])
            pos_now[b, 0] = res[b, F_U]
            pos_now[b, 1] = res[b, F_V]
        else:
            known[b] = 0
    # 2. coarse full-frame search for the rest
    lost = 0
    for b in range(nball):
        if not found[b]:
            lost += 1
    if lost > 0:
        coarse_labels(img, lut, bits, step, grid)
        for b in range(nball):
            if found[b]:
                _grid_erase(grid, step, pos_now[b, 0], pos_now[b, 1], radii[b] + 2.0)
        for b in range(nball):
            if found[b]:
                continue
            lab = labels[b]
            rc = radii[b] / step
            need = min_fill * _disc_cells(rc)
            for _ in range(search_tries):
                bi, bj, s = _grid_best(grid, lab, rc, pref)
                if bi < 0 or s < need:
                    break
                uc = step // 2 + bj * step
                vc = step // 2 + bi * step
                _fine(img, table, b, (uc, vc, 0.0), balls,
                      (mode, min_fill, reach + step, iters, tol), seen, work, res, group[b] > 1)
                if _accept(res[b], min_conf, max_out):
                    found[b] = True
                    known[b] = 1
                    innov[b] = -1.0
                    pos_now[b, 0] = res[b, F_U]
                    pos_now[b, 1] = res[b, F_V]
                    _grid_erase(grid, step, pos_now[b, 0], pos_now[b, 1], radii[b] + 2.0)
                    break
                # not a ball of this size here: clear the candidate's core and retry
                _grid_erase(grid, step, uc, vc, 0.5 * radii[b])
    if touched < 0:  # never: keeps the touching loads alive
        lost += 1
    # 3. state update (constant-velocity model, pixels per frame)
    for b in range(nball):
        if found[b]:
            if tracked[b]:
                vel[b, 0] = pos_now[b, 0] - pos[b, 0]
                vel[b, 1] = pos_now[b, 1] - pos[b, 1]
            else:
                vel[b, 0] = 0.0
                vel[b, 1] = 0.0
            pos[b, 0] = pos_now[b, 0]
            pos[b, 1] = pos_now[b, 1]
            tracked[b] = 1
        else:
            tracked[b] = 0
            innov[b] = -1.0
            vel[b, 0] = 0.0
            vel[b, 1] = 0.0
    return lost


# --- public class --------------------------------------------------------------------------------

@dataclass(frozen=True)
class RansacParams:
    """How :class:`TrackingDetector` separates balls of one colour that share a window.

    Attributes
    ----------
    iterations : int
        Pairs of border pixels drawn per RANSAC run.
    tol_px : float
        Inlier band around a circle hypothesis [px], in [0.25, 10].
    """

    iterations: int = 48
    tol_px: float = 1.5

    def __post_init__(self) -> None:
        if isinstance(self.iterations, bool) or not isinstance(self.iterations, int) \
                or self.iterations < 1:
            raise ParameterError(f"ransac iterations must be a positive integer, "
                                 f"got {self.iterations!r}")
        object.__setattr__(self, "tol_px", check_range("ransac tol_px", self.tol_px, 0.25, 10.0))


class TrackingDetector(Detector):
    """Track several balls: windows around predictions, coarse full-frame search when lost.

    Parameters
    ----------
    classifier : ColourClassifier
    balls : sequence of BallSpec
        The balls; several may share a colour class.  Detection ``label`` is the
        ball's index in this sequence.
    coarse_step : int
        Stride of the full-frame coarse search [px].
    margin_px : int
        Window margin around the predicted disc [px]: the largest error of
        the constant-velocity prediction the tracker tolerates (a ball
        accelerating at a [px/frame^2] deviates by a px per frame).
    subpixel : str
        Refinement of the projection path (see :mod:`.projection`).
    min_confidence, max_outside, min_fill : float
        As for :class:`~.projection.ProjectionDetector`.
    ransac : RansacParams, optional
        The RANSAC separation of same-coloured balls (default ``RansacParams()``).
    search_tries : int
        Coarse candidates tried per lost ball before giving up for this frame.

    The parameters are fixed at construction (handed to the compiled kernel once).
    """

    def __init__(self, classifier: ColourClassifier, balls: Sequence[BallSpec],
                 coarse_step: int = 4, margin_px: int = 6, subpixel: str = "edge",
                 min_confidence: float = 0.6, max_outside: float = 0.02,
                 min_fill: float = 0.3, ransac: RansacParams | None = None,
                 search_tries: int = 3) -> None:
        if not isinstance(classifier, ColourClassifier):
            raise ParameterError("classifier must be a ColourClassifier")
        balls = list(balls)
        if not balls or not all(isinstance(b, BallSpec) for b in balls):
            raise ParameterError("TrackingDetector needs a non-empty sequence of BallSpec")
        for b in balls:
            if b.colour >= classifier.n_classes:
                raise ParameterError(f"ball colour class {b.colour} not in the classifier's "
                                     f"0..{classifier.n_classes - 1}")
        radii = np.array([b.radius_px for b in balls], dtype=float)
        _check_step(coarse_step, radii, subpixel)
        if isinstance(margin_px, bool) or not isinstance(margin_px, int) or margin_px < 2:
            raise ParameterError(f"margin_px must be an integer >= 2, got {margin_px!r}")
        ransac = RansacParams() if ransac is None else ransac
        if not isinstance(ransac, RansacParams):
            raise ParameterError(f"ransac must be a RansacParams, got {ransac!r}")
        if isinstance(search_tries, bool) or not isinstance(search_tries, int) \
                or search_tries < 1:
            raise ParameterError(f"search_tries must be a positive integer, got {search_tries!r}")
        self.min_confidence = check_range("min_confidence", min_confidence, 0.0, 1.0)
        self.max_outside = check_range("max_outside", max_outside, 0.0, 1.0)
        self.min_fill = check_range("min_fill", min_fill, 0.0, 1.0)
        self.ransac = ransac
        self.ransac_tol_px = ransac.tol_px
        self.classifier = classifier
        self.balls = tuple(balls)
        self.coarse_step = coarse_step
        self.margin_px = margin_px
        self.subpixel = subpixel
        self.ransac_iterations = ransac.iterations
        self.search_tries = search_tries
        self._labels = np.array([b.colour + 1 for b in balls], dtype=np.int64)
        self._group = np.array([int(np.sum(self._labels == lab)) for lab in self._labels],
                               dtype=np.int64)
        self._radii = radii
        self._masks, _ = _padded_masks(radii)
        self._halves = np.array([int(math.ceil(r + 0.5)) + margin_px for r in radii], np.int64)
        size = 2 * int(self._halves.max()) + 1
        nb_ = len(balls)
        self._buf = np.zeros((size, size), np.uint8)
        self._pu = np.zeros(size)
        self._pv = np.zeros(size)
        self._pts = np.zeros((max(4 * size, size * size // 2), 2))
        self._wts = np.zeros(self._pts.shape[0])
        self._erase_uv = np.zeros((nb_, 2))
        self._erase_r = np.zeros(nb_)
        self._pos = np.zeros((nb_, 2))
        self._vel = np.zeros((nb_, 2))
        self._tracked = np.zeros(nb_, np.int64)
        self._innov = np.full(nb_, -1.0)
        self.n_searched = 0
        """Balls searched for in the full frame so far (not found in their windows)."""
        self._pos_now = np.zeros((nb_, 2))
        self._known = np.zeros(nb_, np.int64)
        self._found = np.zeros(nb_, np.bool_)
        self._res = np.zeros((nb_, N_FIELDS))
        self._shape: tuple[int, int] | None = None

    @classmethod
    def for_colours(cls, classifier: ColourClassifier, colours: Sequence[int],
                    radius_px: float | Sequence[float], **kwargs: object) -> TrackingDetector:
        """One ball per entry of ``colours`` (class indices, repeats allowed)."""
        radii = np.broadcast_to(np.asarray(radius_px, dtype=float), (len(colours),))
        balls = [BallSpec(int(c), float(r)) for c, r in zip(colours, radii, strict=True)]
        return cls(classifier, balls, **kwargs)

    @property
    def n_balls(self) -> int:
        """Number of balls tracked."""
        return len(self.balls)

    @property
    def velocities_px(self) -> np.ndarray:
        """Current velocity estimates [px/frame], (B, 2); 0 for balls not tracked."""
        return self._vel.copy()

    def reset(self) -> None:
        """Drop all tracks: the next frame is searched in full."""
        self._tracked[:] = 0
        self._innov[:] = -1.0
        self._vel[:] = 0.0

    def _grid(self, shape: tuple[int, int]) -> None:
        if self._shape != shape:
            ny, nx = coarse_grid_size(shape[0], shape[1], self.coarse_step)
            self._gridbuf = np.zeros((ny, nx), np.uint8)
            self._pref = np.zeros((ny, nx + 1), np.int32)
            if self._shape is not None:
                self.reset()
            self._shape = shape
            # every array is updated in place, so the argument list is built once
            self._args = (
                (self.classifier.lut, self.classifier.bits),
                (self._labels, self._radii, self._halves, self._masks, self._group),
                (self.coarse_step, SUBPIXEL_MODES[self.subpixel], self.min_fill,
                 self.min_confidence, self.max_outside, float(self.margin_px),
                 self.ransac_iterations, self.ransac_tol_px, self.search_tries),
                (self._pos, self._vel, self._tracked, self._innov),
                (self._known, self._found, self._pos_now),
                (self._buf, self._pu, self._pv, self._pts, self._wts, self._erase_uv,
                 self._erase_r),
                (self._gridbuf, self._pref), self._res)

    def detect(self, image: np.ndarray) -> list[Detection]:
        """One Detection per ball, in the order of ``balls``."""
        image = check_image(image)
        self._grid(image.shape[:2])
        self.n_searched += _track_frame(image, *self._args)
        res = self._res
        return [Detection.at(res[b, F_U], res[b, F_V], res[b, F_R], res[b, F_CONF], b)
                if f else Detection.missing(b) for b, f in enumerate(self._found)]
