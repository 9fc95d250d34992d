"""The safety layer between the measurements, the control step and the coils.

Kept out of the controllers so that every controller gets it, and the only
place that decides "safe state".  Each tick :class:`Supervisor`:

1. **gates the measurements** (:meth:`Supervisor.gate`): a frame whose capture
   time is not newer than the last accepted one is *stale* (duplicated,
   out-of-order, or a stalled source repeating itself) and dropped; a frame
   older than ``max_frame_age_s`` is *late* and dropped; a frame captured in
   the future is dropped.  Per ball, a non-finite position or one off the bowl
   is "not seen", and a position farther from the ball's last accepted one than
   the ball can have moved is an *outlier* (the ball is then NaN in the frame
   passed on).  The gate is physical (:class:`MotionLimits`): a ball on the bowl
   is never faster than ``v_max = sqrt(2 m g h_rim / I)`` (all the potential
   energy of the rim turned into rolling kinetic energy 1/2 I v^2, I = 7/5 m)
   and the coils accelerate it by at most ``a_max`` (the largest sum of the
   coils' pulls anywhere on the array, over I), so in Delta t since the last
   accepted capture it moves at most ``v_max Delta t + a_max Delta t^2 / 2``;
   the two measurements' noise adds ``gate_sigmas * sqrt(2) * sigma``.  The gate
   grows while frames are rejected, so a ball that really moved is accepted
   again after a while.
2. **times each ball** since it was last seen: beyond ``lost_timeout_s`` (0.2 s)
   the ball is lost and every coil is switched off; until then the loop
   coasts on the estimate.  A lost ball is **re-acquired** when
   ``reacquire_frames`` consecutive frames agree with each other within the
   gate; the control step then resets the estimator there and restarts the
   controller.
3. **checks the estimate**: a frame is accepted only if it also lies within
   the gate (over its age, plus ``divergence_margin_m``) of the current
   estimate, so that an outlier that slips through the first gate after lost
   frames is still rejected; when ``reacquire_frames + 1`` consecutive
   rejected frames agree with each other, the estimate is what diverged, and
   the estimator is reset there.  A non-finite estimate is reset at once
   (:meth:`Supervisor.diverged`).
4. **watches the coil driver** (:meth:`Supervisor.driver`): a status that is
   not ok, or no acknowledgement for ``driver_timeout_s``, switches all coils
   off until the driver is healthy again.

The verdict (:meth:`Supervisor.verdict`) is all-off or not, and the names of
the faults active this tick.

One implementation serves every loop: the logic is a handful of compiled
(numba) functions over arrays -- :func:`supervisor_gate` (the gate and the
timers), :func:`supervisor_diverged`, :func:`supervisor_driver`,
:func:`supervisor_verdict`, :func:`reset_targets` (where the control step
restarts the estimator) -- on the state laid out by :data:`SB` (per ball),
:data:`SS` (scalars) and :data:`C` (the counters of :data:`COUNTS` and this
tick's fault mask) and the parameters :data:`SP`.  :class:`Supervisor` (the
objects loop, the runtime, replay) calls them on its own arrays, one call per
method; the batched kernel (:mod:`magman.batch`) on each member's rows.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numba as nb
import numpy as np

from magman.layouts import FP, FP_TABLE, Row, layout
from magman.loop_params import SupervisorConfig
from magman.measurement import Measurement
from magman.unmanaged import unmanaged


@dataclass(frozen=True)
class MotionLimits:
    """How fast a ball on this platform can move (for the gate).

    Attributes
    ----------
    speed_max_m_s : float
        v_max = sqrt(2 m g h_rim / I) [m/s].
    accel_max_m_s2 : float
        Largest coil acceleration [m/s^2].
    noise_std_m : float
        Measurement noise per axis [m].
    bowl_radius_m : float
        Positions beyond this radius are not on the bowl [m].
    """

    speed_max_m_s: float
    accel_max_m_s2: float
    noise_std_m: float
    bowl_radius_m: float

    @classmethod
    def from_scenario(cls, scenario: Any) -> MotionLimits:
        """The limits of a scenario's platform (controller-side coil model)."""
        from magman.coilfield import field_model
        from magman.surface import Bowl

        p = scenario.platform
        surf = Bowl(p.surface).centre(p.ball.radius_m)
        h_rim = float(surf.height_rho(surf.rho_max))
        v_max = math.sqrt(2.0 * p.ball.mass_kg * p.plant.gravity_m_s2 * h_rim
                          / p.ball.inertance_kg)
        a_max = coil_pull_bound_n(field_model(p.coils, p.ball), p.coils.pitch_m) \
            / p.ball.inertance_kg
        return cls(v_max, a_max, float(p.camera.noise_std_m), float(surf.rho_max))

    def gate_m(self, interval_s: float, sigmas: float) -> float:
        """How far a ball can be from a position measured ``interval_s`` earlier [m]."""
        dt = max(float(interval_s), 0.0)
        noise = sigmas * math.sqrt(2.0) * max(self.noise_std_m, 1e-4)
        return self.speed_max_m_s * dt + 0.5 * self.accel_max_m_s2 * dt * dt + noise


