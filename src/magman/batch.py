"""Batched closed loop: many independent runs of one scenario structure at once.

:func:`simulate_batch` runs B members -- scenarios that share a *structure*
(plant model, sensor, estimator, controller, number of balls and coils,
surface kind) but may differ in every parameter and seed -- in one compiled
kernel: the members advance together, chunk of control ticks by chunk of
control ticks, spread over the machine's cores (``numba.prange``), each with
its own plant, camera model, supervisor, estimator, controller and allocation.

Each member computes what :func:`magman.simulation.simulate` computes for it,
bit for bit: the kernel calls the same compiled functions for the plant
(:func:`magman.dynamics.simplified.simplified_advance_into`), the allocation
(``magman.allocation._allocate_kernel``), the activation map and the
estimator's model and covariance steps, and performs the Python parts
(camera timing, supervisor gate, predictor bookkeeping, natural-oscillation
law and PID) with the same IEEE operations in the same order.  The camera
noise is drawn with the member's own ``numpy`` generator before the run, in
the order ``simulate()`` draws it.  ``tests/test_batch.py`` checks the
equality member by member.

What runs in the kernel (the *batched structure*): the simplified plant, the
camera model (noise, delay), no injected faults, the delay-compensating
predictor, the natural-oscillation controller, the Python control-step
backend.  The kernel follows the loop's nominal path: every frame accepted by
the supervisor, every allocation solved.  A member that leaves it (an outlier
or late frame, a lost ball, a non-finite estimate, an allocation that fails)
is marked and run again whole by ``simulate()``, as is every member whose
scenario has another structure; :attr:`BatchResults.fallback` says which.
The result is therefore always each member's own ``simulate()`` result.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numba as nb
import numpy as np

from magman.allocation import _allocate_kernel
from magman.coilfield import activations_to_weights_kernel, force_kernel
from magman.control import NaturalOscillation
from magman.dynamics import EVENTS, PlantSpec, make_model
from magman.dynamics.base import substeps
from magman.dynamics.simplified import ADVANCE_WORK_SLOTS, _ball_rhs, simplified_advance_into
from magman.estimation import covariance_steps_kernel, model_steps_kernel
from magman.scenario import Scenario
from magman.simulation import SimulationResult, build_source, simulate
from magman.step import ControlStep
from magman.surface import profile_eval, surface_local

__all__ = ["BatchResults", "batch_structure", "plant_side_reason", "simulate_batch",
           "simulate_compiled", "unsupported_reason"]

# -- columns of the per-member float parameters (fp) -------------------------------------
_DT, _RHO_MAX, _STRENGTH, _DEPTH, _MASS, _INERT, _GX, _GY, _GZ, _B, _MU, _CATT, _RB, \
    _REST, _PHYS_DT, _Q, _C3, _PERIOD, _DELAY, _VMAX_G, _AMAX_G, _NOISE_G, _BOWL, _LOST, \
    _MAXAGE, _SIGMAS, _MARGIN, _E_INERT, _E_B, _E_KGRAV, _E_R, _E_FVAR, _E_RVAR, \
    _N_FORCE, _N_MSCALE, _N_VMAX, _N_RADIUS, _KP, _KI_DT, _KD, _KN, _KDEN, _KLIM, \
    _KPITCH, _KSCALE, _A_STRENGTH, _A_DEPTH, _A_LAM, _A_REXCL, _A_Q, _A_C3, _A_TINY = \
    range(52)
_NFP = 52
# -- integer parameters (ip) -------------------------------------------------------------
_NTICKS, _MAXIT, _MAXSEG, _HASNOISE, _SLOPES = range(5)
_NIP = 5
# -- integer state (ist) -----------------------------------------------------------------
_FRAMES, _CAPTURED, _NPEND, _NSEG, _HASSOL, _PIDPREV, _HASEST, _STATUS, _EVENT, _NDONE, \
    _HASZ = range(11)
_NIS = 11
# -- float state (fst) -------------------------------------------------------------------
_LASTCAP, _OLDEST, _ZT, _TLAST, _EST_T = range(5)
_NFS = 5

RUNNING, ENDED, FALLBACK = 0, 1, 2
"""Member status codes in the kernel."""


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
        return float(sum(r.duration_s * r.positions.shape[1] if r.ticks else 0.0
                         for r in self.results))


def plant_side_reason(scenario: Scenario) -> str | None:
    """Why the plant, camera or estimator of ``scenario`` are not the batched ones (None: they are).

    The part of the structure the batched loop and the batched vector env
    (:mod:`magman.envs.vector`) share; names the scenario key and its value.
    """
    if scenario.model != "simplified":
        return f"model = {scenario.model!r} (batched: 'simplified')"
    if scenario.sensor.mode != "model":
        return f"sensor.mode = {scenario.sensor.mode!r} (batched: 'model')"
    if scenario.faults.active:
        return "[faults] are active (batched: no injected faults)"
    if scenario.estimator.kind != "predictor":
        return f"estimator.kind = {scenario.estimator.kind!r} (batched: 'predictor')"
    return None


def unsupported_reason(scenario: Scenario) -> str | None:
    """Why ``scenario`` cannot run in the batched kernel (None: it can)."""
    why = plant_side_reason(scenario)
    if why is not None:
        return why
    if scenario.controller_class is not NaturalOscillation:
        return f"controller.kind = {scenario.controller_kind!r} (batched: " \
               f"'natural_oscillation')"
    if scenario.controller_backend != "python":
        return f"controller.backend = {scenario.controller_backend!r} (batched: 'python')"
    return None


def batch_structure(scenario: Scenario) -> tuple:
    """What members of one kernel call must share: balls, coils, surface kind and size."""
    from magman.surface import Bowl

    p = scenario.platform
    s = Bowl(p.surface).centre(p.ball.radius_m)
    return (scenario.initial.n_balls, p.coils.n_coils, s.kind, s.params.size)


# -- the compiled loop ---------------------------------------------------------------

@nb.njit(cache=True, inline="always")
def _snap(interval: float, dt: float) -> float:
    # magman.estimation.snap_interval (round() is round-half-even, as np.rint)
    n = np.rint(interval / dt)
    if n >= 0 and abs(interval - n * dt) <= 1e-9 * dt:
        return n * dt
    return interval


@nb.njit(cache=True, inline="always")
def _gate_m(interval: float, vmax: float, amax: float, noise_std: float, sigmas: float
            ) -> float:
    # magman.supervisor.MotionLimits.gate_m
    dt = max(interval, 0.0)
    noise = sigmas * math.sqrt(2.0) * max(noise_std, 1e-4)
    return vmax * dt + 0.5 * amax * dt * dt + noise


@nb.njit(cache=True, inline="always")
def _pieces(seg_t: np.ndarray, seg_f: np.ndarray, nseg: int, a: float, b: float, dt: float,
            out_f: np.ndarray, out_dt: np.ndarray) -> int:
    """DelayCompensatingPredictor._pieces into scratch; returns the number of pieces."""
    n = 0
    nb_ = seg_f.shape[1]
    t = a
    for s in range(nseg):
        start = seg_t[s, 0]
        length = seg_t[s, 1]
        end = start + length
        if end <= t:
            continue
        if start >= b:
            break
        if start > t:
            gap = _snap(start - t, dt)
            if gap > 0:
                for i in range(nb_):
                    out_f[n, i, 0] = 0.0
                    out_f[n, i, 1] = 0.0
                out_dt[n] = gap
                n += 1
            t = start
        stop = min(end, b)
        piece = length if (t == start and stop == end) else _snap(stop - t, dt)
        if piece > 0:
            for i in range(nb_):
                out_f[n, i, 0] = seg_f[s, i, 0]
                out_f[n, i, 1] = seg_f[s, i, 1]
            out_dt[n] = piece
            n += 1
        t = stop
    if t < b and _snap(b - t, dt) > 0:
        for i in range(nb_):
            out_f[n, i, 0] = 0.0
            out_f[n, i, 1] = 0.0
        out_dt[n] = _snap(b - t, dt)
        n += 1
    return n


@nb.njit(cache=True)
def _camera_tick(m: int, t: float, f: np.ndarray, ip: np.ndarray, s: np.ndarray,
                 x: np.ndarray, noise: np.ndarray, pend_t: np.ndarray, pend_y: np.ndarray
                 ) -> int:
    """CameraModel + ModelSource.poll of member m at t: capture if due, count what is due.

    The due frames are pend_*[m, :n] (oldest capture first); returns n, or -1
    when the member leaves the nominal path (queue full, out-of-order delivery).
    """
    B = x.shape[0]
    period = f[_PERIOD]
    ptol = 1e-9 * period
    if t >= s[_FRAMES] * period - ptol:
        q = s[_NPEND]
        if q >= pend_t.shape[1]:
            return -1
        pend_t[m, q, 0] = t
        pend_t[m, q, 1] = t + f[_DELAY]
        c = s[_CAPTURED]
        for b in range(B):
            if ip[m, _HASNOISE]:
                pend_y[m, q, b, 0] = x[b, 0] + noise[m, c, b, 0]
                pend_y[m, q, b, 1] = x[b, 1] + noise[m, c, b, 1]
            else:
                pend_y[m, q, b, 0] = x[b, 0]
                pend_y[m, q, b, 1] = x[b, 1]
        s[_NPEND] = q + 1
        s[_CAPTURED] = c + 1
        s[_FRAMES] = max(s[_FRAMES] + 1, int(math.floor(t / period + 1e-9)) + 1)
    n_due = 0
    while n_due < s[_NPEND] and pend_t[m, n_due, 1] <= t + ptol:
        n_due += 1
    for j in range(n_due, s[_NPEND]):
        if pend_t[m, j, 1] <= t + ptol:  # delivered out of capture order: not nominal
            return -1
    return n_due


@nb.njit(cache=True, inline="always")
def _drop_due(m: int, n_due: int, s: np.ndarray, pend_t: np.ndarray, pend_y: np.ndarray
              ) -> None:
    """Remove member m's n_due delivered frames from the head of its camera queue."""
    npd = s[_NPEND]
    for j in range(n_due, npd):
        pend_t[m, j - n_due, 0] = pend_t[m, j, 0]
        pend_t[m, j - n_due, 1] = pend_t[m, j, 1]
        for b in range(pend_y.shape[2]):
            pend_y[m, j - n_due, b, 0] = pend_y[m, j, b, 0]
            pend_y[m, j - n_due, b, 1] = pend_y[m, j, b, 1]
    s[_NPEND] = npd - n_due


