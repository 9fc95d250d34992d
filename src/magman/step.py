"""One control step: supervisor -> estimator -> controller -> allocation -> supervisor.

:class:`ControlStep` is the whole controller side of the loop in one object,
driven the same way by ``simulate()`` (simulated clock), the real-time runtime
(``magman run``, wall clock) and replay (a log).  It does no I/O and never
reads a clock: time comes in as an argument.

Interface (stable)::

    step = ControlStep(scenario)          # or ControlStep.from_scenario(scenario)
    step.reset(t_s=0.0)                   # balls known at the scenario's initial positions
    step.reset(t_s, positions_m=nan_array)  # unknown: coils off until the balls are acquired
    cmd = step.step(t_s, measurements)    # once per control tick, t_s increasing [s]
    cmd = step.step(t_s, measurements, driver_status=status)

* ``measurements``: a sequence of :class:`magman.measurement.Measurement`
  delivered since the previous call (any order; may be empty), positions in
  metres, ``capture_s``/``delivery_s`` in seconds on the same clock as ``t_s``.
  The estimator compensates each one's measured age ``t_s - capture_s``.
* ``driver_status``: the coil driver's :class:`magman.drivers.base.DriverStatus`
  (optional); not ok, or no acknowledgement for ``[supervisor]
  driver_timeout_s``, gives all-off.
* returns a :class:`magman.measurement.Command`: activations (K,) in [0, 1],
  always finite, to hold until the next call; the estimate, desired and model
  force, ``all_off`` and the active fault names for the record.

The step assumes that the command it returned was applied until the next call
(the estimator is told the model force of the previous command, or zero after
an all-off).  State: :attr:`estimator`, :attr:`controller`, :attr:`allocator`,
:attr:`supervisor` and the last applied force; :meth:`reset` resets all of it.

Safety (:mod:`magman.supervisor`): every measurement is gated, lost balls and
a failing driver switch all coils off, a diverged or non-finite estimate is
reset, a non-finite controller output gives all-off for the tick and restarts
the controller, and after any all-off the controller and the allocation
restart from scratch (no integral wound up while the coils were off).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from magman.allocation import Allocator
from magman.coilfield import FieldModel, field_model
from magman.control import ControlContext, Controller
from magman.deprecation import moved_names
from magman.estimation import ESTIMATORS, Estimator, EstimatorModel, observer_gain
from magman.measurement import Command, Measurement
from magman.supervisor import MotionLimits, Supervisor, SupervisorConfig
from magman.surface import Bowl, SurfaceOfRevolution


def _finite(a: np.ndarray) -> bool:
    """``np.isfinite(a).all()`` for the step's small float arrays, without two numpy calls."""
    if a.size > 64:
        return bool(np.isfinite(a).all())
    return all(map(math.isfinite, a.ravel().tolist()))


def controller_field(scenario: Any) -> FieldModel:
    """The coil model the controller side believes in (nominal coefficient)."""
    p = scenario.platform
    return field_model(p.coils, p.ball)


def build_estimator(scenario: Any, surface_centre: SurfaceOfRevolution) -> Estimator:
    """The scenario's estimator, reset to the initial positions at t = 0."""
    p = scenario.platform
    dt = 1.0 / p.rates.control_rate_hz
    cfg = scenario.estimator
    model = EstimatorModel(
        dt=dt, pitch_m=p.coils.pitch_m, inertance_kg=p.ball.inertance_kg,
        friction_b=p.plant.friction_b if cfg.uses("model_friction") else 0.0,
        surface=surface_centre if cfg.uses("model_slopes") else None,
        mass_kg=p.ball.mass_kg, gravity_m_s2=p.plant.gravity_m_s2)
    cls = ESTIMATORS[cfg.kind]
    if cfg.kind == "predictor":
        std = cfg.measurement_std_m or p.camera.noise_std_m
        est = cls(model, measurement_std_m=std, force_std_n=cfg.force_std_n,
                  force_rel_std=cfg.force_rel_std)
    elif cfg.kind in ("observer", "reset"):
        gain = np.asarray(cfg.gain) if cfg.gain else observer_gain(
            (complex(cfg.poles[0], cfg.poles[1]), complex(cfg.poles[0], -cfg.poles[1])), dt,
            p.coils.pitch_m)
        est = cls(model, gain)
    else:
        est = cls(model)
    est.reset(scenario.initial.arrays()[0])
    return est


def control_context(scenario: Any, surface_centre: SurfaceOfRevolution) -> ControlContext:
    """What the scenario's controller may know about the platform."""
    p = scenario.platform
    return ControlContext(dt=1.0 / p.rates.control_rate_hz, pitch_m=p.coils.pitch_m,
                          ball=p.ball, surface=surface_centre,
                          flat_radius_m=p.surface.flat_radius_m,
                          n_balls=scenario.initial.n_balls,
                          gravity_m_s2=p.plant.gravity_m_s2, field=controller_field(scenario),
                          friction_b=p.plant.friction_b,
                          exclusion_radius_m=scenario.allocation.exclusion_radius_m)