def coil_pull_bound_n(field: Any, margin_m: float, step_m: float = 5e-4) -> float:
    """Largest sum of every coil's full in-plane pull at one point [N] (flat region).

    Upper bound of |sum_k w_k F_k| for any weights w_k in [0, 1]: each coil at
    full activation pulls with strength * rho_k / (rho_k^2 + d^2)^3 in the plane
    (:class:`magman.coilfield.FieldModel`); the sum of the magnitudes is taken
    on a ``step_m`` grid over the array plus ``margin_m``.
    """
    return _pull_bound(tuple(map(tuple, np.asarray(field.coil_xy, dtype=float))),
                       float(field.strength), float(field.depth_m), float(margin_m),
                       float(step_m))


@functools.lru_cache(maxsize=32)
def _pull_bound(coil_xy: tuple, strength: float, depth_m: float, margin_m: float,
                step_m: float) -> float:
    xy = np.asarray(coil_xy)
    ext = float(np.max(np.abs(xy))) + margin_m
    g = np.arange(-ext, ext + 0.5 * step_m, step_m)
    gx, gy = np.meshgrid(g, g)
    total = np.zeros_like(gx)
    d2 = depth_m ** 2
    for cx, cy in xy:
        r2 = (gx - cx) ** 2 + (gy - cy) ** 2
        total += strength * np.sqrt(r2) / (r2 + d2) ** 3
    return float(total.max())


# -- the compiled supervisor: one implementation for every loop -------------------------
#
# The Python :class:`Supervisor` (M = 1: the objects loop, the runtime, replay) and the
# batched kernel (:func:`magman.batch._tick`, member m) call the same functions over
# arrays laid out by the layouts below; the kernel keeps the arrays per member.

SP_FIELDS = ("gate_speed", "gate_accel", "gate_noise", "bowl_radius", "lost_timeout",
             "max_frame_age", "gate_sigmas", "divergence_margin", "reacquire_frames",
             "driver_timeout")
"""The supervisor's parameters: consecutive columns of the compiled model's ``fp``."""
SP = layout("SP", tuple(r for r in FP_TABLE if r[0] in SP_FIELDS))
"""Columns of the supervisor's parameter vector (the rows of :data:`FP_TABLE` named in
:data:`SP_FIELDS`, in their order there; ``fp[m, FP.gate_speed:][:len(SP)]``)."""
if SP._fields != SP_FIELDS or \
        FP._fields[FP.gate_speed:FP.gate_speed + len(SP)] != SP_FIELDS:  # pragma: no cover
    raise ImportError("magman.layouts.FP must hold the supervisor's columns SP_FIELDS "
                      "consecutively, in that order")

SB_TABLE: tuple[Row, ...] = (
    ("last_x", "m", "last accepted position, x (NaN: none)"),
    ("last_y", "m", "last accepted position, y"),
    ("last_seen", "s", "its capture time (-inf: never)"),
    ("cand_x", "m", "the newest re-acquisition candidate, x"),
    ("cand_y", "m", "the newest re-acquisition candidate, y"),
    ("cand_t", "s", "its capture time (-inf: none)"),
    ("cand_n", "-", "consecutive candidates that agree with each other"),
    ("acquired", "-", "1: the ball is tracked"),
    ("reacquired", "-", "1: re-acquired or re-locked in this tick's gate"),
)
SB = layout("SB", SB_TABLE)
"""Columns of the supervisor's per-ball state ``sb`` (B, len(SB))."""

