"""Batched closed loop: many independent runs of one scenario structure at once.

:func:`simulate_batch` runs B members -- scenarios that share a *structure*
(plant model, sensor, estimator, controller, number of balls and coils, surface
kind) but may differ in every parameter and seed -- in one compiled kernel,
chunk of control ticks by chunk, spread over the cores (``numba.prange``).
Each member computes what :func:`magman.simulation.simulate` computes for it,
bit for bit (``tests/test_batch.py``): the kernel calls the very compiled
functions the objects of ``simulate()`` call (plant, camera model, supervisor,
estimators of :data:`magman.layouts.EST_KINDS`, laws of
:data:`magman.compiled.BATCHED_LAWS`, allocation), and each member's camera
noise and fault draws are drawn before the run in ``simulate()``'s order.

A member that leaves the kernel's path (an allocation that fails, a non-finite
controller input, a camera queue out of order), and every member of another
structure, is run again whole by ``simulate()``; :attr:`BatchResults.fallback`
says which (:func:`magman.faults.compiled_reason` names the faults the compiled
camera cannot inject).  The result is therefore always each member's own
``simulate()`` result.

The pieces: :func:`magman.compiled.compile` makes a
:class:`~magman.compiled.Model`, ``model.initial_state()`` its
:class:`~magman.compiled.State`, and :func:`run` advances it by a range of
ticks into a :class:`~magman.compiled.History`; :func:`simulate_batch`
(M = N, over the cores) and :func:`simulate_compiled` (M = 1, on the caller's
thread) are that plus the results.  The law and estimator dispatch are here;
the shared per-member steps are in :mod:`magman.member_steps`.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numba as nb
import numpy as np

from magman.allocation import allocate_kernel
from magman.coilfield import activations_to_weights_kernel, force_kernel, gain_kernel
from magman.compiled import (
    ENDED,
    FALLBACK,
    FP,
    FS,
    IP,
    IS,
    RUNNING,
    History,
    Model,
    State,
    batch_structure,
    compile,
    plant_side_reason,
    unsupported_reason,
)
from magman.control import natural_oscillation_law, position_hold_law, reference_tracking_law
from magman.dynamics import EVENTS
from magman.estimator_kernels import held_update, observer_update, reset_update, snap_kernel
from magman.exit_velocity import exit_velocity_law
from magman.layouts import CTRL_KINDS
from magman.member_steps import (
    advance_one,
    camera_tick,
    drop_due,
    predictor_reset,
    predictor_update,
)
from magman.objects_loop import simulate_objects
from magman.params import ParameterError
from magman.result import SimulationResult
from magman.scenario import Scenario
from magman.supervisor import (
    SB,
    SP,
    counts_dict,
    reset_targets,
    supervisor_diverged,
    supervisor_gate,
    supervisor_verdict,
)
from magman.surface import profile_eval, surface_local
from magman.sync import sync_oscillation_law
from magman.tasks import trajectory_tracking_law
from magman.unmanaged import unmanaged

__all__ = ["BatchResults", "act_tick", "batch_structure", "plant_side_reason", "run",
           "sense_tick", "simulate_batch", "simulate_compiled", "unsupported_reason"]



@dataclass
class BatchResults:
    """The members' results, in input order, and how they were computed.

    Attributes
    ----------
    results : list of SimulationResult
        One per member, each what ``simulate(member)`` returns (histories,
        events, metrics); ``wall_time_s`` of a batched member is its share of
        the kernel's wall time (the kernel's time divided by the members in it).
    batched : list of int
        Members computed by the batched kernel.
    fallback : dict
        Member index -> why it ran through ``simulate()`` instead (another
        structure, or the nominal path left at some tick).
    wall_time_s : float
        Wall-clock time of the whole call [s] (building, kernel, fallbacks).
    kernel_wall_time_s : float
        Wall-clock time of the compiled loop alone [s].
    """

    results: list[SimulationResult]
    batched: list[int] = field(default_factory=list)
    fallback: dict[int, str] = field(default_factory=dict)
    wall_time_s: float = 0.0
    kernel_wall_time_s: float = 0.0

    def __len__(self) -> int:
        return len(self.results)

    def __iter__(self):
        return iter(self.results)

    def __getitem__(self, i: int) -> SimulationResult:
        return self.results[i]

    @property
    def ball_seconds(self) -> float:
        """Simulated ball-seconds of all members [s]."""
        return float(sum(r.duration_s * r.scenario.initial.n_balls if r.ticks else 0.0
                         for r in self.results))


# -- the compiled loop ---------------------------------------------------------------

@nb.njit(cache=True, inline="always")
def _restart_controller(m: int, s: np.ndarray, pid: np.ndarray, cs: np.ndarray,
                        cs0: np.ndarray) -> None:
    # Controller.reset() and Allocator.reset() after all-off (ControlStep.step): the
    # law's PID channels and its own state back to their start, no warm start
    for i in range(pid.shape[1]):
        for b in range(pid.shape[2]):
            pid[m, i, b] = 0.0
    for j in range(cs.shape[1]):
        cs[m, j] = cs0[m, j]
    s[IS.pid_started] = 0
    s[IS.has_solution] = 0


@nb.njit(cache=True)
def _law(law: int, t: float, est: np.ndarray, lp: np.ndarray, cs: np.ndarray,
             pid: np.ndarray, started: bool, fdes: np.ndarray) -> bool:
    """The controller law ``CTRL_KINDS[law]`` of one member: its forces into fdes (B, 2).

    False: the law is not in the kernel.  Each law is the very function its
    controller object's compute() calls (one implementation).
    """
    if law == 0:
        natural_oscillation_law(t, est, lp, cs, pid, started, fdes)
    elif law == 1:
        reference_tracking_law(t, est, lp, cs, pid, started, fdes)
    elif law == 2:
        trajectory_tracking_law(t, est, lp, cs, pid, started, fdes)
    elif law == 3:
        position_hold_law(t, est, lp, cs, pid, started, fdes)
    elif law == 4:  # the tasks' laws keep their PIDs in their own state
        sync_oscillation_law(lp, cs, t, est, fdes)
    elif law == 5:
        exit_velocity_law(lp, cs, t, est, fdes)
    else:
        return False
    return True


# _estimate and _control are inlined into act_tick, their one caller: a call copies
# the tuples of arrays it is passed (some 250 words for _control), and the two calls
# cost the demo's member tick 16 % (3.51 -> 2.93 us, same process, best of 5)
@nb.njit(cache=True, inline="always")
def _estimate(m: int, t: float, n_due: int, kind: int, model: tuple, s: np.ndarray,
              g: np.ndarray, cam: tuple, pred: tuple) -> bool:
    """The estimator ``EST_KINDS[ip[m, IP.est_kind]]`` of member m at t (frames pend_*[m, :n_due]).

    The estimate is left in e_pos/e_vel; False: not the nominal path.  Each is
    the very function its estimator object's update() calls.  The predictor's
    arrays hold the others' state: observer ``z_pos`` its held frame [d_c];
    reset ``z_pos``/``z_vel`` its observer's state, ``seg_f[m, 0]`` that
    observer's held frame; none ``FS.z_t`` the last capture time; ``IS.has_z``
    whether a frame (capture) is held.
    """
    fp, ip, sp, coils, axes, noise = model
    law = ip[m, IP.est_kind]
    if law == 0:
        return predictor_update(m, t, n_due, kind, model, s, g, cam, pred)
    pend_t, pend_y = cam
    e_pos, e_vel, z_pos, z_vel, pcov, seg_t, seg_f, scr_f, scr_dt, scr_f2, applied = pred
    f = fp[m]
    dt = f[FP.dt]
    elapsed = snap_kernel(t - g[FS.t_last], dt)
    g[FS.t_last] = t
    em = (dt, f[FP.est_inertance], f[FP.est_friction_b], ip[m, IP.slopes] != 0, kind, sp[m],
          f[FP.est_k_grav])
    gain = (f[FP.est_gain_pos], f[FP.est_gain_vel], f[FP.est_pitch])
    if law == 1:
        s[IS.has_z] = observer_update((e_pos[m], e_vel[m], z_pos[m], scr_f[m, 0], scr_dt[m, :1]),
                                      s[IS.has_z] != 0, elapsed, applied[m:m + 1], pend_y[m],
                                      n_due, em, gain)
    elif law == 2:
        has, c = held_update(e_pos[m], e_vel[m], (s[IS.has_z] != 0, g[FS.z_t]), pend_y[m],
                             pend_t[m], n_due, dt)
        s[IS.has_z] = has
        g[FS.z_t] = c
    elif law == 3:
        s[IS.has_z] = observer_update((z_pos[m], z_vel[m], seg_f[m, 0], scr_f[m, 0],
                                       scr_dt[m, :1]), s[IS.has_z] != 0, elapsed,
                                      applied[m:m + 1], pend_y[m], n_due, em, gain)
        reset_update(e_pos[m], e_vel[m], z_vel[m], elapsed, applied[m:m + 1], scr_dt[m, :1],
                     pend_y[m], n_due, em)
    else:
        return False
    return True


_AGENT_FORCE = CTRL_KINDS.index("agent_force")
_AGENT_ACTIVATION = CTRL_KINDS.index("agent_activation")


@nb.njit(cache=True)
def _agent_activations(m: int, model: tuple, action: np.ndarray, alloc: tuple,
                       applied: np.ndarray) -> None:
    """An agent's K activations [-] (clipped) as member m's coils, with their model force.

    The model force (the estimator's input) is G w: the controller field's
    in-plane force per unit weight at the estimate (``apos[m]``) times the
    weights of the activations.
    """
    fp, ip, sp, coils, axes, noise = model
    apos, fdes, wsG, wsF, wsub, wsstat, wsw, wsM, wsr, wsy, wsws, wsgn, wse, wsout = alloc
    f = fp[m]
    cxy_c = coils[m, 1]
    K = cxy_c.shape[0]
    out = wsout[m]
    for i in range(K):
        out[i] = min(max(action[i], 0.0), 1.0)
    w = wsw[m]  # the allocation's weight work, free here
    activations_to_weights_kernel(out[:K], f[FP.act_q], f[FP.act_c3], w)
    for b in range(apos.shape[1]):
        G = wsG[m, 2 * b:2 * b + 2]
        gain_kernel(apos[m, b, 0], apos[m, b, 1], apos[m, b, 2], cxy_c, f[FP.alloc_strength],
                    f[FP.alloc_depth], G)
        fx = 0.0
        fy = 0.0
        for i in range(K):
            fx += G[0, i] * w[i]
            fy += G[1, i] * w[i]
        applied[m, b, 0] = fx
        applied[m, b, 1] = fy
        fdes[m, b, 0] = 0.0
        fdes[m, b, 1] = 0.0


@nb.njit(cache=True, inline="always")
def _control(m: int, t: float, kind: int, model: tuple, s: np.ndarray, ctrl: tuple,
             alloc: tuple, applied: np.ndarray) -> bool:
    """The controller law and the allocation of member m at its estimate ``est[m]`` at t.

    The activations (K,) in [0, 1] are left in ``wsout[m, :K]``, the model force
    in ``applied[m]``; False: not the kernel's path (the member falls back).
    """
    fp, ip, sp, coils, axes, noise = model
    est, cs0, pid, cs, ctrl_in = ctrl
    apos, fdes, wsG, wsF, wsub, wsstat, wsw, wsM, wsr, wsy, wsws, wsgn, wse, wsout = alloc
    f = fp[m]
    p = sp[m]
    B = est.shape[1]
    cxy_c = coils[m, 1]
    K = cxy_c.shape[0]
    law = ip[m, IP.ctrl_kind]
    for b in range(B):  # the allocation's (and the agent's force model's) positions
        apos[m, b, 0] = est[m, b, 0]
        apos[m, b, 1] = est[m, b, 1]
        apos[m, b, 2] = profile_eval(kind, p, math.hypot(est[m, b, 0], est[m, b, 1]))[0]
    if law == _AGENT_ACTIVATION:
        _agent_activations(m, model, ctrl_in[m], alloc, applied)
        return True
    # -- controller: the scenario's compiled law (magman.control, tasks, sync, ...) ----
    if law == _AGENT_FORCE:  # the agent's action is the desired force
        for b in range(B):
            fdes[m, b, 0] = ctrl_in[m, 2 * b]
            fdes[m, b, 1] = ctrl_in[m, 2 * b + 1]
    elif not _law(law, t, est[m], f[len(FP):], cs[m], pid[m], s[IS.pid_started] != 0,
                  fdes[m]):
        return False
    s[IS.pid_started] = 1
    for b in range(B):
        if not (math.isfinite(fdes[m, b, 0]) and math.isfinite(fdes[m, b, 1])):
            s[IS.status] = FALLBACK  # ControlStep: controller_nan, all coils off
            return False
    # -- allocation at the estimate ------------------------------------------------
    cost, iters, flag = allocate_kernel(
        apos[m], fdes[m], (cxy_c, f[FP.alloc_strength], f[FP.alloc_depth]),
        (f[FP.alloc_lambda], f[FP.alloc_exclusion], ip[m, IP.max_iterations], f[FP.alloc_q],
         f[FP.alloc_c3], f[FP.alloc_tiny]), s[IS.has_solution] != 0,
        (wsG[m], wsF[m], wsub[m], wsstat[m], wsw[m], wsM[m], wsr[m], wsy[m], wsws[m], wsgn[m],
         wse[m], wsout[m]))
    if flag >= 2:
        if law != _AGENT_FORCE:
            return False
        # an agent's loop has no simulate() to fall back to: ControlStep's
        # allocation_nan, all coils off this tick, no warm start
        s[IS.has_solution] = 0
        for i in range(wsout.shape[1]):
            wsout[m, i] = 0.0
        return True
    s[IS.has_solution] = 1
    out = wsout[m]
    for i in range(K):
        out[i] = min(max(out[i], 0.0), 1.0)
    for b in range(B):
        applied[m, b, 0] = out[2 * K + 2 * b]
        applied[m, b, 1] = out[2 * K + 2 * b + 1]
    return True


@nb.njit(cache=True)
def sense_tick(m: int, k: int, model: tuple, state: tuple) -> int:
    """The camera half of control tick k of member m: capture if due, deliver what is due.

    Returns the number n of frames delivered at this tick (``pend_*[m, :n]``,
    as delivered: not yet gated), the newest of them held as the member's
    measurement (``held[m]``); -1 when the member leaves the nominal path (the
    status is then FALLBACK).  :func:`act_tick` does the rest of the tick.
    """
    model, state = unmanaged((model, state))  # held by the caller: no reference counts
    ist, fst, plant, cam, pred, alloc, sup, ctrl = state
    pend_t, pend_y = cam
    held = sup[0]
    s = ist[m]
    x = plant[0][m]
    t = k * model[0][m, FP.dt]
    n_due = camera_tick(m, t, model, s, x, cam)
    if n_due < 0:
        s[IS.status] = FALLBACK
        return -1
    if n_due > 0:  # the newest delivered frame, as delivered (the record's "measured")
        for b in range(x.shape[0]):
            held[m, b, 0] = pend_y[m, n_due - 1, b, 0]
            held[m, b, 1] = pend_y[m, n_due - 1, b, 1]
    return n_due


@nb.njit(cache=True)
def act_tick(m: int, k: int, n_due: int, kind: int, model: tuple, state: tuple) -> bool:
    """The control half of tick k of member m, on the n_due frames :func:`sense_tick` delivered.

    The control step of ``simulate()`` (:class:`magman.step.ControlStep`): the
    supervisor's gate, the estimator, its reset on a re-acquired ball or a
    non-finite estimate, the verdict (all coils off, or the controller and the
    allocation; a restart after all-off), then the coil weights for the plant
    in ``wpl[m]``; the delivered frames leave the camera queue.  False: the
    member left the nominal path (FALLBACK).
    """
    model, state = unmanaged((model, state))  # held by the caller: no reference counts
    fp, ip, sp, coils, axes, noise = model
    ist, fst, plant, cam, pred, alloc, sup, ctrl = state
    wpl = plant[3]
    pend_t, pend_y = cam
    e_pos, e_vel, z_pos, z_vel, pcov, seg_t, seg_f, scr_f, scr_dt, scr_f2, applied = pred
    wsout, fdes = alloc[13], alloc[1]
    held, sb, ss, sc, sidx, est_prev = sup
    est, cs0, pid, cs, ctrl_in = ctrl
    f = fp[m]
    s = ist[m]
    g = fst[m]
    B = est.shape[1]
    K = coils.shape[2]
    t = k * f[FP.dt]
    # -- the control step's supervisor (magman.supervisor, as ControlStep.step) ------
    sp_m = f[FP.gate_speed:FP.gate_speed + len(SP)]
    # no frame ids (sidx[m, :0]): the camera model's ids rise with the capture times,
    # so the gate's capture-time test alone decides what its id test would
    n_pass = supervisor_gate(t, (pend_t[m, :, 0], sidx[m, :0], pend_y[m], n_due),
                             (est_prev[m], g[FS.est_t], s[IS.has_estimate] != 0), sp_m,
                             (sb[m], ss[m], sc[m], sidx[m]))
    # -- estimator: the scenario's compiled estimator, on the frames passed on ---------
    if not _estimate(m, t, n_pass, kind, model, s, g, cam, pred):
        s[IS.status] = FALLBACK
        return False
    reset = False
    for b in range(B):
        est[m, b, 0] = e_pos[m, b, 0]
        est[m, b, 1] = e_pos[m, b, 1]
        est[m, b, 2] = e_vel[m, b, 0]
        est[m, b, 3] = e_vel[m, b, 1]
        if sb[m, b, SB.reacquired] != 0.0:
            reset = True
        for j in range(4):
            if not math.isfinite(est[m, b, j]):
                reset = True
    if reset:  # ControlStep._reset_estimate
        which = np.zeros(B, dtype=np.bool_)
        supervisor_diverged(est[m], which, sc[m])
        for b in range(B):
            if sb[m, b, SB.reacquired] != 0.0:
                which[b] = True
        if ip[m, IP.est_kind] != 0:  # only the predictor's reset is compiled
            s[IS.status] = FALLBACK
            return False
        reset_targets(est[m], which, sb[m], est[m])
        predictor_reset(m, t, est[m], f[FP.est_r], s, g, pred)
    all_off = supervisor_verdict(sb[m], ss[m], sc[m])[0]
    if all_off:
        for i in range(K):  # the allocation starts cold after all-off: no warm start lost
            wsout[m, i] = 0.0
        for b in range(B):
            fdes[m, b, 0] = 0.0
            fdes[m, b, 1] = 0.0
            applied[m, b, 0] = 0.0
            applied[m, b, 1] = 0.0
        s[IS.was_off] = 1
    else:
        if s[IS.was_off]:  # restart: nothing wound up while the coils were off
            _restart_controller(m, s, pid, cs, cs0)
            s[IS.was_off] = 0
        if not _control(m, t, kind, model, s, ctrl, alloc, applied):
            s[IS.status] = FALLBACK
            return False
    for b in range(B):
        for j in range(4):
            est_prev[m, b, j] = est[m, b, j]
    g[FS.est_t] = t
    s[IS.has_estimate] = 1
    # -- the coils --------------------------------------------------------------------
    activations_to_weights_kernel(wsout[m, :K], f[FP.act_q], f[FP.act_c3], wpl[m])
    drop_due(m, n_due, s, cam)
    return True


@nb.njit(cache=True)
def _record(m: int, k: int, kind: int, model: tuple, state: tuple, hist: tuple) -> None:
    """Tick k of member m into its history: truth, estimate, measurement, forces, coils."""
    model, state, hist = unmanaged((model, state, hist))  # held by the caller
    fp, ip, sp, coils, axes, noise = model
    ist, fst, plant, cam, pred, alloc, sup, ctrl = state
    xs, impacts, pwork, wpl = plant
    applied = pred[10]
    wsout, fdes = alloc[13], alloc[1]
    held = sup[0]
    est = ctrl[0]
    h_pos, h_vel, h_est, h_meas, h_fdes, h_fmod, h_fpl, h_u = hist
    f = fp[m]
    p = sp[m]
    x = xs[m]
    cxy_pl = coils[m, 0]
    for b in range(x.shape[0]):
        h, hx, hy, _, _, _ = surface_local(kind, p, x[b, 0], x[b, 1])
        h_pos[m, k, b, 0] = x[b, 0]
        h_pos[m, k, b, 1] = x[b, 1]
        h_pos[m, k, b, 2] = h
        h_vel[m, k, b, 0] = x[b, 2]
        h_vel[m, k, b, 1] = x[b, 3]
        h_vel[m, k, b, 2] = hx * x[b, 2] + hy * x[b, 3]
        for j in range(4):
            h_est[m, k, b, j] = est[m, b, j]
        h_meas[m, k, b, 0] = held[m, b, 0]
        h_meas[m, k, b, 1] = held[m, b, 1]
        h_fdes[m, k, b, 0] = fdes[m, b, 0]
        h_fdes[m, k, b, 1] = fdes[m, b, 1]
        h_fmod[m, k, b, 0] = applied[m, b, 0]
        h_fmod[m, k, b, 1] = applied[m, b, 1]
        fx, fy, fz, _ = force_kernel(x[b, 0], x[b, 1], h, wpl[m], cxy_pl,
                                     f[FP.strength], f[FP.depth])
        h_fpl[m, k, b, 0] = fx
        h_fpl[m, k, b, 1] = fy
        h_fpl[m, k, b, 2] = fz
    for i in range(coils.shape[2]):
        h_u[m, k, i] = wsout[m, i]


@nb.njit(cache=True)
def _tick(m: int, k: int, kind: int, model: tuple, state: tuple, keep: bool, hist: tuple
          ) -> bool:
    """Control tick k of member m up to the plant (the loop of ``simulate()``, nominal path).

    True: the coil weights for the plant are in ``wpl[m]``; False: the member is
    not running (ended, fallen back, or past its ticks).  ``model``, ``state``
    and ``hist`` are the arrays of :class:`magman.compiled.Model`,
    :class:`~magman.compiled.State` and :class:`~magman.compiled.History`.
    """
    model, state, hist = unmanaged((model, state, hist))  # held by the caller
    s = state[0][m]
    if k >= model[1][m, IP.n_ticks] or s[IS.status] != RUNNING:
        return False
    n_due = sense_tick(m, k, model, state)
    if n_due < 0 or not act_tick(m, k, n_due, kind, model, state):
        return False
    if keep:
        _record(m, k, kind, model, state, hist)
    s[IS.n_done] = k + 1
    return True


@nb.njit(cache=True)
def _members(ma: int, mb: int, k0: int, k1: int, kind: int, model: tuple, state: tuple,
             keep: bool, hist: tuple) -> None:
    """Ticks k0..k1-1 of members ma and mb (mb < 0: none), tick by tick."""
    model, state, hist = unmanaged((model, state, hist))  # held by the caller
    ist = state[0]
    plant = state[2]
    for k in range(k0, k1):
        ra = _tick(ma, k, kind, model, state, keep, hist)
        rb = mb >= 0 and _tick(mb, k, kind, model, state, keep, hist)
        if ra:
            advance_one(ma, kind, model, plant, ist)
        if rb:
            advance_one(mb, kind, model, plant, ist)
        if not (ra or rb):  # both ended, fell back or ran out of ticks: for good
            return


@nb.njit(parallel=True, cache=True)
def _run_chunk(k0: int, k1: int, kind: int, model: tuple, state: tuple, keep: bool,
               hist: tuple) -> None:  # pragma: no cover - compiled
    # pairs of members on the cores; each runs its ticks k0..k1-1 (all members
    # cross every chunk boundary together).  A parallel loop takes arrays, not
    # tuples of them: the leaves go in, each pair rebuilds the same tuples.
    fp, ip, sp, coils, axes, noise = model
    ist, fst, plant, cam, pred, alloc, sup, ctrl = state
    xs, impacts, pwork, wpl = plant
    pend_t, pend_y = cam
    e_pos, e_vel, z_pos, z_vel, pcov, seg_t, seg_f, scr_f, scr_dt, scr_f2, applied = pred
    apos, fdes, wsG, wsF, wsub, wsstat, wsw, wsM, wsr, wsy, wsws, wsgn, wse, wsout = alloc
    held, sb, ss, sc, sidx, est_prev = sup
    est, cs0, pid, cs, ctrl_in = ctrl
    h_pos, h_vel, h_est, h_meas, h_fdes, h_fmod, h_fpl, h_u = hist
    M = fp.shape[0]
    for i in nb.prange((M + 1) // 2):
        ma, mb = 2 * i, 2 * i + 1 if 2 * i + 1 < M else -1
        _members(ma, mb, k0, k1, kind, (fp, ip, sp, coils, axes, noise),
                 (ist, fst, (xs, impacts, pwork, wpl), (pend_t, pend_y),
                  (e_pos, e_vel, z_pos, z_vel, pcov, seg_t, seg_f, scr_f, scr_dt, scr_f2,
                   applied),
                  (apos, fdes, wsG, wsF, wsub, wsstat, wsw, wsM, wsr, wsy, wsws, wsgn, wse,
                   wsout),
                  (held, sb, ss, sc, sidx, est_prev), (est, cs0, pid, cs, ctrl_in)),
                 keep, (h_pos, h_vel, h_est, h_meas, h_fdes, h_fmod, h_fpl, h_u))


@nb.njit(cache=True)
def _run_chunk_serial(k0: int, k1: int, kind: int, model: tuple, state: tuple, keep: bool,
                      hist: tuple) -> None:  # pragma: no cover - compiled
    M = model[0].shape[0]
    for i in range((M + 1) // 2):
        ma, mb = 2 * i, 2 * i + 1 if 2 * i + 1 < M else -1
        _members(ma, mb, k0, k1, kind, model, state, keep, hist)


def serial_kernel_cached() -> bool:
    """Whether numba's cache holds the one-member loop kernel's index (its cache file).

    :func:`magman.loop_cache.ready` asks, so that a marker outliving the cache (the
    ``__pycache__`` folders deleted, another ``NUMBA_CACHE_DIR``) does not send a run
    into two minutes of compiling in the foreground.  The index's path is numba's
    own (where this dispatcher reads and writes its cache); a numba without that
    attribute trusts the marker alone.
    """
    try:
        index = _run_chunk_serial._cache._cache_file._index_path
    except AttributeError:
        return True
    return os.path.isfile(index)


def run(model: Model, state: State, k0: int, k1: int, history: History | None = None,
        parallel: bool = True) -> None:
    """Advance every running member of ``state`` through control ticks k0..k1-1, in place.

    Parameters
    ----------
    model : Model
        The members' constants (:func:`magman.compiled.compile`).
    state : State
        Their state (``model.initial_state()``), advanced in place: a member
        ends at a plant event (``state.ist[m, IS.status] == ENDED``) or where it
        leaves the nominal path (``FALLBACK``; see the module docstring), and
        stops after its own ``model.n_ticks[m]`` ticks.
    k0, k1 : int
        The ticks (each member's next tick must be k0: ``state.ist[:, IS.n_done]``).
    history : History, optional
        Where tick k of member m writes its series (``model.new_history()``);
        None: nothing kept.
    parallel : bool
        Members in pairs over numba's threads (False: this thread only; the
        same results either way).

    Examples
    --------
    >>> import magman
    >>> from magman.batch import run
    >>> model = magman.compile(magman.builtin_scenario("natural_oscillation"))
    >>> state, hist = model.initial_state(), model.new_history()
    >>> run(model, state, 0, 270, hist)                    # the first second
    >>> hist.pos[0, 269, 0]                                # ball 0 at t = 269 dt [m]
    """
    hist = history if history is not None else model.new_history(keep=False)
    kernel = _run_chunk if parallel else _run_chunk_serial
    # Pairs go to the threads four at a time as they free up (dynamic), not in
    # two fixed halves: members differ in cost and the cores in speed (+11 %
    # kernel throughput on this 2-core machine, 4 of 4 alternated runs).  Fewer
    # than four chunks a thread: one pair at a time, or the last chunk leaves a
    # thread idle (10 pairs on 2 threads: 6 and 4, a sixth of the time lost).
    pairs = (model.n_members + 1) // 2
    with nb.parallel_chunksize(4 if pairs >= 16 * nb.get_num_threads() else 1):
        kernel(int(k0), int(k1), model.kind, model.arrays, state.arrays, hist.keep,
               hist.arrays)


CHUNK_MEMBER_TICKS = 50_000
"""Member-ticks of the parallel compiled loop at least between two progress reports."""


def _run_chunks(model: Model, state: State, hist: History, progress: Callable | None,
                parallel: bool, stop: Callable[[], bool] | None) -> int | None:
    # the compiled loop, chunk of ticks by chunk of ticks, reporting progress between;
    # returns the tick before which ``stop()`` ended it (None: it ran to the end)
    n_max = int(model.n_ticks.max())
    chunks = max(1, min(50, n_max // 27))
    if parallel:
        # each parallel chunk ends at a barrier where the threads wait for the slowest
        # pair: chunks of at least CHUNK_MEMBER_TICKS member-ticks (about 0.1 s of work
        # on two cores) keep that wait small (7 % of a 20-member run at 50 chunks)
        chunks = max(1, min(chunks, n_max * model.n_members // CHUNK_MEMBER_TICKS))
    edges = np.linspace(0, n_max, chunks + 1).astype(int)
    for c in range(chunks):
        if stop is not None and stop():
            return int(edges[c])
        run(model, state, int(edges[c]), int(edges[c + 1]), hist, parallel)
        if progress is not None:
            progress((c + 1) / chunks)
    return None


def _run_group(scenarios: list[Scenario], keep: bool, progress: Callable[[float], None] | None,
               parallel: bool, stop: Callable[[], bool] | None = None
               ) -> tuple[list[SimulationResult | None], list[str | None], float]:
    build0 = time.perf_counter()
    model = compile(scenarios)
    state = model.initial_state()
    hist = model.new_history(keep)
    n_hist = hist.pos.shape[1]
    w0 = time.perf_counter()
    stopped_at = _run_chunks(model, state, hist, progress, parallel, stop)
    kernel_wall = time.perf_counter() - w0
    results: list[SimulationResult | None] = []
    reasons: list[str | None] = []
    share = kernel_wall / model.n_members
    ist = state.ist
    for i, scen in enumerate(scenarios):
        dt = float(model.dt[i])
        if ist[i, IS.status] == FALLBACK:
            results.append(None)
            reasons.append(f"left the nominal path at t = {ist[i, IS.n_done] * dt:.4f} s")
            continue
        n_done = int(ist[i, IS.n_done])
        sl = slice(0, min(n_done, n_hist))
        ended = ist[i, IS.status] == ENDED
        event = EVENTS[int(ist[i, IS.event])] if ended else None
        event_time = (n_done - 1) * dt + dt if ended else None
        if not ended and stopped_at is not None and n_done < int(model.n_ticks[i]):
            event, event_time = "stopped", n_done * dt  # as simulate() stops: before it
        fdes_h, fmod_h = hist.fdes[i, sl], hist.fmod[i, sl]
        law_reference = getattr(scen.controller_class, "law_reference", None)
        ref = None if law_reference is None else law_reference(
            model.fp[i, len(FP):], np.arange(fdes_h.shape[0]) * dt, model.n_balls)
        results.append(SimulationResult(
            scenario=scen, t=np.arange(fdes_h.shape[0]) * dt, positions=hist.pos[i, sl],
            velocities=hist.vel[i, sl], estimates=hist.est[i, sl],
            measured=hist.meas[i, sl], force_desired=fdes_h, force_model=fmod_h,
            force_plant=hist.fpl[i, sl], activations=hist.u[i, sl],
            allocation_residual=np.linalg.norm(fdes_h - fmod_h, axis=2),
            collisions=int(state.impacts[i, 0]), event=event, event_time_s=event_time,
            wall_time_s=share, timed_s=n_done * dt, startup_wall_time_s=w0 - build0,
            ticks=n_done, supervisor_counts=counts_dict(state.sc[i]), reference=ref))
        reasons.append(None)
    return results, reasons, kernel_wall


def simulate_batch(scenarios: Sequence[Scenario], keep_history: bool = True,
                   progress: Callable[[float], None] | None = None,
                   parallel: bool = True) -> BatchResults:
    """Run every scenario's closed loop; the batched structure in one compiled kernel.

    Parameters
    ----------
    scenarios : sequence of Scenario
        The members (any mix; parameters and seeds may differ).
    keep_history : bool
        Keep each member's histories, as ``simulate()`` does (False: only the
        run facts -- ticks, event, collisions -- for long runs of many members;
        the results then hold no ticks).
    progress : callable, optional
        Called with the completed fraction (0..1).
    parallel : bool
        Spread the members over numba's threads (False: one thread, for worker
        processes that are already one per core; same results either way).

    Returns
    -------
    BatchResults
        ``results[i]`` equals ``simulate(scenarios[i])`` (histories, event,
        metrics); see the module docstring for what runs batched.
    """
    t0 = time.perf_counter()
    scenarios = list(scenarios)
    results: list[SimulationResult | None] = [None] * len(scenarios)
    fallback: dict[int, str] = {}
    groups: dict[tuple, list[int]] = {}
    for i, s in enumerate(scenarios):
        if not isinstance(s, Scenario):
            raise ParameterError(f"scenarios[{i}] must be a Scenario, got {type(s).__name__}")
        why = unsupported_reason(s)
        if why is None:
            groups.setdefault(batch_structure(s), []).append(i)
        else:
            fallback[i] = why
    n_total = max(1, len(scenarios))
    done = 0
    kernel_wall = 0.0
    batched: list[int] = []
    for idx in groups.values():
        n_group, base = len(idx), done

        def part(f: float, n_group: int = n_group, base: int = base) -> None:
            if progress is not None:
                progress((base + f * n_group) / n_total)
        res, reasons, kw = _run_group([scenarios[i] for i in idx], keep_history, part, parallel)
        kernel_wall += kw
        for i, r, why in zip(idx, res, reasons, strict=True):
            if r is None:
                fallback[i] = why or "fallback"
            else:
                results[i] = r
                batched.append(i)
        done += len(idx)
    for i in sorted(fallback):
        results[i] = simulate_objects(scenarios[i], keep_history=keep_history)
        done += 1 if i not in batched else 0
        if progress is not None:
            progress(min(1.0, done / n_total))
    return BatchResults(results=list(results), batched=sorted(batched), fallback=fallback,
                        wall_time_s=time.perf_counter() - t0, kernel_wall_time_s=kernel_wall)


def simulate_compiled(scenario: Scenario, progress: Callable[[float], None] | None = None,
                      keep_history: bool = True, controls: Any = None
                      ) -> SimulationResult | None:
    """``simulate(scenario)`` as the batched kernel's one member, on this thread.

    ``controls.stop`` is read between chunks of ticks (about 1/50 of the run);
    the run then ends before the chunk's first tick, with event ``"stopped"``
    as :func:`magman.simulation.simulate` ends it.  Returns None when the run
    left the nominal path (the caller then runs it tick by tick) -- the kernel
    leaves it exactly where the tick-by-tick loop would first differ.
    """
    stop = (lambda: bool(controls.stop)) if controls is not None else None
    results, _, _ = _run_group([scenario], keep_history, progress, False, stop)
    return results[0]
