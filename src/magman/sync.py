"""Synchronised oscillations of 2 to 4 balls (Sec 5.7), and the collision avoidance filter.

:class:`SyncOscillation` -- balls oscillating along their own axes, phases
locked: the cascade the thesis proposed (Sec 5.7.1) and did not build.  Inner
loop per ball: a proportional *speed* loop with friction feed-forward, pushing
only in the flat region, plus PID across the axis; outer loop: a
phase-locking law that measures the timing of the centre crossings and speeds
one ball up while slowing another down (the period falls with speed, T ~ 4R/v
+ const).  Start-up from arbitrary positions without a hand: the balls first
form up at rest on their axes, ball 1 is launched, the others are released in
turn.  Multi-ball controllers pass their forces through
:class:`CollisionAvoidance`, a predictive repulsion on pairs heading for a
collision.  Forces in N, positions in m; PID gains in coil diameters (see
:mod:`magman.control`).

Each law is ONE numba function over its own parameter and state vectors (laid
out by the named layouts of this module), called by the Python object (M = 1)
and by the batched kernel (:mod:`magman.batch`, member m: ``fp[m, len(FP):]``
and ``State.cs[m]``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numba as nb
import numpy as np

from magman.control import (
    AXIS_DEG_SPEC,
    PIDP,
    ControlContext,
    Controller,
    ideal_oscillation,
    np_clip,
    np_sign,
    oscillation_axes,
    pid_params,
    pid_step,
    py_max,
    py_min,
)
from magman.layouts import layout
from magman.params import ParameterError, PIDGains, check_positive
from magman.schema import Spec, declare
from magman.unmanaged import unmanaged


@nb.njit(cache=True)
def collision_filter(d_safe: float, horizon: float, limit: float, est: np.ndarray,
                     f: np.ndarray) -> int:  # pragma: no cover - compiled
    """:class:`CollisionAvoidance`'s repulsions added to ``f`` (B, 2) [N] in place.

    ``est`` (B, 4) the estimate [m, m/s]; d_safe [m], horizon [s], limit [N] as
    in :class:`CollisionAvoidance`.  Returns the number of pairs corrected.
    """
    n_b = est.shape[0]
    count = 0
    for i in range(n_b):
        for j in range(i + 1, n_b):
            rx, ry = est[j, 0] - est[i, 0], est[j, 1] - est[i, 1]
            vx, vy = est[j, 2] - est[i, 2], est[j, 3] - est[i, 3]
            tau = np_clip(-(rx * vx + ry * vy) / ((vx * vx + vy * vy) + 1e-12), 0.0, horizon)
            cx, cy = rx + vx * tau, ry + vy * tau
            d_min = math.hypot(cx, cy)
            if d_min >= d_safe:
                continue
            if d_min > 1e-6:
                nx, ny = cx / d_min, cy / d_min
            else:
                h = py_max(math.hypot(rx, ry), 1e-9)
                nx, ny = rx / h, ry / h
            push = limit * (d_safe - d_min) / d_safe * (1 - tau / horizon)
            f[i, 0] = f[i, 0] - push * nx
            f[i, 1] = f[i, 1] - push * ny
            f[j, 0] = f[j, 0] + push * nx
            f[j, 1] = f[j, 1] + push * ny
            count += 1
    return count


class CollisionAvoidance:
    """Predictive safety layer keeping balls apart: repel pairs on a collision course.

    For each pair, the relative motion is extrapolated at constant velocity over
    a horizon; if the closest approach within it, d_min at time tau, falls below
    d_safe, equal and opposite forces push the balls apart along the direction
    of closest approach, growing with the intrusion and with urgency:
    F = F_lim (d_safe - d_min)/d_safe (1 - tau/horizon).  Straight-line
    extrapolation flags none of the encounters of a synchronised quarter-phase
    pair (their paths' closest approach stays above 30 mm), so it stays out of
    the way in steady state and acts in transients and on genuine collision
    courses.  (A second-order control-barrier filter with a fixed rate was
    tried first: it braked the balls in normal synchronised passes.)  The
    filter is the compiled :func:`collision_filter` (also the sync law's).

    Parameters
    ----------
    safe_distance_m : float
        d_safe [m], e.g. 2 r_b plus a margin.
    horizon_s : float
        Prediction horizon [s].
    force_limit_n : float
        Largest repulsion per ball [N].
    """

    def __init__(self, safe_distance_m: float, horizon_s: float, force_limit_n: float) -> None:
        self.d_safe = check_positive("safe_distance_m", safe_distance_m)
        self.horizon = check_positive("horizon_s", horizon_s)
        self.limit = check_positive("force_limit_n", force_limit_n)
        self.active = 0  # ticks with a correction, for diagnostics

    def filter(self, estimate: np.ndarray, forces: np.ndarray) -> np.ndarray:
        """Forces (B, 2) [N] with the repulsions of every pair on a collision course added."""
        f = np.array(forces, dtype=float)
        self.active += collision_filter(self.d_safe, self.horizon, self.limit,
                                        np.ascontiguousarray(estimate[:, :4], dtype=float), f)
        return f


MAX_BALLS = 4
"""Most balls of :class:`SyncOscillation`."""


def _per_ball(name: str, unit: str, meaning: str) -> tuple:
    # one column per ball: name_0 .. name_3 (ball b at L.name_0 + b)
    return tuple((f"{name}_{b}", unit, f"{meaning}, ball {b + 1}") for b in range(MAX_BALLS))


def _block(name: str, width: int, meaning: str) -> tuple:
    # `width` columns from L.name on
    return ((name, "-", meaning),) + tuple((f"{name}_{j}", "-", meaning)
                                           for j in range(1, width))


SYNC_P = layout("SyncOscillationParams", (
    ("n", "-", "balls N (2 to 4)"),
    ("speed", "m/s", "nominal flat-region speed v0"),
    ("start_radius", "m", "start points' distance from the centre"),
    ("phase_gain", "-", "relative speed change per unit phase error"),
    ("phase_integral_gain", "-", "integral action per crossing"),
    ("cap", "-", "cap of the relative speed change"),
    ("gain", "N s/m", "inner speed loop gain, mass-scaled"),
    ("launch_tolerance", "m", "ball 1 launches once all are this close to their start"),
    ("limit", "N", "push limit (and the safety layer's largest repulsion)"),
    ("flat_radius", "m", "flat radius R: pushes only inside"),
    ("friction_b", "kg/s", "friction feed-forward"),
    ("dt", "s", "control period"),
    ("period", "s", "nominal period T of the oscillation at v0"),
    ("d_safe", "m", "safety layer: distance kept between centres"),
    ("horizon", "s", "safety layer: prediction horizon"),
) + _per_ball("ax", "-", "oscillation axis, x") + _per_ball("ay", "-", "oscillation axis, y")
    + _per_ball("qx", "-", "its normal, x") + _per_ball("qy", "-", "its normal, y")
    + _block("pid_y", len(PIDP), "across-axis PID (PIDP)")
    + _block("pid_hold", len(PIDP), "holding PID (PIDP)"))
"""Columns of :class:`SyncOscillation`'s law parameters."""

SYNC_S = layout("SyncOscillationState", (
    ("started", "-", "1: the start points are chosen"),
    ("has_prev", "-", "1: prev_along holds the previous tick's coordinates"),
    ("launch_time", "s", "ball 1's launch (NaN: not yet)"),
    ("safety_active", "-", "pairs corrected by the safety layer so far"),
) + _per_ball("mode", "-", "FORM (0) or OSC (1)")
    + _per_ball("direction", "-", "direction of motion pushed along the axis")
    + _per_ball("start_x", "m", "start point, x") + _per_ball("start_y", "m", "start point, y")
    + _per_ball("prev_along", "m", "previous coordinate along the axis")
    + _per_ball("n_cross", "-", "centre crossings counted")
    + _per_ball("cross_1", "s", "the last crossing") + _per_ball("cross_2", "s", "the one before")
    + _per_ball("cross_3", "s", "the one before that")
    + _per_ball("sense", "-", "sense of the last crossing (+1: to positive along)")
    + _per_ball("last_plus", "s", "the last crossing in the + sense (NaN: none)")
    + _per_ball("last_minus", "s", "the last crossing in the - sense (NaN: none)")
    + _per_ball("phase_error", "periods", "phase error against ball 1 (> 0: late)")
    + _per_ball("phase_integral", "-", "phase integral")
    + _per_ball("v_ref", "m/s", "speed reference")
    + _block("pid_y", 1 + 3 * MAX_BALLS, "across-axis PID state")
    + _block("pid_hold", 1 + 6 * MAX_BALLS, "holding PID state"))
"""Columns of :class:`SyncOscillation`'s law state (the crossing bookkeeping: the last
three crossings and the last of each sense per ball are all the phase law reads)."""

_FORM, _OSC = 0.0, 1.0


@nb.njit(cache=True, inline="always")
def _speed_push(direction: float, v_along: float, v_ref: float, gain: float, friction_b: float,
                limit: float) -> float:
    """Inner speed loop along the direction of motion: feed-forward b v_ref + P on |v|."""
    speed = direction * v_along
    return direction * np_clip(friction_b * v_ref + gain * (v_ref - speed), -limit, limit)


@nb.njit(cache=True)
def _set_error(p: np.ndarray, s: np.ndarray, n: int, k: int, e: float) -> None:
    # ball k's phase error e [periods] (> 0: late) and the speed references
    cap = p[SYNC_P.cap]
    s[SYNC_S.phase_error_0 + k] = e
    s[SYNC_S.phase_integral_0 + k] = np_clip(s[SYNC_S.phase_integral_0 + k]
                                           + p[SYNC_P.phase_integral_gain] * e, -cap, cap)
    # followers speed up when late; ball 1 gives way by their mean (two balls: -rel_2)
    speed = p[SYNC_P.speed]
    acc = 0.0
    for j in range(1, n):
        rel = np_clip(p[SYNC_P.phase_gain] * s[SYNC_S.phase_error_0 + j]
                    + s[SYNC_S.phase_integral_0 + j], -cap, cap)
        s[SYNC_S.v_ref_0 + j] = speed * (1.0 + rel)
        acc = rel if j == 1 else acc + rel
    s[SYNC_S.v_ref_0] = speed * (1.0 - np_clip(acc / (n - 1), -cap, cap))


@nb.njit(cache=True)
def _own_period(p: np.ndarray, s: np.ndarray, b: int) -> float:
    # ball b's last whole period (robust to unequal half periods), clamped [s]
    T = p[SYNC_P.period]
    full = s[SYNC_S.cross_1_0 + b] - s[SYNC_S.cross_3_0 + b] if s[SYNC_S.n_cross_0 + b] >= 3 else T
    return py_min(py_max(full, 0.5 * T), 2.0 * T)


@nb.njit(cache=True)
def _phase_pair(p: np.ndarray, s: np.ndarray, b: int, tc: float) -> None:
    # two balls: ball 2 half a half-period after ball 1, modulo half a period
    o = 1 - b
    if s[SYNC_S.n_cross_0 + o] == 0:
        return
    T = p[SYNC_P.period]
    # the mean of the last two half periods: a tilted bowl makes them unequal
    if s[SYNC_S.n_cross_0 + b] >= 3:
        half = 0.5 * (s[SYNC_S.cross_1_0 + b] - s[SYNC_S.cross_3_0 + b])
    elif s[SYNC_S.n_cross_0 + b] == 2:
        half = s[SYNC_S.cross_1_0 + b] - s[SYNC_S.cross_2_0 + b]
    else:
        half = 0.5 * T
    half = py_min(py_max(half, 0.25 * T), T)
    # Ball 2 should cross half a half-period after ball 1; e > 0: ball 2 is late.
    lag = (tc - s[SYNC_S.cross_1_0 + o]) / half - 0.5
    lag = (lag + 0.5) % 1.0 - 0.5
    _set_error(p, s, 2, 1, 0.5 * lag if b == 1 else -0.5 * lag)  # in periods


@nb.njit(cache=True, inline="always")
def _last_same(s: np.ndarray, k: int, sense: float) -> float:
    # ball k's last crossing in the sense `sense` (NaN: none)
    return s[SYNC_S.last_plus_0 + k] if sense == 1.0 else s[SYNC_S.last_minus_0 + k]


@nb.njit(cache=True)
def phase_sensed(p: np.ndarray, s: np.ndarray, n: int, b: int, tc: float
                 ) -> None:  # pragma: no cover - compiled
    """N >= 3: ball k should cross k T/(2N) after ball 1's crossing of the same sense.

    Ball b's crossing at tc [s] (recorded: :func:`record_crossing`) updates the
    phase errors and speed references in the state ``s`` (:data:`SYNC_S`).
    """
    sense = s[SYNC_S.sense_0 + b]
    if b > 0:
        ref = _last_same(s, 0, sense)
        if not math.isnan(ref):
            lag = (tc - ref) / _own_period(p, s, b) - b / (2 * n)
            _set_error(p, s, n, b, (lag + 0.5) % 1.0 - 0.5)
        return
    period = _own_period(p, s, 0)
    for k in range(1, n):
        ref = _last_same(s, k, sense)
        if not math.isnan(ref):
            lag = (tc - ref) / period - (1.0 - k / (2 * n))
            _set_error(p, s, n, k, -((lag + 0.5) % 1.0 - 0.5))


@nb.njit(cache=True)
def record_crossing(s: np.ndarray, b: int, tc: float, sense: float
                    ) -> None:  # pragma: no cover - compiled
    """Ball b crossed the centre at tc [s] in the sense ``sense`` (+1: to positive along)."""
    s[SYNC_S.cross_3_0 + b] = s[SYNC_S.cross_2_0 + b]
    s[SYNC_S.cross_2_0 + b] = s[SYNC_S.cross_1_0 + b]
    s[SYNC_S.cross_1_0 + b] = tc
    s[SYNC_S.n_cross_0 + b] += 1.0
    s[SYNC_S.sense_0 + b] = sense
    if sense == 1.0:
        s[SYNC_S.last_plus_0 + b] = tc
    else:
        s[SYNC_S.last_minus_0 + b] = tc


@nb.njit(cache=True)
def _formation_sides(p: np.ndarray, est: np.ndarray, n: int, side: np.ndarray) -> None:
    # N >= 3: of the 2^N choices of start side (in itertools.product order), the one whose
    # straight paths, travelled in step (21 points), keep the balls farthest apart
    # (ties: the shorter total path); see SyncOscillation._formation_sides
    r = p[SYNC_P.start_radius]
    sx = np.empty(n)
    sy = np.empty(n)
    best0, best1 = 0.0, 0.0
    for idx in range(1 << n):
        for i in range(n):
            si = -1.0 if (idx >> (n - 1 - i)) & 1 else 1.0
            sx[i] = si * r * p[SYNC_P.ax_0 + i]
            sy[i] = si * r * p[SYNC_P.ay_0 + i]
        gap = 1e9
        for kk in range(21):
            tau = 1.0 if kk == 20 else kk * (1.0 / 20) + 0.0  # np.linspace(0, 1, 21)
            for i in range(n):
                xi = est[i, 0] + tau * (sx[i] - est[i, 0])
                yi = est[i, 1] + tau * (sy[i] - est[i, 1])
                for j in range(n):
                    if j == i:
                        continue
                    dx = xi - (est[j, 0] + tau * (sx[j] - est[j, 0]))
                    dy = yi - (est[j, 1] + tau * (sy[j] - est[j, 1]))
                    g = math.sqrt(dx * dx + dy * dy)
                    if g < gap:
                        gap = g
        total = 0.0
        for i in range(n):
            dx, dy = sx[i] - est[i, 0], sy[i] - est[i, 1]
            total = math.sqrt(dx * dx + dy * dy) if i == 0 else \
                total + math.sqrt(dx * dx + dy * dy)
        k0, k1 = round(gap, 4), -total
        if idx == 0 or k0 > best0 or (k0 == best0 and k1 > best1):
            best0, best1 = k0, k1
            for i in range(n):
                side[i] = -1.0 if (idx >> (n - 1 - i)) & 1 else 1.0


@nb.njit(cache=True)
def sync_oscillation_law(p: np.ndarray, s: np.ndarray, t: float, est: np.ndarray,
                         out: np.ndarray) -> None:  # pragma: no cover - compiled
    """:meth:`SyncOscillation.compute` at t [s]: forces ``out`` (N, 2) [N] from ``est`` (N, 4).

    Formation, launch, release in turn, the phase-locked speed loops, the
    crossing bookkeeping and the safety filter (:func:`collision_filter`).
    ``p`` the law's parameters (:data:`SYNC_P`), ``s`` its state (:data:`SYNC_S`),
    advanced in place.
    """
    p, s, est, out = unmanaged((p, s, est, out))  # held by the caller: unmanaged
    n = est.shape[0]
    T = p[SYNC_P.period]
    # one allocation a tick for the six work vectors (along, v_along, across, err, hold,
    # fy), not six: 0.68 -> 0.51 us a call of the two-ball law, the same bits
    buf = np.empty(8 * n)
    along, v_along, across = buf[:n], buf[n:2 * n], buf[2 * n:3 * n]
    for b in range(n):
        ax, ay = p[SYNC_P.ax_0 + b], p[SYNC_P.ay_0 + b]
        along[b] = est[b, 0] * ax + est[b, 1] * ay
        across[b] = est[b, 0] * p[SYNC_P.qx_0 + b] + est[b, 1] * p[SYNC_P.qy_0 + b]
        v_along[b] = est[b, 2] * ax + est[b, 3] * ay
    if s[SYNC_S.started] == 0:
        side = np.empty(n)
        for b in range(n):
            side[b] = 1.0 if along[b] >= 0 else -1.0
        if n > 2:
            _formation_sides(p, est, n, side)
        r = p[SYNC_P.start_radius]
        for b in range(n):
            s[SYNC_S.start_x_0 + b] = side[b] * r * p[SYNC_P.ax_0 + b]
            s[SYNC_S.start_y_0 + b] = side[b] * r * p[SYNC_P.ay_0 + b]
        s[SYNC_S.started] = 1.0
    # the crossing bookkeeping (balls oscillating only)
    if s[SYNC_S.has_prev] == 0:
        s[SYNC_S.has_prev] = 1.0
    else:
        for b in range(n):
            if s[SYNC_S.mode_0 + b] != _OSC:
                continue
            prev = s[SYNC_S.prev_along_0 + b]
            if prev * along[b] < 0 and abs(v_along[b]) > 0.02:
                frac = prev / (prev - along[b])
                tc = t - p[SYNC_P.dt] * (1 - frac)
                # A correction of the estimate can jump it back across zero right
                # after a crossing: a real crossing comes about half a period later.
                if s[SYNC_S.n_cross_0 + b] > 0 and tc - s[SYNC_S.cross_1_0 + b] < 0.3 * T:
                    continue
                record_crossing(s, b, tc, 1.0 if along[b] > 0 else -1.0)
                if n == 2:
                    _phase_pair(p, s, b, tc)
                else:
                    phase_sensed(p, s, n, b, tc)
    for b in range(n):
        s[SYNC_S.prev_along_0 + b] = along[b]
    # mode switches
    ready = True
    for b in range(n):
        dx, dy = est[b, 0] - s[SYNC_S.start_x_0 + b], est[b, 1] - s[SYNC_S.start_y_0 + b]
        near = math.sqrt(dx * dx + dy * dy) < p[SYNC_P.launch_tolerance]
        slow = math.sqrt(est[b, 2] * est[b, 2] + est[b, 3] * est[b, 3]) < 0.02
        ready = ready and near and slow
    if s[SYNC_S.mode_0] == _FORM and ready:
        s[SYNC_S.mode_0] = _OSC
        d = -np_sign(along[0])
        s[SYNC_S.direction_0] = d if d != 0 else 1.0
        s[SYNC_S.launch_time] = t
    for b in range(1, n):
        if s[SYNC_S.mode_0 + b] != _FORM or s[SYNC_S.mode_0] != _OSC:
            continue
        # two balls: release when ball 1 crosses the centre (as the thesis planned);
        # N >= 3: after ball 1's launch so that ball b crosses in turn, in the same sense
        if n == 2:
            go = s[SYNC_S.n_cross_0] > 0
        else:
            same = np_sign(s[SYNC_S.start_x_0 + b] * p[SYNC_P.ax_0 + b]
                         + s[SYNC_S.start_y_0 + b] * p[SYNC_P.ay_0 + b]) == \
                np_sign(s[SYNC_S.start_x_0] * p[SYNC_P.ax_0] + s[SYNC_S.start_y_0] * p[SYNC_P.ay_0])
            go = t - s[SYNC_S.launch_time] >= T * (b / (2 * n) + (0.0 if same else 0.5))
        if go:
            s[SYNC_S.mode_0 + b] = _OSC
            d = -np_sign(along[b])
            s[SYNC_S.direction_0 + b] = d if d != 0 else 1.0
    # the forces: PIDs on every ball every tick, then per mode
    err, hold, fy = buf[3 * n:5 * n], buf[5 * n:7 * n], buf[7 * n:]
    for b in range(n):
        err[2 * b] = s[SYNC_S.start_x_0 + b] - est[b, 0]
        err[2 * b + 1] = s[SYNC_S.start_y_0 + b] - est[b, 1]
    pid_step(p, SYNC_P.pid_hold, s, SYNC_S.pid_hold, 2 * n, err, hold)
    for b in range(n):
        err[b] = -across[b]
    pid_step(p, SYNC_P.pid_y, s, SYNC_S.pid_y, n, err, fy)
    for b in range(n):
        if s[SYNC_S.mode_0 + b] == _FORM:
            out[b, 0], out[b, 1] = hold[2 * b], hold[2 * b + 1]
            continue
        # The direction of motion flips only on a clear reversal (3 cm/s): near rest,
        # just after the launch, the estimate's noise must not turn the push around.
        if abs(v_along[b]) > 0.03:
            s[SYNC_S.direction_0 + b] = np_sign(v_along[b])
        fa = 0.0
        if math.sqrt(est[b, 0] * est[b, 0] + est[b, 1] * est[b, 1]) < p[SYNC_P.flat_radius]:
            fa = _speed_push(s[SYNC_S.direction_0 + b], v_along[b], s[SYNC_S.v_ref_0 + b],
                             p[SYNC_P.gain], p[SYNC_P.friction_b], p[SYNC_P.limit])
        out[b, 0] = fa * p[SYNC_P.ax_0 + b] + fy[b] * p[SYNC_P.qx_0 + b]
        out[b, 1] = fa * p[SYNC_P.ay_0 + b] + fy[b] * p[SYNC_P.qy_0 + b]
    s[SYNC_S.safety_active] += collision_filter(p[SYNC_P.d_safe], p[SYNC_P.horizon],
                                                p[SYNC_P.limit], est, out)


class SyncOscillation(Controller):
    """N balls (2 to 4) on their own axes, phases evenly spread (see the module docstring).

    Two balls: perpendicular axes a quarter period apart (Sec 5.7.1).  N balls
    on axes ``k 180/N`` deg (any axes may be given): ball k should cross the
    centre ``k T / (2 N)`` after ball 1, in the same sense along its axis.  For
    sinusoidal motion the balls then lie on a circle of diameter A through the
    centre (A: amplitude) at fixed chords A sin(pi/N) apart -- the arrangement
    that keeps them farthest apart; crossing in the opposite sense (the same
    timing modulo half a period) would bring neighbours to A sin(pi/N)/2.  So
    for N >= 3 the phase law compares crossings of the same sense over whole
    periods; for two balls both senses are equally safe, and the phase is
    compared modulo half a period as before.

    The per-tick law is :func:`sync_oscillation_law` (compiled, shared with the
    batched kernel); :meth:`law_params` and :meth:`law_state` are its vectors.
    """

    name = "sync_oscillation"
    MAX_BALLS = MAX_BALLS

    @dataclass(frozen=True)
    class Config:
        """Synchronised oscillation parameters.

        Attributes
        ----------
        speed_m_s : float
            Nominal flat-region speed v0 [m/s].
        axis_deg : tuple of float
            Oscillation axis of each ball [deg]; (0, 90): ball 1 along x, ball 2
            along y.  With N != 2 balls give N angles, e.g. (0, 60, 120).
        start_radius_m : float
            Distance of the start points from the centre on each axis [m].
        phase_gain : float
            Relative speed change per unit phase error (phase error in fractions of
            a period): dv/v0 = phase_gain * e + phase_integral_gain * sum(e).
        phase_integral_gain : float
            Integral action per crossing: removes the steady phase error that a
            proportional law keeps when the balls' natural periods differ
            (the tilt, the coils' mismatch).
        max_speed_change : float
            Cap of |dv/v0|.
        speed_gain_n_s_m : float
            Inner speed loop gain [N/(m/s)] for the 110 g reference ball (mass-scaled).
        launch_tolerance_m : float
            Ball 1 launches once all balls are this close to their start points.
        safety_margin_m : float
            The safety layer keeps the centres 2 r_b + this apart [m].
        safety_horizon_s : float
            How far ahead the safety layer extrapolates the balls' motion [s].
        pid_y : PIDGains
            Regulation across the axis.
        pid_hold : PIDGains
            Holding at the start points.
        """

        speed_m_s: float = 0.18
        axis_deg: tuple[float, ...] = (0.0, 90.0)
        start_radius_m: float = 0.035
        phase_gain: float = 1.0
        phase_integral_gain: float = 0.0
        max_speed_change: float = 0.25
        speed_gain_n_s_m: float = 5.0
        launch_tolerance_m: float = 0.003
        safety_margin_m: float = 0.01
        safety_horizon_s: float = 0.4
        pid_y: PIDGains = field(default_factory=PIDGains)
        pid_hold: PIDGains = field(default_factory=PIDGains)

    FORM, OSC = 0, 1

    def __init__(self, config: Config, ctx: ControlContext) -> None:
        super().__init__(config, ctx)
        n = ctx.n_balls
        if not 2 <= n <= self.MAX_BALLS:
            raise ParameterError(f"sync_oscillation needs 2 to {self.MAX_BALLS} balls, got {n}")
        if len(config.axis_deg) != n:
            raise ParameterError(f"controller.axis_deg needs one angle per ball ({n}), got "
                                 f"{config.axis_deg!r}")
        check_positive("controller.speed_m_s", config.speed_m_s)
        self.n = n
        self.axis, self.perp = oscillation_axes(config.axis_deg, n)
        _, period = ideal_oscillation(config.speed_m_s, ctx.surface, ctx.ball.mass_kg,
                                      ctx.ball.inertance_kg, ctx.gravity_m_s2)
        self.nominal_period = period
        self.limit = 0.2 * ctx.mass_scale
        self.safety = CollisionAvoidance(2 * ctx.ball.radius_m + config.safety_margin_m,
                                         config.safety_horizon_s, self.limit)
        self._p = self.law_params()
        self.reset()

    def law_params(self) -> np.ndarray:
        """The law's parameter vector (:data:`SYNC_P`)."""
        c, ctx, n = self.config, self.ctx, self.n
        v = np.zeros(len(SYNC_P))
        for name, val in dict(
                n=n, speed=c.speed_m_s, start_radius=c.start_radius_m,
                phase_gain=c.phase_gain, phase_integral_gain=c.phase_integral_gain,
                cap=c.max_speed_change, gain=c.speed_gain_n_s_m * ctx.mass_scale,
                launch_tolerance=c.launch_tolerance_m, limit=self.limit,
                flat_radius=ctx.flat_radius_m, friction_b=ctx.friction_b, dt=ctx.dt,
                period=self.nominal_period, d_safe=self.safety.d_safe,
                horizon=self.safety.horizon).items():
            v[getattr(SYNC_P, name)] = val
        for j, col in enumerate((SYNC_P.ax_0, SYNC_P.ay_0)):
            v[col:col + n] = self.axis[:, j]
        for j, col in enumerate((SYNC_P.qx_0, SYNC_P.qy_0)):
            v[col:col + n] = self.perp[:, j]
        v[SYNC_P.pid_y:SYNC_P.pid_y + len(PIDP)] = pid_params(c.pid_y, ctx.dt,
                                                              ctx.pitch_m, ctx.mass_scale)
        v[SYNC_P.pid_hold:SYNC_P.pid_hold + len(PIDP)] = pid_params(c.pid_hold, ctx.dt,
                                                                    ctx.pitch_m, ctx.mass_scale)
        return v

    def law_state(self) -> np.ndarray:
        """The law's initial state (:data:`SYNC_S`): every ball forming up."""
        s = np.zeros(len(SYNC_S))
        s[SYNC_S.launch_time] = np.nan
        for name in ("last_plus_0", "last_minus_0"):
            col = getattr(SYNC_S, name)
            s[col:col + MAX_BALLS] = np.nan
        s[SYNC_S.v_ref_0:SYNC_S.v_ref_0 + self.n] = self.config.speed_m_s
        return s

    def reset(self) -> None:
        """Back to the formation phase."""
        self._s = self.law_state()

    def _ball(self, name: str) -> np.ndarray:
        col = getattr(SYNC_S, name + "_0")
        return self._s[col:col + self.n].copy()

    @property
    def mode(self) -> np.ndarray:
        """FORM or OSC per ball."""
        return self._ball("mode").astype(int)

    @property
    def direction(self) -> np.ndarray:
        """Direction of motion pushed along each axis (+-1; 0 before the launch)."""
        return self._ball("direction")

    @property
    def start(self) -> np.ndarray | None:
        """The start points (N, 2) [m] (None before the first tick)."""
        if not self._s[SYNC_S.started]:
            return None
        return np.column_stack([self._ball("start_x"), self._ball("start_y")])

    @property
    def launch_time(self) -> float | None:
        """Ball 1's launch [s] (None: not yet)."""
        t = float(self._s[SYNC_S.launch_time])
        return None if math.isnan(t) else t

    @property
    def phase_errors(self) -> np.ndarray:
        """e_b of ball b against ball 1 [periods]."""
        return self._ball("phase_error")

    @property
    def phase_integrals(self) -> np.ndarray:
        """The phase integrals per ball."""
        return self._ball("phase_integral")

    @property
    def v_ref(self) -> np.ndarray:
        """The speed references [m/s]."""
        return self._ball("v_ref")

    @property
    def crossing_counts(self) -> np.ndarray:
        """Centre crossings counted per ball."""
        return self._ball("n_cross").astype(int)

    @property
    def phase_error(self) -> float:
        """The latest phase error [periods]: ball 2's for two balls, else the largest."""
        e = self.phase_errors
        if self.n == 2:
            return float(e[1])
        return float(e[np.argmax(np.abs(e))])

    @property
    def phase_integral(self) -> float:
        """Ball 2's phase integral (two balls)."""
        return float(self.phase_integrals[1])

    def _record_crossing(self, b: int, tc: float, sense: float) -> None:
        """Book a centre crossing of ball b at tc [s] (sense +-1) without the phase law."""
        record_crossing(self._s, b, float(tc), float(sense))

    def _update_phase_sensed(self, b: int, tc: float) -> None:
        """N >= 3: the phase law after ball b's booked crossing at tc [s]."""
        phase_sensed(self._p, self._s, self.n, b, float(tc))

    def compute(self, t: float, estimate: np.ndarray) -> np.ndarray:
        """Formation, launch, then the phase-locked speed loops; safety-filtered."""
        out = np.empty((self.n, 2))
        before = self._s[SYNC_S.safety_active]
        sync_oscillation_law(self._p, self._s, float(t),
                             np.ascontiguousarray(estimate[:, :4], dtype=float), out)
        self.safety.active += int(self._s[SYNC_S.safety_active] - before)
        return out


declare(SyncOscillation.Config,
        speed_m_s=Spec("m/s", gt=0, plausible=(0, 2.0)), axis_deg=AXIS_DEG_SPEC,
        start_radius_m=Spec("m", ge=0, plausible=(0, 0.5)),
        phase_gain=Spec("-", plausible=(-100.0, 100.0)),
        phase_integral_gain=Spec("-", plausible=(-100.0, 100.0)),
        max_speed_change=Spec("-", ge=0, plausible=(0, 1.0)),
        speed_gain_n_s_m=Spec("N s/m", ge=0, plausible=(0, 1e3)),
        launch_tolerance_m=Spec("m", ge=0, plausible=(0, 0.1)),
        safety_margin_m=Spec("m", ge=0, plausible=(0, 0.1)),
        safety_horizon_s=Spec("s", ge=0, plausible=(0, 10.0)))
