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

import functools
import math
from abc import ABC, abstractmethod
from dataclasses import dataclass, field

import numba as nb
import numpy as np

from magman.coilfield import FieldModel
from magman.layouts import Row, layout
from magman.params import BallParams, ParameterError, PIDGains, check_positive
from magman.schema import Spec, declare
from magman.surface import SurfaceOfRevolution
from magman.unmanaged import unmanaged

REFERENCE_MASS_KG = 0.110
"""Mass of the ball the thesis tuned its gains for (Table 5.1) [kg]."""


PID_TABLE: tuple[Row, ...] = (
    ("kp", "N/d_c", "proportional gain (error in coil diameters)"),
    ("ki_dt", "N/d_c", "integral gain times the control period"),
    ("kd", "N s/d_c", "derivative gain"),
    ("n", "1/s", "derivative filter coefficient N"),
    ("den", "-", "derivative filter denominator 1 + N dt"),
    ("limit", "N", "output limit (before the output scale)"),
    ("pitch", "m", "error scale: the coil diameter d_c"),
    ("scale", "-", "factor on the output (Eq. 5.10 mass ratio)"),
)
PIDP = layout("PIDParams", PID_TABLE)
"""Columns of a PID's parameter vector (:func:`pid_params`, :func:`pid_update`)."""


def pid_params(gains: PIDGains, dt: float, pitch_m: float, output_scale: float) -> np.ndarray:
    """A PID's parameter vector (len(PIDP),): gains, period, pitch, scale (:data:`PIDP`)."""
    vals = dict(kp=gains.kp, ki_dt=gains.ki * dt, kd=gains.kd, n=gains.n,
                den=1.0 + gains.n * dt, limit=gains.force_limit_n, pitch=pitch_m,
                scale=output_scale)
    return np.array([vals[name] for name in PIDP._fields], dtype=float)


@nb.njit(cache=True, inline="always")
def pid_channel(st: np.ndarray, c: int, started: bool, error_m: float, p: np.ndarray
                ) -> float:
    """One channel c of a PID (Eq. 5.9): the force [N] for a position error [m].

    ``st`` (3, C) holds the integral, the filtered derivative and the previous
    error [d_c] of every channel; ``started``: the previous error is valid (the
    first call differentiates nothing); ``p`` the parameters (:data:`PIDP`).
    A non-finite error gives 0 N and leaves the channel's state as it was (a
    channel never started takes 0 as its previous error), so that one bad
    estimate never latches a NaN into the integral or the derivative filter.
    """
    e = error_m / p[PIDP.pitch]
    if not math.isfinite(e):
        if not started:
            st[2, c] = 0.0
        return p[PIDP.scale] * 0.0
    pk = st[2, c] if started else e
    # D(s) = K_D N s/(s + N): backward Euler  d_k = (d_{k-1} + N (e_k - e_{k-1})) / (1 + N dt)
    d = (st[1, c] + p[PIDP.n] * (e - pk)) / p[PIDP.den]
    raw = p[PIDP.kp] * e + st[0, c] + p[PIDP.kd] * d
    limit = p[PIDP.limit]
    o = min(max(raw, -limit), limit)
    # Clamping: integrate only where the output is not saturated or the error
    # would pull it back out of saturation.
    frozen = raw != o and e * raw > 0
    st[0, c] = st[0, c] + p[PIDP.ki_dt] * (0.0 if frozen else e)
    st[1, c] = d
    st[2, c] = e
    return p[PIDP.scale] * o


@nb.njit(cache=True)
def pid_update(st: np.ndarray, started: bool, error_m: np.ndarray, p: np.ndarray,
               out: np.ndarray) -> None:
    """:func:`pid_channel` of every channel: forces ``out`` (C,) [N] for errors (C,) [m]."""
    for c in range(error_m.shape[0]):
        out[c] = pid_channel(st, c, started, error_m[c], p)


# -- pieces the compiled task laws share (magman.sync, magman.exit_velocity) -------------
# Python's min/max and numpy's clip/sign on floats, as compiled scalars: the laws do the
# objects' former IEEE operations in the same order, so results keep their bits.

