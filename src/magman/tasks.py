"""Trajectory tracking, and the table of the controllers beyond one oscillating ball.

* :class:`TrajectoryTracking` -- follow a planned reachable trajectory
  (:mod:`magman.planning`) with force feed-forward and PID on both axes; its
  law is one compiled function (:func:`trajectory_tracking_law`) the object
  and the batched kernel call.
* :data:`TASK_CONTROLLERS` -- the task controllers by scenario ``kind``: this
  one, :class:`magman.sync.SyncOscillation` (2 to 4 balls, Sec 5.7) and
  :class:`magman.exit_velocity.ExitVelocity` (re-exported here, with their
  compiled laws and :class:`magman.sync.CollisionAvoidance`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numba as nb
import numpy as np

from magman.control import (
    PIDP,
    CompiledLaw,
    ControlContext,
    Controller,
    pid_channel,
    pid_params,
)
from magman.exit_velocity import EXIT_P, EXIT_S, ExitVelocity, exit_velocity_law, needed_speed
from magman.layouts import Row, layout
from magman.params import ParameterError, PIDGains
from magman.planning import (
    circle_path,
    figure_eight_path,
    time_parametrise,
    trajectory_sample,
)
from magman.schema import Spec, declare
from magman.sync import (
    SYNC_P,
    SYNC_S,
    CollisionAvoidance,
    SyncOscillation,
    collision_filter,
    sync_oscillation_law,
)
from magman.unmanaged import unmanaged

__all__ = ["EXIT_P", "EXIT_S", "SYNC_P", "SYNC_S", "TASK_CONTROLLERS", "TRJ", "CollisionAvoidance",
           "ExitVelocity", "SyncOscillation", "TrajectoryTracking", "collision_filter",
           "exit_velocity_law", "needed_speed", "sync_oscillation_law", "trajectory_references",
           "trajectory_tracking_law"]


TRJ_TABLE: tuple[Row, ...] = (
    ("lead_in", "s", "time held at the start point before following"),
    ("inertance", "kg", "feed-forward: ball inertance"),
    ("friction_b", "kg/s", "feed-forward: viscous friction"),
    ("n_samples", "-", "samples N of the planned trajectory"),
)
TRJ = layout("TrajectoryTrackingParams", TRJ_TABLE)
"""Header of :func:`trajectory_tracking_law`'s parameters; then the PID (:data:`PIDP`),
the N sample times [s], the N samples (x, y, vx, vy, ax, ay) (:attr:`Trajectory.samples`)."""


@nb.njit(cache=True, inline="always")
def _trajectory_ref(t: float, lp: np.ndarray, r: np.ndarray) -> None:
    # the reference (x, y, vx, vy, ax, ay) at t: the start point, at rest, during the lead-in
    t0 = len(TRJ) + len(PIDP)
    n = int(lp[TRJ.n_samples])
    tau = t - lp[TRJ.lead_in]
    trajectory_sample(lp[t0:t0 + n], lp[t0 + n:t0 + 7 * n], tau if tau >= 0 else 0.0, r)
    if tau < 0:
        for j in range(2, 6):
            r[j] = 0.0


@nb.njit(cache=True)
def trajectory_references(lp: np.ndarray, t: np.ndarray, out: np.ndarray) -> None:
    """The reference positions ``out`` (N, B, 2) [m] of the law ``lp`` at times ``t`` (N,) [s]."""
    r = np.empty(6)
    for k in range(t.shape[0]):
        _trajectory_ref(t[k], lp, r)
        for b in range(out.shape[1]):
            out[k, b, 0] = r[0]
            out[k, b, 1] = r[1]


@nb.njit(cache=True)
def trajectory_tracking_law(t: float, est: np.ndarray, lp: np.ndarray, cs: np.ndarray,
                            pid: np.ndarray, started: bool, fdes: np.ndarray) -> None:
    """:class:`TrajectoryTracking`: feed-forward I a_ref + b v_ref plus PID on x and y.

    ``lp``: :data:`TRJ`, PIDP, sample times, samples; ``pid`` (3, 2B): channel 2b
    is ball b's x, 2b + 1 its y; ``cs`` (6,) receives the tick's reference.
    """
    est, lp, cs, pid, fdes = unmanaged((est, lp, cs, pid, fdes))  # held by the caller: unmanaged
    p0 = len(TRJ)
    pp = lp[p0:p0 + len(PIDP)]
    r = cs  # the reference of this tick (x, y, vx, vy, ax, ay)
    _trajectory_ref(t, lp, r)
    for j in range(2):
        ff = lp[TRJ.inertance] * r[4 + j] + lp[TRJ.friction_b] * r[2 + j]
        for b in range(est.shape[0]):
            fdes[b, j] = ff + pid_channel(pid, 2 * b + j, started, r[j] - est[b, j], pp)


_PLANS: dict[tuple, object] = {}
"""Planned trajectories by their inputs (path, size, margin, speed cap, exclusion, friction,
ball, coil model): planning takes about 0.1 s, and the members of a batch or a sweep
usually share it.  The plans are read, never changed."""
_PLANS_KEPT = 32


class TrajectoryTracking(CompiledLaw, Controller):
    """Follow a planned reachable trajectory: force feed-forward plus PID on both axes."""

    name = "trajectory_tracking"
    law = staticmethod(trajectory_tracking_law)

    @dataclass(frozen=True)
    class Config:
        """Trajectory tracking parameters.

        Attributes
        ----------
        path : str
            ``"circle"`` or ``"figure_eight"``.
        size_m : float
            Circle radius or lemniscate half-width [m].
        margin : float
            Fraction of the coils' force budget the plan may use.
        v_cap_m_s : float
            Speed cap of the plan [m/s].
        lead_in_s : float
            Time spent holding at the start point before following [s].
        pid : PIDGains
            Tracking gains (both axes).
        """

        path: str = "circle"
        size_m: float = 0.03
        margin: float = 0.35
        v_cap_m_s: float = 0.25
        lead_in_s: float = 2.0
        pid: PIDGains = field(default_factory=lambda: PIDGains(kp=0.2, ki=0.15, kd=0.04,
                                                               n=40.0))

    def __init__(self, config: Config, ctx: ControlContext) -> None:
        super().__init__(config, ctx)
        if config.path == "circle":
            path = circle_path(config.size_m)
        elif config.path == "figure_eight":
            path = figure_eight_path(config.size_m)
        else:
            raise ParameterError(f"controller.path must be 'circle' or 'figure_eight', got "
                                 f"{config.path!r}")
        if np.max(np.linalg.norm(path.points, axis=1)) >= ctx.flat_radius_m:
            raise ParameterError(f"controller.size_m = {config.size_m} m: the path leaves the "
                                 f"flat region (R = {ctx.flat_radius_m} m)")
        if ctx.field is None:
            raise ParameterError("trajectory_tracking needs the coil model in the context")
        f = ctx.field
        key = (config.path, config.size_m, config.margin, config.v_cap_m_s,
               ctx.exclusion_radius_m, ctx.friction_b, ctx.ball, f.coil_xy.tobytes(),
               f.strength, f.depth_m)
        plan = _PLANS.get(key)
        if plan is None:  # deterministic in its inputs: members of a sweep share one plan
            plan = time_parametrise(path, f, ctx.ball, ctx.friction_b, config.margin,
                                    config.v_cap_m_s, ctx.exclusion_radius_m)
            if len(_PLANS) >= _PLANS_KEPT:
                _PLANS.pop(next(iter(_PLANS)))
            _PLANS[key] = plan
        self.trajectory = plan
        self.pid_channels = 2 * ctx.n_balls
        self.reset()

    def law_params(self) -> np.ndarray:
        """:func:`trajectory_tracking_law`'s parameters (:data:`TRJ`, PID, times, samples)."""
        c, ctx, tr = self.config, self.ctx, self.trajectory
        return np.concatenate([
            [c.lead_in_s, ctx.ball.inertance_kg, ctx.friction_b, tr.t.size],
            pid_params(c.pid, ctx.dt, ctx.pitch_m, ctx.mass_scale), tr.t, tr.samples])

    def law_state(self) -> np.ndarray:
        """Room for the tick's reference (x, y, vx, vy, ax, ay) [SI]."""
        return np.zeros(6)

    @staticmethod
    def law_reference(lp: np.ndarray, t: np.ndarray, n_balls: int) -> np.ndarray:
        """The reference positions (N, B, 2) [m] at times ``t`` (N,) [s] of the law ``lp``."""
        out = np.empty((t.shape[0], n_balls, 2))
        trajectory_references(np.ascontiguousarray(lp, dtype=float),
                              np.ascontiguousarray(t, dtype=float), out)
        return out

    def reset(self) -> None:
        """Reset the PIDs."""
        self._reset_law()

    def reference_positions(self, t: float) -> np.ndarray:
        """The planned position for every ball (B, 2) [m]."""
        return self.law_reference(self._lp, np.array([float(t)]), self.ctx.n_balls)[0]

    def compute(self, t: float, estimate: np.ndarray) -> np.ndarray:
        """Feed-forward I a_ref + b v_ref plus PID on the position error."""
        return self._run_law(t, estimate)


TASK_CONTROLLERS: dict[str, type[Controller]] = {
    c.name: c for c in (SyncOscillation, TrajectoryTracking, ExitVelocity)}
"""Task controllers by scenario ``kind``."""


# -- the ranges of the [controller] keys (magman.schema) ---------------------------------

declare(TrajectoryTracking.Config,
        path=Spec(choices=("circle", "figure_eight")),
        size_m=Spec("m", gt=0, plausible=(0, 0.5)),
        margin=Spec("-", gt=0, le=1.0),
        v_cap_m_s=Spec("m/s", gt=0, plausible=(0, 5.0)),
        lead_in_s=Spec("s", ge=0, plausible=(0, 1e3)))
