"""Automatic ground truth: circles found by the Hough transform on the saturation channel (Sec 4.5).

The thesis annotates frames with Matlab's ``imfindcircles`` on the saturation
channel, where every painted ball stands out from the white print whatever its
hue, and shading barely matters (scaling a colour keeps S).  Here:

1. S channel, a Gaussian blur, then ``cv2.HoughCircles`` for circles of the
   expected radius range: robust, but its centre is quantised and biased;
2. refinement: the Canny edge pixels of the lightly blurred S channel within
   ``band_px`` of the Hough circle (edges inside the ball lie farther in),
   each moved to the sub-pixel gradient-magnitude maximum along the gradient,
   an algebraic (Coope) circle fit, then a geometric least-squares fit with a
   soft-L1 loss (limb indentations by paint spots do not pull it).

Slow (milliseconds per frame), for offline ground truth as in the thesis; its
centres estimate the silhouette centre, like the detectors.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from magman.outputs import write_atomic
from magman.params import ParameterError, SurfaceParams, check_positive
from magman.vision.colour import check_image

if TYPE_CHECKING:
    from magman.vision.pinhole import PinholeCamera


@dataclass(frozen=True, eq=False)
class Annotation:
    """One circle found in a frame.

    Attributes
    ----------
    centre_px, radius_px : ndarray, shape (2,), float
        Refined centre (u, v) and radius [px].
    hough_centre_px, hough_radius_px : ndarray, shape (2,), float
        The Hough transform's centre and radius [px].
    rms_px : float
        RMS distance of the edge points from the refined circle [px].
    n_points : int
        Edge points used in the fit (0: the Hough circle was kept).
    """

    centre_px: np.ndarray
    radius_px: float
    hough_centre_px: np.ndarray
    hough_radius_px: float
    rms_px: float
    n_points: int

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form [px]."""
        return {"u": float(self.centre_px[0]), "v": float(self.centre_px[1]),
                "radius_px": float(self.radius_px),
                "hough_u": float(self.hough_centre_px[0]),
                "hough_v": float(self.hough_centre_px[1]),
                "hough_radius_px": float(self.hough_radius_px),
                "rms_px": None if not math.isfinite(self.rms_px) else float(self.rms_px),
                "n_points": int(self.n_points)}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Annotation:
        """Inverse of :meth:`to_dict`."""
        rms = d.get("rms_px")
        return cls(np.array([d["u"], d["v"]], float), float(d["radius_px"]),
                   np.array([d.get("hough_u", d["u"]), d.get("hough_v", d["v"])], float),
                   float(d.get("hough_radius_px", d["radius_px"])),
                   math.nan if rms is None else float(rms), int(d.get("n_points", 0)))


@dataclass(frozen=True)
class AnnotateOptions:
    """Parameters of :func:`annotate_image`.

    Attributes
    ----------
    min_radius_px, max_radius_px : int
        Radius range searched by the Hough transform [px].
    max_circles : int
        At most this many circles per frame (strongest first).
    blur_px : int
        Gaussian kernel size before the Hough transform [px] (odd).
    canny_high : float
        Upper Canny threshold (the lower is half) on the S channel [0-255].
    accumulator : float
        Hough accumulator threshold (``param2``): smaller finds more, and more
        false, circles.
    min_distance_px : float
        Smallest distance between circle centres [px]; 0 = 1.6 x min radius.
    band_px : float
        Edge points within this distance of the Hough circle are fitted [px].
    """

    min_radius_px: int = 15
    max_radius_px: int = 45
    max_circles: int = 8
    blur_px: int = 7
    canny_high: float = 60.0
    accumulator: float = 20.0
    min_distance_px: float = 0.0
    band_px: float = 3.0

    def __post_init__(self) -> None:
        if not 2 <= self.min_radius_px < self.max_radius_px:
            raise ParameterError(f"need 2 <= min_radius_px < max_radius_px, got "
                                 f"{self.min_radius_px}, {self.max_radius_px}")
        if self.blur_px < 1 or self.blur_px % 2 == 0:
            raise ParameterError(f"blur_px must be odd and >= 1, got {self.blur_px}")
        if self.max_circles < 1:
            raise ParameterError(f"max_circles must be >= 1, got {self.max_circles}")
        check_positive("canny_high", self.canny_high)
        check_positive("accumulator", self.accumulator)
        check_positive("band_px", self.band_px)
        check_positive("min_distance_px", self.min_distance_px, allow_zero=True)

    @classmethod
    def for_radius(cls, radius_px: float, **kw: Any) -> AnnotateOptions:
        """Options for balls of about ``radius_px`` (search 0.8-1.25 x)."""
        r = check_positive("radius_px", radius_px)
        return cls(min_radius_px=max(2, int(math.floor(0.8 * r))),
                   max_radius_px=int(math.ceil(1.25 * r)), **kw)