SS_TABLE: tuple[Row, ...] = (
    ("last_capture", "s", "capture time of the last accepted frame (-inf: none)"),
    ("last_frame_id", "-", "its frame id (-1: none)"),
    ("oldest_seen", "s", "the earliest last sighting of the acquired balls (inf: none)"),
    ("driver_fault", "-", "1: the coil driver is not healthy"),
    ("operator_off", "-", "1: an operator's all coils off"),
)
SS = layout("SS", SS_TABLE)
"""Columns of the supervisor's scalar state ``ss`` (len(SS),)."""

COUNTS: tuple[str, ...] = ("bad_time", "stale_frame", "late_frame", "off_bowl", "outlier",
                           "reacquired", "estimator_reset", "ball_lost", "driver")
"""The supervisor's reactions, counted: ``sc[i]`` counts ``COUNTS[i]``; ``sc[TICK]`` is the
bit mask (bit i: ``FAULTS[i]``) of the faults of this tick."""
FAULTS: tuple[str, ...] = (*COUNTS, "operator_off")
"""The verdict's fault names, by bit of the mask."""
C = layout("C", tuple((n, "-", f"times {n}") for n in COUNTS) +
           (("tick", "-", "bit mask of this tick's faults"),))
"""Columns of the supervisor's counters ``sc`` (len(C),) int64."""
_OPERATOR_BIT = 1 << len(COUNTS)


@nb.njit(cache=True, inline="always")
def gate_m(interval: float, p: np.ndarray) -> float:
    """How far a ball can be from a position measured ``interval`` [s] earlier [m] (p: SP)."""
    dt = max(interval, 0.0)
    noise = p[SP.gate_sigmas] * math.sqrt(2.0) * max(p[SP.gate_noise], 1e-4)
    return p[SP.gate_speed] * dt + 0.5 * p[SP.gate_accel] * dt * dt + noise


@nb.njit(cache=True, inline="always")
def _count(sc: np.ndarray, i: int) -> None:
    sc[i] += 1
    sc[C.tick] |= 1 << i


@nb.njit(cache=True, inline="always")
def _refresh_oldest(sb: np.ndarray, ss: np.ndarray) -> None:
    # Oldest last-seen time of the acquired balls (inf: none): t - a is monotone in a
    # under rounding, so "some acquired ball has t - last_seen > timeout" is exactly
    # "t - oldest > timeout", one float comparison per healthy tick.
    oldest = math.inf
    for b in range(sb.shape[0]):
        if sb[b, SB.acquired] != 0.0 and sb[b, SB.last_seen] < oldest:
            oldest = sb[b, SB.last_seen]
    ss[SS.oldest_seen] = oldest


@nb.njit(cache=True, inline="always")
def _check_lost(t: float, p: np.ndarray, sb: np.ndarray, ss: np.ndarray, sc: np.ndarray
                ) -> None:
    # the ball-lost timers at t [s]
    timeout = p[SP.lost_timeout]
    if not t - ss[SS.oldest_seen] > timeout:
        return
    lost = False
    for b in range(sb.shape[0]):
        if sb[b, SB.acquired] != 0.0 and t - sb[b, SB.last_seen] > timeout:
            sb[b, SB.acquired] = 0.0
            sb[b, SB.cand_n] = 0.0
            lost = True
    if lost:
        _count(sc, C.ball_lost)
        _refresh_oldest(sb, ss)


@nb.njit(cache=True)
def supervisor_reset(t: float, pos: np.ndarray, sb: np.ndarray, ss: np.ndarray,
                     sc: np.ndarray) -> None:
    """Start at ``t`` [s]; balls with finite ``pos`` (B, 2) [m] count as seen then."""
    for b in range(sb.shape[0]):
        known = math.isfinite(pos[b, 0]) and math.isfinite(pos[b, 1])
        sb[b, SB.last_x] = pos[b, 0]
        sb[b, SB.last_y] = pos[b, 1]
        sb[b, SB.last_seen] = t if known else -math.inf
        sb[b, SB.cand_x] = math.nan
        sb[b, SB.cand_y] = math.nan
        sb[b, SB.cand_t] = -math.inf
        sb[b, SB.cand_n] = 0.0
        sb[b, SB.acquired] = 1.0 if known else 0.0
        sb[b, SB.reacquired] = 0.0
    ss[SS.last_capture] = -math.inf
    ss[SS.last_frame_id] = -1.0
    ss[SS.driver_fault] = 0.0
    ss[SS.operator_off] = 0.0
    for i in range(sc.shape[0]):
        sc[i] = 0
    _refresh_oldest(sb, ss)


