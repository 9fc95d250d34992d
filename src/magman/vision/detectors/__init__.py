"""Ball detectors behind one interface, :class:`~magman.vision.detectors.base.Detector`.

* :class:`ProjectionDetector` (:mod:`.projection`) -- the thesis's method
  (Sec 4.1): colour classification by lookup table, row and column
  projections correlated with the ball's secant mask, one ball per colour;
  coarse to fine, with a sub-pixel circle fit to the blob's outline;
* :class:`TrackingDetector` (:mod:`.tracking`) -- several balls, of different
  colours or of one, tracked in windows around constant-velocity predictions,
  a coarse full-frame search when lost, and RANSAC + Coope circle fits to
  separate balls of one colour.

Both return one :class:`Detection` per expected ball; a ball that cannot be
located is ``Detection(found=False)``, never an exception or a guess.
"""

from magman.vision.detectors.base import BallSpec, Detection, Detector, detections_to_array
from magman.vision.detectors.projection import ProjectionDetector, secant_mask
from magman.vision.detectors.tracking import RansacParams, TrackingDetector

__all__ = ["BallSpec", "Detection", "Detector", "ProjectionDetector", "RansacParams",
           "TrackingDetector", "detections_to_array", "secant_mask"]
