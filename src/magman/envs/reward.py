"""The environments' reward: the task's own figures of merit per tick, over the members.

One implementation for :class:`magman.envs.vector.BatchedPlatformVectorEnv` and
:class:`magman.envs.platform.PlatformEnv` (its one member), computed with
numpy over the members' axis.
"""

from __future__ import annotations

import numpy as np

from magman.metrics import Y_BAND_M
from magman.scenario import Scenario
from magman.step import control_context
from magman.surface import Bowl

__all__ = ["COLLISION_PENALTY", "TaskReward"]

COLLISION_PENALTY = 10.0
"""Reward per ball-ball impact (TwoBallSync) [-]."""


class TaskReward:
    """Per-tick reward from the task's figures of merit (dimensionless, per second).

    * oscillation (``natural_oscillation``, ``sync_oscillation`` and the
      others): on the flat region, the along-axis speed as a fraction of the
      target speed (capped at 1), minus (across-axis distance / 5 mm)^2 -- the
      two conditions of a steady oscillation in :mod:`magman.metrics`; sync
      adds -10 per collision.
    * tracking (``reference_tracking``): -(distance from the reference / 5 mm)^2.

    Multiplied by the tick length, so that an episode's return is in seconds.

    Parameters
    ----------
    scenario : Scenario
        The task: its controller's axes, speed and reference.
    n_ticks : int
        Ticks of an episode (the tracking reference is tabulated per tick).
    """

    def __init__(self, scenario: Scenario, n_ticks: int) -> None:
        c = scenario.controller
        kind = scenario.controller_kind
        p = scenario.platform
        n = scenario.initial.n_balls
        self.dt = 1.0 / p.rates.control_rate_hz
        self.kind = "tracking" if kind == "reference_tracking" else "oscillation"
        angles = np.radians(np.resize(np.asarray(getattr(c, "axis_deg", (0.0,)), float), n))
        self.axis = np.column_stack([np.cos(angles), np.sin(angles)])
        self.perp = np.column_stack([-self.axis[:, 1], self.axis[:, 0]])
        self.flat = p.surface.flat_radius_m
        # target flat speed: the controller's nominal speed, or F_m / b (Sec 5.5.3)
        v = getattr(c, "speed_m_s", None)
        if v is None:
            v = getattr(c, "force_n", 0.025) * p.ball.force_scale / max(p.plant.friction_b, 1e-9)
            v = min(v, getattr(c, "v_max_m_s", v))
        self.v_target = float(v)
        self.collisions = kind == "sync_oscillation"
        self.ref = None
        if self.kind == "tracking":  # the reference of every tick index, (n_ticks + 1, B, 2)
            surface = Bowl(p.surface).centre(p.ball.radius_m)
            ctrl = scenario.controller_class(c, control_context(scenario, surface))
            self.ref = np.stack([_reference(ctrl, self.axis, k * self.dt)
                                 for k in range(n_ticks + 1)])

    def __call__(self, ticks: np.ndarray, pos: np.ndarray, vel: np.ndarray,
                 new_impacts: np.ndarray) -> np.ndarray:
        """Reward [s] of each member's tick, (M,).

        ``ticks`` (M,) the members' tick index (their time = ticks * dt), ``pos``
        and ``vel`` (M, B, >= 2) the true centres [m] and velocities [m/s],
        ``new_impacts`` (M,) the impacts of the tick.
        """
        xy, v = pos[:, :, :2], vel[:, :, :2]
        dt = self.dt
        if self.ref is not None:
            ref = self.ref[np.minimum(ticks, self.ref.shape[0] - 1)]
            return -dt * np.sum((np.linalg.norm(xy - ref, axis=2) / Y_BAND_M) ** 2, axis=1)
        across = np.einsum("mij,ij->mi", xy, self.perp)
        along_v = np.abs(np.einsum("mij,ij->mi", v, self.axis))
        inside = np.linalg.norm(xy, axis=2) < self.flat
        r = np.sum(np.where(inside, np.minimum(along_v / self.v_target, 1.0), 0.0), axis=1)
        r -= np.sum((across / Y_BAND_M) ** 2, axis=1)
        out = dt * r
        if self.collisions:
            out = out - COLLISION_PENALTY * new_impacts
        return out


def _reference(controller, axis: np.ndarray, t: float) -> np.ndarray:
    """The tracking controller's reference positions (B, 2) [m] at t [s]."""
    ref = controller.reference_positions(t)
    if ref is None:  # ReferenceTracking: the along-axis reference of each ball
        along = np.array([controller.reference(t - ph)[0] for ph in controller.phase])
        ref = along[:, None] * axis
    return ref