class ControlStep:
    """Estimation, control and allocation of one tick, behind the supervisor.

    Parameters
    ----------
    scenario : Scenario
        Platform, estimator, controller, allocation and ``[supervisor]`` settings.
    """

    def __init__(self, scenario: Any) -> None:
        self.scenario = scenario
        p = scenario.platform
        self.dt = 1.0 / p.rates.control_rate_hz
        self.surface = Bowl(p.surface).centre(p.ball.radius_m)
        self.n_balls = scenario.initial.n_balls
        self.n_coils = p.coils.n_coils
        self.controller: Controller = scenario.controller_class(
            scenario.controller, control_context(scenario, self.surface))
        self.estimator = build_estimator(scenario, self.surface)
        self.allocator = Allocator(controller_field(scenario), p.coils, scenario.allocation)
        cfg = getattr(scenario, "supervisor", None) or SupervisorConfig()
        self.supervisor = Supervisor(cfg, MotionLimits.from_scenario(scenario), self.n_balls)
        self._has_ref = self.controller.reference_positions(0.0) is not None
        self.reset()

    @classmethod
    def from_scenario(cls, scenario: Any) -> ControlStep:
        """Same as ``ControlStep(scenario)``."""
        return cls(scenario)

    def reset(self, t_s: float = 0.0, positions_m: np.ndarray | None = None) -> None:
        """Forget everything; the balls are at ``positions_m`` (B, 2) [m] at ``t_s`` [s].

        ``None`` means the scenario's initial positions.  Balls given as NaN are
        unknown: the coils stay off until the supervisor acquires them.
        """
        pos = self.scenario.initial.arrays()[0] if positions_m is None else \
            np.array(positions_m, dtype=float).reshape(self.n_balls, 2)
        known = np.all(np.isfinite(pos), axis=1)
        self.estimator.reset(np.where(known[:, None], pos, 0.0), t_s=t_s)
        self.controller.reset()
        self.allocator.reset()
        self.supervisor.reset(t_s, pos)
        self._applied = np.zeros((self.n_balls, 2))
        self._was_off = not bool(np.all(known))
        self._estimate: np.ndarray | None = None
        self._estimate_t: float | None = None
        self.ticks = 0

    def _reset_estimate(self, t_s: float, est: np.ndarray, which: np.ndarray) -> np.ndarray:
        """Reset the estimator with ``which`` balls at their newest accepted position.

        The targets come from :func:`magman.supervisor.reset_targets`, as in the batched loop.
        """
        target = self.supervisor.reset_targets(est, which)
        self.estimator.reset(target[:, :2].copy(), target[:, 2:4].copy(), t_s=t_s)
        return target

    def step(self, t_s: float, measurements: Sequence[Measurement],
             driver_status: Any = None) -> Command:
        """One control tick at time ``t_s`` [s] (see the module docstring)."""
        sup = self.supervisor
        accepted = sup.gate(t_s, measurements, self._estimate, self._estimate_t)
        if driver_status is not None:
            sup.driver(t_s, driver_status)
        est = self.estimator.update(t_s, accepted, self._applied)
        reacquired = sup.reacquired
        if reacquired or not _finite(est):
            which = sup.diverged(est)
            which[reacquired] = True
            est = self._reset_estimate(t_s, est, which)
        all_off, faults = sup.verdict()
        f_des = f_mod = u = None  # zeros when all off (allocated only then)
        if not all_off:
            if self._was_off:  # restart: nothing wound up while the coils were off
                self.controller.reset()
                self.allocator.reset()
                self._was_off = False
            f_des = np.asarray(self.controller.compute(t_s, est), dtype=float)
            if not _finite(f_des):
                faults = tuple(sorted(set(faults) | {"controller_nan"}))
                all_off, f_des = True, None
            else:
                centres = np.empty((self.n_balls, 3))  # (x, y, h) of the estimate
                centres[:, :2] = est[:, :2]
                centres[:, 2] = self.surface.height(est[:, 0], est[:, 1])
                alloc = self.allocator.solve(centres, f_des)
                u = alloc.activations
                f_mod = alloc.force_n
                if not (_finite(u) and _finite(f_mod)):
                    faults = tuple(sorted(set(faults) | {"allocation_nan"}))
                    all_off = True
        if f_des is None:
            f_des = np.zeros((self.n_balls, 2))
        if all_off:
            u = np.zeros(self.n_coils)
            f_mod = np.zeros((self.n_balls, 2))
            self._was_off = True
        else:
            u = np.minimum(np.maximum(u, 0.0), 1.0)
        self._applied = f_mod
        self._estimate, self._estimate_t = est, t_s
        self.ticks += 1
        ref = self.controller.reference_positions(t_s) if self._has_ref else None
        return Command(t_s=float(t_s), activations=u, estimate=est, force_desired=f_des,
                       force_model=f_mod, all_off=all_off, faults=faults, reference=ref)


# The backend factory moved above the firmware package, which builds on this module
# (the old path keeps working for one release and warns).
__getattr__ = moved_names(__name__, {"make_control_step": "magman.step_backends"})
