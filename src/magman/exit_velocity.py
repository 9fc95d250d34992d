"""Exit-velocity control: launch a ball off the actuated area to climb to requested heights.

:class:`ExitVelocity` launches the ball out of the actuated area at the speed
and direction that make it climb the slope to a requested height (shooting on
the model at construction), catches it when it returns, and repeats.  Forces
in N, positions in m; PID gains in coil diameters (see :mod:`magman.control`).
Its law, :func:`exit_velocity_law`, is the one implementation: the object and
the batched kernel call it on the vectors laid out by :data:`EXIT_P` and
:data:`EXIT_S`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numba as nb
import numpy as np

from magman.control import (
    PIDP,
    ControlContext,
    Controller,
    np_clip,
    pid_params,
    pid_reset,
    pid_step,
    py_max,
    py_min,
)
from magman.layouts import layout
from magman.params import ParameterError, PIDGains, PlantParams
from magman.planning import (
    exit_speed_for_height,
)
from magman.schema import Spec, declare
from magman.unmanaged import unmanaged

EXIT_P = layout("ExitVelocityParams", (
    ("axis_x", "-", "launch direction, x"),
    ("axis_y", "-", "launch direction, y"),
    ("perp_x", "-", "its normal, x"),
    ("perp_y", "-", "its normal, y"),
    ("start_radius", "m", "start point behind the centre"),
    ("hold_s", "s", "time at rest before each launch"),
    ("flat_radius", "m", "flat radius R"),
    ("inertance", "kg", "ball inertance (acceleration feed-forward)"),
    ("friction_b", "kg/s", "viscous friction (friction feed-forward)"),
    ("gain", "N s/m", "speed loop gain, mass-scaled"),
    ("limit", "N", "push saturation, mass-scaled"),
    ("decel_per_m", "1/s", "b / I: speed lost per metre on the flat part"),
    ("n_launches", "-", "requested heights"),
    ("pid_hold", "-", "holding PID: len(PIDP) columns from here"),
) + tuple((f"pid_hold_{j}", "-", "holding PID") for j in range(1, len(PIDP))) + (
    ("pid_y", "-", "across-axis PID: len(PIDP) columns from here"),
) + tuple((f"pid_y_{j}", "-", "across-axis PID") for j in range(1, len(PIDP))))
"""Columns of :class:`ExitVelocity`'s law parameters; then per launch i, at
``len(EXIT_P) + 3 i``: the entry speed at R, the release speed, the ramp's acceleration."""

EXIT_S = layout("ExitVelocityState", (
    ("phase", "-", "HOLD, PUSH, COAST or DONE"),
    ("launch", "-", "index of the current launch"),
    ("hold_since", "s", "when the ball settled at the start point (NaN: not yet)"),
    ("left_flat", "-", "1: the ball has left the flat region since the release"),
    ("pid_hold", "-", "holding PID state: 1 + 3 * 2 columns from here"),
) + tuple((f"pid_hold_{j}", "-", "holding PID state") for j in range(1, 7)) + (
    ("pid_y", "-", "across-axis PID state: 1 + 3 columns from here"),
) + tuple((f"pid_y_{j}", "-", "across-axis PID state") for j in range(1, 4)))
"""Columns of :class:`ExitVelocity`'s law state."""


@nb.njit(cache=True)
def needed_speed(entry: float, decel_per_m: float, flat_radius: float, along: float
                 ) -> float:  # pragma: no cover - compiled
    """Speed [m/s] needed at ``along`` [m] to enter the slope at R with ``entry`` [m/s].

    Coils off after, viscous friction on the flat part: v_R + (b/I)(R - s).
    """
    return entry + decel_per_m * (flat_radius - along)