@nb.njit(cache=True)
def supervisor_gate(t: float, frames: tuple, estimate: tuple, p: np.ndarray, sup: tuple
                    ) -> int:
    """Gate the frames delivered at ``t`` [s] (the module docstring); returns how many pass.

    ``frames = (cap, fid, y, n)``: the first n of capture times [s] (>= n,), frame
    ids (n,) int64 (or empty: none) and positions [m] (>= n, B, 2), in the order
    they are gated (oldest capture first).  The frames passed on are moved to the
    front of ``cap`` and ``y``, each rejected ball NaN, and their indices among the
    n are written to ``idx`` (>= n,) int64.  ``estimate = (est, est_t, use)``: the
    estimator's latest state (B, >=2), its time [s], and whether to check the frames
    against it.  ``sup = (sb, ss, sc, idx)``: the state (:data:`SB`, :data:`SS`,
    :data:`C`) and ``idx``.
    """
    # The caller holds the arrays for the call: unmanaged, their views cost no
    # reference counting (magman.unmanaged; the same arithmetic).
    frames, estimate, p, sup = unmanaged((frames, estimate, p, sup))
    cap, fid, y, n = frames
    est, est_t, use_est = estimate
    sb, ss, sc, idx = sup
    B = sb.shape[0]
    sc[C.tick] = 0
    for b in range(B):
        sb[b, SB.reacquired] = 0.0
    if n == 0:
        _check_lost(t, p, sb, ss, sc)
        return 0
    radius = p[SP.bowl_radius]
    n_out = 0
    for j in range(n):
        c = cap[j]
        f_id = fid[j] if fid.shape[0] > 0 else -1
        if not math.isfinite(c) or c > t + 1e-9:
            _count(sc, C.bad_time)
            continue
        if c <= ss[SS.last_capture] or (f_id >= 0 and f_id == ss[SS.last_frame_id]):
            _count(sc, C.stale_frame)
            continue
        if t - c > p[SP.max_frame_age]:
            _count(sc, C.late_frame)
            continue
        ss[SS.last_capture] = c
        ss[SS.last_frame_id] = f_id
        off = False
        for b in range(B):
            yx, yy = y[j, b, 0], y[j, b, 1]
            if math.isfinite(yx) and math.isfinite(yy) and not math.hypot(yx, yy) <= radius:
                off = True
        if off:
            _count(sc, C.off_bowl)
        for b in range(B):
            yx, yy = y[j, b, 0], y[j, b, 1]
            if not (math.isfinite(yx) and math.isfinite(yy) and math.hypot(yx, yy) <= radius):
                y[j, b, 0] = math.nan
                y[j, b, 1] = math.nan
                continue
            s = sb[b]
            if s[SB.acquired] != 0.0:
                near_last = math.hypot(yx - s[SB.last_x], yy - s[SB.last_y]) <= \
                    gate_m(c - s[SB.last_seen], p)
                near_est = True
                if use_est:
                    ex, ey = est[b, 0], est[b, 1]
                    if math.isfinite(ex) and math.isfinite(ey):
                        near_est = math.hypot(yx - ex, yy - ey) <= \
                            gate_m(abs(c - est_t), p) + p[SP.divergence_margin]
                if near_last and near_est:
                    s[SB.last_x] = yx
                    s[SB.last_y] = yy
                    s[SB.last_seen] = c
                    s[SB.cand_n] = 0.0
                    continue
                _count(sc, C.outlier)
                need = p[SP.reacquire_frames] + 1.0
            else:
                need = p[SP.reacquire_frames]
            # a candidate: re-acquire (lost ball) or re-lock (the estimate is wrong)
            # once enough consecutive candidates agree with each other
            if s[SB.cand_n] > 0 and math.hypot(yx - s[SB.cand_x], yy - s[SB.cand_y]) <= \
                    gate_m(c - s[SB.cand_t], p):
                s[SB.cand_n] += 1.0
            else:
                s[SB.cand_n] = 1.0
            s[SB.cand_x] = yx
            s[SB.cand_y] = yy
            s[SB.cand_t] = c
            if s[SB.cand_n] >= need:
                _count(sc, C.reacquired if s[SB.acquired] == 0.0 else C.estimator_reset)
                s[SB.acquired] = 1.0
                s[SB.last_x] = yx
                s[SB.last_y] = yy
                s[SB.last_seen] = c
                s[SB.cand_n] = 0.0
                s[SB.reacquired] = 1.0
            else:
                y[j, b, 0] = math.nan
                y[j, b, 1] = math.nan
        # passed on: to the front
        if n_out != j:
            cap[n_out] = c
            for b in range(B):
                y[n_out, b, 0] = y[j, b, 0]
                y[n_out, b, 1] = y[j, b, 1]
        idx[n_out] = j
        n_out += 1
    _refresh_oldest(sb, ss)  # last_seen and acquired may have changed
    _check_lost(t, p, sb, ss, sc)
    return n_out


