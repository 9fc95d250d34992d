"""Controllers that ask for forces (Sec 5.5); the allocation turns forces into currents.

Units at the boundary.  The controllers receive the state estimate in SI
(``[x, y, vx, vy]`` in m, m/s) and return desired in-plane forces in newtons.
The thesis's PID gains (Table 5.1) act on positions in *coil diameters*, so the
PID converts its error to coil diameters (``/ d_c``) on entry -- the only place
in the package where those units appear besides the camera's output.

For the small ball the output is scaled by the mass ratio m/m_ref (Eq. 5.10)
so that the same gains give the same accelerations.

One base class (:class:`Controller`), one class per strategy, each with a
frozen ``Config`` dataclass that the scenario files fill; :data:`CONTROLLERS`
maps the scenario's ``kind`` to the class (:mod:`magman.tasks` holds the
controllers of the tasks beyond one oscillating ball; :mod:`magman.scenario`
knows both).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass, field

import numpy as np

from magman.coilfield import FieldModel
from magman.params import BallParams, ParameterError, PIDGains, check_positive
from magman.schema import Spec, declare
from magman.surface import SurfaceOfRevolution

REFERENCE_MASS_KG = 0.110
"""Mass of the ball the thesis tuned its gains for (Table 5.1) [kg]."""


class PID:
    """Parallel PID with filtered derivative and clamping anti-windup (Eq. 5.9).

    ``tau = K_P e + K_I int(e) + K_D N s/(s + N) e`` on errors ``e`` in coil
    diameters, output saturated to +-force_limit [N].  Discretised at ``dt``:
    backward Euler for the derivative filter (stable for any N dt), forward
    Euler for the integral, which is frozen while the output is saturated in the
    direction the error pushes (clamping).  Vectorised over several channels.

    Parameters
    ----------
    gains : PIDGains
        Gains in the thesis's units (N per coil diameter, ...).
    dt : float
        Control period [s].
    pitch_m : float
        Coil diameter d_c [m].
    channels : int
        Number of independent loops (e.g. one per ball).
    output_scale : float
        Factor on the output and its limit (Eq. 5.10 mass ratio).
    """

    def __init__(self, gains: PIDGains, dt: float, pitch_m: float, channels: int = 1,
                 output_scale: float = 1.0) -> None:
        self.gains = gains
        self.dt = check_positive("dt", dt)
        self.pitch = check_positive("pitch_m", pitch_m)
        self.scale = output_scale
        self.channels = channels
        self.reset()

    def reset(self) -> None:
        """Zero the integral and derivative states."""
        self.integral = np.zeros(self.channels)
        self.deriv = np.zeros(self.channels)
        self.prev_error: np.ndarray | None = None

    def update(self, error_m: np.ndarray) -> np.ndarray:
        """Force [N] for position errors [m] (reference minus estimate), shape (channels,).

        A non-finite error gives 0 N on its channel and leaves that channel's
        state as it was, so that one bad estimate never latches a NaN into the
        integral or the derivative filter.
        """
        g = self.gains
        pitch = self.pitch
        e_list = [x / pitch for x in np.asarray(error_m, dtype=float).tolist()]
        if all(map(math.isfinite, e_list)):
            return self._update_finite(e_list)
        e = np.array(e_list)
        ok = np.isfinite(e)
        e = np.where(ok, e, self.prev_error if self.prev_error is not None else 0.0)
        if self.prev_error is None:
            self.prev_error = e.copy()
        # D(s) = K_D N s/(s + N): backward Euler  d_k = (d_{k-1} + N (e_k - e_{k-1})) / (1 + N dt)
        deriv = (self.deriv + g.n * (e - self.prev_error)) / (1.0 + g.n * self.dt)
        limit = g.force_limit_n
        raw = g.kp * e + self.integral + g.kd * deriv
        out = np.minimum(np.maximum(raw, -limit), limit)
        # Clamping: integrate only where the output is not saturated or the error
        # would pull it back out of saturation.
        frozen = (raw != out) & (e * raw > 0)
        integral = self.integral + (g.ki * self.dt) * np.where(frozen, 0.0, e)
        self.deriv = np.where(ok, deriv, self.deriv)
        self.prev_error = np.where(ok, e, self.prev_error)
        self.integral = np.where(ok, integral, self.integral)
        return self.scale * np.where(ok, out, 0.0)

    def update_floats(self, error_m: list[float]) -> list[float]:
        """:meth:`update` on a list of Python floats, returning one (the same numbers)."""
        pitch = self.pitch
        e_list = [x / pitch for x in error_m]
        if all(map(math.isfinite, e_list)):
            scale = self.scale
            return [scale * o for o in self._update_finite_raw(e_list)]
        return self.update(np.array(error_m, dtype=float)).tolist()

    def _update_finite(self, e: list[float]) -> np.ndarray:
        """:meth:`update` for finite errors [d_c] (see :meth:`_update_finite_raw`)."""
        return self.scale * np.array(self._update_finite_raw(e))

    def _update_finite_raw(self, e: list[float]) -> list[float]:
        """The unscaled outputs of :meth:`update` for finite errors [d_c], channel by
        channel in Python floats.

        The same operations in the same order as the vectorised path (IEEE
        doubles either way, so the same bits), without a dozen numpy calls on
        arrays of one to eight channels.
        """
        g = self.gains
        n, kp, kd, limit = g.n, g.kp, g.kd, g.force_limit_n
        ki_dt = g.ki * self.dt
        den = 1.0 + n * self.dt
        prev = e if self.prev_error is None else self.prev_error.tolist()
        out, deriv, integral = [], [], []
        for ek, pk, dk, ik in zip(e, prev, self.deriv.tolist(), self.integral.tolist(),
                                  strict=True):
            # backward-Euler derivative filter, saturation and clamping as above
            d = (dk + n * (ek - pk)) / den
            raw = kp * ek + ik + kd * d
            o = min(max(raw, -limit), limit)
            frozen = raw != o and ek * raw > 0
            integral.append(ik + ki_dt * (0.0 if frozen else ek))
            deriv.append(d)
            out.append(o)
        self.deriv, self.prev_error, self.integral = np.array(deriv), np.array(e), \
            np.array(integral)
        return out


@dataclass(frozen=True, eq=False)
class ControlContext:
    """What every controller may know about the platform (controller side).

    Attributes
    ----------
    dt : float
        Control period [s].
    pitch_m : float
        Coil diameter d_c [m].
    ball : BallParams
        The ball kind.
    surface : SurfaceOfRevolution
        Centre surface.
    flat_radius_m : float
        Radius of the flat region R [m].
    n_balls : int
        Number of balls.
    gravity_m_s2 : float
        g [m/s^2].
    field : FieldModel or None
        The coil model the controller side believes in (for planning).
    friction_b : float
        Viscous friction the controller assumes [kg/s].
    exclusion_radius_m : float
        The allocation's exclusion radius [m] (for planning).
    """

    dt: float
    pitch_m: float
    ball: BallParams
    surface: SurfaceOfRevolution
    flat_radius_m: float
    n_balls: int = 1
    gravity_m_s2: float = 9.81
    field: FieldModel | None = None
    friction_b: float = 0.1
    exclusion_radius_m: float = 0.0125

    @property
    def mass_scale(self) -> float:
        """m / m_ref of Eq. 5.10."""
        return self.ball.mass_kg / REFERENCE_MASS_KG


class Controller(ABC):
    """Maps the state estimate (B, 4) [m, m/s] to desired forces (B, 2) [N]."""

    name = "abstract"

    @dataclass(frozen=True)
    class Config:
        """Parameters of the strategy (filled from the scenario's [controller] table)."""

    def __init__(self, config: Controller.Config, ctx: ControlContext) -> None:
        self.config = config
        self.ctx = ctx

    @abstractmethod
    def reset(self) -> None:
        """Forget all internal state."""

    @abstractmethod
    def compute(self, t: float, estimate: np.ndarray) -> np.ndarray:
        """Desired forces (B, 2) [N] at time t [s] from the estimate (B, 4)."""

    def reference_positions(self, t: float) -> np.ndarray | None:
        """The positions (B, 2) [m] the controller wants at time t, if it has a reference."""
        return None


def rowdot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise dot product of two (B, 2) arrays (cheaper than sum(a * b, axis=1))."""
    return a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1]


def oscillation_axes(angles_deg: tuple[float, ...], n: int) -> tuple[np.ndarray, np.ndarray]:
    """Unit axes (n, 2) of n balls' oscillations and their normals, from ``axis_deg``.

    One angle [deg] is every ball's; otherwise one per ball (a ParameterError names
    ``controller.axis_deg``).
    """
    if len(angles_deg) not in (1, n):
        raise ParameterError(f"controller.axis_deg needs 1 or {n} angles, got {angles_deg!r}")
    a = np.radians(np.resize(np.asarray(angles_deg, dtype=float), n))
    e = np.column_stack([np.cos(a), np.sin(a)])
    return e, np.column_stack([-e[:, 1], e[:, 0]])


@dataclass(frozen=True)
class OscillationReference:
    """Piecewise-linear reference of an oscillation through the centre (Fig. 5.4).

    The position ramps at +-``speed`` through the flat region and rests at
    +-``amplitude`` for the rest of each half period, so that its slope is the
    desired speed and its period that of the ideal oscillation (a pure triangle,
    the thesis's shape, when the ramps alone fill the period).

    Attributes
    ----------
    speed_m_s, amplitude_m, period_s : float
        Ramp slope [m/s], turning point [m], period [s].
    """

    speed_m_s: float
    amplitude_m: float
    period_s: float

    def __call__(self, t: float) -> tuple[float, float]:
        """Reference (position [m], velocity [m/s]) at time t [s]; starts at 0 moving +."""
        v, a, period = self.speed_m_s, self.amplitude_m, self.period_s
        ramp = 2.0 * a / v
        rest = max(0.5 * period - ramp, 0.0)
        # One period: up-ramp from -a... shifted so that t = 0 is the centre moving +.
        tau = (t + 0.5 * ramp + 0.5 * rest) % (2 * (ramp + rest))
        if tau < 0.5 * rest:
            return -a, 0.0
        tau -= 0.5 * rest
        if tau < ramp:
            return -a + v * tau, v
        tau -= ramp
        if tau < rest:
            return a, 0.0
        tau -= rest
        if tau < ramp:
            return a - v * tau, -v
        return -a, 0.0


def ideal_oscillation(speed_m_s: float, surface: SurfaceOfRevolution, mass_kg: float,
                      inertance_kg: float, g: float = 9.81) -> tuple[float, float]:
    """Turning radius [m] and period [s] of a frictionless radial oscillation.

    The simplified model on z = h(rho): 1/2 I rho'^2 (1 + h'^2) + m g h = 1/2 I v0^2,
    so the ball turns where m g h = 1/2 I v0^2 and a quarter period is
    int_0^rho_t sqrt(1 + h'^2) / sqrt(v0^2 - 2 m g h / I) d rho.
    """
    v0 = check_positive("speed_m_s", speed_m_s)
    e = 0.5 * inertance_kg * v0 * v0 / (mass_kg * g)  # height at the turning point
    lo, hi = 0.0, surface.rho_max
    if float(surface.height_rho(hi)) <= e:
        raise ParameterError(f"speed {v0} m/s leaves the surface: it would climb {e:.4f} m")
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if float(surface.height_rho(mid)) < e:
            lo = mid
        else:
            hi = mid
    rho_t = 0.5 * (lo + hi)

    def integrand(rho: float) -> float:
        h, d1, _ = surface.profile(rho)
        arg = max(v0 * v0 - 2.0 * mass_kg * g * h / inertance_kg, 1e-300)
        return math.sqrt(1.0 + d1 * d1) / math.sqrt(arg)

    # The flat part analytically, the slope with quad (integrable 1/sqrt at rho_t).
    flat = min(surface.flat_radius, rho_t)
    import scipy.integrate  # here, not at import: 0.3 s that most runs do not need

    slope, _ = scipy.integrate.quad(integrand, flat, rho_t, limit=200)
    return rho_t, 4.0 * (flat / v0 + slope)


class _PerpendicularRegulation:
    """PID of the coordinate perpendicular to each ball's oscillation axis (to zero)."""

    def __init__(self, pid: PIDGains, ctx: ControlContext) -> None:
        self.pid = PID(pid, ctx.dt, ctx.pitch_m, ctx.n_balls, ctx.mass_scale)

    def force(self, perp: np.ndarray) -> np.ndarray:
        return self.pid.update(-perp)


class ReferenceTracking(Controller):
    """PID_x tracking the piecewise-linear oscillation reference, PID_y to zero (Sec 5.5.2)."""

    name = "reference_tracking"

    @dataclass(frozen=True)
    class Config:
        """Reference tracking parameters.

        Attributes
        ----------
        speed_m_s : float
            Reference speed through the flat region [m/s]; 0.24 (Sec 5.5.2).
        axis_deg : tuple of float
            Oscillation direction per ball [deg] (one value: all balls).
        phase_s : tuple of float
            Time shift of each ball's reference [s].
        pid_x, pid_y : PIDGains
            Along and across the axis; Table 5.1.
        """

        speed_m_s: float = 0.24
        axis_deg: tuple[float, ...] = (0.0,)
        phase_s: tuple[float, ...] = (0.0,)
        pid_x: PIDGains = field(default_factory=PIDGains)
        pid_y: PIDGains = field(default_factory=PIDGains)

    def __init__(self, config: Config, ctx: ControlContext) -> None:
        super().__init__(config, ctx)
        self.axis, self.perp = oscillation_axes(config.axis_deg, ctx.n_balls)
        amp, period = ideal_oscillation(config.speed_m_s, ctx.surface, ctx.ball.mass_kg,
                                        ctx.ball.inertance_kg, ctx.gravity_m_s2)
        self.reference = OscillationReference(config.speed_m_s, amp, period)
        self.phase = np.resize(np.asarray(config.phase_s, dtype=float), ctx.n_balls)
        self.reset()

    def reset(self) -> None:
        """Reset both PIDs."""
        self.pid_x = PID(self.config.pid_x, self.ctx.dt, self.ctx.pitch_m, self.ctx.n_balls,
                         self.ctx.mass_scale)
        self.perp_reg = _PerpendicularRegulation(self.config.pid_y, self.ctx)

    def compute(self, t: float, estimate: np.ndarray) -> np.ndarray:
        """PID forces toward the reference along the axis and toward zero across it."""
        pos = estimate[:, :2]
        along = rowdot(pos, self.axis)
        across = rowdot(pos, self.perp)
        ref = np.array([self.reference(t - p)[0] for p in self.phase])
        fa = self.pid_x.update(ref - along)
        fp = self.perp_reg.force(across)
        return fa[:, None] * self.axis + fp[:, None] * self.perp


class NaturalOscillation(Controller):
    """Push with +-F_m in the direction of motion below v_max; PID across (Sec 5.5.3).

    The limit cycle has flat-region speed about F_m / b for viscous friction b.
    The push acts only inside ``active_radius_m`` (default: the flat region),
    where the coils can deliver it.
    """

    name = "natural_oscillation"

    @dataclass(frozen=True)
    class Config:
        """Natural-oscillation parameters.

        Attributes
        ----------
        force_n : float
            F_m [N]; 0.025 (for the 110 g ball; scaled by Eq. 5.10).
        v_max_m_s : float
            No push above this speed [m/s].
        active_radius_m : float
            Push only inside this radius [m]; 0 means the flat radius R.
        axis_deg : tuple of float
            Oscillation direction per ball [deg].
        pid_y : PIDGains
            Regulation across the axis; Table 5.1.
        """

        force_n: float = 0.025
        v_max_m_s: float = 0.35
        active_radius_m: float = 0.0
        axis_deg: tuple[float, ...] = (0.0,)
        pid_y: PIDGains = field(default_factory=PIDGains)

    def __init__(self, config: Config, ctx: ControlContext) -> None:
        super().__init__(config, ctx)
        check_positive("controller.force_n", config.force_n, allow_zero=True)
        check_positive("controller.v_max_m_s", config.v_max_m_s)
        self.axis, self.perp = oscillation_axes(config.axis_deg, ctx.n_balls)
        self._axis, self._perp = self.axis.tolist(), self.perp.tolist()
        self.radius = config.active_radius_m or ctx.flat_radius_m
        self.reset()

    def reset(self) -> None:
        """Reset the perpendicular PID and the remembered direction."""
        self.perp_reg = _PerpendicularRegulation(self.config.pid_y, self.ctx)
        self.direction = np.zeros(self.ctx.n_balls)

    def compute(self, t: float, estimate: np.ndarray) -> np.ndarray:
        """+-F_m along the axis in the direction of motion, PID across it."""
        # Ball by ball in Python floats (B is 1..4: cheaper than numpy calls on
        # tiny arrays); the same operations in the same order as row-wise numpy.
        # One hypot call gives |pos| and |vel| of every ball.
        rho_speed = np.hypot(estimate[:, 0:4:2], estimate[:, 1:4:2]).tolist()
        v_max, radius = self.config.v_max_m_s, self.radius
        force_n, mass_scale = self.config.force_n, self.ctx.mass_scale
        push, across, direction = [], [], []
        for (x, y, vx, vy), (rho, speed), (ax, ay), (px, py), held in zip(
                estimate[:, :4].tolist(), rho_speed, self._axis, self._perp,
                self.direction.tolist(), strict=True):
            along = x * ax + y * ay
            v_along = vx * ax + vy * ay
            # Below 5 mm/s the direction of motion is noise: keep the last one (at the
            # start, toward the centre), so that a ball at rest is pushed one way only.
            if abs(v_along) > 5e-3:
                d = 1.0 if v_along > 0 else -1.0
            elif held != 0:
                d = held
            else:
                d = -1.0 if along > 0 else 1.0
            direction.append(d)
            push.append(d * force_n * mass_scale if speed < v_max and rho < radius else 0.0)
            across.append(x * px + y * py)
        self.direction = np.array(direction)
        fp = self.perp_reg.pid.update_floats([-a for a in across])
        return np.array([[pu * ax + fq * px, pu * ay + fq * py] for pu, fq, (ax, ay), (px, py)
                         in zip(push, fp, self._axis, self._perp, strict=True)])


class PositionHold(Controller):
    """PID of both coordinates to a fixed set point per ball (parking a ball)."""

    name = "position_hold"

    @dataclass(frozen=True)
    class Config:
        """Set points and gains.

        Attributes
        ----------
        target_m : tuple of (x, y)
            Set point per ball [m] (one pair: all balls).
        pid : PIDGains
            Gains for both axes; Table 5.1.
        """

        target_m: tuple[tuple[float, float], ...] = ((0.0, 0.0),)
        pid: PIDGains = field(default_factory=PIDGains)

    def __init__(self, config: Config, ctx: ControlContext) -> None:
        super().__init__(config, ctx)
        t = np.asarray(config.target_m, dtype=float).reshape(-1, 2)
        if t.shape[0] not in (1, ctx.n_balls):
            raise ParameterError(f"controller.target_m needs 1 or {ctx.n_balls} points")
        self.target = np.resize(t, (ctx.n_balls, 2))
        self.reset()

    def reset(self) -> None:
        """Reset the PIDs."""
        self.pid = PID(self.config.pid, self.ctx.dt, self.ctx.pitch_m, 2 * self.ctx.n_balls,
                       self.ctx.mass_scale)

    def compute(self, t: float, estimate: np.ndarray) -> np.ndarray:
        """PID forces toward the set points."""
        return self.pid.update((self.target - estimate[:, :2]).ravel()).reshape(-1, 2)


CONTROLLERS: dict[str, type[Controller]] = {
    c.name: c for c in (NaturalOscillation, ReferenceTracking, PositionHold)}
"""The thesis's controllers by scenario ``kind``; :mod:`magman.tasks` adds the others."""
"""Controller classes by scenario ``kind``."""


# -- the ranges of the controllers' [controller] keys (magman.schema) --------------------

AXIS_DEG_SPEC = Spec("deg", min_items=1, plausible=(-360.0, 360.0))
"""Range of a controller's ``axis_deg``: one angle for every ball, or one per ball."""

declare(NaturalOscillation.Config,
        force_n=Spec("N", ge=0, plausible=(0, 1.0)),
        v_max_m_s=Spec("m/s", gt=0, plausible=(0, 5.0)),
        active_radius_m=Spec("m", ge=0, plausible=(0, 0.5)),
        axis_deg=AXIS_DEG_SPEC)
declare(ReferenceTracking.Config,
        speed_m_s=Spec("m/s", gt=0, plausible=(0, 2.0)),
        axis_deg=AXIS_DEG_SPEC, phase_s=Spec("s", min_items=1, plausible=(-100.0, 100.0)))
declare(PositionHold.Config,
        target_m=Spec("m", min_items=1, plausible=(-0.5, 0.5)))
