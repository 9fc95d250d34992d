"""The interface every ball detector implements.

A detector turns one RGB frame into one :class:`Detection` per ball it expects.
Pixel coordinates follow OpenCV: u to the right, v down, the centre of pixel
(row i, column j) at (u, v) = (j, i).  A ball that cannot be located reliably is
reported as ``Detection(found=False)`` with NaN position; a detector never
raises on a valid frame and never reports a guessed position as found.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from magman.params import ParameterError, check_positive


@dataclass(frozen=True, eq=False)
class Detection:
    """One ball in one frame.

    Attributes
    ----------
    found : bool
        Whether the ball was located with at least the detector's minimum
        confidence.
    centre_px : ndarray, shape (2,)
        Centre (u, v) of the ball's silhouette [px]; NaN when not found.
    radius_px : float
        Apparent radius [px] (the detector's estimate); NaN when not found.
    confidence : float
        In [0, 1]: how well the pixels support a disc of the expected size at
        ``centre_px`` (see the detector); 0 when nothing was found.
    label : int
        Index of the ball in the detector's list of expected balls (for the
        projection detector: the colour class).
    """

    found: bool
    centre_px: np.ndarray
    radius_px: float
    confidence: float
    label: int = 0

    @classmethod
    def missing(cls, label: int = 0) -> Detection:
        """A "not found" result."""
        return _fast(False, np.full(2, np.nan), math.nan, 0.0, label)

    @classmethod
    def at(cls, u: float, v: float, radius_px: float, confidence: float, label: int
           ) -> Detection:
        """A found ball; the detectors' fast constructor (no validation, ~4x faster)."""
        return _fast(True, np.array([u, v]), float(radius_px), float(confidence), int(label))

    def to_dict(self) -> dict:
        """JSON-ready dict (NaN becomes None)."""
        def num(x: float) -> float | None:
            return None if not math.isfinite(x) else float(x)

        return {"found": bool(self.found), "label": int(self.label),
                "u": num(self.centre_px[0]), "v": num(self.centre_px[1]),
                "radius_px": num(self.radius_px), "confidence": float(self.confidence)}


_new = object.__new__


def _fast(found: bool, centre: np.ndarray, radius: float, conf: float, label: int) -> Detection:
    # A frozen dataclass's __init__ sets each field through object.__setattr__
    # (~1 us for five fields); filling __dict__ at once gives the same object.
    d = _new(Detection)
    d.__dict__.update(found=found, centre_px=centre, radius_px=radius, confidence=conf,
                      label=label)
    return d


@dataclass(frozen=True)
class BallSpec:
    """A ball a detector should look for.

    Attributes
    ----------
    colour : int
        Zero-based colour class of the ball in the detector's classifier.
    radius_px : float
        Expected apparent radius [px], e.g. the mean radius of an annotation
        (Sec 4.5) or focal length x r_b / distance.
    """

    colour: int
    radius_px: float

    def __post_init__(self) -> None:
        if isinstance(self.colour, bool) or not isinstance(self.colour, (int, np.integer)) \
                or self.colour < 0:
            raise ParameterError(f"ball colour must be a class index >= 0, got {self.colour!r}")
        r = check_positive("ball radius_px", self.radius_px)
        if not 2.0 <= r <= 200.0:
            raise ParameterError(f"ball radius_px must be in [2, 200] px, got {self.radius_px!r}")


class Detector(ABC):
    """A ball detector: ``detect(image) -> list[Detection]``, one per expected ball."""

    @abstractmethod
    def detect(self, image: np.ndarray) -> list[Detection]:
        """Locate the expected balls in one (H, W, 3) uint8 RGB frame.

        Raises :class:`~magman.params.ParameterError` (a ValueError) only for a
        frame of the wrong type, shape or dtype.
        """

    def reset(self) -> None:  # noqa: B027 - optional hook, stateless detectors need nothing
        """Forget any state carried between frames (tracks, predictions)."""

    @property
    @abstractmethod
    def n_balls(self) -> int:
        """Number of Detections :meth:`detect` returns."""


def detections_to_array(frames: Sequence[Sequence[Detection]]) -> np.ndarray:
    """Stack detections of several frames into (F, B, 4) [u, v, radius, confidence], NaN if lost."""
    n_f = len(frames)
    n_b = max((len(f) for f in frames), default=0)
    out = np.full((n_f, n_b, 4), np.nan)
    for i, frame in enumerate(frames):
        for j, d in enumerate(frame):
            if d.found:
                out[i, j] = (d.centre_px[0], d.centre_px[1], d.radius_px, d.confidence)
    return out