@nb.njit(cache=True)
def supervisor_diverged(est: np.ndarray, which: np.ndarray, sc: np.ndarray) -> bool:
    """Mark in ``which`` (B,) the balls whose estimate (B, >=2) is not finite; any?"""
    bad = False
    for b in range(est.shape[0]):
        ok = True
        for j in range(est.shape[1]):
            if not math.isfinite(est[b, j]):
                ok = False
        which[b] = not ok
        bad = bad or not ok
    if bad:
        _count(sc, C.estimator_reset)
    return bad


@nb.njit(cache=True)
def supervisor_driver(ok: bool, ack_age_s: float, p: np.ndarray, ss: np.ndarray,
                      sc: np.ndarray) -> None:
    """The coil driver's health: not ok, or no acknowledgement for ``driver_timeout``."""
    fault = (not ok) or (math.isfinite(ack_age_s) and ack_age_s > p[SP.driver_timeout])
    ss[SS.driver_fault] = 1.0 if fault else 0.0
    if fault:
        _count(sc, C.driver)


@nb.njit(cache=True)
def supervisor_verdict(sb: np.ndarray, ss: np.ndarray, sc: np.ndarray) -> tuple:
    """(all coils off?, the bit mask of this tick's faults by :data:`FAULTS`)."""
    all_seen = True
    for b in range(sb.shape[0]):
        if sb[b, SB.acquired] == 0.0:
            all_seen = False
    driver = ss[SS.driver_fault] != 0.0
    operator = ss[SS.operator_off] != 0.0
    mask = sc[C.tick]
    if all_seen and mask == 0 and not operator:
        return driver, 0
    if not all_seen:
        mask |= 1 << C.ball_lost
    if operator:
        mask |= _OPERATOR_BIT
    return driver or operator or not all_seen, mask


@nb.njit(cache=True)
def reset_targets(est: np.ndarray, which: np.ndarray, sb: np.ndarray, out: np.ndarray
                  ) -> None:
    """Where the estimator restarts (ControlStep._reset_estimate), into ``out`` (B, 4).

    ``which`` (B,) balls restart at rest at their last accepted position (after this
    tick's gate: the newest finite position among the frames it passed on); so does
    every ball whose estimate ``est`` (B, 4) is not finite, at 0 where no position
    is known.  The others keep their estimate.
    """
    for b in range(est.shape[0]):
        nx, ny = sb[b, SB.last_x], sb[b, SB.last_y]
        if which[b]:
            out[b, 0], out[b, 1], out[b, 2], out[b, 3] = nx, ny, 0.0, 0.0
        else:
            for j in range(4):
                out[b, j] = est[b, j]
        ok = True
        for j in range(4):
            if not math.isfinite(out[b, j]):
                ok = False
        if not ok:  # np.nan_to_num(newest, nan=0.0): +-inf to the largest finite
            out[b, 0] = _to_num(nx)
            out[b, 1] = _to_num(ny)
            out[b, 2] = 0.0
            out[b, 3] = 0.0


@nb.njit(cache=True, inline="always")
def _to_num(v: float) -> float:
    if math.isnan(v):
        return 0.0
    if math.isinf(v):
        return 1.7976931348623157e308 if v > 0 else -1.7976931348623157e308
    return v