@nb.njit(cache=True)
def exit_velocity_law(p: np.ndarray, s: np.ndarray, t: float, est: np.ndarray,
                      out: np.ndarray) -> None:  # pragma: no cover - compiled
    """:meth:`ExitVelocity.compute` at t [s]: forces ``out`` (1, 2) [N] from ``est`` (1, 4).

    ``p`` the law's parameters (:data:`EXIT_P`, then the launches), ``s`` its
    state (:data:`EXIT_S`), advanced in place.
    """
    p, s, est, out = unmanaged((p, s, est, out))  # held by the caller: unmanaged
    ax, ay, qx, qy = p[EXIT_P.axis_x], p[EXIT_P.axis_y], p[EXIT_P.perp_x], p[EXIT_P.perp_y]
    sr, flat = p[EXIT_P.start_radius], p[EXIT_P.flat_radius]
    px, py, vx, vy = est[0, 0], est[0, 1], est[0, 2], est[0, 3]
    along, across = px * ax + py * ay, px * qx + py * qy
    v_along = vx * ax + vy * ay
    rho = math.hypot(px, py)
    phase = int(s[EXIT_S.phase])
    err = np.empty(2)
    fo = np.empty(2)
    if phase == 0 or phase == 3:  # HOLD, DONE
        tx, ty = (-sr * ax, -sr * ay) if phase == 0 else (0.0, 0.0)
        err[0], err[1] = tx - px, ty - py
        pid_step(p, EXIT_P.pid_hold, s, EXIT_S.pid_hold, 2, err, fo)
        out[0, 0], out[0, 1] = fo[0], fo[1]
        settled = math.hypot(px - tx, py - ty) < 0.002 and math.hypot(vx, vy) < 0.01
        if phase == 0:
            if settled and math.isnan(s[EXIT_S.hold_since]):
                s[EXIT_S.hold_since] = t
            if not math.isnan(s[EXIT_S.hold_since]) and \
                    t - s[EXIT_S.hold_since] >= p[EXIT_P.hold_s]:
                s[EXIT_S.phase] = 1.0
                pid_reset(s, EXIT_S.pid_y, 1)
        return
    out[0, 0], out[0, 1] = 0.0, 0.0
    launch = int(s[EXIT_S.launch])
    if phase == 1:  # PUSH
        late = along >= flat - 0.005
        fast = along > 0.0 and v_along >= needed_speed(
            p[len(EXIT_P) + 3 * launch], p[EXIT_P.decel_per_m], flat, along)
        if late or fast:
            s[EXIT_S.phase] = 2.0
            s[EXIT_S.left_flat] = 0.0
            return
        # planned ramp v_ref(s) = sqrt(2 a (s - s0)) up to the release speed, with its
        # acceleration fed forward and a P loop on the speed error
        v_rel, acc = p[len(EXIT_P) + 3 * launch + 1], p[len(EXIT_P) + 3 * launch + 2]
        ramp = math.sqrt(py_max(2.0 * acc * (along + sr), 0.0))
        v_ref = py_min(v_rel, ramp)
        a_ff = acc if ramp < v_rel else 0.0
        lim = p[EXIT_P.limit]
        fa = np_clip(p[EXIT_P.inertance] * a_ff + p[EXIT_P.friction_b] * v_along
                   + p[EXIT_P.gain] * (v_ref - v_along), -lim, lim)
        err[0] = -across
        pid_step(p, EXIT_P.pid_y, s, EXIT_S.pid_y, 1, err, fo)
        fy = fo[0]
        out[0, 0], out[0, 1] = fa * ax + fy * qx, fa * ay + fy * qy
        return
    # COAST: coils off until the ball is back in the flat region, moving inward
    if rho > flat:
        s[EXIT_S.left_flat] = 1.0
    if s[EXIT_S.left_flat] != 0 and rho < flat - 0.005 and v_along < 0:
        s[EXIT_S.launch] = launch + 1
        s[EXIT_S.phase] = 0.0 if launch + 1 < int(p[EXIT_P.n_launches]) else 3.0
        s[EXIT_S.hold_since] = np.nan
        pid_reset(s, EXIT_S.pid_hold, 2)


_SPEEDS: dict[tuple, float] = {}
_SPEEDS_KEPT = 256


def _entry_speed(height_m: float, ctx: ControlContext, plant: PlantParams,
                 direction_deg: float) -> float:
    # exit_speed_for_height is deterministic in its inputs and shoots for about 6 ms:
    # the members of a batch or a sweep with the same platform share the answer
    f, srf = ctx.field, ctx.surface
    key = (height_m, srf.kind, np.asarray(srf.params).tobytes(), ctx.ball, plant,
           f.coil_xy.tobytes(), f.strength, f.depth_m, direction_deg, ctx.flat_radius_m)
    v = _SPEEDS.get(key)
    if v is None:
        v = exit_speed_for_height(height_m, srf, ctx.ball, plant, f, direction_deg,
                                  ctx.flat_radius_m)
        if len(_SPEEDS) >= _SPEEDS_KEPT:
            _SPEEDS.pop(next(iter(_SPEEDS)))
        _SPEEDS[key] = v
    return v


