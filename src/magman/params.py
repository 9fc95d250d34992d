"""Physical and timing parameters of the Magman platform, as frozen dataclasses.

Everything here is in SI units (metres, kilograms, seconds, amperes, newtons).
The defaults are the values of J. Filip's thesis (CTU 2015), cited by section.

The thesis identifies the coil force model (Eq. 1.5) with the coefficient
``c = 1.85e-9``.  That coefficient is only physical with lengths in *metres*:
one fully excited coil then pulls at most about 0.71 N at 6.5 mm from its axis,
whereas the same formula in coil diameters gives ~7e-9 N.  The thesis's PID
gains (Table 5.1) on the other hand act on positions measured in coil diameters
(``d_c = 25 mm``); that conversion happens only at the controller boundary
(:mod:`magman.control`), never inside the models.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from typing import Any

G_EARTH = 9.81
"""Gravitational acceleration used throughout [m/s^2]."""


class ParameterError(ValueError):
    """A parameter has a value outside its physical or numerical domain."""


def check_finite(name: str, value: float) -> float:
    """Return ``value`` as float, raising :class:`ParameterError` if it is not finite."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ParameterError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(v):
        raise ParameterError(f"{name} must be finite, got {value!r}")
    return v


def check_positive(name: str, value: float, allow_zero: bool = False) -> float:
    """Return ``value`` if it is finite and > 0 (or >= 0), else raise naming it."""
    v = check_finite(name, value)
    if v < 0 or (v == 0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise ParameterError(f"{name} must be {bound}, got {value!r}")
    return v


def check_range(name: str, value: float, lo: float, hi: float) -> float:
    """Return ``value`` if lo <= value <= hi, else raise naming it."""
    v = check_finite(name, value)
    if not lo <= v <= hi:
        raise ParameterError(f"{name} must be in [{lo}, {hi}], got {value!r}")
    return v


def _validate_numbers(obj: Any, prefix: str, positive: tuple[str, ...] = (),
                      nonnegative: tuple[str, ...] = ()) -> None:
    for f in fields(obj):
        val = getattr(obj, f.name)
        if isinstance(val, bool) or not isinstance(val, (int, float)):
            continue
        name = f"{prefix}.{f.name}"
        if f.name in positive:
            check_positive(name, val)
        elif f.name in nonnegative:
            check_positive(name, val, allow_zero=True)
        else:
            check_finite(name, val)


@dataclass(frozen=True)
class BallParams:
    """A homogeneous steel ball.

    Attributes
    ----------
    mass_kg : float
        Mass m_b [kg]; 0.110 for the thesis's large ball (Ch. 3).
    radius_m : float
        Radius r_b [m]; 0.015 for the large ball.
    force_scale : float
        Factor on the identified coil force (dimensionless); 1 for the large
        ball, 0.75 for the small one (Sec 5.7, measured by J. Zemánek).
    field_height_m : float
        Height d of the ball's centre above the coils' reference plane when the
        ball lies on the flat region [m]; 14.5 mm (Sec 1.4).  The small ball
        keeps this value: the thesis folds its lower centre into ``force_scale``.
    """

    mass_kg: float = 0.110
    radius_m: float = 0.015
    force_scale: float = 1.0
    field_height_m: float = 0.0145

    def __post_init__(self) -> None:
        _validate_numbers(self, "ball", positive=("mass_kg", "radius_m", "field_height_m"),
                          nonnegative=("force_scale",))

    @property
    def inertia_kg_m2(self) -> float:
        """Moment of inertia J = 2/5 m r_b^2 about any axis through the centre [kg m^2]."""
        return 0.4 * self.mass_kg * self.radius_m**2

    @property
    def inertance_kg(self) -> float:
        """Generalised inertance I = 7/5 m of a ball rolling without slip [kg] (Eq. 2.5)."""
        return 1.4 * self.mass_kg

    @property
    def weight_n(self) -> float:
        """Weight m g [N]."""
        return self.mass_kg * G_EARTH

    @classmethod
    def large(cls) -> BallParams:
        """The 110 g, r = 15 mm ball used for most of the thesis."""
        return cls()

    @classmethod
    def small(cls) -> BallParams:
        """The 39 g, r = 10 mm ball of Sec 5.7 (force x 0.75)."""
        return cls(mass_kg=0.039, radius_m=0.010, force_scale=0.75)


@dataclass(frozen=True)
class CoilArrayParams:
    """A rectangular array of coils with iron cores, centred under the origin.

    Attributes
    ----------
    rows, cols : int
        Array size; 4 x 4 on the reference platform (Sec 1.3).
    pitch_m : float
        Distance between neighbouring coil axes, equal to the coil diameter
        d_c [m]; 25 mm.
    i_max_a : float
        Maximal allowed current [A]; 0.42 (Eq. 1.2).
    coefficient : float
        Aggregate constant c of Eq. 1.4-1.5 with lengths in metres
        [N m^5 per unit of f^2]; 1.85e-9.
    f_quad, f_cubic : float
        Coefficients of the scaling function f(i)^2 = f_quad i^2 - f_cubic |i|^3
        (Eq. 1.3) [1/A^2, 1/A^3 in units of f^2]; 11.1 and 13.6.
    """

    rows: int = 4
    cols: int = 4
    pitch_m: float = 0.025
    i_max_a: float = 0.42
    coefficient: float = 1.85e-9
    f_quad: float = 11.1
    f_cubic: float = 13.6

    def __post_init__(self) -> None:
        for name in ("rows", "cols"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ParameterError(f"coils.{name} must be a positive integer, got {v!r}")
        _validate_numbers(self, "coils", positive=("pitch_m", "i_max_a", "coefficient",
                                                   "f_quad"), nonnegative=("f_cubic",))
        i_peak = 2.0 * self.f_quad / (3.0 * self.f_cubic) if self.f_cubic > 0 else math.inf
        if self.i_max_a > i_peak:
            raise ParameterError(
                f"coils.i_max_a = {self.i_max_a} A exceeds {i_peak:.4f} A, where f(i)^2 of "
                "Eq. 1.3 stops rising; the activation-to-force map would not be monotone")

    @property
    def n_coils(self) -> int:
        """Number of coils rows*cols."""
        return self.rows * self.cols

    @property
    def coil_radius_m(self) -> float:
        """Coil radius r_c = d_c / 2 [m]; the thesis's exclusion radius (Sec 5.6)."""
        return 0.5 * self.pitch_m


@dataclass(frozen=True)
class SurfaceParams:
    """A surface of revolution: flat centre of radius R, then a rising side.

    Attributes
    ----------
    flat_radius_m : float
        Radius R of the flat region [m]; 53 mm (Sec 2.2).
    side_radius_m : float
        Radius r_s of the circular-arc side [m]; 104.5 mm (Table 2.1).
    build_radius_m : float
        Outer radius r_build of the printed surface [m]; 103 mm.
    profile : str
        ``"arc"`` (Eq. 2.3) or ``"parabola"`` (Eq. 2.2).
    parabola_a : float
        Steepness a of z = a (rho - R)^2 [1/m], used when profile is parabola.
    """

    flat_radius_m: float = 0.053
    side_radius_m: float = 0.1045
    build_radius_m: float = 0.103
    profile: str = "arc"
    parabola_a: float = 5.0

    def __post_init__(self) -> None:
        _validate_numbers(self, "surface", positive=("flat_radius_m", "side_radius_m",
                                                     "build_radius_m", "parabola_a"))
        if self.profile not in ("arc", "parabola"):
            raise ParameterError(
                f"surface.profile must be 'arc' or 'parabola', got {self.profile!r}")
        if self.flat_radius_m >= self.build_radius_m:
            raise ParameterError(
                f"surface.flat_radius_m = {self.flat_radius_m} m must be smaller than "
                f"surface.build_radius_m = {self.build_radius_m} m")
        span = self.build_radius_m - self.flat_radius_m
        if self.profile == "arc" and self.side_radius_m <= span:
            raise ParameterError(
                f"surface.side_radius_m = {self.side_radius_m} m is too small for the "
                f"slope's span r_build - R = {span:.6g} m (the arc would turn vertical)")


@dataclass(frozen=True)
class CameraParams:
    """The overhead camera as the controller sees it (Sec 4.4).

    Attributes
    ----------
    rate_hz : float
        Frame rate f_cam [Hz]; 45 (35 with several balls, Sec 5.7).
    exposure_s : float
        Exposure time [s]; 7.5 ms.
    latency_s : float
        Time from the start of the exposure until the position is known [s];
        26.1 ms (exposure + transfer + processing), modelled as ``delay_samples``
        whole camera periods.
    delay_samples : int
        Delay in camera periods; 1.
    noise_std_m : float
        Standard deviation of Gaussian position noise per axis [m].
    """

    rate_hz: float = 45.0
    exposure_s: float = 0.0075
    latency_s: float = 0.0261
    delay_samples: int = 1
    noise_std_m: float = 0.0

    def __post_init__(self) -> None:
        _validate_numbers(self, "camera", positive=("rate_hz",),
                          nonnegative=("exposure_s", "latency_s", "noise_std_m"))
        if isinstance(self.delay_samples, bool) or not isinstance(self.delay_samples, int) \
                or self.delay_samples < 0:
            raise ParameterError(
                f"camera.delay_samples must be an integer >= 0, got {self.delay_samples!r}")

    @property
    def period_s(self) -> float:
        """Camera sampling period T_cam [s]."""
        return 1.0 / self.rate_hz


@dataclass(frozen=True)
class PlantParams:
    """What the real platform adds to the ideal models (Sec 3.7, 5.5.3).

    Attributes
    ----------
    friction_b : float
        Viscous friction coefficient b [kg/s]; 0.1 (Sec 5.5.3).
    rolling_resistance : float
        Rolling resistance coefficient mu_r (force mu_r * N against the motion,
        N the normal force) [dimensionless]; 0 by default.
    tilt_deg : float
        Tilt of the whole platform (surface and coils) against the horizontal [deg].
    tilt_azimuth_deg : float
        Direction, in the platform's xy plane, in which the surface falls [deg].
    coil_coefficient_factor : float
        The plant's coil coefficient relative to the controller's model
        (model mismatch) [dimensionless]; 1 means a perfect model.
    gravity_m_s2 : float
        Gravitational acceleration [m/s^2].
    attraction_n : float
        Mutual magnetic attraction of two *small* balls (r_b = 10 mm) whose
        centres are 25 mm apart [N]; 8.9 mN by default, the small ball's F_m
        (0.025 N x 39/110), as the thesis observed attraction "comparable" to the
        control force (Sec 5.7).  Induced-dipole model: F = attraction_n
        (r_b / 10 mm)^6 (25 mm / d)^4 along the line of centres (moments grow
        with the ball's volume, dipole-dipole force falls as d^-4).  Ball-ball
        forces act only with several balls.
    restitution : float
        Coefficient of restitution of ball-ball impacts (steel on steel) [-].
    """

    friction_b: float = 0.1
    rolling_resistance: float = 0.0
    tilt_deg: float = 0.0
    tilt_azimuth_deg: float = 0.0
    coil_coefficient_factor: float = 1.0
    gravity_m_s2: float = G_EARTH
    attraction_n: float = 0.025 * 0.039 / 0.110
    restitution: float = 0.8

    def __post_init__(self) -> None:
        _validate_numbers(self, "plant", positive=("gravity_m_s2",),
                          nonnegative=("friction_b", "rolling_resistance",
                                       "coil_coefficient_factor", "attraction_n"))
        check_range("plant.tilt_deg", self.tilt_deg, -10.0, 10.0)
        check_range("plant.restitution", self.restitution, 0.0, 1.0)

    def attraction_coefficient(self, ball_radius_m: float) -> float:
        """c in F = c / d^4 of the induced-dipole attraction for this ball size [N m^4]."""
        return self.attraction_n * (ball_radius_m / 0.010) ** 6 * 0.025**4

    def gravity_vector(self) -> tuple[float, float, float]:
        """Gravity in the platform frame [m/s^2]: mostly -z, tilted by ``tilt_deg``."""
        b = math.radians(self.tilt_deg)
        a = math.radians(self.tilt_azimuth_deg)
        g = self.gravity_m_s2
        return (g * math.sin(b) * math.cos(a), g * math.sin(b) * math.sin(a),
                -g * math.cos(b))


@dataclass(frozen=True)
class PIDGains:
    """Parallel PID with filtered derivative (Eq. 5.9), gains of Table 5.1.

    The gains act on positions in coil diameters and output newtons, as in the
    thesis: K_P [N/d_c], K_I [N/(d_c s)], K_D [N s/d_c], N [1/s].

    Attributes
    ----------
    kp, ki, kd : float
        Proportional, integral and derivative gains.
    n : float
        Derivative filter coefficient N [1/s].
    force_limit_n : float
        Output saturation |F| <= force_limit_n [N]; 0.2 (Sec 5.5.1).
    """

    kp: float = 0.065
    ki: float = 0.025
    kd: float = 0.015
    n: float = 30.0
    force_limit_n: float = 0.2

    def __post_init__(self) -> None:
        _validate_numbers(self, "pid", positive=("n", "force_limit_n"),
                          nonnegative=("kp", "ki", "kd"))


@dataclass(frozen=True)
class RateParams:
    """Sampling rates of the multirate loop (Sec 5.3).

    Attributes
    ----------
    control_rate_hz : float
        Rate of estimator + controller + feedback linearisation [Hz]; 270.
        Must be an integer multiple of the camera rate.
    physics_dt_s : float
        Largest integration step of the plant between control ticks [s].
    """

    control_rate_hz: float = 270.0
    physics_dt_s: float = 1.0 / 1080.0

    def __post_init__(self) -> None:
        _validate_numbers(self, "rates", positive=("control_rate_hz", "physics_dt_s"))


@dataclass(frozen=True)
class Platform:
    """Everything physical about one platform: ball, coils, surface, camera, plant."""

    ball: BallParams = field(default_factory=BallParams)
    coils: CoilArrayParams = field(default_factory=CoilArrayParams)
    surface: SurfaceParams = field(default_factory=SurfaceParams)
    camera: CameraParams = field(default_factory=CameraParams)
    plant: PlantParams = field(default_factory=PlantParams)
    rates: RateParams = field(default_factory=RateParams)

    def __post_init__(self) -> None:
        ratio = self.rates.control_rate_hz / self.camera.rate_hz
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ParameterError(
                f"rates.control_rate_hz = {self.rates.control_rate_hz} must be an integer "
                f"multiple of camera.rate_hz = {self.camera.rate_hz}")

    @property
    def control_per_camera(self) -> int:
        """Number of control ticks per camera frame (6 on the reference platform)."""
        return int(round(self.rates.control_rate_hz / self.camera.rate_hz))

    def with_(self, **changes: Any) -> Platform:
        """Copy with some sub-parameter objects replaced."""
        return replace(self, **changes)