class Supervisor:
    """Gating, ball-lost timers, estimator checks and the driver watch (module docstring).

    Each method calls the compiled function the batched loop calls for its
    members (:func:`supervisor_gate`, :func:`supervisor_driver`, ...) on this
    object's own arrays: ``sb`` (B, len(SB)), ``ss`` (len(SS),), ``sc``
    (len(C),), the parameters ``params`` (len(SP),).

    Parameters
    ----------
    config : SupervisorConfig
        Timeouts and gate settings.
    limits : MotionLimits
        The physical gate.
    n_balls : int
        B.
    """

    def __init__(self, config: SupervisorConfig, limits: MotionLimits, n_balls: int) -> None:
        self.config = config
        self.limits = limits
        self.n_balls = int(n_balls)
        self.params = supervisor_params(config, limits)
        b = self.n_balls
        self.sb = np.zeros((b, len(SB)))
        self.ss = np.zeros(len(SS))
        self.sc = np.zeros(len(C), dtype=np.int64)
        self._idx = np.zeros(8, dtype=np.int64)
        self._no_est = np.zeros((b, 2))
        self._none = (np.zeros(0), np.zeros(0, dtype=np.int64), np.zeros((0, b, 2)))
        self.reset(0.0, None)

    def reset(self, t_s: float, positions: np.ndarray | None) -> None:
        """Start at ``t_s``; balls with finite ``positions`` (B, 2) [m] count as seen then."""
        b = self.n_balls
        pos = np.full((b, 2), np.nan) if positions is None else \
            np.array(positions, dtype=float).reshape(b, 2)
        supervisor_reset(float(t_s), pos, self.sb, self.ss, self.sc)

    # -- the state, as names ---------------------------------------------------------------
    @property
    def acquired(self) -> np.ndarray:
        """(B,) bool: the balls tracked."""
        return self.sb[:, SB.acquired] != 0.0

    @property
    def last_pos(self) -> np.ndarray:
        """(B, 2) last accepted positions [m] (NaN: none)."""
        return self.sb[:, SB.last_x:SB.last_y + 1].copy()

    @property
    def last_seen(self) -> np.ndarray:
        """(B,) their capture times [s] (-inf: never)."""
        return self.sb[:, SB.last_seen].copy()

    @property
    def cand_pos(self) -> np.ndarray:
        """(B, 2) the newest re-acquisition candidates [m]."""
        return self.sb[:, SB.cand_x:SB.cand_y + 1].copy()

    @property
    def cand_t(self) -> np.ndarray:
        """(B,) their capture times [s]."""
        return self.sb[:, SB.cand_t].copy()

    @property
    def cand_n(self) -> np.ndarray:
        """(B,) consecutive candidates that agree."""
        return self.sb[:, SB.cand_n].astype(int)

    @property
    def last_capture(self) -> float:
        """Capture time of the last accepted frame [s] (-inf: none)."""
        return float(self.ss[SS.last_capture])

    @property
    def last_frame_id(self) -> int | None:
        """Its frame id (None: none)."""
        f = int(self.ss[SS.last_frame_id])
        return None if f < 0 else f

    @property
    def driver_fault(self) -> bool:
        """The coil driver is not healthy (:meth:`driver`)."""
        return bool(self.ss[SS.driver_fault])

    @property
    def operator_off(self) -> bool:
        """An operator's "all coils off" (the live view's button); set by the loop."""
        return bool(self.ss[SS.operator_off])

    @operator_off.setter
    def operator_off(self, value: bool) -> None:
        self.ss[SS.operator_off] = 1.0 if value else 0.0

    @property
    def reacquired(self) -> list[int]:
        """The balls re-acquired or re-locked by the last :meth:`gate` (to reset there)."""
        return [b for b, v in enumerate(self.sb[:, SB.reacquired].tolist()) if v]

    @property
    def counts(self) -> dict[str, int]:
        """How often each reaction of :data:`COUNTS` happened since :meth:`reset`."""
        return counts_dict(self.sc)

    @property
    def tick_faults(self) -> set[str]:
        """The reactions of this tick (since the last :meth:`gate`)."""
        mask = int(self.sc[C.tick])
        return {n for i, n in enumerate(COUNTS) if mask >> i & 1}

    # -- the tick ----------------------------------------------------------------------------
    def gate(self, t_s: float, measurements: Sequence[Measurement],
             estimate: np.ndarray | None = None, estimate_t_s: float | None = None
             ) -> list[Measurement]:
        """The measurements to pass on, oldest first, with rejected balls NaN.

        ``estimate`` (B, >=2) is the estimator's latest state, valid at
        ``estimate_t_s``: an accepted position must lie within the gate both of
        the ball's last accepted position and of that estimate.  Frames that fail
        are candidates: ``reacquire_frames + 1`` consecutive candidates that agree
        with each other mean the estimate, not the frames, is wrong, and the ball
        is re-locked there.  Updates the timers; the balls re-acquired or
        re-locked in this call (the estimator must be reset to them) are left in
        :attr:`reacquired`.
        """
        ms = sorted(measurements, key=lambda m: m.capture_s) if len(measurements) > 1 \
            else list(measurements)
        n, b = len(ms), self.n_balls
        if n:
            cap = np.array([float(m.capture_s) for m in ms])
            fid = np.array([int(m.frame_id) for m in ms], dtype=np.int64)
            y = np.empty((n, b, 2))
            for j, m in enumerate(ms):
                y[j] = np.asarray(m.positions_m, dtype=float).reshape(b, 2)
            if self._idx.shape[0] < n:
                self._idx = np.zeros(2 * n, dtype=np.int64)
        else:  # most ticks (6 per camera frame): no arrays to build
            cap, fid, y = self._none
        use = estimate is not None and estimate_t_s is not None
        est = np.asarray(estimate, dtype=float) if use else self._no_est
        n_out = supervisor_gate(float(t_s), (cap, fid, y, n),
                                (est, float(estimate_t_s) if use else 0.0, use),
                                self.params, (self.sb, self.ss, self.sc, self._idx))
        return [Measurement(ms[j].capture_s, ms[j].delivery_s, y[i], ms[j].source,
                            ms[j].frame_id) for i, j in enumerate(self._idx[:n_out].tolist())]

    def diverged(self, estimate: np.ndarray) -> np.ndarray:
        """(B,) bool: balls whose estimate is not finite (to be reset)."""
        est = np.asarray(estimate, dtype=float)
        which = np.zeros(est.shape[0], dtype=np.bool_)
        supervisor_diverged(est, which, self.sc)
        return which

    def driver(self, t_s: float, status: Any) -> None:
        """Take the coil driver's :class:`~magman.drivers.base.DriverStatus` into account."""
        supervisor_driver(bool(status.ok), float(status.last_ack_age_s), self.params, self.ss,
                          self.sc)

    def verdict(self) -> tuple[bool, tuple[str, ...]]:
        """(all coils off?, the faults active this tick)."""
        off, mask = supervisor_verdict(self.sb, self.ss, self.sc)
        return bool(off), fault_names(mask)

    def reset_targets(self, estimate: np.ndarray, which: np.ndarray) -> np.ndarray:
        """Where the estimator restarts, (B, 4): see :func:`reset_targets`."""
        out = np.empty((self.n_balls, 4))
        reset_targets(np.asarray(estimate, dtype=float), np.asarray(which, dtype=np.bool_),
                      self.sb, out)
        return out


def supervisor_params(config: SupervisorConfig, limits: MotionLimits) -> np.ndarray:
    """The parameter vector (len(SP),) of the compiled supervisor."""
    vals = dict(gate_speed=limits.speed_max_m_s, gate_accel=limits.accel_max_m_s2,
                gate_noise=limits.noise_std_m, bowl_radius=limits.bowl_radius_m,
                lost_timeout=config.lost_timeout_s, max_frame_age=config.max_frame_age_s,
                gate_sigmas=config.gate_sigmas, divergence_margin=config.divergence_margin_m,
                reacquire_frames=config.reacquire_frames,
                driver_timeout=config.driver_timeout_s)
    return np.array([float(vals[n]) for n in SP._fields])


def counts_dict(sc: np.ndarray) -> dict[str, int]:
    """The counters ``sc`` (len(C),) as ``{name: count}`` of the reactions that happened."""
    return {n: int(sc[i]) for i, n in enumerate(COUNTS) if sc[i]}


def fault_names(mask: int) -> tuple[str, ...]:
    """The sorted names of the faults in a verdict's bit mask (:data:`FAULTS`)."""
    mask = int(mask)
    if not mask:
        return ()
    return tuple(sorted(n for i, n in enumerate(FAULTS) if mask >> i & 1))