def saturation(image: np.ndarray) -> np.ndarray:
    """The S channel of an RGB frame, uint8 (OpenCV's HSV, S scaled to 0-255)."""
    import cv2

    return cv2.cvtColor(check_image(image), cv2.COLOR_RGB2HSV)[:, :, 1]


def _coope(p: np.ndarray) -> tuple[float, float, float]:
    a = np.column_stack([p[:, 0], p[:, 1], np.ones(len(p))])
    b = -(p[:, 0] ** 2 + p[:, 1] ** 2)
    (d, e, f), *_ = np.linalg.lstsq(a, b, rcond=None)
    cu, cv = -0.5 * d, -0.5 * e
    return float(cu), float(cv), float(math.sqrt(max(cu * cu + cv * cv - f, 0.0)))


def fit_circle(points: np.ndarray, loss: str = "soft_l1", f_scale: float = 0.5
               ) -> tuple[np.ndarray, float, float]:
    """Circle through points: algebraic (Coope) start, then geometric least squares.

    Parameters
    ----------
    points : ndarray, shape (N, 2), N >= 3
        Points [px].
    loss, f_scale : str, float
        Robust loss of ``scipy.optimize.least_squares`` on the distances
        |p - c| - r, with its scale [px].

    Returns
    -------
    centre (2,), radius, rms : the circle [px] and the RMS distance of the points.
    """
    from scipy.optimize import least_squares

    p = np.asarray(points, dtype=float)
    if p.ndim != 2 or p.shape[1] != 2 or p.shape[0] < 3:
        raise ParameterError(f"fit_circle needs (N >= 3, 2) points, got {p.shape}")
    m = p.mean(axis=0)
    q = p - m
    cu, cv, r = _coope(q)

    def res(x: np.ndarray) -> np.ndarray:
        return np.hypot(q[:, 0] - x[0], q[:, 1] - x[1]) - x[2]

    def jac(x: np.ndarray) -> np.ndarray:
        d = np.maximum(np.hypot(q[:, 0] - x[0], q[:, 1] - x[1]), 1e-12)
        return np.column_stack([-(q[:, 0] - x[0]) / d, -(q[:, 1] - x[1]) / d,
                                -np.ones(len(q))])

    sol = least_squares(res, np.array([cu, cv, r]), jac=jac, loss=loss, f_scale=f_scale,
                        method="trf")
    x = sol.x
    rms = float(np.sqrt(np.mean(res(x) ** 2)))
    return np.array([x[0] + m[0], x[1] + m[1]]), float(x[2]), rms