@nb.njit(cache=True)
def _predictor_update(m: int, t: float, n_due: int, kind: int, f: np.ndarray, ip: np.ndarray,
                      s: np.ndarray, g: np.ndarray, p: np.ndarray, pend_t: np.ndarray,
                      pend_y: np.ndarray, seg_t: np.ndarray, seg_f: np.ndarray,
                      scr_f: np.ndarray, scr_dt: np.ndarray, scr_f2: np.ndarray,
                      z_pos: np.ndarray, z_vel: np.ndarray, pcov: np.ndarray,
                      e_pos: np.ndarray, e_vel: np.ndarray, applied: np.ndarray) -> bool:
    """DelayCompensatingPredictor.update of member m at t with the frames pend_*[m, :n_due].

    ``applied`` (M, B, 2) is the model force held since the previous call [N];
    the estimate is left in e_pos/e_vel.  False: not the nominal path (an
    interval that is not one control period).
    """
    B = e_pos.shape[1]
    dt = f[_DT]
    t_prev = g[_TLAST]
    elapsed = _snap(t - t_prev, dt)
    g[_TLAST] = t
    if elapsed > 0:
        if elapsed != dt:
            return False
        ns = s[_NSEG]
        seg_t[m, ns, 0] = t_prev
        seg_t[m, ns, 1] = elapsed
        for b in range(B):
            seg_f[m, ns, b, 0] = applied[m, b, 0]
            seg_f[m, ns, b, 1] = applied[m, b, 1]
        s[_NSEG] = ns + 1
    slopes = ip[m, _SLOPES] != 0
    if n_due == 0:
        if elapsed > 0:
            ns = s[_NSEG]
            scr_dt[m, 0] = dt
            model_steps_kernel(e_pos[m], e_vel[m], seg_f[m, ns - 1:ns], scr_dt[m, :1],
                               f[_E_INERT], f[_E_B], slopes, kind, p, f[_E_KGRAV])
        ns = s[_NSEG]
        if ns > ip[m, _MAXSEG]:
            drop = ns - ip[m, _MAXSEG]
            for j in range(ns - drop):
                seg_t[m, j, 0] = seg_t[m, j + drop, 0]
                seg_t[m, j, 1] = seg_t[m, j + drop, 1]
                for b in range(B):
                    seg_f[m, j, b, 0] = seg_f[m, j + drop, b, 0]
                    seg_f[m, j, b, 1] = seg_f[m, j + drop, b, 1]
            s[_NSEG] = ns - drop
    else:
        for j in range(n_due):
            c = pend_t[m, j, 0]
            if not s[_HASZ]:
                for b in range(B):
                    z_pos[m, b, 0] = pend_y[m, j, b, 0]
                    z_pos[m, b, 1] = pend_y[m, j, b, 1]
                g[_ZT] = c
                s[_HASZ] = 1
                continue
            if c < g[_ZT]:
                continue
            if c > g[_ZT]:
                n = _pieces(seg_t[m], seg_f[m], s[_NSEG], g[_ZT], c, dt, scr_f[m],
                            scr_dt[m])
                if n > 0:
                    model_steps_kernel(z_pos[m], z_vel[m], scr_f[m, :n], scr_dt[m, :n],
                                       f[_E_INERT], f[_E_B], slopes, kind, p,
                                       f[_E_KGRAV])
                    for i in range(n):
                        mx = -math.inf
                        for b in range(B):
                            v2 = scr_f[m, i, b, 0] * scr_f[m, i, b, 0] + \
                                scr_f[m, i, b, 1] * scr_f[m, i, b, 1]
                            if v2 > mx or b == 0:
                                mx = v2
                        scr_f2[m, i] = mx
                    pn = covariance_steps_kernel(pcov[m], scr_dt[m, :n], scr_f2[m, :n],
                                                 f[_E_INERT], f[_E_FVAR], f[_E_RVAR])
                    pcov[m, :, :] = pn
            g[_ZT] = c
            den = pcov[m, 0, 0] + f[_E_R]
            kg0 = pcov[m, 0, 0] / den
            kg1 = pcov[m, 1, 0] / den
            for b in range(B):
                ix = pend_y[m, j, b, 0] - z_pos[m, b, 0]
                iy = pend_y[m, j, b, 1] - z_pos[m, b, 1]
                z_pos[m, b, 0] = z_pos[m, b, 0] + kg0 * ix
                z_pos[m, b, 1] = z_pos[m, b, 1] + kg0 * iy
                z_vel[m, b, 0] = z_vel[m, b, 0] + kg1 * ix
                z_vel[m, b, 1] = z_vel[m, b, 1] + kg1 * iy
            p00, p01 = pcov[m, 0, 0], pcov[m, 0, 1]
            pcov[m, 0, 0] = p00 - kg0 * p00
            pcov[m, 0, 1] = p01 - kg0 * p01
            pcov[m, 1, 0] = pcov[m, 1, 0] - kg1 * p00
            pcov[m, 1, 1] = pcov[m, 1, 1] - kg1 * p01
        c = g[_ZT]
        for b in range(B):
            e_pos[m, b, 0] = z_pos[m, b, 0]
            e_pos[m, b, 1] = z_pos[m, b, 1]
            e_vel[m, b, 0] = z_vel[m, b, 0]
            e_vel[m, b, 1] = z_vel[m, b, 1]
        if t > c:
            n = _pieces(seg_t[m], seg_f[m], s[_NSEG], c, t, dt, scr_f[m], scr_dt[m])
            model_steps_kernel(e_pos[m], e_vel[m], scr_f[m, :n], scr_dt[m, :n],
                               f[_E_INERT], f[_E_B], slopes, kind, p, f[_E_KGRAV])
        # forget the forces before the newest capture
        ns = s[_NSEG]
        kept = 0
        for j in range(ns):
            if seg_t[m, j, 0] + seg_t[m, j, 1] > c:
                if kept != j:
                    seg_t[m, kept, 0] = seg_t[m, j, 0]
                    seg_t[m, kept, 1] = seg_t[m, j, 1]
                    for b in range(B):
                        seg_f[m, kept, b, 0] = seg_f[m, j, b, 0]
                        seg_f[m, kept, b, 1] = seg_f[m, j, b, 1]
                kept += 1
        s[_NSEG] = kept
    return True


