"""Vision for the Magman platform: camera geometry, a renderer, detection and calibration.

The package is split so that importing :mod:`magman.vision` itself is cheap
(no OpenCV, numba or matplotlib); import the submodule you need:

* :mod:`magman.vision.pinhole` -- :class:`~magman.vision.pinhole.PinholeCamera`
  (OpenCV's pinhole model with k1, k2, p1, p2, k3 distortion), sphere silhouettes;
* :mod:`magman.vision.render` -- :class:`~magman.vision.render.Renderer`, a fast
  physically based camera simulator of balls on the bowl, and
  :func:`~magman.vision.render.sample_scenes`;
* :mod:`magman.vision.correction` -- the thesis's Eq. 4.3-4.9 for the centred
  camera and the general pixel -> ball-centre back-projection for any pose;
* :mod:`magman.vision.calibration` -- homography and full camera calibration,
  saved and loaded as JSON;
* :mod:`magman.vision.figures` -- reproductions of the thesis's Fig. 4.1 and 4.2;
* :mod:`magman.vision.detectors` and friends -- ball detection (thesis method
  and a multi-ball tracker), annotation, threshold tuning, evaluation.

Frames and conventions (shared by all submodules): the world frame is the
platform frame, origin on the bowl's axis on the top face of the flat region,
z up, metres.  A ball of radius r_b has its centre at z = r_b + h_c(rho), h_c
the ball-centre surface ``Bowl(surface).centre(r_b)``.  Images are uint8 RGB
(H, W, 3); pixel (row i, column j) has its centre at (u, v) = (j, i).
"""

__all__: list[str] = []