@nb.njit(cache=True, inline="always")
def py_max(a: float, b: float) -> float:
    # Python's max(a, b): b only if b > a
    return b if b > a else a


@nb.njit(cache=True, inline="always")
def py_min(a: float, b: float) -> float:
    # Python's min(a, b): b only if b < a
    return b if b < a else a


@nb.njit(cache=True, inline="always")
def np_clip(x: float, lo: float, hi: float) -> float:
    # np.clip of a scalar: x on ties (signed zeros), NaN stays NaN
    return py_min(py_max(x, lo), hi)


@nb.njit(cache=True, inline="always")
def np_sign(x: float) -> float:
    # np.sign (0 for either zero, NaN for NaN)
    if x > 0:
        return 1.0
    if x < 0:
        return -1.0
    if x == 0:
        return 0.0
    return x


@nb.njit(cache=True)
def pid_step(p: np.ndarray, po: int, s: np.ndarray, so: int, channels: int,
             err: np.ndarray, out: np.ndarray) -> None:  # pragma: no cover - compiled
    """A PID held in a law's vectors, updated by :func:`pid_update`.

    Parameters ``p[po:po + len(PIDP)]`` (:data:`magman.control.PIDP`); state
    ``s[so]`` (1: a previous error exists), then the ``channels`` integrals,
    filtered derivatives and previous errors (the (3, channels) state of
    ``pid_channel``, row by row).  ``err`` are the errors [m], ``out`` receives
    the forces [N].
    """
    pid_update(s[so + 1:so + 1 + 3 * channels].reshape((3, channels)), s[so] != 0,
               err[:channels], p[po:po + len(PIDP)], out)
    s[so] = 1.0


@nb.njit(cache=True, inline="always")
def pid_reset(s: np.ndarray, so: int, channels: int) -> None:
    for j in range(so, so + 1 + 3 * channels):
        s[j] = 0.0