@nb.njit(cache=True)
def _tick(m: int, k: int, kind: int, fp: np.ndarray, ip: np.ndarray,
            sp: np.ndarray, coils: np.ndarray, axes: np.ndarray, noise: np.ndarray,
            xs: np.ndarray, impacts: np.ndarray, pwork: np.ndarray, wpl: np.ndarray,
            ist: np.ndarray, fst: np.ndarray, pend_t: np.ndarray, pend_y: np.ndarray,
            held: np.ndarray, last_pos: np.ndarray, last_seen: np.ndarray,
            e_pos: np.ndarray, e_vel: np.ndarray, z_pos: np.ndarray, z_vel: np.ndarray,
            pcov: np.ndarray, seg_t: np.ndarray, seg_f: np.ndarray, scr_f: np.ndarray,
            scr_dt: np.ndarray, scr_f2: np.ndarray, applied: np.ndarray,
            est_prev: np.ndarray, est: np.ndarray, direction: np.ndarray,
            pid: np.ndarray, fdes: np.ndarray, apos: np.ndarray, wsG: np.ndarray,
            wsF: np.ndarray, wsub: np.ndarray, wsstat: np.ndarray, wsw: np.ndarray,
            wsM: np.ndarray, wsr: np.ndarray, wsy: np.ndarray, wsws: np.ndarray,
            wsgn: np.ndarray, wse: np.ndarray, wsout: np.ndarray, keep: bool,
            h_pos: np.ndarray, h_vel: np.ndarray, h_est: np.ndarray, h_meas: np.ndarray,
            h_fdes: np.ndarray, h_fmod: np.ndarray, h_fpl: np.ndarray, h_u: np.ndarray
            ) -> bool:
    """Control tick k of member m up to the plant (the loop of ``simulate()``, nominal path).

    True: the coil weights for the plant are in ``wpl[m]``; False: the member is
    not running (ended, fallen back, or past its ticks).
    """
    f = fp[m]
    s = ist[m]
    g = fst[m]
    p = sp[m]
    x = xs[m]
    B = x.shape[0]
    K = coils.shape[2]
    dt = f[_DT]
    cxy_pl = coils[m, 0]
    cxy_c = coils[m, 1]
    n_ticks = ip[m, _NTICKS]
    if k >= n_ticks or s[_STATUS] != RUNNING:
        return False
    t = k * dt
    # -- the source: camera frame (zero-order hold + noise), delivery -------------
    n_due = _camera_tick(m, t, f, ip, s, x, noise, pend_t, pend_y)
    if n_due < 0:
        s[_STATUS] = FALLBACK
        return False
    # -- supervisor gate ---------------------------------------------------------
    for j in range(n_due):
        c = pend_t[m, j, 0]
        if not math.isfinite(c) or c > t + 1e-9 or c <= g[_LASTCAP] \
                or t - c > f[_MAXAGE]:
            s[_STATUS] = FALLBACK
            return False
        g[_LASTCAP] = c
        for b in range(B):
            yx = pend_y[m, j, b, 0]
            yy = pend_y[m, j, b, 1]
            if not (math.isfinite(yx) and math.isfinite(yy)) or \
                    math.hypot(yx, yy) > f[_BOWL]:
                s[_STATUS] = FALLBACK
                return False
            near_last = math.hypot(yx - last_pos[m, b, 0], yy - last_pos[m, b, 1]) <= \
                _gate_m(c - last_seen[m, b], f[_VMAX_G], f[_AMAX_G], f[_NOISE_G],
                        f[_SIGMAS])
            near_est = True
            if s[_HASEST] and math.isfinite(est_prev[m, b, 0]) and \
                    math.isfinite(est_prev[m, b, 1]):
                near_est = math.hypot(yx - est_prev[m, b, 0], yy - est_prev[m, b, 1]) <= \
                    _gate_m(abs(c - g[_EST_T]), f[_VMAX_G], f[_AMAX_G], f[_NOISE_G],
                            f[_SIGMAS]) + f[_MARGIN]
            if not (near_last and near_est):
                s[_STATUS] = FALLBACK
                return False
            last_pos[m, b, 0] = yx
            last_pos[m, b, 1] = yy
            last_seen[m, b] = c
    if n_due > 0:
        oldest = math.inf
        for b in range(B):
            oldest = min(oldest, last_seen[m, b])
        g[_OLDEST] = oldest
        for b in range(B):
            held[m, b, 0] = pend_y[m, n_due - 1, b, 0]
            held[m, b, 1] = pend_y[m, n_due - 1, b, 1]
    if t - g[_OLDEST] > f[_LOST]:
        s[_STATUS] = FALLBACK
        return False
    # -- estimator (DelayCompensatingPredictor.update) -----------------------------
    if not _predictor_update(m, t, n_due, kind, f, ip, s, g, p, pend_t, pend_y, seg_t,
                             seg_f, scr_f, scr_dt, scr_f2, z_pos, z_vel, pcov, e_pos,
                             e_vel, applied):
        s[_STATUS] = FALLBACK
        return False
    for b in range(B):
        est[m, b, 0] = e_pos[m, b, 0]
        est[m, b, 1] = e_pos[m, b, 1]
        est[m, b, 2] = e_vel[m, b, 0]
        est[m, b, 3] = e_vel[m, b, 1]
        for j in range(4):
            if not math.isfinite(est[m, b, j]):
                s[_STATUS] = FALLBACK
                return False
    # -- controller (NaturalOscillation.compute, PID._update_finite) -------------
    for b in range(B):
        ex, ey, evx, evy = est[m, b, 0], est[m, b, 1], est[m, b, 2], est[m, b, 3]
        ax, ay, px, py = axes[m, b, 0], axes[m, b, 1], axes[m, b, 2], axes[m, b, 3]
        rho = math.hypot(ex, ey)
        speed = math.hypot(evx, evy)
        along = ex * ax + ey * ay
        v_along = evx * ax + evy * ay
        if abs(v_along) > 5e-3:
            d = 1.0 if v_along > 0 else -1.0
        elif direction[m, b] != 0:
            d = direction[m, b]
        else:
            d = -1.0 if along > 0 else 1.0
        direction[m, b] = d
        push = d * f[_N_FORCE] * f[_N_MSCALE] \
            if speed < f[_N_VMAX] and rho < f[_N_RADIUS] else 0.0
        across = ex * px + ey * py
        e = -across / f[_KPITCH]
        if not math.isfinite(e):
            s[_STATUS] = FALLBACK
            return False
        pk = e if not s[_PIDPREV] else pid[m, 2, b]
        dd = (pid[m, 1, b] + f[_KN] * (e - pk)) / f[_KDEN]
        raw = f[_KP] * e + pid[m, 0, b] + f[_KD] * dd
        o = min(max(raw, -f[_KLIM]), f[_KLIM])
        frozen = raw != o and e * raw > 0
        pid[m, 0, b] = pid[m, 0, b] + f[_KI_DT] * (0.0 if frozen else e)
        pid[m, 1, b] = dd
        pid[m, 2, b] = e
        fq = f[_KSCALE] * o
        fdes[m, b, 0] = push * ax + fq * px
        fdes[m, b, 1] = push * ay + fq * py
    s[_PIDPREV] = 1
    # -- allocation at the estimate ------------------------------------------------
    for b in range(B):
        apos[m, b, 0] = est[m, b, 0]
        apos[m, b, 1] = est[m, b, 1]
        apos[m, b, 2] = profile_eval(kind, p, math.hypot(est[m, b, 0], est[m, b, 1]))[0]
    cost, iters, flag = _allocate_kernel(
        apos[m], fdes[m], cxy_c, f[_A_STRENGTH], f[_A_DEPTH], f[_A_LAM], f[_A_REXCL],
        ip[m, _MAXIT], s[_HASSOL] != 0, f[_A_Q], f[_A_C3], f[_A_TINY], wsG[m], wsF[m],
        wsub[m], wsstat[m], wsw[m], wsM[m], wsr[m], wsy[m], wsws[m], wsgn[m], wse[m],
        wsout[m])
    if flag >= 2:
        s[_STATUS] = FALLBACK
        return False
    s[_HASSOL] = 1
    out = wsout[m]
    for i in range(K):
        out[i] = min(max(out[i], 0.0), 1.0)
    for b in range(B):
        applied[m, b, 0] = out[2 * K + 2 * b]
        applied[m, b, 1] = out[2 * K + 2 * b + 1]
        for j in range(4):
            est_prev[m, b, j] = est[m, b, j]
    g[_EST_T] = t
    s[_HASEST] = 1
    # -- the coils and the plant -------------------------------------------------
    activations_to_weights_kernel(out[:K], f[_Q], f[_C3], wpl[m])
    if keep:
        for b in range(B):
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
                                         f[_STRENGTH], f[_DEPTH])
            h_fpl[m, k, b, 0] = fx
            h_fpl[m, k, b, 1] = fy
            h_fpl[m, k, b, 2] = fz
        for i in range(K):
            h_u[m, k, i] = out[i]
    _drop_due(m, n_due, s, pend_t, pend_y)
    s[_NDONE] = k + 1
    return True


