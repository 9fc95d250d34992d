"""The camera as the control loop sees it (Sec 4.4, Fig. 4.3).

A camera frame is taken every T_cam = 1/f_cam (zero-order hold of the ball
positions at the frame instant), measured by a :class:`Sensor`, and delivered
``delay_samples`` camera periods later (26.1 ms of exposure, transfer and
processing round up to one period at 45 Hz).  The output is in *coil
diameters*, as the thesis's controller expects (Eq. 5.2); NaN marks a ball that
was not found.

Two sensors implement :class:`Sensor`: :class:`ModelSensor` (the true position
plus Gaussian noise, what the thesis simulated) and, in :mod:`magman.vision`,
a sensor that renders the frame and runs a detector on it.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections import deque
from dataclasses import dataclass

import numpy as np

from magman.params import CameraParams


@dataclass(frozen=True)
class Measurement:
    """One delivered camera measurement.

    Attributes
    ----------
    capture_tick : int
        Control tick at which the frame was taken.
    deliver_tick : int
        Control tick at which it reaches the estimator.
    positions_dc : ndarray, shape (B, 2)
        Measured ball positions in coil diameters (NaN: not found).
    processing_s : float
        Time the sensor needed [s] (0 for the model sensor).
    """

    capture_tick: int
    deliver_tick: int
    positions_dc: np.ndarray
    processing_s: float = 0.0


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


class Camera:
    """Zero-order hold at f_cam, a delay of whole camera periods, output in coil diameters.

    Parameters
    ----------
    params : CameraParams
        Rate and delay (noise lives in the sensor).
    control_per_camera : int
        Control ticks per camera period (6 at 270/45 Hz).
    coil_pitch_m : float
        Coil diameter d_c [m] used for the output scaling.
    sensor : Sensor
        What turns the true state into positions.
    add_processing_delay : bool
        If True, the sensor's measured processing time is added to the delay
        (rounded up to whole control ticks), on top of ``delay_samples``.
    """

    def __init__(self, params: CameraParams, control_per_camera: int, coil_pitch_m: float,
                 sensor: Sensor, add_processing_delay: bool = False) -> None:
        self.params = params
        self.n = int(control_per_camera)
        self.pitch = float(coil_pitch_m)
        self.sensor = sensor
        self.add_processing_delay = add_processing_delay
        self._pending: deque[Measurement] = deque()
        self.control_dt = params.period_s / self.n

    def is_frame_tick(self, tick: int) -> bool:
        """True when a frame is taken at this control tick."""
        return tick % self.n == 0

    def capture(self, tick: int, centres: np.ndarray, velocities: np.ndarray,
                orientations: np.ndarray | None) -> None:
        """Take a frame at control tick ``tick`` (call only on frame ticks)."""
        t = tick * self.control_dt
        pos, proc = self.sensor.measure(t, centres, velocities, orientations)
        delay = self.params.delay_samples * self.n
        if self.add_processing_delay and proc > 0:
            delay += int(np.ceil(proc / self.control_dt - 1e-9))
        self._pending.append(Measurement(tick, tick + delay, pos / self.pitch, proc))

    def deliver(self, tick: int) -> Measurement | None:
        """The newest measurement due at or before ``tick``, if any (older ones are dropped)."""
        out = None
        while self._pending and self._pending[0].deliver_tick <= tick:
            out = self._pending.popleft()
        return out
