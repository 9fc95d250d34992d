"""Vision in the closed loop: render every camera frame and measure it with a detector.

:class:`RenderedSensor` is a :class:`magman.camera.Sensor`: at each camera tick
it renders the frame the overhead camera would see from the true ball states
(:class:`magman.vision.render.Renderer`, all effects on), runs the detector and
maps the silhouette centres onto the ball-centre surface
(:func:`magman.vision.correction.pixel_to_world`).  A ball not found is NaN:
the estimator coasts, and the allocation switches the coils off if the
estimate itself becomes unusable.

The processing time (detection and correction; the rendering stands in for the
camera) is kept in :attr:`RenderedSensor.processing_s` for benchmarks only: the
loop's camera delay is the *modelled* ``[sensor] processing_delay_s``, never
the wall clock, so a run gives the same result on an idle and a loaded machine.
"""

from __future__ import annotations

import time
from collections import deque
from typing import Any

import numpy as np

from magman.camera import Sensor
from magman.surface import Bowl, SurfaceOfRevolution
from magman.vision.correction import pixel_to_world
from magman.vision.pinhole import PinholeCamera
from magman.vision.pipeline import detector_for_paints
from magman.vision.render import BallLook, Renderer, default_looks


class RenderedSensor(Sensor):
    """Renders each frame and detects the balls in it.

    Parameters
    ----------
    renderer : Renderer
        Camera and scene.
    looks : list of BallLook
        Appearance of each ball (distinct colours for the projection detector).
    detector : Detector
        Returns one Detection per ball, in the order of ``looks``.
    centre_surface : SurfaceOfRevolution
        The surface the ball centres move on (heights above the flat-region
        centre height, as the dynamics use).
    ball_radius : float
        r_b [m].
    seed : int
        Seed of the renderer's noise; frame k uses seed + k.
    """

    def __init__(self, renderer: Renderer, looks: list[BallLook], detector: Any,
                 centre_surface: SurfaceOfRevolution, ball_radius: float, seed: int = 0) -> None:
        self.renderer = renderer
        self.camera: PinholeCamera = renderer.camera
        self.looks = looks
        self.detector = detector
        self.surface = centre_surface
        self.rb = float(ball_radius)
        self.seed = int(seed)
        self.frames = 0
        self.not_found = 0
        self.processing_s: deque[float] = deque(maxlen=100_000)  # bounded in long runs

    @classmethod
    def from_scenario(cls, scenario: Any, rng: np.random.Generator) -> RenderedSensor:
        """The default overhead camera and a detector for the scenario's balls."""
        p = scenario.platform
        n = scenario.initial.n_balls
        rb = p.ball.radius_m
        renderer = Renderer(PinholeCamera.overhead(), p.surface)
        looks = default_looks(n, rb)
        r_px = float(renderer.camera.silhouette(np.array([[0.0, 0.0, rb]]), rb)
                     .mean_radius_px[0])
        detector = detector_for_paints(scenario.sensor.detector, [lk.rgb for lk in looks], r_px)
        centre = Bowl(p.surface).centre(rb)
        sensor = cls(renderer, looks, detector, centre, rb, int(rng.integers(0, 2**31 - 1)))
        sensor.warm_up(scenario.initial.arrays()[0])
        return sensor

    def warm_up(self, positions: np.ndarray) -> None:
        """Run the pipeline once so that compilation does not count as processing time."""
        world = np.column_stack([positions, np.full(len(positions), self.rb)])
        frame = self.renderer.render(world, self.looks, seed=self.seed - 1)
        dets = self.detector.detect(frame.image)
        px = np.array([d.centre_px for d in dets if d.found], dtype=float).reshape(-1, 2)
        if px.size:
            pixel_to_world(self.camera, px, self.surface, self.rb)
        if hasattr(self.detector, "reset"):
            self.detector.reset()

    def measure(self, t: float, centres: np.ndarray, velocities: np.ndarray,
                orientations: np.ndarray | None) -> tuple[np.ndarray, float]:
        """Positions (B, 2) [m] measured from a rendered frame (NaN: not found).

        The second value is the measured processing time [s], for reports only:
        :class:`magman.camera.CameraModel` ignores it.
        """
        world = np.array(centres, dtype=float)
        world[:, 2] += self.rb  # dynamics heights are above the flat-region centre height
        frame = self.renderer.render(world, self.looks, orientations, velocities,
                                     seed=self.seed + self.frames)
        self.frames += 1
        t0 = time.perf_counter()
        dets = self.detector.detect(frame.image)
        px = np.array([d.centre_px if d.found else (np.nan, np.nan) for d in dets],
                      dtype=float)
        out = np.full((len(dets), 2), np.nan)
        ok = np.all(np.isfinite(px), axis=1)
        if np.any(ok):
            out[ok] = pixel_to_world(self.camera, px[ok], self.surface, self.rb)[:, :2]
        proc = time.perf_counter() - t0
        self.processing_s.append(proc)
        self.not_found += int(np.count_nonzero(~np.all(np.isfinite(out), axis=1)))
        return out, proc