@nb.njit(cache=True)
def _advance_one(m: int, kind: int, fp: np.ndarray, sp: np.ndarray, coils: np.ndarray,
                 xs: np.ndarray, impacts: np.ndarray, pwork: np.ndarray, wpl: np.ndarray,
                 ist: np.ndarray) -> None:
    """The plant of member m over one control period (simplified_advance_into)."""
    f = fp[m]
    gvec = np.empty(3)
    gvec[0], gvec[1], gvec[2] = f[_GX], f[_GY], f[_GZ]
    code = simplified_advance_into(xs[m], wpl[m], f[_DT], f[_PHYS_DT], kind, sp[m],
                                   f[_RHO_MAX], coils[m, 0], f[_STRENGTH], f[_DEPTH], f[_MASS],
                                   f[_INERT], gvec, f[_B], f[_MU], f[_CATT], f[_RB], f[_REST],
                                   impacts[m], pwork[m])
    if code != 0:
        ist[m, _STATUS] = ENDED
        ist[m, _EVENT] = code


@nb.njit(cache=True)
def _advance_pair(ma: int, mb: int, kind: int, fp: np.ndarray, sp: np.ndarray,
                  coils: np.ndarray, xs: np.ndarray, wpl: np.ndarray, pwork: np.ndarray,
                  ist: np.ndarray, n: int) -> None:
    """The plants of two one-ball members without rolling resistance, stage by stage.

    The same operations per member as :func:`simplified_advance_into` (one ball:
    no pair forces, no contacts; mu_r = 0: no stop location), interleaved so
    that the processor overlaps the two members' dependency chains (about a
    quarter faster than one after the other).
    """
    fa, fb = fp[ma], fp[mb]
    pa, pb = sp[ma], sp[mb]
    ca, cb = coils[ma, 0], coils[mb, 0]
    wa, wb = wpl[ma], wpl[mb]
    xa, xb = xs[ma, 0], xs[mb, 0]
    wka, wkb = pwork[ma], pwork[mb]
    ga = np.empty(3)
    gb = np.empty(3)
    ga[0], ga[1], ga[2] = fa[_GX], fa[_GY], fa[_GZ]
    gb[0], gb[1], gb[2] = fb[_GX], fb[_GY], fb[_GZ]
    x0a, k1a, k2a, k3a, k4a, sta, xna = wka[0, 0], wka[1, 0], wka[2, 0], wka[3, 0], \
        wka[4, 0], wka[5, 0], wka[8, 0]
    x0b, k1b, k2b, k3b, k4b, stb, xnb = wkb[0, 0], wkb[1, 0], wkb[2, 0], wkb[3, 0], \
        wkb[4, 0], wkb[5, 0], wkb[8, 0]
    ea, eb = wka[9, 0], wkb[9, 0]  # the other balls' force: none
    for j in range(4):
        ea[j] = 0.0
        eb[j] = 0.0
        x0a[j] = xa[j]
        x0b[j] = xb[j]
    step_a = fa[_DT] / n
    step_b = fb[_DT] / n
    half_a, half_b = 0.5 * step_a, 0.5 * step_b
    sixth_a, sixth_b = step_a / 6.0, step_b / 6.0
    run_a, run_b = True, True
    for _ in range(n):
        if run_a:
            _ball_rhs(xa, wa, kind, pa, ca, fa[_STRENGTH], fa[_DEPTH], fa[_MASS], fa[_INERT],
                      ga, fa[_B], fa[_MU], ea, k1a)
        if run_b:
            _ball_rhs(xb, wb, kind, pb, cb, fb[_STRENGTH], fb[_DEPTH], fb[_MASS], fb[_INERT],
                      gb, fb[_B], fb[_MU], eb, k1b)
        for j in range(4):
            sta[j] = xa[j] + half_a * k1a[j]
            stb[j] = xb[j] + half_b * k1b[j]
        if run_a:
            _ball_rhs(sta, wa, kind, pa, ca, fa[_STRENGTH], fa[_DEPTH], fa[_MASS], fa[_INERT],
                      ga, fa[_B], fa[_MU], ea, k2a)
        if run_b:
            _ball_rhs(stb, wb, kind, pb, cb, fb[_STRENGTH], fb[_DEPTH], fb[_MASS], fb[_INERT],
                      gb, fb[_B], fb[_MU], eb, k2b)
        for j in range(4):
            sta[j] = xa[j] + half_a * k2a[j]
            stb[j] = xb[j] + half_b * k2b[j]
        if run_a:
            _ball_rhs(sta, wa, kind, pa, ca, fa[_STRENGTH], fa[_DEPTH], fa[_MASS], fa[_INERT],
                      ga, fa[_B], fa[_MU], ea, k3a)
        if run_b:
            _ball_rhs(stb, wb, kind, pb, cb, fb[_STRENGTH], fb[_DEPTH], fb[_MASS], fb[_INERT],
                      gb, fb[_B], fb[_MU], eb, k3b)
        for j in range(4):
            sta[j] = xa[j] + step_a * k3a[j]
            stb[j] = xb[j] + step_b * k3b[j]
        if run_a:
            _ball_rhs(sta, wa, kind, pa, ca, fa[_STRENGTH], fa[_DEPTH], fa[_MASS], fa[_INERT],
                      ga, fa[_B], fa[_MU], ea, k4a)
        if run_b:
            _ball_rhs(stb, wb, kind, pb, cb, fb[_STRENGTH], fb[_DEPTH], fb[_MASS], fb[_INERT],
                      gb, fb[_B], fb[_MU], eb, k4b)
        for j in range(4):
            xna[j] = xa[j] + sixth_a * (k1a[j] + 2.0 * k2a[j] + 2.0 * k3a[j] + k4a[j])
            xnb[j] = xb[j] + sixth_b * (k1b[j] + 2.0 * k2b[j] + 2.0 * k3b[j] + k4b[j])
        if run_a:
            run_a = _finish_substep(ma, xa, x0a, xna, fa[_RHO_MAX], ist)
        if run_b:
            run_b = _finish_substep(mb, xb, x0b, xnb, fb[_RHO_MAX], ist)
        if not (run_a or run_b):
            return


