"""Controllers for the tasks beyond one oscillating ball (Sec 5.7, assignment task 4).

* :class:`SyncOscillation` -- two balls oscillating along perpendicular axes a
  quarter period apart, passing the centre without meeting: the cascade the
  thesis proposed (Sec 5.7.1) and did not build.  Inner loop per ball: a
  proportional *speed* loop with friction feed-forward, pushing only in the
  flat region, plus PID across the axis; outer loop: a phase-locking law that
  measures the timing of the centre crossings and speeds one ball up while
  slowing the other down (the period falls with speed, T ~ 4R/v + const).
  Start-up from arbitrary positions without a hand: both balls first form up
  at rest on their axes (ball 1 at +-35 mm on x, ball 2 at +-35 mm on y), ball
  1 is launched, and ball 2 is released when ball 1 crosses the centre -- when
  a ball at rest at its start point is, in phase terms, at its turning point.
* :class:`TrajectoryTracking` -- follow a planned reachable trajectory
  (:mod:`magman.planning`) with force feed-forward and PID on both axes.
* :class:`ExitVelocity` -- launch the ball out of the actuated area at the
  speed and direction that make it climb the slope to a requested height
  (shooting on the model), catch it when it returns, repeat.

Multi-ball controllers pass their forces through :class:`CollisionAvoidance`,
a predictive repulsion on pairs heading for a collision.  Forces in N, positions in
m; PID gains as everywhere in coil diameters (see :mod:`magman.control`).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import numpy as np

from magman.control import (
    AXIS_DEG_SPEC,
    PID,
    ControlContext,
    Controller,
    ideal_oscillation,
    oscillation_axes,
    rowdot,
)
from magman.params import ParameterError, PIDGains, PlantParams, check_positive
from magman.planning import (
    circle_path,
    exit_speed_for_height,
    figure_eight_path,
    time_parametrise,
)
from magman.schema import Spec, declare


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
    tried first: it braked the balls in normal synchronised passes.)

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
        pos, vel = estimate[:, :2], estimate[:, 2:4]
        n_b = pos.shape[0]
        for i in range(n_b):
            for j in range(i + 1, n_b):
                r = pos[j] - pos[i]
                vr = vel[j] - vel[i]
                tau = float(np.clip(-(r @ vr) / (vr @ vr + 1e-12), 0.0, self.horizon))
                c = r + vr * tau
                d_min = float(np.hypot(*c))
                if d_min >= self.d_safe:
                    continue
                n = c / d_min if d_min > 1e-6 else r / max(float(np.hypot(*r)), 1e-9)
                push = self.limit * (self.d_safe - d_min) / self.d_safe * (1 - tau / self.horizon)
                f[i] -= push * n
                f[j] += push * n
                self.active += 1
        return f


def _speed_push(direction: float, v_along: float, v_ref: float, gain: float, friction_b: float,
                limit: float) -> float:
    """Inner speed loop along the direction of motion: feed-forward b v_ref + P on |v|."""
    speed = direction * v_along
    return direction * float(np.clip(friction_b * v_ref + gain * (v_ref - speed), -limit, limit))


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
    """

    name = "sync_oscillation"
    MAX_BALLS = 4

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
        self.reset()

    def reset(self) -> None:
        """Back to the formation phase."""
        c, ctx, n = self.config, self.ctx, self.n
        self.pid_y = PID(c.pid_y, ctx.dt, ctx.pitch_m, n, ctx.mass_scale)
        self.pid_hold = PID(c.pid_hold, ctx.dt, ctx.pitch_m, 2 * n, ctx.mass_scale)
        self.mode = np.full(n, self.FORM)
        self.start: np.ndarray | None = None
        self.direction = np.zeros(n)
        self.prev_along: np.ndarray | None = None
        self.crossings: list[list[float]] = [[] for _ in range(n)]
        self.senses: list[list[float]] = [[] for _ in range(n)]
        self.launch_time: float | None = None
        self.phase_errors = np.zeros(n)  # e_b of ball b against ball 1 [periods]
        self.phase_integrals = np.zeros(n)
        self.v_ref = np.full(n, c.speed_m_s)

    @property
    def phase_error(self) -> float:
        """The latest phase error [periods]: ball 2's for two balls, else the largest."""
        if self.n == 2:
            return float(self.phase_errors[1])
        return float(self.phase_errors[np.argmax(np.abs(self.phase_errors))])

    @property
    def phase_integral(self) -> float:
        """Ball 2's phase integral (two balls)."""
        return float(self.phase_integrals[1])

    def _crossing_updates(self, t: float, along: np.ndarray, v_along: np.ndarray) -> None:
        if self.prev_along is None:
            self.prev_along = along.copy()
            return
        for b in range(self.n):
            if self.mode[b] != self.OSC:
                continue
            if self.prev_along[b] * along[b] < 0 and abs(v_along[b]) > 0.02:
                frac = self.prev_along[b] / (self.prev_along[b] - along[b])
                tc = t - self.ctx.dt * (1 - frac)
                # A correction of the estimate can jump it back across zero right
                # after a crossing: a real crossing comes about half a period later.
                own = self.crossings[b]
                if own and tc - own[-1] < 0.3 * self.nominal_period:
                    continue
                own.append(tc)
                self.senses[b].append(1.0 if along[b] > 0 else -1.0)
                if self.n == 2:
                    self._update_phase_pair(b, tc)
                else:
                    self._update_phase_sensed(b, tc)
        self.prev_along = along.copy()

    def _own_period(self, b: int) -> float:
        """Ball b's last whole period (robust to unequal half periods), clamped [s]."""
        own = self.crossings[b]
        full = own[-1] - own[-3] if len(own) >= 3 else self.nominal_period
        return min(max(full, 0.5 * self.nominal_period), 2.0 * self.nominal_period)

    def _update_phase_pair(self, b: int, tc: float) -> None:
        """Two balls: ball 2 half a half-period after ball 1, modulo half a period."""
        other = self.crossings[1 - b]
        if not other:
            return
        own = self.crossings[b]
        # the mean of the last two half periods: a tilted bowl makes them unequal
        if len(own) >= 3:
            half = 0.5 * (own[-1] - own[-3])
        elif len(own) == 2:
            half = own[-1] - own[-2]
        else:
            half = 0.5 * self.nominal_period
        half = min(max(half, 0.25 * self.nominal_period), self.nominal_period)
        # Ball 2 should cross half a half-period after ball 1; e > 0: ball 2 is late.
        lag = (tc - other[-1]) / half - 0.5
        lag = (lag + 0.5) % 1.0 - 0.5
        self._set_error(1, 0.5 * lag if b == 1 else -0.5 * lag)  # in periods

    def _update_phase_sensed(self, b: int, tc: float) -> None:
        """N >= 3: ball k crosses k T/(2N) after ball 1's crossing of the same sense."""
        sense = self.senses[b][-1]

        def last_same(k: int) -> float | None:
            for tk, sk in zip(reversed(self.crossings[k]), reversed(self.senses[k]),
                              strict=True):
                if sk == sense:
                    return tk
            return None

        if b > 0:
            ref = last_same(0)
            if ref is not None:
                lag = (tc - ref) / self._own_period(b) - b / (2 * self.n)
                self._set_error(b, (lag + 0.5) % 1.0 - 0.5)
            return
        period = self._own_period(0)
        for k in range(1, self.n):
            ref = last_same(k)
            if ref is not None:
                lag = (tc - ref) / period - (1.0 - k / (2 * self.n))
                self._set_error(k, -((lag + 0.5) % 1.0 - 0.5))

    def _set_error(self, k: int, e: float) -> None:
        """Record ball k's phase error e [periods] (> 0: late) and update the speed references."""
        c = self.config
        cap = c.max_speed_change
        self.phase_errors[k] = e
        self.phase_integrals[k] = float(np.clip(self.phase_integrals[k]
                                                + c.phase_integral_gain * e, -cap, cap))
        rel = np.clip(c.phase_gain * self.phase_errors + self.phase_integrals, -cap, cap)
        rel[0] = 0.0
        # followers speed up when late; ball 1 gives way by their mean (two balls: -rel_2)
        self.v_ref = c.speed_m_s * (1.0 + rel)
        self.v_ref[0] = c.speed_m_s * (1.0 - float(np.clip(rel[1:].sum() / (self.n - 1),
                                                           -cap, cap)))

    def _formation_sides(self, pos: np.ndarray) -> np.ndarray:
        """N >= 3: the start side on each axis whose paths keep the balls farthest apart.

        Each ball goes to +-start_radius on its own axis; of the 2^N choices, take
        the one whose straight paths, travelled in step, have the largest
        smallest distance between any two balls (ties: the shorter total path).
        Nearest sides alone make paths cross (measured: 7 contacts in one of four
        seeds while forming up).
        """
        r = self.config.start_radius_m
        tau = np.linspace(0.0, 1.0, 21)[:, None, None]
        best, best_key = None, None
        for sides in itertools.product((1.0, -1.0), repeat=self.n):
            start = np.array(sides)[:, None] * r * self.axis
            path = pos[None] + tau * (start - pos)[None]  # (21, N, 2)
            gaps = np.linalg.norm(path[:, :, None] - path[:, None], axis=3)
            gaps += np.eye(self.n)[None] * 1e9
            key = (round(float(gaps.min()), 4), -float(np.linalg.norm(start - pos, axis=1).sum()))
            if best_key is None or key > best_key:
                best, best_key = np.array(sides), key
        return best

    def _release_delay(self, b: int) -> float:
        """N >= 3: wait after ball 1's launch so that ball b crosses in turn, same sense [s]."""
        same_side = np.sign(self.start[b] @ self.axis[b]) == np.sign(self.start[0] @ self.axis[0])
        return self.nominal_period * (b / (2 * self.n) + (0.0 if same_side else 0.5))

    def compute(self, t: float, estimate: np.ndarray) -> np.ndarray:
        """Formation, launch, then the phase-locked speed loops; safety-filtered."""
        c, ctx, n = self.config, self.ctx, self.n
        pos, vel = estimate[:, :2], estimate[:, 2:4]
        along = rowdot(pos, self.axis)
        across = rowdot(pos, self.perp)
        v_along = rowdot(vel, self.axis)
        if self.start is None:
            side = np.where(along >= 0, 1.0, -1.0)
            if n > 2:
                side = self._formation_sides(pos)
            self.start = side[:, None] * c.start_radius_m * self.axis
        self._crossing_updates(t, along, v_along)

        # mode switches
        near = np.linalg.norm(pos - self.start, axis=1) < c.launch_tolerance_m
        slow = np.linalg.norm(vel, axis=1) < 0.02
        if self.mode[0] == self.FORM and np.all(near & slow):
            self.mode[0] = self.OSC
            self.direction[0] = -np.sign(along[0]) or 1.0
            self.launch_time = t
        for b in range(1, n):
            if self.mode[b] != self.FORM or self.mode[0] != self.OSC:
                continue
            # two balls: release when ball 1 crosses the centre (as the thesis planned)
            go = bool(self.crossings[0]) if n == 2 else \
                t - self.launch_time >= self._release_delay(b)
            if go:
                self.mode[b] = self.OSC
                self.direction[b] = -np.sign(along[b]) or 1.0

        f = np.zeros((n, 2))
        hold = self.pid_hold.update((self.start - pos).ravel()).reshape(n, 2)
        fy = self.pid_y.update(-across)
        inside = np.linalg.norm(pos, axis=1) < ctx.flat_radius_m
        for b in range(n):
            if self.mode[b] == self.FORM:
                f[b] = hold[b]
                continue
            # The direction of motion flips only on a clear reversal (3 cm/s): near rest,
            # just after the launch, the estimate's noise must not turn the push around.
            if abs(v_along[b]) > 0.03:
                self.direction[b] = np.sign(v_along[b])
            fa = 0.0
            if inside[b]:
                fa = _speed_push(self.direction[b], v_along[b], self.v_ref[b],
                                 c.speed_gain_n_s_m * ctx.mass_scale, ctx.friction_b,
                                 self.limit)
            f[b] = fa * self.axis[b] + fy[b] * self.perp[b]
        return self.safety.filter(estimate, f)


