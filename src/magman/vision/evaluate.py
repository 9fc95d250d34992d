"""Error statistics of a detector against ground truth or annotations (thesis Sec 4.5).

Errors are *detection minus truth*.  In pixels they compare image centres
(rendered frames: the exact silhouette centre ``RenderedFrame.silhouette_px``,
what an unbiased detector measures; real frames: the annotations of
:mod:`magman.vision.annotate`).  In millimetres they compare platform x, y: the
detected pixel mapped by the full correction
(:func:`magman.vision.correction.pixel_to_world`, any camera pose) or by the
thesis's uncorrected homography to the plane z = r_b.

:class:`ErrorStats`: signed mean and standard deviation per axis (the thesis:
-0.05 mm in x, 0.54 mm in y for 100 frames of a 15 mm ball), mean, RMS, 95th
percentile and maximum of the error's length, and the detection rate.  A ball
in the truth but not found counts as missed, never as an error of zero.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from magman.params import ParameterError, SurfaceParams, check_positive
from magman.vision.detectors.base import Detector, detections_to_array

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from magman.vision.calibration import Homography
    from magman.vision.pinhole import PinholeCamera
    from magman.vision.render import RenderedFrame


def _json_num(x: float) -> float | None:
    # JSON has no NaN or infinity
    return None if not math.isfinite(x) else float(x)


@dataclass(frozen=True, eq=False)
class ErrorStats:
    """Statistics of 2-D position errors.

    Attributes
    ----------
    unit : str
        ``"px"`` or ``"mm"``.
    errors : ndarray, shape (N, 2)
        Error vectors (estimate - truth) of the balls found, in ``unit``.
    n_truth : int
        Balls present in the truth.
    n_found : int
        Of those, how many the detector found.
    n_spurious : int
        Balls reported found where the truth has none.
    """

    unit: str
    errors: np.ndarray
    n_truth: int
    n_found: int
    n_spurious: int = 0

    @property
    def norms(self) -> np.ndarray:
        """Lengths of the error vectors."""
        return np.hypot(self.errors[:, 0], self.errors[:, 1]) if len(self.errors) else \
            np.zeros(0)

    def _stat(self, f: Any, a: np.ndarray) -> Any:
        return f(a) if len(a) else math.nan

    @property
    def mean(self) -> np.ndarray:
        """Signed mean per axis (bias)."""
        return self.errors.mean(axis=0) if len(self.errors) else np.full(2, math.nan)

    @property
    def std(self) -> np.ndarray:
        """Standard deviation per axis."""
        return self.errors.std(axis=0) if len(self.errors) else np.full(2, math.nan)

    @property
    def p95_axis(self) -> np.ndarray:
        """95th percentile of |error| per axis."""
        return np.percentile(np.abs(self.errors), 95, axis=0) if len(self.errors) else \
            np.full(2, math.nan)

    @property
    def mean_norm(self) -> float:
        """Mean length of the error vector."""
        return float(self._stat(np.mean, self.norms))

    @property
    def rms_norm(self) -> float:
        """Root mean square length of the error vector."""
        return float(self._stat(lambda a: np.sqrt(np.mean(a * a)), self.norms))

    @property
    def p95_norm(self) -> float:
        """95th percentile of the error's length."""
        return float(self._stat(lambda a: np.percentile(a, 95), self.norms))

    @property
    def max_norm(self) -> float:
        """Largest error length."""
        return float(self._stat(np.max, self.norms))

    @property
    def detection_rate(self) -> float:
        """Fraction of the true balls found."""
        return self.n_found / self.n_truth if self.n_truth else math.nan

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary (no per-ball errors)."""
        f = _json_num
        return {"unit": self.unit, "n_truth": self.n_truth, "n_found": self.n_found,
                "n_spurious": self.n_spurious, "detection_rate": f(self.detection_rate),
                "mean_x": f(self.mean[0]), "mean_y": f(self.mean[1]),
                "std_x": f(self.std[0]), "std_y": f(self.std[1]),
                "p95_abs_x": f(self.p95_axis[0]), "p95_abs_y": f(self.p95_axis[1]),
                "mean_norm": f(self.mean_norm), "rms_norm": f(self.rms_norm),
                "p95_norm": f(self.p95_norm), "max_norm": f(self.max_norm)}

    def summary(self) -> str:
        """One line for humans."""
        return (f"found {self.n_found}/{self.n_truth}, mean ({self.mean[0]:+.3f}, "
                f"{self.mean[1]:+.3f}) {self.unit}, |e| mean {self.mean_norm:.3f} p95 "
                f"{self.p95_norm:.3f} max {self.max_norm:.3f} {self.unit}")

    def plot(self) -> Figure:
        """Error vectors as points (thesis Fig. 4.4d), with the mean and the p95 circle."""
        from matplotlib.figure import Figure

        fig = Figure(figsize=(4.5, 4.5))
        ax = fig.add_subplot()
        e = self.errors
        if len(e):
            ax.plot(e[:, 0], e[:, 1], ".", ms=3, alpha=0.6, label="detection - truth")
            ax.plot(*self.mean, "r+", ms=12, label="mean")
            t = np.linspace(0, 2 * np.pi, 200)
            ax.plot(self.p95_norm * np.cos(t), self.p95_norm * np.sin(t), "k--", lw=0.8,
                    label="95 %")
        ax.set_aspect("equal")
        ax.set_xlabel(f"error x [{self.unit}]")
        ax.set_ylabel(f"error y [{self.unit}]")
        ax.set_title(self.summary(), fontsize=7)
        ax.legend(fontsize=7)
        fig.tight_layout()
        return fig


def error_stats(estimates: np.ndarray, truth: np.ndarray, unit: str = "px") -> ErrorStats:
    """Statistics of matched estimates against truth.

    Parameters
    ----------
    estimates, truth : ndarray, shape (N, 2) (or (F, B, 2), flattened)
        Positions, NaN where the detector found nothing / the truth has no
        ball.  Only the first two columns are used.
    unit : str
        Unit of the positions, reported as is.
    """
    est = np.asarray(estimates, dtype=float)
    tru = np.asarray(truth, dtype=float)
    if est.shape != tru.shape or est.shape[-1] < 2:
        raise ParameterError(f"estimates {est.shape} and truth {tru.shape} must have the same "
                             "shape (..., 2)")
    est = est.reshape(-1, est.shape[-1])[:, :2]
    tru = tru.reshape(-1, tru.shape[-1])[:, :2]
    have_t = np.all(np.isfinite(tru), axis=1)
    have_e = np.all(np.isfinite(est), axis=1)
    ok = have_t & have_e
    return ErrorStats(unit, est[ok] - tru[ok], int(have_t.sum()), int(ok.sum()),
                      int((have_e & ~have_t).sum()))


def match_nearest(estimates: np.ndarray, truth: np.ndarray, max_dist: float = math.inf
                  ) -> np.ndarray:
    """Reorder each frame's estimates to the truth by minimum total distance.

    Parameters
    ----------
    estimates : ndarray, shape (F, B, 2)
        Positions, NaN rows for missing ones.
    truth : ndarray, shape (F, T, 2)
        True positions (NaN for absent balls).
    max_dist : float
        Pairs farther apart are not matched.

    Returns
    -------
    ndarray, shape (F, T, 2)
        The estimate matched to each true ball, NaN where none is.
    """
    from scipy.optimize import linear_sum_assignment

    est = np.asarray(estimates, dtype=float)
    tru = np.asarray(truth, dtype=float)
    if est.ndim != 3 or tru.ndim != 3 or est.shape[0] != tru.shape[0]:
        raise ParameterError(f"estimates {est.shape} and truth {tru.shape} must be (F, B, 2) "
                             "and (F, T, 2)")
    out = np.full(tru.shape[:2] + (2,), np.nan)
    for f in range(est.shape[0]):
        ie = np.flatnonzero(np.all(np.isfinite(est[f, :, :2]), axis=1))
        it = np.flatnonzero(np.all(np.isfinite(tru[f, :, :2]), axis=1))
        if not len(ie) or not len(it):
            continue
        d = np.linalg.norm(est[f][ie][:, None, :2] - tru[f][it][None, :, :2], axis=-1)
        rows, cols = linear_sum_assignment(d)
        for r_, c_ in zip(rows, cols, strict=True):
            if d[r_, c_] <= max_dist:
                out[f, it[c_]] = est[f, ie[r_], :2]
    return out


def run_detector(detector: Detector, images: Sequence[np.ndarray], reset: bool = False
                 ) -> np.ndarray:
    """Detections of a detector on a sequence of frames, (F, B, 4): u, v, radius, confidence.

    With ``reset`` the detector forgets its tracks before every frame (each
    frame judged on its own, as for independent random scenes).
    """
    out = []
    for im in images:
        if reset:
            detector.reset()
        out.append(detector.detect(im))
    return detections_to_array(out)


def pixels_to_platform(pixels: np.ndarray, ball_radius: float,
                       camera: PinholeCamera | None = None,
                       homography: Homography | None = None,
                       surface: SurfaceParams | None = None) -> np.ndarray:
    """Platform positions [m] of detected silhouette centres, (N, 3).

    With ``camera`` the full correction (ray cast onto the ball-centre surface
    of ``surface`` for a ball of ``ball_radius``); otherwise ``homography``
    (the plane z = r_b; the returned z is r_b).  NaN rows stay NaN.
    """
    rb = check_positive("ball_radius", ball_radius)
    px = np.asarray(pixels, dtype=float).reshape(-1, 2)
    out = np.full((px.shape[0], 3), np.nan)
    ok = np.all(np.isfinite(px), axis=1)
    if not np.any(ok):
        return out
    if camera is not None:
        from magman.surface import Bowl
        from magman.vision.correction import pixel_to_world

        cs = Bowl(SurfaceParams() if surface is None else surface).centre(rb)
        out[ok] = pixel_to_world(camera, px[ok], cs, rb)
    elif homography is not None:
        out[ok, :2] = homography.apply(px[ok])
        out[ok, 2] = rb
    else:
        raise ParameterError("pixels_to_platform needs a camera or a homography")
    return out


@dataclass(frozen=True, eq=False)
class FrameEvaluation:
    """A detector on rendered frames: pixel errors and platform errors.

    Attributes
    ----------
    pixels : ErrorStats
        Against the exact silhouette centres [px].
    corrected : ErrorStats
        Platform x, y after :func:`pixel_to_world` against the true centres [mm].
    homography : ErrorStats or None
        Platform x, y by the uncorrected homography to z = r_b [mm].
    detections : ndarray, shape (F, B, 4)
        Raw detections (matched to the truth's balls).
    """

    pixels: ErrorStats
    corrected: ErrorStats
    homography: ErrorStats | None
    detections: np.ndarray

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary."""
        return {"pixels": self.pixels.to_dict(), "corrected_mm": self.corrected.to_dict(),
                "homography_mm": None if self.homography is None else self.homography.to_dict()}


def evaluate_frames(detector: Detector, frames: Sequence[RenderedFrame], camera: PinholeCamera,
                    ball_radius: float, surface: SurfaceParams | None = None,
                    homography: Homography | None = None, match: str = "index",
                    reset: bool = True) -> FrameEvaluation:
    """Run ``detector`` on rendered frames and compare with their ground truth.

    Parameters
    ----------
    detector : Detector
        Its i-th Detection is compared with ball i of each frame
        (``match="index"``), or detections are assigned to balls by minimum total
        distance (``match="nearest"``, for balls of one colour).
    frames : sequence of RenderedFrame
        Rendered frames (all with the same balls).
    camera : PinholeCamera
        The camera the frames were rendered with (for the corrected mm errors).
    ball_radius : float
        r_b [m] of the balls.
    surface : SurfaceParams, optional
        Bowl design (default: the thesis's).
    homography : Homography, optional
        If given, also the uncorrected homography errors.
    reset : bool
        Reset the detector before every frame (independent scenes).
    """
    if match not in ("index", "nearest"):
        raise ParameterError(f"match must be 'index' or 'nearest', got {match!r}")
    if not frames:
        raise ParameterError("evaluate_frames needs at least one frame")
    det = run_detector(detector, [f.image for f in frames], reset=reset)
    truth_px = np.stack([np.where(f.visible[:, None], f.silhouette_px, np.nan) for f in frames])
    truth_m = np.stack([np.where(f.visible[:, None], f.centres_m, np.nan) for f in frames])
    if match == "nearest":
        est_px = match_nearest(det[..., :2], truth_px)
    else:
        nb_ = min(det.shape[1], truth_px.shape[1])
        est_px = np.full(truth_px.shape, np.nan)
        est_px[:, :nb_] = det[:, :nb_, :2]
    flat = est_px.reshape(-1, 2)
    world = pixels_to_platform(flat, ball_radius, camera=camera, surface=surface)
    tm = truth_m.reshape(-1, 3)
    px_stats = error_stats(est_px, truth_px, "px")
    corr = error_stats(world[:, :2] * 1e3, tm[:, :2] * 1e3, "mm")
    hom = None
    if homography is not None:
        wh = pixels_to_platform(flat, ball_radius, homography=homography)
        hom = error_stats(wh[:, :2] * 1e3, tm[:, :2] * 1e3, "mm")
    return FrameEvaluation(px_stats, corr, hom, det)