@nb.njit(cache=True, inline="always")
def _finish_substep(m: int, x: np.ndarray, x0: np.ndarray, xn: np.ndarray, rho_max: float,
                    ist: np.ndarray) -> bool:
    # the end of one substep of simplified_advance_into for one ball (mu_r = 0)
    for j in range(4):
        if not math.isfinite(xn[j]):
            for i in range(4):
                x[i] = x0[i]
            ist[m, _STATUS] = ENDED
            ist[m, _EVENT] = 2
            return False
    if xn[0] * xn[0] + xn[1] * xn[1] >= rho_max * rho_max:
        ist[m, _STATUS] = ENDED
        ist[m, _EVENT] = 1
        return False
    for j in range(4):
        x[j] = xn[j]
        x0[j] = xn[j]
    return True


@nb.njit(cache=True)
def _members(ma: int, mb: int, k0: int, k1: int, kind, fp, ip, sp, coils, axes, noise, xs,
            impacts, pwork, wpl, ist, fst, pend_t, pend_y, held, last_pos, last_seen, e_pos,
            e_vel, z_pos, z_vel, pcov, seg_t, seg_f, scr_f, scr_dt, scr_f2, applied, est_prev,
            est, direction, pid, fdes, apos, wsG, wsF, wsub, wsstat, wsw, wsM, wsr, wsy, wsws,
            wsgn, wse, wsout, keep, h_pos, h_vel, h_est, h_meas, h_fdes, h_fmod, h_fpl,
             h_u) -> None:
    """Ticks k0..k1-1 of members ma and mb (mb < 0: none), their plants interleaved."""
    pairable = mb >= 0 and xs.shape[1] == 1 and fp[ma, _MU] == 0.0 and fp[mb, _MU] == 0.0
    n = substeps(fp[ma, _DT], fp[ma, _PHYS_DT])
    if pairable and substeps(fp[mb, _DT], fp[mb, _PHYS_DT]) != n:
        pairable = False
    for k in range(k0, k1):
        ra = _tick(ma, k, kind, fp, ip, sp, coils, axes, noise, xs, impacts, pwork, wpl, ist,
                   fst, pend_t, pend_y, held, last_pos, last_seen, e_pos, e_vel, z_pos, z_vel,
                   pcov, seg_t, seg_f, scr_f, scr_dt, scr_f2, applied, est_prev, est,
                   direction, pid, fdes, apos, wsG, wsF, wsub, wsstat, wsw, wsM, wsr, wsy,
                   wsws, wsgn, wse, wsout, keep, h_pos, h_vel, h_est, h_meas, h_fdes, h_fmod,
                   h_fpl, h_u)
        rb = mb >= 0 and _tick(mb, k, kind, fp, ip, sp, coils, axes, noise, xs, impacts, pwork,
                   wpl, ist, fst, pend_t, pend_y, held, last_pos, last_seen, e_pos, e_vel,
                   z_pos, z_vel, pcov, seg_t, seg_f, scr_f, scr_dt, scr_f2, applied, est_prev,
                   est, direction, pid, fdes, apos, wsG, wsF, wsub, wsstat, wsw, wsM, wsr, wsy,
                   wsws, wsgn, wse, wsout, keep, h_pos, h_vel, h_est, h_meas, h_fdes, h_fmod,
                   h_fpl, h_u)
        if ra and rb and pairable:
            _advance_pair(ma, mb, kind, fp, sp, coils, xs, wpl, pwork, ist, n)
            continue
        if ra:
            _advance_one(ma, kind, fp, sp, coils, xs, impacts, pwork, wpl, ist)
        if rb:
            _advance_one(mb, kind, fp, sp, coils, xs, impacts, pwork, wpl, ist)
        if not (ra or rb):  # both ended, fell back or ran out of ticks: for good
            return


