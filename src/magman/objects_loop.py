"""The multirate closed loop (Sec 5.3, Fig. 5.1-5.2), tick by tick through the objects.

Timing: the camera takes a frame every T_cam (45 Hz) and delivers it one
camera period (plus the modelled processing delay) later; estimator,
controller and feedback linearisation run at the control rate (270 Hz =
6 f_cam); the plant is integrated in continuous time between control ticks
with the activations held, in steps no longer than the physics step.  At
control tick k (t_k = k T_ctrl, the simulated clock; the wall clock is never
read by anything that decides):

1. the source (:class:`magman.sources.model.ModelSource`: the plant through
   the camera model and the fault injector) returns the measurements due;
2. the control step (:class:`magman.step.ControlStep`, the same object the
   real-time runtime and replay drive) gates them, advances the estimator to
   t_k compensating each measurement's age, asks the controller for forces and
   allocates activations u in [0, 1] at the *estimated* positions, with the
   controller's coil model; the supervisor turns the command into all-off on a
   fault;
3. the coil link (:class:`magman.faults.SimulatedLink` when driver stalls are
   injected) hands the activations to the plant, which integrates
   [t_k, t_k+1] with its own (mismatched) coil model.

The loop is the only place that wires the parts together; each stays a pure
component with no I/O.  This module runs it through the Python objects
(``simulate(engine="objects")``, and every run the compiled loop of
:mod:`magman.batch` does not cover or leaves).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from magman.coilfield import (
    activation_to_weight,
    activations_to_weights_kernel,
    force_many_kernel,
)
from magman.coilfield import force as coil_force
from magman.dynamics import PlantModel, PlantSpec, make_model
from magman.faults import SimulatedLink
from magman.loop_params import WARM_UP_TICKS
from magman.measurement import Command
from magman.result import SimulationResult
from magman.scenario import Scenario
from magman.sources.model import build_source
from magman.step_backends import make_control_step

__all__ = ["TickHook", "simulate_objects"]


TickHook = Callable[[int, float, np.ndarray, Command, np.ndarray], None]
"""Called every tick with (k, t [s], true centres (B, 3), command, activations at the coils)."""


def simulate_objects(scenario: Scenario, progress: Callable[[float], None] | None = None,
                     plant_model: PlantModel | None = None, recorder: Any = None,
                     keep_history: bool = True, on_tick: TickHook | None = None,
                     controls: Any = None) -> SimulationResult:
    """:func:`magman.simulation.simulate` tick by tick through the control-step objects.

    Takes any scenario and every hook; the parameters are
    :func:`~magman.simulation.simulate`'s.
    """
    build0 = time.perf_counter()  # reported only; nothing in the loop depends on it
    p = scenario.platform
    rng = np.random.default_rng(scenario.seed)
    spec = PlantSpec.from_platform(p)
    plant = plant_model or make_model(scenario.model, spec)
    dt = 1.0 / p.rates.control_rate_hz
    n_ticks = int(round(scenario.duration_s / dt))
    pos0, vel0, spin0 = scenario.initial.arrays()
    n_balls = pos0.shape[0]
    k_coils = p.coils.n_coils
    x = plant.initial_state(pos0, vel0, spin=spin0)

    step = make_control_step(scenario)
    state: dict[str, Any] = {}
    has_orient = hasattr(plant, "orientation")

    def truth() -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        return state["c"], state["v"], plant.orientation(state["x"]) if has_orient else None

    source = build_source(scenario, rng, truth)
    link = SimulatedLink(scenario.faults, k_coils) if scenario.faults.driver_stall_windows_s \
        else None

    n_hist = n_ticks if keep_history else 0
    hist_pos = np.full((n_hist, n_balls, 3), np.nan)
    hist_vel = np.full((n_hist, n_balls, 3), np.nan)
    hist_est = np.full((n_hist, n_balls, 4), np.nan)
    hist_meas = np.full((n_hist, n_balls, 2), np.nan)
    hist_fdes = np.zeros((n_hist, n_balls, 2))
    hist_fmod = np.zeros((n_hist, n_balls, 2))
    hist_fpl = np.zeros((n_hist, n_balls, 3))
    hist_u = np.zeros((n_hist, k_coils))
    hist_uc = np.zeros((n_hist, k_coils)) if link is not None else hist_u
    has_spin = hasattr(plant, "spin")
    hist_spin = np.zeros((n_hist, n_balls)) if has_spin else None
    has_ref = step.controller.reference_positions(0.0) is not None
    hist_ref = np.full((n_hist, n_balls, 2), np.nan) if has_ref else None

    held = np.full((n_balls, 2), np.nan)
    event, event_time = None, None
    report_every = max(1, n_ticks // 50)
    # activation_to_weight's constants, hoisted out of the tick (the same kernel)
    q_w, c3_w = p.coils.f_quad * p.coils.i_max_a**2, p.coils.f_cubic * p.coils.i_max_a**3
    # Timing (reported only): the first ticks call each compiled kernel for the
    # first time (loaded from numba's cache, once per process), so the clock
    # starts after them.
    n_startup = WARM_UP_TICKS if n_ticks >= 2 * WARM_UP_TICKS else 0
    loop0 = wall0 = time.perf_counter()
    n_done = 0
    for k in range(n_ticks):
        if k == n_startup:
            wall0 = time.perf_counter()
        t = k * dt
        centres, vels = plant.kinematics(x)
        state["c"], state["v"], state["x"] = centres, vels, x
        delivered = source.poll(t)
        if delivered:
            held = delivered[-1].positions_m
        status = link.status(t) if link is not None else None
        if controls is not None:
            if controls.stop:
                event, event_time = "stopped", t
                break
            if hasattr(step.supervisor, "operator_off"):
                step.supervisor.operator_off = bool(controls.all_off)
        cmd = step.step(t, delivered, driver_status=status)
        if controls is not None and controls.all_off and not cmd.all_off:
            cmd = dataclasses.replace(cmd, activations=np.zeros_like(cmd.activations),
                                      all_off=True, faults=(*cmd.faults, "operator_off"))
        u = link.transmit(t, cmd.activations) if link is not None else cmd.activations
        if type(u) is np.ndarray and u.ndim == 1 and u.dtype == np.float64 and \
                u.flags.c_contiguous:
            w = np.empty_like(u)
            activations_to_weights_kernel(u, q_w, c3_w, w)
        else:
            w = activation_to_weight(u, p.coils)
        if recorder is not None:
            recorder.tick(k, t, delivered, status, cmd, centres, vels)
        if on_tick is not None:
            on_tick(k, t, centres, cmd, u)
        if keep_history:
            hist_pos[k], hist_vel[k], hist_est[k], hist_meas[k] = centres, vels, cmd.estimate, held
            hist_fdes[k], hist_fmod[k], hist_u[k] = cmd.force_desired, cmd.force_model, \
                cmd.activations
            if link is not None:
                hist_uc[k] = u
            if hist_spin is not None:
                hist_spin[k] = plant.spin(x)
            if hist_ref is not None:
                hist_ref[k] = cmd.reference
        n_done = k + 1

        x, ev = plant.advance(x, w, t, dt)
        if ev is not None:
            event, event_time = ev, t + dt
            break
        if progress is not None and k % report_every == 0:
            progress(k / n_ticks)
    loop_end = time.perf_counter()
    if n_done > n_startup:
        wall, timed_ticks = loop_end - wall0, n_done - n_startup
    else:  # ended during start-up: the whole loop is timed
        wall0, wall, timed_ticks = loop0, loop_end - loop0, n_done
    sl = slice(0, min(n_done, n_hist))
    # The true coil force at every tick, from the recorded positions and the activations
    # the coils held (kept out of the loop: it is a record, not part of the control).
    weights = activation_to_weight(hist_uc[sl], p.coils)
    fm = spec.field
    kept = hist_pos[sl]
    if np.isfinite(kept).all() and (kept[..., 2] > -fm.depth_m).all():
        # what coil_force checks, once for all ticks; then its kernel tick by tick
        for k in range(weights.shape[0]):
            force_many_kernel(hist_pos[k], weights[k], fm.coil_xy, fm.strength, fm.depth_m,
                               hist_fpl[k])
    else:  # coil_force raises, naming the tick's ball
        for k in range(weights.shape[0]):
            hist_fpl[k] = coil_force(fm, hist_pos[k], weights[k])
    if progress is not None:
        progress(1.0)
    n_kept = weights.shape[0]
    residual = np.linalg.norm(hist_fdes[sl] - hist_fmod[sl], axis=2)
    return SimulationResult(
        scenario=scenario, t=np.arange(n_kept) * dt, positions=hist_pos[sl],
        velocities=hist_vel[sl], estimates=hist_est[sl], measured=hist_meas[sl],
        force_desired=hist_fdes[sl], force_model=hist_fmod[sl], force_plant=hist_fpl[sl],
        activations=hist_u[sl], allocation_residual=residual,
        spin=None if hist_spin is None else hist_spin[sl],
        reference=None if hist_ref is None else hist_ref[sl],
        collisions=int(plant.impacts[0]), event=event,
        event_time_s=event_time, wall_time_s=wall, timed_s=timed_ticks * dt,
        startup_wall_time_s=wall0 - build0, ticks=n_done,
        supervisor_counts=dict(step.supervisor.counts))
