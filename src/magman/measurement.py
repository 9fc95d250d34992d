"""What crosses the arrows of the control loop: measurements in, commands out.

A :class:`Measurement` is what any source delivers (the camera model in
simulation, a real camera with the detector, the lab's tracker, the twin):
ball positions in metres with the time the frame was *captured* and the time
it was *delivered* to the loop, both in seconds on the loop's clock.  There are
no tick indices: a real camera does not know the control rate, and the
estimator compensates each measurement's own age (now minus capture time).

A :class:`Command` is what the control step returns each tick: the coil
activations to hold until the next tick, and what a recording needs to explain
them (estimate, desired and achieved force, the supervisor's faults).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True, eq=False)
class Measurement:
    """One delivered observation of the balls.

    Attributes
    ----------
    capture_s : float
        When the frame was exposed (mid-exposure) [s], on the loop's clock.
    delivery_s : float
        When it reached the loop [s] (>= capture_s).
    positions_m : ndarray, shape (B, 2)
        Horizontal ball-centre positions (x, y) [m]; NaN where the ball was not found.
    source : str
        Where it came from (a URL or ``"model"``), for the record.
    frame_id : int
        The source's frame counter (detects stalled, duplicated and out-of-order frames).
    """

    capture_s: float
    delivery_s: float
    positions_m: np.ndarray
    source: str = "model"
    frame_id: int = -1

    @property
    def valid(self) -> np.ndarray:
        """(B,) bool: the ball was found (both coordinates finite)."""
        return np.all(np.isfinite(self.positions_m), axis=1)

    def age_s(self, now_s: float) -> float:
        """Time since capture at ``now_s`` [s]."""
        return float(now_s - self.capture_s)


@dataclass(frozen=True, eq=False)
class Command:
    """The control step's output for one tick.

    Attributes
    ----------
    t_s : float
        Tick time [s].
    activations : ndarray, shape (K,)
        Coil activations u in [0, 1], finite, held until the next tick.
    estimate : ndarray, shape (B, 4)
        State estimate [x, y, vx, vy] (m, m/s) the controller used.
    force_desired : ndarray, shape (B, 2)
        Controller output [N].
    force_model : ndarray, shape (B, 2)
        Force the allocation achieves under the controller's coil model [N].
    all_off : bool
        The supervisor forced every coil off this tick.
    faults : tuple of str
        Fault names active this tick (empty when healthy).
    reference : ndarray or None, shape (B, 2)
        The controller's reference positions [m], if it has one.
    """

    t_s: float
    activations: np.ndarray
    estimate: np.ndarray
    force_desired: np.ndarray
    force_model: np.ndarray
    all_off: bool = False
    faults: tuple[str, ...] = field(default_factory=tuple)
    reference: np.ndarray | None = None