@nb.njit(parallel=True, cache=True)
def _run_chunk(k0: int, k1: int, kind: int, fp, ip, sp, coils, axes, noise, xs, impacts,
               pwork, wpl, ist, fst, pend_t, pend_y, held, last_pos, last_seen, e_pos, e_vel,
               z_pos, z_vel, pcov, seg_t, seg_f, scr_f, scr_dt, scr_f2, applied, est_prev,
               est, direction, pid, fdes, apos, wsG, wsF, wsub, wsstat, wsw, wsM, wsr, wsy,
               wsws, wsgn, wse, wsout, keep, h_pos, h_vel, h_est, h_meas, h_fdes, h_fmod,
               h_fpl, h_u) -> None:  # pragma: no cover - compiled
    # pairs of members on the cores; each runs its ticks k0..k1-1 (all members
    # cross every chunk boundary together)
    for i in nb.prange((fp.shape[0] + 1) // 2):
        ma, mb = 2 * i, 2 * i + 1 if 2 * i + 1 < fp.shape[0] else -1
        _members(ma, mb, k0, k1, kind, fp, ip, sp, coils, axes, noise, xs, impacts, pwork, wpl,
                 ist, fst, pend_t, pend_y, held, last_pos, last_seen, e_pos, e_vel, z_pos,
                 z_vel, pcov, seg_t, seg_f, scr_f, scr_dt, scr_f2, applied, est_prev, est,
                 direction, pid, fdes, apos, wsG, wsF, wsub, wsstat, wsw, wsM, wsr, wsy, wsws,
                 wsgn, wse, wsout, keep, h_pos, h_vel, h_est, h_meas, h_fdes, h_fmod, h_fpl,
                 h_u)


@nb.njit(cache=True)
def _run_chunk_serial(k0: int, k1: int, kind: int, fp, ip, sp, coils, axes, noise, xs, impacts,
               pwork, wpl, ist, fst, pend_t, pend_y, held, last_pos, last_seen, e_pos, e_vel,
               z_pos, z_vel, pcov, seg_t, seg_f, scr_f, scr_dt, scr_f2, applied, est_prev,
               est, direction, pid, fdes, apos, wsG, wsF, wsub, wsstat, wsw, wsM, wsr, wsy,
               wsws, wsgn, wse, wsout, keep, h_pos, h_vel, h_est, h_meas, h_fdes, h_fmod,
               h_fpl, h_u) -> None:  # pragma: no cover - compiled
    for i in range((fp.shape[0] + 1) // 2):
        ma, mb = 2 * i, 2 * i + 1 if 2 * i + 1 < fp.shape[0] else -1
        _members(ma, mb, k0, k1, kind, fp, ip, sp, coils, axes, noise, xs, impacts, pwork, wpl,
                 ist, fst, pend_t, pend_y, held, last_pos, last_seen, e_pos, e_vel, z_pos,
                 z_vel, pcov, seg_t, seg_f, scr_f, scr_dt, scr_f2, applied, est_prev, est,
                 direction, pid, fdes, apos, wsG, wsF, wsub, wsstat, wsw, wsM, wsr, wsy, wsws,
                 wsgn, wse, wsout, keep, h_pos, h_vel, h_est, h_meas, h_fdes, h_fmod, h_fpl,
                 h_u)


# -- building the members' arrays ---------------------------------------------------------

def _member_params(scenario: Scenario) -> dict[str, Any]:
    """One member's parameters, read from the very objects ``simulate()`` builds."""
    p = scenario.platform
    spec = PlantSpec.from_platform(p)
    plant = make_model(scenario.model, spec)
    kind, sparams, cxy, st, dep, mass, inert, gv, b, mu, ca = plant._args()
    step = ControlStep(scenario)
    est = step.estimator
    e_inert, e_b, slopes, e_kind, e_params, k_grav = est.model._kernel_consts
    ctrl = step.controller
    pid = ctrl.perp_reg.pid
    gains = pid.gains
    al = step.allocator
    sup = step.supervisor
    lim = sup.limits
    rng = np.random.default_rng(scenario.seed)
    source = build_source(scenario, rng, lambda: (None, None, None))
    cam = source.camera
    dt = 1.0 / p.rates.control_rate_hz
    n_ticks = int(round(scenario.duration_s / dt))
    n_frames = int(n_ticks * dt / cam.period_s) + 3
    pos0, vel0, spin0 = scenario.initial.arrays()
    n_balls = pos0.shape[0]
    std = cam.sensor.noise_std_m
    noise = rng.normal(0.0, std, size=(n_frames, n_balls, 2)) if std > 0 else \
        np.zeros((n_frames, n_balls, 2))
    fp = np.zeros(_NFP)
    vals = {
        _DT: dt, _RHO_MAX: spec.surface.rho_max, _STRENGTH: st, _DEPTH: dep, _MASS: mass,
        _INERT: inert, _GX: gv[0], _GY: gv[1], _GZ: gv[2], _B: b, _MU: mu, _CATT: ca,
        _RB: spec.ball.radius_m, _REST: spec.plant.restitution, _PHYS_DT: spec.physics_dt_s,
        _Q: p.coils.f_quad * p.coils.i_max_a**2, _C3: p.coils.f_cubic * p.coils.i_max_a**3,
        _PERIOD: cam.period_s, _DELAY: cam.delay_s, _VMAX_G: lim.speed_max_m_s,
        _AMAX_G: lim.accel_max_m_s2, _NOISE_G: lim.noise_std_m, _BOWL: lim.bowl_radius_m,
        _LOST: sup.config.lost_timeout_s, _MAXAGE: sup.config.max_frame_age_s,
        _SIGMAS: sup.config.gate_sigmas, _MARGIN: sup.config.divergence_margin_m,
        _E_INERT: e_inert, _E_B: e_b, _E_KGRAV: k_grav, _E_R: est.r, _E_FVAR: est.force_var,
        _E_RVAR: est.rel_var, _N_FORCE: ctrl.config.force_n, _N_MSCALE: ctrl.ctx.mass_scale,
        _N_VMAX: ctrl.config.v_max_m_s, _N_RADIUS: ctrl.radius, _KP: gains.kp,
        _KI_DT: gains.ki * pid.dt, _KD: gains.kd, _KN: gains.n, _KDEN: 1.0 + gains.n * pid.dt,
        _KLIM: gains.force_limit_n, _KPITCH: pid.pitch, _KSCALE: pid.scale,
        _A_STRENGTH: al.model.strength, _A_DEPTH: al.model.depth_m,
        _A_LAM: al.params.regularization, _A_REXCL: al.params.exclusion_radius_m,
        _A_Q: al._q, _A_C3: al._c3, _A_TINY: al._tiny}
    for i, v in vals.items():
        fp[i] = v
    ip = np.zeros(_NIP, dtype=np.int64)
    ip[_NTICKS], ip[_MAXIT], ip[_MAXSEG] = n_ticks, al.params.max_iterations, \
        est.max_segments
    ip[_HASNOISE], ip[_SLOPES] = int(std > 0), int(bool(slopes))
    if slopes and (e_kind != kind or not np.array_equal(e_params, sparams)):
        raise AssertionError("estimator surface differs from the plant's centre surface")
    axes = np.concatenate([ctrl.axis, ctrl.perp], axis=1)
    x0 = plant.initial_state(pos0, vel0, spin=spin0)
    return dict(fp=fp, ip=ip, sp=np.asarray(sparams, float), kind=int(kind),
                coils=np.stack([np.asarray(cxy, float), np.asarray(al._coil_xy, float)]),
                axes=axes, noise=noise, x0=x0, pos0=np.asarray(pos0, float), n_ticks=n_ticks,
                dt=dt, p_r=est.r, p_v=0.5**2, spec=spec, n_frames=n_frames,
                delay_periods=int(math.ceil(cam.delay_s / cam.period_s)))


def _run_chunks(run, edges, progress, kind, fp, ip, sp, coils, axes, noise, xs, a, h, ist,
                fst, keep, stop) -> int | None:
    # the compiled loop, chunk of ticks by chunk of ticks, reporting progress between;
    # returns the tick before which ``stop()`` ended it (None: it ran to the end)
    chunks = len(edges) - 1
    for c in range(chunks):
        if stop is not None and stop():
            return int(edges[c])
        run(int(edges[c]), int(edges[c + 1]), kind, fp, ip, sp, coils, axes, noise,
                   xs, a["impacts"], a["pwork"], a["wpl"], ist, fst, a["pend_t"], a["pend_y"],
                   a["held"], a["last_pos"], a["last_seen"], a["e_pos"], a["e_vel"],
                   a["z_pos"], a["z_vel"], a["pcov"], a["seg_t"], a["seg_f"], a["scr_f"],
                   a["scr_dt"], a["scr_f2"], a["applied"], a["est_prev"], a["est"],
                   a["direction"], a["pid"], a["fdes"], a["apos"], a["wsG"], a["wsF"],
                   a["wsub"], a["wsstat"], a["wsw"], a["wsM"], a["wsr"], a["wsy"], a["wsws"],
                   a["wsgn"], a["wse"], a["wsout"], keep, h["h_pos"], h["h_vel"], h["h_est"],
                   h["h_meas"], h["h_fdes"], h["h_fmod"], h["h_fpl"], h["h_u"])
        if progress is not None:
            progress((c + 1) / chunks)
    return None


def _run_group(scenarios: list[Scenario], keep: bool, progress: Callable[[float], None] | None,
               parallel: bool, stop: Callable[[], bool] | None = None
               ) -> tuple[list[SimulationResult | None], list[str | None], float]:
    build0 = time.perf_counter()
    params = [_member_params(s) for s in scenarios]
    M = len(params)
    B, K = params[0]["x0"].shape[0], params[0]["coils"].shape[1]
    kind = params[0]["kind"]
    fp = np.stack([q["fp"] for q in params])
    ip = np.stack([q["ip"] for q in params])
    sp = np.stack([q["sp"] for q in params])
    coils = np.ascontiguousarray(np.stack([q["coils"] for q in params]))
    axes = np.ascontiguousarray(np.stack([q["axes"] for q in params]))
    n_frames = max(q["n_frames"] for q in params)
    noise = np.zeros((M, n_frames, B, 2))
    for i, q in enumerate(params):
        noise[i, :q["n_frames"]] = q["noise"]
    xs = np.ascontiguousarray(np.stack([q["x0"] for q in params]))
    n_max = int(ip[:, _NTICKS].max())
    n_seg = int(ip[:, _MAXSEG].max()) + 2
    n_pend = max(q["delay_periods"] for q in params) + 3
    m2 = 2 * B
    ist = np.zeros((M, _NIS), dtype=np.int64)
    fst = np.zeros((M, _NFS))
    fst[:, _LASTCAP] = -np.inf
    pos0 = np.stack([q["pos0"] for q in params])
    pcov = np.zeros((M, 2, 2))
    pcov[:, 0, 0] = [q["p_r"] for q in params]
    pcov[:, 1, 1] = [q["p_v"] for q in params]
    n_hist = n_max if keep else 0
    kh = n_hist
    arrays = dict(
        impacts=np.zeros((M, 1), dtype=np.int64),
        pwork=np.zeros((M, ADVANCE_WORK_SLOTS, B, 4)), wpl=np.zeros((M, K)),
        pend_t=np.zeros((M, n_pend, 2)), pend_y=np.zeros((M, n_pend, B, 2)),
        held=np.full((M, B, 2), np.nan), last_pos=pos0.copy(), last_seen=np.zeros((M, B)),
        e_pos=pos0.copy(), e_vel=np.zeros((M, B, 2)), z_pos=pos0.copy(),
        z_vel=np.zeros((M, B, 2)), pcov=pcov, seg_t=np.zeros((M, n_seg, 2)),
        seg_f=np.zeros((M, n_seg, B, 2)), scr_f=np.zeros((M, n_seg + 2, B, 2)),
        scr_dt=np.zeros((M, n_seg + 2)), scr_f2=np.zeros((M, n_seg + 2)),
        applied=np.zeros((M, B, 2)), est_prev=np.zeros((M, B, 4)), est=np.zeros((M, B, 4)),
        direction=np.zeros((M, B)), pid=np.zeros((M, 3, B)), fdes=np.zeros((M, B, 2)),
        apos=np.zeros((M, B, 3)), wsG=np.zeros((M, m2, K)), wsF=np.zeros((M, m2)),
        wsub=np.ones((M, K)), wsstat=np.zeros((M, K), dtype=np.int64), wsw=np.zeros((M, K)),
        wsM=np.zeros((M, m2, m2)), wsr=np.zeros((M, m2)), wsy=np.zeros((M, m2)),
        wsws=np.zeros((M, K)), wsgn=np.zeros((M, K)), wse=np.zeros((M, m2)),
        wsout=np.zeros((M, 2 * K + 3 * B)))
    # Every kept entry is written by the kernel: no fill (np.empty), so that
    # the pages are first touched where the kernel writes them, in parallel.
    hist = {name: np.empty((M, kh) + tail) for name, tail in (
        ("h_pos", (B, 3)), ("h_vel", (B, 3)), ("h_est", (B, 4)), ("h_meas", (B, 2)),
        ("h_fdes", (B, 2)), ("h_fmod", (B, 2)), ("h_fpl", (B, 3)), ("h_u", (K,)))}
    a, h = arrays, hist
    chunks = max(1, min(50, n_max // 27))
    edges = np.linspace(0, n_max, chunks + 1).astype(int)
    w0 = time.perf_counter()
    run = _run_chunk if parallel else _run_chunk_serial
    # Pairs go to the threads four at a time as they free up (dynamic), not in
    # two fixed halves: members differ in cost and the cores in speed (+11 %
    # kernel throughput on this 2-core machine, 4 of 4 alternated runs).
    with nb.parallel_chunksize(4):
        stopped_at = _run_chunks(run, edges, progress, kind, fp, ip, sp, coils, axes, noise,
                                 xs, a, h, ist, fst, keep, stop)
    kernel_wall = time.perf_counter() - w0
    results: list[SimulationResult | None] = []
    reasons: list[str | None] = []
    share = kernel_wall / M
    for i, (scen, q) in enumerate(zip(scenarios, params, strict=True)):
        if ist[i, _STATUS] == FALLBACK:
            results.append(None)
            reasons.append(f"left the nominal path at t = {ist[i, _NDONE] * q['dt']:.4f} s")
            continue
        n_done = int(ist[i, _NDONE])
        sl = slice(0, min(n_done, n_hist))
        ended = ist[i, _STATUS] == ENDED
        event = EVENTS[int(ist[i, _EVENT])] if ended else None
        event_time = (n_done - 1) * q["dt"] + q["dt"] if ended else None
        if not ended and stopped_at is not None and n_done < q["n_ticks"]:
            event, event_time = "stopped", n_done * q["dt"]  # as simulate() stops: before it
        dt = q["dt"]
        fdes_h, fmod_h = h["h_fdes"][i, sl], h["h_fmod"][i, sl]
        results.append(SimulationResult(
            scenario=scen, t=np.arange(fdes_h.shape[0]) * dt, positions=h["h_pos"][i, sl],
            velocities=h["h_vel"][i, sl], estimates=h["h_est"][i, sl],
            measured=h["h_meas"][i, sl], force_desired=fdes_h, force_model=fmod_h,
            force_plant=h["h_fpl"][i, sl], activations=h["h_u"][i, sl],
            allocation_residual=np.linalg.norm(fdes_h - fmod_h, axis=2),
            collisions=int(a["impacts"][i, 0]), event=event, event_time_s=event_time,
            wall_time_s=share, timed_s=n_done * dt, startup_wall_time_s=w0 - build0,
            ticks=n_done, supervisor_counts={}))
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
            from magman.params import ParameterError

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
        results[i] = simulate(scenarios[i], keep_history=keep_history, engine="objects")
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
