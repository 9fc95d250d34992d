"""The camera as the control loop sees it (Sec 4.4, Fig. 4.3).

A camera frame is taken every T_cam = 1/f_cam (zero-order hold of the ball
positions at the frame instant), measured by a :class:`Sensor`, and delivered
``delay_samples`` camera periods later (26.1 ms of exposure, transfer and
processing round up to one period at 45 Hz), plus a modelled processing
delay.  The output is a :class:`magman.measurement.Measurement`: positions in
metres with capture and delivery times in seconds; NaN marks a ball that was
not found.  :class:`magman.sources.model.ModelSource` makes the camera model
with the plant a measurement source like any real one.

Two sensors implement :class:`Sensor`: :class:`ModelSensor` (the true position
plus Gaussian noise, what the thesis simulated) and, in :mod:`magman.vision`,
a sensor that renders the frame and runs a detector on it.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np

from magman import camera_timing as timing
from magman.measurement import Measurement
from magman.params import CameraParams


class Sensor(ABC):
    """Measures horizontal ball positions [m] from the true state at a frame instant."""

    @abstractmethod
    def measure(self, t: float, centres: np.ndarray, velocities: np.ndarray,
                orientations: np.ndarray | None) -> tuple[np.ndarray, float]:
        """Return (positions (B, 2) [m], NaN where not found; processing time [s]).

        Parameters
        ----------
        t : float
            Frame time [s].
        centres : ndarray, shape (B, 3)
            True ball centres (x, y, h) [m].
        velocities : ndarray, shape (B, 3)
            True centre velocities [m/s] (for motion blur).
        orientations : ndarray or None, shape (B, 4)
            Unit quaternions (w, x, y, z) if the plant model has them.
        """


class ModelSensor(Sensor):
    """True horizontal position plus white Gaussian noise of ``noise_std_m`` per axis.

    Parameters
    ----------
    noise_std_m : float
        Standard deviation [m].
    rng : numpy.random.Generator
        Source of the noise (seeded by the scenario).
    """

    def __init__(self, noise_std_m: float, rng: np.random.Generator) -> None:
        self.noise_std_m = float(noise_std_m)
        self.rng = rng

    def measure(self, t: float, centres: np.ndarray, velocities: np.ndarray,
                orientations: np.ndarray | None) -> tuple[np.ndarray, float]:
        """Noisy copy of the true (x, y) [m]."""
        p = np.array(centres[:, :2], dtype=float)
        if self.noise_std_m > 0:
            p += self.rng.normal(0.0, self.noise_std_m, size=p.shape)
        return p, 0.0


class CameraModel:
    """Zero-order hold at f_cam and a modelled latency; output :class:`Measurement` in metres.

    A frame is taken at the first control tick at or after each frame instant
    n T_cam (the loop calls :meth:`frame_due` every tick) and is delivered
    ``delay_samples`` T_cam + ``processing_delay_s`` after its capture.  The
    processing delay is a *modelled* value (``[sensor] processing_delay_s``),
    never the wall time the detector took: a simulation must give the same
    result on a loaded machine.

    Parameters
    ----------
    params : CameraParams
        Rate and delay (noise lives in the sensor).
    sensor : Sensor
        What turns the true state into positions.
    processing_delay_s : float
        Modelled processing time added to the delay [s].
    source : str
        Label carried by every measurement.
    """

    def __init__(self, params: CameraParams, sensor: Sensor, processing_delay_s: float = 0.0,
                 source: str = "model") -> None:
        self.params = params
        self.sensor = sensor
        self.period_s = params.period_s
        self.delay_s = params.delay_samples * params.period_s + float(processing_delay_s)
        self.source = source
        self.reset()

    def reset(self, t0_s: float = 0.0) -> None:
        """First frame at ``t0_s`` [s]."""
        self.t0 = float(t0_s)
        self.frames = 0

    @property
    def next_frame_s(self) -> float:
        """Instant of the next frame [s]."""
        return timing.frame_instant(self.t0, self.frames, self.period_s)

    def frame_due(self, now_s: float) -> bool:
        """True when a frame instant has come (:func:`magman.camera_timing.frame_due`)."""
        p = self.period_s
        return timing.frame_due(now_s, timing.frame_instant(self.t0, self.frames, p), p)

    def capture(self, now_s: float, centres: np.ndarray, velocities: np.ndarray,
                orientations: np.ndarray | None) -> Measurement:
        """Take the frame at ``now_s`` from the true state (B, 3) [m]."""
        pos, _ = self.sensor.measure(now_s, centres, velocities, orientations)
        m = Measurement(capture_s=now_s, delivery_s=now_s + self.delay_s,
                        positions_m=np.asarray(pos, dtype=float), source=self.source,
                        frame_id=self.frames)
        # a late poll skips the instants it missed (camera_timing.frames_after)
        self.frames = timing.frames_after(now_s, self.t0, self.frames, self.period_s)
        return m