def _bilinear(a: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    h, w = a.shape
    x = np.clip(x, 0.0, w - 1.001)
    y = np.clip(y, 0.0, h - 1.001)
    x0 = np.floor(x).astype(np.int64)
    y0 = np.floor(y).astype(np.int64)
    fx = x - x0
    fy = y - y0
    return ((1 - fy) * ((1 - fx) * a[y0, x0] + fx * a[y0, x0 + 1])
            + fy * ((1 - fx) * a[y0 + 1, x0] + fx * a[y0 + 1, x0 + 1]))


def subpixel_edges(channel: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Move integer edge points (N, 2) (u, v) to the gradient-magnitude maximum along the
    gradient in ``channel`` (H, W), the smoothed image they were found in.

    Parabola through the magnitude at -1, 0, +1 px (bilinear samples); a point
    whose magnitude profile is not a maximum stays.
    """
    import cv2

    c = channel.astype(np.float32)
    gx = cv2.Sobel(c, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(c, cv2.CV_32F, 0, 1, ksize=3)
    mag = np.hypot(gx, gy)
    u = points[:, 0].astype(np.int64)
    v = points[:, 1].astype(np.int64)
    g = np.maximum(mag[v, u], 1e-9)
    dx = gx[v, u] / g
    dy = gy[v, u] / g
    pu = points[:, 0].astype(float)
    pv = points[:, 1].astype(float)
    m0 = mag[v, u]
    mm = _bilinear(mag, pu - dx, pv - dy)
    mp = _bilinear(mag, pu + dx, pv + dy)
    den = mm - 2.0 * m0 + mp
    ok = (den < 0) & (m0 >= mm) & (m0 >= mp)
    t = np.where(ok, 0.5 * (mm - mp) / np.where(ok, den, -1.0), 0.0)
    t = np.clip(t, -0.5, 0.5)
    return np.column_stack([pu + t * dx, pv + t * dy])


def bowl_region(camera: PinholeCamera, surface: SurfaceParams | None = None,
                margin_px: float = 2.0) -> np.ndarray:
    """Pixels (H, W) bool where the printed bowl is seen (its top face out to r_build).

    The rim circle rho = r_build at its height is projected by ``camera`` and
    filled, grown by ``margin_px``.  Outside lies the dark floor, whose
    saturation is noise (S = (max - min) / max of small values) and fills the
    Hough transform with false circles.
    """
    import cv2

    from magman.surface import Bowl

    phys = Bowl(SurfaceParams() if surface is None else surface).physical
    a = np.linspace(0.0, 2.0 * np.pi, 360, endpoint=False)
    x, y = phys.rho_max * np.cos(a), phys.rho_max * np.sin(a)
    rim = camera.project(np.column_stack([x, y, phys.height(x, y)]))
    mask = np.zeros((camera.height, camera.width), np.uint8)
    cv2.fillPoly(mask, [np.round(rim * 16).astype(np.int32)], 1, lineType=cv2.LINE_8, shift=4)
    if margin_px > 0:
        k = int(2 * math.ceil(margin_px) + 1)
        mask = cv2.dilate(mask, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k)))
    return mask.astype(bool)


def annotate_image(image: np.ndarray, options: AnnotateOptions | None = None,
                   mask: np.ndarray | None = None) -> list[Annotation]:
    """Circles in one frame, strongest Hough response first (see the module docstring).

    With ``mask`` (H, W) bool (e.g. :func:`bowl_region`) the saturation outside
    it is set to zero and circles whose centre lies outside are dropped.
    """
    import cv2

    opt = AnnotateOptions() if options is None else options
    s = saturation(image)
    if mask is not None:
        m = np.asarray(mask, dtype=bool)
        if m.shape != s.shape:
            raise ParameterError(f"mask must have the image's shape {s.shape}, got {m.shape}")
        s = np.where(m, s, 0).astype(np.uint8)
    blurred = cv2.GaussianBlur(s, (opt.blur_px, opt.blur_px), 0)
    min_dist = opt.min_distance_px or 1.6 * opt.min_radius_px
    circles = cv2.HoughCircles(blurred, cv2.HOUGH_GRADIENT, dp=1, minDist=min_dist,
                               param1=opt.canny_high, param2=opt.accumulator,
                               minRadius=opt.min_radius_px, maxRadius=opt.max_radius_px)
    if circles is None:
        return []
    if mask is not None:
        cu_, cv_ = circles[0, :, 0], circles[0, :, 1]
        iu = np.clip(np.round(cu_).astype(int), 0, m.shape[1] - 1)
        iv = np.clip(np.round(cv_).astype(int), 0, m.shape[0] - 1)
        circles = circles[:, m[iv, iu]]
        if circles.shape[1] == 0:
            return []
    fine = cv2.GaussianBlur(s, (3, 3), 0)
    edges = cv2.Canny(fine, 0.5 * opt.canny_high, opt.canny_high, L2gradient=True)
    ev, eu = np.nonzero(edges)
    pts = np.column_stack([eu, ev]).astype(float)
    if len(pts):
        pts = subpixel_edges(fine, pts)
    out = []
    for cu, cv, cr in circles[0, :opt.max_circles]:
        hc = np.array([float(cu), float(cv)])
        d = np.abs(np.hypot(pts[:, 0] - cu, pts[:, 1] - cv) - cr)
        near = pts[d <= opt.band_px]
        if len(near) >= max(12, int(0.5 * math.pi * cr)):
            c, r, rms = fit_circle(near)
            # a refinement that runs away from the Hough circle fitted something else
            if np.hypot(*(c - hc)) <= opt.band_px and abs(r - cr) <= opt.band_px:
                out.append(Annotation(c, r, hc, float(cr), rms, len(near)))
                continue
        out.append(Annotation(hc, float(cr), hc, float(cr), math.nan, 0))
    return out


def annotate_frames(images: Sequence[np.ndarray], options: AnnotateOptions | None = None,
                    mask: np.ndarray | None = None,
                    progress: Callable[[int, int], None] | None = None
                    ) -> list[list[Annotation]]:
    """:func:`annotate_image` for every frame (one ``mask`` for all); ``progress(done,
    total)`` after each frame."""
    out = []
    for k, im in enumerate(images):
        out.append(annotate_image(im, options, mask))
        if progress is not None:
            progress(k + 1, len(images))
    return out


def annotations_to_array(annotations: Sequence[Sequence[Annotation]], n_max: int | None = None
                         ) -> np.ndarray:
    """(F, B, 2) centres [px], NaN-padded to the largest count (or ``n_max``)."""
    b = max((len(a) for a in annotations), default=0) if n_max is None else int(n_max)
    out = np.full((len(annotations), b, 2), np.nan)
    for i, a in enumerate(annotations):
        for j, c in enumerate(a[:b]):
            out[i, j] = c.centre_px
    return out


def mean_radius(annotations: Sequence[Sequence[Annotation]]) -> float:
    """Mean refined radius over all annotations [px] (for the secant mask, Sec 4.5)."""
    r = [c.radius_px for a in annotations for c in a]
    if not r:
        raise ParameterError("no circles were annotated")
    return float(np.mean(r))


def save_annotations(path: str | Path, names: Sequence[str],
                     annotations: Sequence[Sequence[Annotation]],
                     options: AnnotateOptions | None = None) -> Path:
    """Write annotations as JSON: ``{"frames": [{"file": ..., "circles": [...]}, ...]}``."""
    if len(names) != len(annotations):
        raise ParameterError(f"{len(names)} names for {len(annotations)} annotated frames")
    d = {"format": "magman-vision-annotations", "version": 1,
         "options": None if options is None else options.__dict__,
         "frames": [{"file": str(n), "circles": [c.to_dict() for c in a]}
                    for n, a in zip(names, annotations, strict=True)]}
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(p, json.dumps(d, indent=1))
    return p


def load_annotations(path: str | Path) -> tuple[list[str], list[list[Annotation]]]:
    """Read :func:`save_annotations` output: (file names, annotations per frame)."""
    p = Path(path)
    try:
        d = json.loads(p.read_text())
    except json.JSONDecodeError as exc:
        raise ParameterError(f"{p}: not valid JSON ({exc.msg}, line {exc.lineno})") from None
    except UnicodeDecodeError:
        raise ParameterError(f"{p}: not a text file") from None
    if not isinstance(d, dict) or d.get("format") != "magman-vision-annotations":
        raise ParameterError(f"{p}: not a magman-vision-annotations file")
    names = [str(f["file"]) for f in d["frames"]]
    ann = [[Annotation.from_dict(c) for c in f["circles"]] for f in d["frames"]]
    return names, ann
