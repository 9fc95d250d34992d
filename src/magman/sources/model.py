"""The camera model with the plant as a measurement source (simulation's sensor side).

:class:`ModelSource` is a :class:`magman.sources.base.Source` like a real
camera: ``poll(now_s)`` returns the measurements delivered since the last call.
At each frame instant it takes the true state from ``truth()`` (the plant),
measures it with the camera model (:class:`magman.camera.CameraModel`: zero-order
hold at f_cam, modelled delay, noise or rendering plus detection), passes the
frame through the fault injector (:class:`magman.faults.FaultInjector`, if
any) and holds it until its delivery time.  :func:`build_source` makes the one a
scenario describes (every simulated loop's source).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

import numpy as np

from magman.camera import CameraModel, ModelSensor, Sensor
from magman.camera_timing import delivered
from magman.faults import FaultInjector
from magman.measurement import Measurement
from magman.scenario import Scenario
from magman.sources.base import Source


class MeasurementFaults(Protocol):
    """What the source needs of a fault injector (:class:`magman.faults.FaultInjector`)."""

    def apply(self, m: Measurement) -> list[Measurement]:
        """The measurements the link delivers in place of ``m`` (none, ``m``, or altered)."""
        ...


Truth = Callable[[], tuple[np.ndarray, np.ndarray, "np.ndarray | None"]]
"""Returns the true (centres (B, 3) [m], velocities (B, 3) [m/s], orientations or None)."""


class ModelSource(Source):
    """The plant seen through the camera model.

    Parameters
    ----------
    camera : CameraModel
        Frame timing, delay and sensor.
    truth : callable
        The plant's true state now (see :data:`Truth`).
    faults : FaultInjector, optional
        Faults applied to every captured frame.
    """

    url = "model://"

    def __init__(self, camera: CameraModel, truth: Truth,
                 faults: MeasurementFaults | None = None) -> None:
        self.camera = camera
        self.truth = truth
        self.faults = faults
        self.pending: list[Measurement] = []
        self.captured = 0

    def poll(self, now_s: float) -> list[Measurement]:
        """Capture if a frame is due; return what is due for delivery, oldest capture first."""
        if self.camera.frame_due(now_s):
            m = self.camera.capture(now_s, *self.truth())
            self.captured += 1
            self.pending.extend(self.faults.apply(m) if self.faults is not None else [m])
        if not self.pending:
            return []
        p = self.camera.period_s
        due = [m for m in self.pending if delivered(m.delivery_s, now_s, p)]
        if due:
            self.pending = [m for m in self.pending if not delivered(m.delivery_s, now_s, p)]
        return due


def build_sensor(scenario: Scenario, rng: np.random.Generator) -> Sensor:
    """The scenario's sensor: the camera model, or rendering + detection."""
    if scenario.sensor.mode == "model":
        return ModelSensor(scenario.platform.camera.noise_std_m, rng)
    from magman.vision.loop import RenderedSensor  # heavy: OpenCV, renderer

    return RenderedSensor.from_scenario(scenario, rng)


def build_source(scenario: Scenario, rng: np.random.Generator, truth: Truth) -> ModelSource:
    """The plant seen through the scenario's camera model and fault injector."""
    p = scenario.platform
    delay = scenario.sensor.processing_delay_s if scenario.sensor.add_processing_delay else 0.0
    camera = CameraModel(p.camera, build_sensor(scenario, rng), delay,
                         source=f"model:{scenario.sensor.mode}")
    faults = FaultInjector(scenario.faults, scenario.seed, p.camera.period_s) \
        if scenario.faults.active else None
    return ModelSource(camera, truth, faults)

