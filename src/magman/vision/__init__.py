"""Vision for the Magman platform: camera geometry, a renderer, detection and calibration.

Importing :mod:`magman.vision` itself is cheap (no OpenCV, numba or
matplotlib); import the submodule you need:

* :mod:`~magman.vision.pinhole` -- :class:`~magman.vision.pinhole.PinholeCamera`
  (OpenCV's pinhole model with k1, k2, p1, p2, k3 distortion), sphere silhouettes;
* :mod:`~magman.vision.render` -- :class:`~magman.vision.render.Renderer`, a fast
  physically based camera simulator of balls on the bowl (inputs in
  :mod:`~magman.vision.appearance` and :mod:`~magman.vision.scenes`, kernels in
  :mod:`~magman.vision.render_kernels`, frames on disk in :mod:`~magman.vision.samples`);
* :mod:`~magman.vision.mujoco_render` -- an independent renderer (MuJoCo, extra
  ``magman[mujoco]``) and our pipeline's accuracy on its frames;
* :mod:`~magman.vision.correction` -- the thesis's Eq. 4.3-4.9 for the centred
  camera and the pixel -> ball-centre back-projection for any pose;
* :mod:`~magman.vision.calibration` -- homography and full camera calibration (JSON);
* :mod:`~magman.vision.figures` -- the thesis's Fig. 4.1 and 4.2;
* :mod:`~magman.vision.colour` -- HSV rules, the presets, the lookup tables;
* :mod:`~magman.vision.detectors` and friends -- ball detection (thesis method
  and a multi-ball tracker), annotation, threshold tuning, evaluation;
* :mod:`~magman.vision.pipeline` -- the one place that builds detectors (for
  the CLI and the loop); :mod:`~magman.vision.frames` -- frames from image
  files, folders, videos, cameras.

Frames and conventions (shared by all submodules): the world frame is the
platform frame, origin on the bowl's axis on the top face of the flat region,
z up, metres.  A ball of radius r_b has its centre at z = r_b + h_c(rho), h_c
the ball-centre surface ``Bowl(surface).centre(r_b)``.  Images are uint8 RGB
(H, W, 3); pixel (row i, column j) has its centre at (u, v) = (j, i).
"""

__all__: list[str] = []