class TrajectoryTracking(Controller):
    """Follow a planned reachable trajectory: force feed-forward plus PID on both axes."""

    name = "trajectory_tracking"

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
        self.trajectory = time_parametrise(path, ctx.field, ctx.ball, ctx.friction_b,
                                           config.margin, config.v_cap_m_s,
                                           ctx.exclusion_radius_m)
        self.reset()

    def reset(self) -> None:
        """Reset the PIDs."""
        self.pid = PID(self.config.pid, self.ctx.dt, self.ctx.pitch_m, 2 * self.ctx.n_balls,
                       self.ctx.mass_scale)

    def _ref(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        tau = t - self.config.lead_in_s
        if tau < 0:
            p, _, _ = self.trajectory(0.0)
            return p, np.zeros(2), np.zeros(2)
        return self.trajectory(tau)

    def reference_positions(self, t: float) -> np.ndarray:
        """The planned position for every ball (B, 2) [m]."""
        return np.tile(self._ref(t)[0], (self.ctx.n_balls, 1))

    def compute(self, t: float, estimate: np.ndarray) -> np.ndarray:
        """Feed-forward I a_ref + b v_ref plus PID on the position error."""
        p, v, a = self._ref(t)
        ff = self.ctx.ball.inertance_kg * a + self.ctx.friction_b * v
        fb = self.pid.update((p[None, :] - estimate[:, :2]).ravel()).reshape(-1, 2)
        return ff[None, :] + fb


class ExitVelocity(Controller):
    """Launch the ball off the actuated area so that it climbs to requested heights."""

    name = "exit_velocity"

    @dataclass(frozen=True)
    class Config:
        """Exit-velocity parameters.

        Attributes
        ----------
        heights_m : tuple of float
            Requested peak heights of the ball's centre, one per launch [m].
        direction_deg : float
            Launch direction [deg].
        start_radius_m : float
            The ball starts at rest this far behind the centre [m]; the coils can
            hold it only over the array (<= 37.5 mm on the axes).
        release_radius_m : float
            Where the planned speed ramp should reach the release speed [m];
            the ball is released once its speed suffices, the rest is ballistic.
        hold_s : float
            Time at rest at the start point before each launch [s].
        speed_gain_n_s_m : float
            Speed loop gain [N/(m/s)] for the 110 g reference ball (mass-scaled).
        ramp_fraction : float
            The planned speed ramp reaches the release speed after this fraction of
            the push distance (constant acceleration, fed forward).
        force_limit_n : float
            Saturation of the push [N] (110 g reference ball; mass-scaled).
        pid_hold : PIDGains
            Holding and catching.
        pid_y : PIDGains
            Regulation across the launch direction during the push.
        """

        heights_m: tuple[float, ...] = (0.004, 0.006)
        direction_deg: float = 0.0
        start_radius_m: float = 0.035
        release_radius_m: float = 0.035
        hold_s: float = 1.5
        speed_gain_n_s_m: float = 2.0
        ramp_fraction: float = 0.5
        force_limit_n: float = 0.3
        pid_hold: PIDGains = field(default_factory=PIDGains)
        pid_y: PIDGains = field(default_factory=PIDGains)

    HOLD, PUSH, COAST, DONE = 0, 1, 2, 3

    def __init__(self, config: Config, ctx: ControlContext) -> None:
        super().__init__(config, ctx)
        if ctx.n_balls != 1:
            raise ParameterError("exit_velocity controls one ball")
        if not config.heights_m:
            raise ParameterError("controller.heights_m needs at least one height")
        if ctx.field is None:
            raise ParameterError("exit_velocity needs the coil model in the context")
        a = math.radians(config.direction_deg)
        self.axis = np.array([math.cos(a), math.sin(a)])
        self.perp = np.array([-self.axis[1], self.axis[0]])
        plant = PlantParams(friction_b=ctx.friction_b)
        # Speed needed on entering the slope (at the flat radius R), by shooting; on the
        # flat part with the coils off, viscous friction lowers the speed linearly with
        # distance, dv/ds = -b/I, so from a point s before R the ball needs
        # v_R + (b/I)(R - s).  The push releases the ball as soon as its speed reaches
        # that line (or at the last point it may, 5 mm before R).
        self.entry_speeds = [exit_speed_for_height(h, ctx.surface, ctx.ball, plant, ctx.field,
                                                   config.direction_deg, ctx.flat_radius_m)
                             for h in config.heights_m]
        self.decel_per_m = ctx.friction_b / ctx.ball.inertance_kg
        self.speeds = [self.needed_speed(i, config.release_radius_m)
                       for i in range(len(config.heights_m))]
        self.limit = config.force_limit_n * ctx.mass_scale
        distance = config.release_radius_m + config.start_radius_m
        # constant acceleration of the planned ramp, per launch [m/s^2]
        self.accel = [v * v / (2.0 * config.ramp_fraction * distance) for v in self.speeds]
        self.reset()

    def needed_speed(self, launch: int, along: float) -> float:
        """Speed [m/s] the ball needs at ``along`` metres from the centre (coils off after)."""
        return self.entry_speeds[launch] + self.decel_per_m * (self.ctx.flat_radius_m - along)

    def reset(self) -> None:
        """Start over with the first launch."""
        c, ctx = self.config, self.ctx
        self.pid_hold = PID(c.pid_hold, ctx.dt, ctx.pitch_m, 2, ctx.mass_scale)
        self.pid_y = PID(c.pid_y, ctx.dt, ctx.pitch_m, 1, ctx.mass_scale)
        self.phase = self.HOLD
        self.launch = 0
        self.hold_since: float | None = None
        self.left_flat = False

    def compute(self, t: float, estimate: np.ndarray) -> np.ndarray:
        """Hold, push to the release speed, coast, catch; repeat per requested height."""
        c, ctx = self.config, self.ctx
        pos, vel = estimate[0, :2], estimate[0, 2:4]
        along, across = float(pos @ self.axis), float(pos @ self.perp)
        v_along = float(vel @ self.axis)
        start = -c.start_radius_m * self.axis
        rho = float(np.hypot(*pos))
        if self.phase in (self.HOLD, self.DONE):
            target = start if self.phase == self.HOLD else np.zeros(2)
            f = self.pid_hold.update(target - pos)
            settled = np.hypot(*(pos - target)) < 0.002 and np.hypot(*vel) < 0.01
            if self.phase == self.HOLD:
                if settled and self.hold_since is None:
                    self.hold_since = t
                if self.hold_since is not None and t - self.hold_since >= c.hold_s:
                    self.phase = self.PUSH
                    self.pid_y.reset()
            return f[None, :]
        if self.phase == self.PUSH:
            late = along >= self.ctx.flat_radius_m - 0.005
            fast = along > 0.0 and v_along >= self.needed_speed(self.launch, along)
            if late or fast:
                self.phase = self.COAST
                self.left_flat = False
                return np.zeros((1, 2))
            # planned ramp v_ref(s) = sqrt(2 a (s - s0)) up to the release speed, with its
            # acceleration fed forward and a P loop on the speed error
            v_rel, acc = self.speeds[self.launch], self.accel[self.launch]
            ramp = math.sqrt(max(2.0 * acc * (along + c.start_radius_m), 0.0))
            v_ref = min(v_rel, ramp)
            a_ff = acc if ramp < v_rel else 0.0
            fa = float(np.clip(ctx.ball.inertance_kg * a_ff + ctx.friction_b * v_along
                               + c.speed_gain_n_s_m * ctx.mass_scale * (v_ref - v_along),
                               -self.limit, self.limit))
            fy = self.pid_y.update(np.array([-across]))[0]
            return (fa * self.axis + fy * self.perp)[None, :]
        # COAST: coils off until the ball is back in the flat region, moving inward
        if rho > ctx.flat_radius_m:
            self.left_flat = True
        if self.left_flat and rho < ctx.flat_radius_m - 0.005 and v_along < 0:
            self.launch += 1
            self.phase = self.HOLD if self.launch < len(self.speeds) else self.DONE
            self.hold_since = None
            self.pid_hold.reset()
        return np.zeros((1, 2))


TASK_CONTROLLERS: dict[str, type[Controller]] = {
    c.name: c for c in (SyncOscillation, TrajectoryTracking, ExitVelocity)}
"""Task controllers by scenario ``kind``."""


# -- the ranges of the tasks' [controller] keys (magman.schema) ----------------------------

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
declare(TrajectoryTracking.Config,
        path=Spec(choices=("circle", "figure_eight")),
        size_m=Spec("m", gt=0, plausible=(0, 0.5)),
        margin=Spec("-", gt=0, le=1.0),
        v_cap_m_s=Spec("m/s", gt=0, plausible=(0, 5.0)),
        lead_in_s=Spec("s", ge=0, plausible=(0, 1e3)))
declare(ExitVelocity.Config,
        heights_m=Spec("m", gt=0, min_items=1, plausible=(0, 0.1)),
        direction_deg=Spec("deg", plausible=(-360.0, 360.0)),
        start_radius_m=Spec("m", ge=0, plausible=(0, 0.5)),
        release_radius_m=Spec("m", ge=0, plausible=(0, 0.5)),
        hold_s=Spec("s", ge=0, plausible=(0, 100.0)),
        speed_gain_n_s_m=Spec("N s/m", ge=0, plausible=(0, 1e3)),
        ramp_fraction=Spec("-", gt=0, le=1.0),
        force_limit_n=Spec("N", gt=0, plausible=(0, 10.0)))
