"""The record of one closed-loop run: :class:`SimulationResult`.

Every loop returns one (:func:`magman.simulation.simulate`, tick by tick or
compiled, each member of :func:`magman.batch.simulate_batch`, a recording read
back by :func:`magman.recording.result_from_log`).  Like python-control's
response objects it knows its figures of merit (:meth:`SimulationResult.metrics`,
:mod:`magman.metrics`) and its figures (:meth:`SimulationResult.plot`,
:mod:`magman.plotting`): both read the finished histories, below the loops that
fill them, so that a record's methods never reach up to the code that made it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from magman.faults import fault_metrics
from magman.metrics import compute_metrics
from magman.scenario import Scenario

__all__ = ["SimulationResult"]


@dataclass(frozen=True, eq=False)
class SimulationResult:
    """Histories of one closed-loop run, sampled at the control rate.

    Attributes
    ----------
    scenario : Scenario
        What was run.
    t : ndarray (N,)
        Control tick times [s].
    positions : ndarray (N, B, 3)
        True ball centres (x, y, h) [m] at t.
    velocities : ndarray (N, B, 3)
        True centre velocities [m/s].
    estimates : ndarray (N, B, 4)
        Estimator output [x, y, vx, vy] used by the controller at t.
    measured : ndarray (N, B, 2)
        Newest delivered camera measurement at t, in metres (NaN before the first).
    force_desired : ndarray (N, B, 2)
        Controller output [N].
    force_model : ndarray (N, B, 2)
        Force the allocation achieves under the controller's model at the estimate [N].
    force_plant : ndarray (N, B, 3)
        True coil force on each ball at t [N].
    activations : ndarray (N, K)
        Coil activations u in [0, 1] held over [t, t + T_ctrl).
    allocation_residual : ndarray (N, B)
        |F_desired - F_model| [N].
    spin : ndarray (N, B) or None
        Spin about the normal [rad/s] (rolling model).
    reference : ndarray (N, B, 2) or None
        The controller's reference positions [m], if it has one.
    collisions : int
        Ball-ball impacts in the plant.
    event : str or None
        ``"left_surface"`` etc. when the run ended early.
    event_time_s : float or None
        When it happened.
    wall_time_s : float
        Wall-clock time of the control ticks from :data:`magman.warmup.WARM_UP_TICKS`
        on (all ticks in a run shorter than twice that) [s]: not building the loop,
        the first ticks (where compiled kernels load) or the records computed
        after it.  Reported, never used by the loop.
    timed_s : float or None
        Simulated time those ticks cover [s] (None: all of ``duration_s``).
    startup_wall_time_s : float
        Wall-clock time before the timed ticks [s]: building the loop's parts
        and the start-up ticks.
    ticks : int
        Control ticks run (also when the histories were not kept).
    supervisor_counts : dict
        How often each supervisor reaction happened (outliers, stale frames, ...).
    """

    scenario: Scenario
    t: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    estimates: np.ndarray
    measured: np.ndarray
    force_desired: np.ndarray
    force_model: np.ndarray
    force_plant: np.ndarray
    activations: np.ndarray
    allocation_residual: np.ndarray
    spin: np.ndarray | None = None
    reference: np.ndarray | None = None
    collisions: int = 0
    event: str | None = None
    event_time_s: float | None = None
    wall_time_s: float = 0.0
    timed_s: float | None = None
    startup_wall_time_s: float = 0.0
    ticks: int = 0
    supervisor_counts: dict = field(default_factory=dict)
    _cache: dict = field(default_factory=dict, repr=False)

    @property
    def duration_s(self) -> float:
        """Simulated time actually covered [s] (ticks x the control period without a history)."""
        if self.t.size == 0:
            return self.ticks / self.scenario.platform.rates.control_rate_hz
        return float(self.t[-1] + (self.t[1] - self.t[0] if self.t.size > 1 else 0.0))

    @property
    def realtime_factor(self) -> float:
        """Simulated seconds per wall-clock second of the ticks after start-up.

        ``timed_s / wall_time_s``: a process's first run (which loads the
        compiled kernels in its first ticks) and a later one measure the same.
        """
        timed = self.duration_s if self.timed_s is None else self.timed_s
        return timed / self.wall_time_s if self.wall_time_s > 0 else float("inf")

    def metrics(self) -> Any:
        """The run's :class:`magman.metrics.Metrics` (computed once)."""
        if "metrics" not in self._cache:
            self._cache["metrics"] = compute_metrics(self)
        return self._cache["metrics"]

    def fault_metrics(self) -> dict[str, Any]:
        """Reactions to the scenario's injected faults (:func:`magman.faults.fault_metrics`)."""
        return fault_metrics(self.t, self.activations, self.estimates, self.scenario.faults)

    def to_dict(self, series: bool = False) -> dict[str, Any]:
        """Metrics and run facts; with ``series`` also the histories as lists."""
        d: dict[str, Any] = {"scenario": self.scenario.name, "model": self.scenario.model,
                             "duration_s": self.duration_s, "event": self.event,
                             "event_time_s": self.event_time_s,
                             "wall_time_s": self.wall_time_s,
                             "realtime_factor": self.realtime_factor,
                             "metrics": self.metrics().to_dict()}
        if self.scenario.faults.active:
            d["metrics"].update(self.fault_metrics())
            d["metrics"]["supervisor_counts"] = dict(self.supervisor_counts)
        if series:
            for name in ("t", "positions", "velocities", "estimates", "measured",
                         "force_desired", "force_model", "activations"):
                d[name] = np.asarray(getattr(self, name)).tolist()
        return d

    def plot(self, out_dir: str, prefix: str = "") -> list[str]:
        """Write the standard figures as PNG files into ``out_dir``; returns their paths."""
        from magman.plotting import plot_simulation  # matplotlib only when drawn

        return plot_simulation(self, out_dir, prefix)
