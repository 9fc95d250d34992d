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
from dataclasses import dataclass, field, replace
from typing import Any

from magman.schema import ParameterError, key, validate

__all__ = ["G_EARTH", "ParameterError", "check_finite", "check_positive", "check_range",
           "BallParams", "CoilArrayParams", "SurfaceParams", "CameraParams", "PlantParams",
           "PIDGains", "RateParams", "Platform"]

G_EARTH = 9.81
"""Gravitational acceleration used throughout [m/s^2]."""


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

    mass_kg: float = key(0.110, unit="kg", gt=0, plausible=(1e-3, 2.0),
                         hint="values are SI (kilograms, not grams)")
    radius_m: float = key(0.015, unit="m", gt=0, plausible=(1e-3, 0.05))
    force_scale: float = key(1.0, unit="-", ge=0, plausible=(0, 10))
    field_height_m: float = key(0.0145, unit="m", gt=0, plausible=(1e-3, 0.1))

    def __post_init__(self) -> None:
        validate(self, "ball")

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
        Array size; 4 x 4 on the reference platform (Sec 1.3).  The platform is
        built of modules of 2 x 2 coils (Sec 1.3), so both are even.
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

    rows: int = key(4, ge=2, plausible=(2, 64), multiple_of=2,
                    hint="the array is made of modules of 2 x 2 coils")
    cols: int = key(4, ge=2, plausible=(2, 64), multiple_of=2,
                    hint="the array is made of modules of 2 x 2 coils")
    pitch_m: float = key(0.025, unit="m", gt=0, plausible=(5e-3, 0.2))
    i_max_a: float = key(0.42, unit="A", gt=0, plausible=(1e-3, 10.0),
                         hint="values are SI (amperes, not milliamperes)")
    coefficient: float = key(1.85e-9, unit="N m^5", gt=0, plausible=(1e-12, 1e-6),
                             hint="Eq. 1.5's c is 1.85e-9 with lengths in metres")
    f_quad: float = key(11.1, unit="1/A^2", gt=0, plausible=(0, 1e3))
    f_cubic: float = key(13.6, unit="1/A^3", ge=0, plausible=(0, 1e4))

    def __post_init__(self) -> None:
        validate(self, "coils")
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

    flat_radius_m: float = key(0.053, unit="m", gt=0, plausible=(5e-3, 0.5))
    side_radius_m: float = key(0.1045, unit="m", gt=0, plausible=(5e-3, 5.0))
    build_radius_m: float = key(0.103, unit="m", gt=0, plausible=(1e-2, 0.5))
    profile: str = key("arc", choices=("arc", "parabola"))
    parabola_a: float = key(5.0, unit="1/m", gt=0, plausible=(1e-2, 1e3))

    def __post_init__(self) -> None:
        validate(self, "surface")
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

    rate_hz: float = key(45.0, unit="Hz", gt=0, plausible=(1.0, 1e4))
    exposure_s: float = key(0.0075, unit="s", ge=0, plausible=(0, 1.0),
                            hint="values are SI (seconds, not milliseconds)")
    latency_s: float = key(0.0261, unit="s", ge=0, plausible=(0, 1.0),
                           hint="values are SI (seconds, not milliseconds)")
    delay_samples: int = key(1, ge=0, plausible=(0, 100))
    noise_std_m: float = key(0.0, unit="m", ge=0, plausible=(0, 0.01))

    def __post_init__(self) -> None:
        validate(self, "camera")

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

    friction_b: float = key(0.1, unit="kg/s", ge=0, plausible=(0, 10.0))
    rolling_resistance: float = key(0.0, unit="-", ge=0, plausible=(0, 0.5))
    tilt_deg: float = key(0.0, unit="deg", ge=-10.0, le=10.0)
    tilt_azimuth_deg: float = key(0.0, unit="deg", plausible=(-360.0, 360.0))
    coil_coefficient_factor: float = key(1.0, unit="-", ge=0, plausible=(0, 10.0))
    gravity_m_s2: float = key(G_EARTH, unit="m/s^2", gt=0, plausible=(0.1, 100.0))
    attraction_n: float = key(0.025 * 0.039 / 0.110, unit="N", ge=0, plausible=(0, 1.0))
    restitution: float = key(0.8, unit="-", ge=0.0, le=1.0)

    def __post_init__(self) -> None:
        validate(self, "plant")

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

    kp: float = key(0.065, unit="N/d_c", ge=0, plausible=(0, 100.0))
    ki: float = key(0.025, unit="N/(d_c s)", ge=0, plausible=(0, 100.0))
    kd: float = key(0.015, unit="N s/d_c", ge=0, plausible=(0, 100.0))
    n: float = key(30.0, unit="1/s", gt=0, plausible=(0, 1e4))
    force_limit_n: float = key(0.2, unit="N", gt=0, plausible=(0, 10.0))

    def __post_init__(self) -> None:
        validate(self, "pid")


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

    control_rate_hz: float = key(270.0, unit="Hz", gt=0, plausible=(1.0, 1e5))
    physics_dt_s: float = key(1.0 / 1080.0, unit="s", gt=0, plausible=(1e-6, 0.1))

    def __post_init__(self) -> None:
        validate(self, "rates")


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