class PID:
    """Parallel PID with filtered derivative and clamping anti-windup (Eq. 5.9).

    ``tau = K_P e + K_I int(e) + K_D N s/(s + N) e`` on errors ``e`` in coil
    diameters, output saturated to +-force_limit [N].  Discretised at ``dt``:
    backward Euler for the derivative filter (stable for any N dt), forward
    Euler for the integral, which is frozen while the output is saturated in the
    direction the error pushes (clamping).  Vectorised over several channels.
    The arithmetic is :func:`pid_channel`, the one the compiled loops call.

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
        self.params = pid_params(gains, self.dt, self.pitch, output_scale)
        self.reset()

    def reset(self) -> None:
        """Zero the integral and derivative states."""
        self.state = np.zeros((3, self.channels))
        self.started = False

    @property
    def integral(self) -> np.ndarray:
        """The integral state per channel [d_c s]."""
        return self.state[0]

    @property
    def deriv(self) -> np.ndarray:
        """The filtered derivative per channel [d_c/s]."""
        return self.state[1]

    @property
    def prev_error(self) -> np.ndarray | None:
        """The previous error per channel [d_c] (None before the first update)."""
        return self.state[2] if self.started else None

    def update(self, error_m: np.ndarray) -> np.ndarray:
        """Force [N] for position errors [m] (reference minus estimate), shape (channels,).

        A non-finite error gives 0 N on its channel and leaves that channel's
        state as it was (see :func:`pid_channel`).
        """
        out = np.empty(self.channels)
        pid_update(self.state, self.started, np.ascontiguousarray(error_m, dtype=float),
                   self.params, out)
        self.started = True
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
        return oscillation_reference(float(t), self.speed_m_s, self.amplitude_m, self.period_s)


def ideal_oscillation(speed_m_s: float, surface: SurfaceOfRevolution, mass_kg: float,
                      inertance_kg: float, g: float = 9.81) -> tuple[float, float]:
    """Turning radius [m] and period [s] of a frictionless radial oscillation.

    The simplified model on z = h(rho): 1/2 I rho'^2 (1 + h'^2) + m g h = 1/2 I v0^2,
    so the ball turns where m g h = 1/2 I v0^2 and a quarter period is
    int_0^rho_t sqrt(1 + h'^2) / sqrt(v0^2 - 2 m g h / I) d rho.
    """
    v0 = check_positive("speed_m_s", speed_m_s)
    # Remembered by value (the surface's kind, parameters and extent): the members of
    # a batch or a sweep share it, and each quad costs about 5 ms.
    return _ideal_oscillation(v0, surface.kind, tuple(float(v) for v in surface.params),
                              float(surface.rho_max), float(mass_kg), float(inertance_kg),
                              float(g))


@functools.lru_cache(maxsize=256)
def _ideal_oscillation(v0: float, kind: int, params: tuple[float, ...], rho_max: float,
                       mass_kg: float, inertance_kg: float, g: float) -> tuple[float, float]:
    surface = SurfaceOfRevolution(kind, np.array(params), rho_max)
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


# -- the compiled laws ---------------------------------------------------------------------
# Each controller's arithmetic is one numba function over arrays and floats, called by
# the object's compute() on its own arrays and by the batched kernel for member m:
# ``law(t, est (B, 4), lp, cs, pid (3, C), started, fdes (B, 2))``, with ``lp`` the
# law's parameter vector (the object's ``law_params()``: a header laid out by the law's
# layout, then PID parameter vectors (PIDP) and per-ball blocks), ``cs`` its own state
# (``law_state()``) and ``pid`` the state of its PID channels (see pid_channel).

NAT_TABLE: tuple[Row, ...] = (
    ("force", "N", "push F_m along the axis"),
    ("mass_scale", "-", "push scale m / m_ref (Eq. 5.10)"),
    ("v_max", "m/s", "no push above this speed"),
    ("radius", "m", "no push beyond this radius"),
)
NAT = layout("NaturalOscillationParams", NAT_TABLE)
"""Header of :func:`natural_oscillation_law`'s parameters; then the PID across the
axis (:data:`PIDP`), then per ball the axis and its normal (ax, ay, px, py)."""

REF_TABLE: tuple[Row, ...] = (
    ("speed", "m/s", "reference ramp slope"),
    ("amplitude", "m", "reference turning point"),
    ("period", "s", "reference period"),
)
REF = layout("ReferenceTrackingParams", REF_TABLE)
"""Header of :func:`reference_tracking_law`'s parameters; then PID_x, PID_y
(:data:`PIDP` each), per ball (ax, ay, px, py), then per ball its phase [s]."""


@nb.njit(cache=True, inline="always")
def oscillation_reference(t: float, v: float, a: float, period: float) -> tuple[float, float]:
    """:class:`OscillationReference` (speed v, amplitude a, period) at t [s]: (x [m], v [m/s])."""
    ramp = 2.0 * a / v
    rest = max(0.5 * period - ramp, 0.0)
    # One period: up-ramp from -a... shifted so that t = 0 is the centre moving +.
    tau = (t + 0.5 * ramp + 0.5 * rest) % (2.0 * (ramp + rest))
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


@nb.njit(cache=True)
def natural_oscillation_law(t: float, est: np.ndarray, lp: np.ndarray, cs: np.ndarray,
                            pid: np.ndarray, started: bool, fdes: np.ndarray) -> None:
    """:class:`NaturalOscillation`: +-F_m along each ball's axis, PID across (Sec 5.5.3).

    ``lp``: :data:`NAT`, PIDP, (ax, ay, px, py) per ball; ``cs`` (B,) the push
    direction remembered per ball (0: none yet); ``pid`` (3, B).
    """
    # The caller holds the arrays for the call: unmanaged, their views cost no
    # reference counting (magman.unmanaged; the same arithmetic).
    est, lp, cs, pid, fdes = unmanaged((est, lp, cs, pid, fdes))
    p0 = len(NAT)
    a0 = p0 + len(PIDP)
    pp = lp[p0:a0]
    for b in range(est.shape[0]):
        x, y, vx, vy = est[b, 0], est[b, 1], est[b, 2], est[b, 3]
        ax, ay = lp[a0 + 4 * b], lp[a0 + 4 * b + 1]
        px, py = lp[a0 + 4 * b + 2], lp[a0 + 4 * b + 3]
        rho = np.hypot(x, y)
        speed = np.hypot(vx, vy)
        along = x * ax + y * ay
        v_along = vx * ax + vy * ay
        # Below 5 mm/s the direction of motion is noise: keep the last one (at the
        # start, toward the centre), so that a ball at rest is pushed one way only.
        if abs(v_along) > 5e-3:
            d = 1.0 if v_along > 0 else -1.0
        elif cs[b] != 0:
            d = cs[b]
        else:
            d = -1.0 if along > 0 else 1.0
        cs[b] = d
        push = d * lp[NAT.force] * lp[NAT.mass_scale] \
            if speed < lp[NAT.v_max] and rho < lp[NAT.radius] else 0.0
        across = x * px + y * py
        fq = pid_channel(pid, b, started, -across, pp)
        fdes[b, 0] = push * ax + fq * px
        fdes[b, 1] = push * ay + fq * py


@nb.njit(cache=True)
def reference_tracking_law(t: float, est: np.ndarray, lp: np.ndarray, cs: np.ndarray,
                           pid: np.ndarray, started: bool, fdes: np.ndarray) -> None:
    """:class:`ReferenceTracking`: PID_x to the reference along the axis, PID_y across.

    ``lp``: :data:`REF`, PID_x, PID_y, (ax, ay, px, py) per ball, phase per ball;
    ``pid`` (3, 2B): channels 0..B-1 PID_x, B..2B-1 PID_y; ``cs`` unused.
    """
    # The caller holds the arrays for the call: unmanaged, their views cost no
    # reference counting (magman.unmanaged; the same arithmetic).
    est, lp, cs, pid, fdes = unmanaged((est, lp, cs, pid, fdes))
    B = est.shape[0]
    px0 = len(REF)
    py0 = px0 + len(PIDP)
    a0 = py0 + len(PIDP)
    ph0 = a0 + 4 * B
    ppx = lp[px0:py0]
    ppy = lp[py0:a0]
    for b in range(B):
        x, y = est[b, 0], est[b, 1]
        ax, ay = lp[a0 + 4 * b], lp[a0 + 4 * b + 1]
        px, py = lp[a0 + 4 * b + 2], lp[a0 + 4 * b + 3]
        along = x * ax + y * ay
        across = x * px + y * py
        ref = oscillation_reference(t - lp[ph0 + b], lp[REF.speed], lp[REF.amplitude],
                                    lp[REF.period])[0]
        fa = pid_channel(pid, b, started, ref - along, ppx)
        fq = pid_channel(pid, B + b, started, -across, ppy)
        fdes[b, 0] = fa * ax + fq * px
        fdes[b, 1] = fa * ay + fq * py


@nb.njit(cache=True)
def position_hold_law(t: float, est: np.ndarray, lp: np.ndarray, cs: np.ndarray,
                      pid: np.ndarray, started: bool, fdes: np.ndarray) -> None:
    """:class:`PositionHold`: PID of x and y to each ball's set point.

    ``lp``: PIDP, then (x, y) per ball [m]; ``pid`` (3, 2B): channel 2b is ball
    b's x, 2b + 1 its y; ``cs`` unused.
    """
    # The caller holds the arrays for the call: unmanaged, their views cost no
    # reference counting (magman.unmanaged; the same arithmetic).
    est, lp, cs, pid, fdes = unmanaged((est, lp, cs, pid, fdes))
    t0 = len(PIDP)
    pp = lp[:t0]
    for b in range(est.shape[0]):
        for j in range(2):
            fdes[b, j] = pid_channel(pid, 2 * b + j, started,
                                     lp[t0 + 2 * b + j] - est[b, j], pp)


class CompiledLaw:
    """Mix-in: a controller whose compute() is its compiled law on its own arrays.

    The subclass sets ``law`` (the numba function), ``law_params()``,
    ``law_state()`` and ``pid_channels``; :meth:`_reset_law` and
    :meth:`_run_law` hold and advance the state.
    """

    law = None
    pid_channels = 0

    def law_params(self) -> np.ndarray:  # pragma: no cover - every subclass has its own
        raise NotImplementedError

    def law_state(self) -> np.ndarray:
        """The law's own initial state (default: none)."""
        return np.zeros(0)

    def _reset_law(self) -> None:
        self._lp = self.law_params()
        self._cs = self.law_state()
        self._pid = np.zeros((3, self.pid_channels))
        self._started = False

    def _run_law(self, t: float, estimate: np.ndarray) -> np.ndarray:
        fdes = np.empty((self.ctx.n_balls, 2))
        type(self).law(float(t), np.ascontiguousarray(estimate[:, :4], dtype=float), self._lp,
                       self._cs, self._pid, self._started, fdes)
        self._started = True
        return fdes


class ReferenceTracking(CompiledLaw, Controller):
    """PID_x tracking the piecewise-linear oscillation reference, PID_y to zero (Sec 5.5.2)."""

    name = "reference_tracking"
    law = staticmethod(reference_tracking_law)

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
        self.pid_channels = 2 * ctx.n_balls
        self.reset()

    def law_params(self) -> np.ndarray:
        """:func:`reference_tracking_law`'s parameters (:data:`REF`, PID_x, PID_y, axes, phases)."""
        c, ctx, r = self.config, self.ctx, self.reference
        return np.concatenate([
            [r.speed_m_s, r.amplitude_m, r.period_s],
            pid_params(c.pid_x, ctx.dt, ctx.pitch_m, ctx.mass_scale),
            pid_params(c.pid_y, ctx.dt, ctx.pitch_m, ctx.mass_scale),
            np.concatenate([self.axis, self.perp], axis=1).ravel(), self.phase])

    def reset(self) -> None:
        """Reset both PIDs."""
        self._reset_law()

    def compute(self, t: float, estimate: np.ndarray) -> np.ndarray:
        """PID forces toward the reference along the axis and toward zero across it."""
        return self._run_law(t, estimate)


class NaturalOscillation(CompiledLaw, Controller):
    """Push with +-F_m in the direction of motion below v_max; PID across (Sec 5.5.3).

    The limit cycle has flat-region speed about F_m / b for viscous friction b.
    The push acts only inside ``active_radius_m`` (default: the flat region),
    where the coils can deliver it.
    """

    name = "natural_oscillation"
    law = staticmethod(natural_oscillation_law)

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
        self.radius = config.active_radius_m or ctx.flat_radius_m
        self.pid_channels = ctx.n_balls
        self.reset()

    def law_params(self) -> np.ndarray:
        """:func:`natural_oscillation_law`'s parameters (:data:`NAT`, PID across, axes)."""
        c, ctx = self.config, self.ctx
        return np.concatenate([
            [c.force_n, ctx.mass_scale, c.v_max_m_s, self.radius],
            pid_params(c.pid_y, ctx.dt, ctx.pitch_m, ctx.mass_scale),
            np.concatenate([self.axis, self.perp], axis=1).ravel()])

    def law_state(self) -> np.ndarray:
        """The push direction per ball (0: none yet)."""
        return np.zeros(self.ctx.n_balls)

    @property
    def direction(self) -> np.ndarray:
        """The remembered push direction per ball (+-1; 0 before the first tick)."""
        return self._cs

    def reset(self) -> None:
        """Reset the perpendicular PID and the remembered direction."""
        self._reset_law()

    def compute(self, t: float, estimate: np.ndarray) -> np.ndarray:
        """+-F_m along the axis in the direction of motion, PID across it."""
        return self._run_law(t, estimate)


class PositionHold(CompiledLaw, Controller):
    """PID of both coordinates to a fixed set point per ball (parking a ball)."""

    name = "position_hold"
    law = staticmethod(position_hold_law)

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
        self.pid_channels = 2 * ctx.n_balls
        self.reset()

    def law_params(self) -> np.ndarray:
        """:func:`position_hold_law`'s parameters (PID, set points)."""
        c, ctx = self.config, self.ctx
        return np.concatenate([pid_params(c.pid, ctx.dt, ctx.pitch_m, ctx.mass_scale),
                               self.target.ravel()])

    def reset(self) -> None:
        """Reset the PIDs."""
        self._reset_law()

    def compute(self, t: float, estimate: np.ndarray) -> np.ndarray:
        """PID forces toward the set points."""
        return self._run_law(t, estimate)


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