class ExitVelocity(Controller):
    """Launch the ball off the actuated area so that it climbs to requested heights.

    The per-tick law is :func:`exit_velocity_law` (compiled, shared with the
    batched kernel); the speeds found by shooting at construction are its
    parameters (:meth:`law_params`).
    """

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
        self.entry_speeds = [_entry_speed(h, ctx, plant, config.direction_deg)
                             for h in config.heights_m]
        self.decel_per_m = ctx.friction_b / ctx.ball.inertance_kg
        self.speeds = [self.needed_speed(i, config.release_radius_m)
                       for i in range(len(config.heights_m))]
        self.limit = config.force_limit_n * ctx.mass_scale
        distance = config.release_radius_m + config.start_radius_m
        # constant acceleration of the planned ramp, per launch [m/s^2]
        self.accel = [v * v / (2.0 * config.ramp_fraction * distance) for v in self.speeds]
        self._p = self.law_params()
        self.reset()

    def needed_speed(self, launch: int, along: float) -> float:
        """Speed [m/s] the ball needs at ``along`` metres from the centre (coils off after)."""
        return needed_speed(self.entry_speeds[launch], self.decel_per_m,
                            self.ctx.flat_radius_m, float(along))

    def law_params(self) -> np.ndarray:
        """The law's parameter vector (:data:`EXIT_P`, then 3 per launch)."""
        c, ctx = self.config, self.ctx
        base = dict(axis_x=self.axis[0], axis_y=self.axis[1], perp_x=self.perp[0],
                    perp_y=self.perp[1], start_radius=c.start_radius_m, hold_s=c.hold_s,
                    flat_radius=ctx.flat_radius_m, inertance=ctx.ball.inertance_kg,
                    friction_b=ctx.friction_b, gain=c.speed_gain_n_s_m * ctx.mass_scale,
                    limit=self.limit, decel_per_m=self.decel_per_m,
                    n_launches=len(self.speeds))
        v = [base.get(name, 0.0) for name in EXIT_P._fields]
        v[EXIT_P.pid_hold:EXIT_P.pid_hold + len(PIDP)] = pid_params(c.pid_hold, ctx.dt,
                                                                    ctx.pitch_m, ctx.mass_scale)
        v[EXIT_P.pid_y:EXIT_P.pid_y + len(PIDP)] = pid_params(c.pid_y, ctx.dt,
                                                              ctx.pitch_m, ctx.mass_scale)
        for e, r, a in zip(self.entry_speeds, self.speeds, self.accel, strict=True):
            v += [e, r, a]
        return np.array(v, dtype=float)

    def law_state(self) -> np.ndarray:
        """The law's initial state (:data:`EXIT_S`): holding for the first launch."""
        s = np.zeros(len(EXIT_S))
        s[EXIT_S.hold_since] = np.nan
        return s

    def reset(self) -> None:
        """Start over with the first launch."""
        self._s = self.law_state()

    @property
    def phase(self) -> int:
        """HOLD, PUSH, COAST or DONE."""
        return int(self._s[EXIT_S.phase])

    @property
    def launch(self) -> int:
        """Index of the current launch."""
        return int(self._s[EXIT_S.launch])

    @property
    def hold_since(self) -> float | None:
        """When the ball settled at the start point [s] (None: not yet)."""
        h = float(self._s[EXIT_S.hold_since])
        return None if math.isnan(h) else h

    @property
    def left_flat(self) -> bool:
        """Whether the ball has left the flat region since the release."""
        return bool(self._s[EXIT_S.left_flat])

    def compute(self, t: float, estimate: np.ndarray) -> np.ndarray:
        """Hold, push to the release speed, coast, catch; repeat per requested height."""
        out = np.empty((1, 2))
        exit_velocity_law(self._p, self._s, float(t),
                          np.ascontiguousarray(estimate[:, :4], dtype=float), out)
        return out


declare(ExitVelocity.Config,
        heights_m=Spec("m", gt=0, min_items=1, plausible=(0, 0.1)),
        direction_deg=Spec("deg", plausible=(-360.0, 360.0)),
        start_radius_m=Spec("m", ge=0, plausible=(0, 0.5)),
        release_radius_m=Spec("m", ge=0, plausible=(0, 0.5)),
        hold_s=Spec("s", ge=0, plausible=(0, 100.0)),
        speed_gain_n_s_m=Spec("N s/m", ge=0, plausible=(0, 1e3)),
        ramp_fraction=Spec("-", gt=0, le=1.0),
        force_limit_n=Spec("N", gt=0, plausible=(0, 10.0)))
