"""Surfaces of revolution: the printed bowl and the surface its ball's centre moves on.

A surface is ``z = h(rho)``, ``rho = sqrt(x^2 + y^2)`` (metres), flat (h = 0)
inside the flat radius R.  Two families come from the thesis (Sec 2.2):

* ``arc``: a toroidal side, ``h = r - sqrt(r^2 - (rho - R)^2)`` (Eq. 2.3);
* ``parabola``: ``h = a (rho - R)^2`` (Eq. 2.2).

The ball's centre moves on the *offset* of the physical surface by r_b along its
normal (Sec 3.2).  For the arc that offset is again an arc, with r_e = r_s - r_b
(Eq. 3.8); for the parabola it is not a parabola, and is evaluated here exactly
by solving for the foot point with Newton's method; it develops a cusp when
r_b exceeds the parabola's smallest radius of curvature 1/(2a).  Centre
surfaces are measured from the ball's centre height on the flat region, as the
thesis's frame (origin r_b above the flat top face, Sec 3.1).

For the tests of the rolling model there are also a plane, a cone and a
spherical bowl.  All profile arithmetic lives in one compiled kernel,
:func:`profile_eval`, so that the dynamics' compiled integrators call exactly
the same geometry as the numpy methods here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np

from magman.params import (
    G_EARTH,
    ParameterError,
    SurfaceParams,
    check_finite,
    check_positive,
    check_range,
)

# Profile kinds understood by profile_eval.  Parameters p[...] per kind:
PLANE = 0  # p = []                       h = 0
FLAT_ARC = 1  # p = [R, r]                h = r - sqrt(r^2 - (rho-R)^2) for rho > R
FLAT_PARABOLA = 2  # p = [R, a]           h = a (rho-R)^2 for rho > R
FLAT_PARABOLA_OFFSET = 3  # p = [R, a, rb]  centre surface of FLAT_PARABOLA, offset by rb
CONE = 4  # p = [tan(alpha)]              h = rho tan(alpha)
SPHERE = 5  # p = [Rs]                    h = Rs - sqrt(Rs^2 - rho^2)


@nb.njit(cache=True, inline="always")
def arc_profile(u: float, r: float) -> tuple[float, float, float]:
    """Circular arc h = r - sqrt(r^2 - u^2) and its two derivatives at u = rho - R [m]."""
    # Keep the root's argument positive so that a point past the
    # arc's vertical tangent gives a finite (if meaningless) value, never NaN.
    s2 = max(r * r - u * u, 1e-18 * r * r)
    s = math.sqrt(s2)
    return r - s, u / s, r * r / (s2 * s)


@nb.njit(cache=True, inline="always")
def parabola_profile(u: float, a: float) -> tuple[float, float, float]:
    """Parabola h = a u^2 and its two derivatives at u = rho - R [m]."""
    return a * u * u, 2.0 * a * u, 2.0 * a


@nb.njit(cache=True)
def offset_parabola(rho: float, big_r: float, a: float, rb: float
                    ) -> tuple[float, float, float]:
    """Centre surface of z = a (rho - R)^2 offset by rb: (h, h', h'') at ``rho`` [m].

    Solves for the foot point s on the parabola whose normal offset by rb lands
    at rho, rho_c(s) = s - rb z'(s)/sqrt(1 + z'^2) (monotone while rb kappa < 1),
    by Newton's method.  Heights are relative to the flat part (minus rb); the
    formula is the analytic continuation, also for rho <= R.
    """
    s = rho
    for _ in range(50):
        zp = 2.0 * a * (s - big_r)
        q = math.sqrt(1.0 + zp * zp)
        g = s - rb * zp / q - rho
        dg = 1.0 - rb * 2.0 * a / (q * q * q)
        step = g / dg
        s -= step
        if abs(step) < 1e-15:
            break
    u = s - big_r
    zp = 2.0 * a * u
    q = math.sqrt(1.0 + zp * zp)
    return a * u * u + rb / q - rb, zp, 2.0 * a / (1.0 - rb * 2.0 * a / (q * q * q))


@nb.njit(cache=True, inline="always")
def profile_eval(kind: int, p: np.ndarray, rho: float) -> tuple[float, float, float]:
    """Height and its first two radial derivatives of a profile at ``rho``.

    Parameters
    ----------
    kind : int
        One of the module's profile kinds (PLANE, FLAT_ARC, ...).
    p : ndarray
        The kind's parameters, in metres (see the module constants).
    rho : float
        Radial distance from the axis [m], >= 0.

    Returns
    -------
    h, dh, d2h : float
        h(rho) [m], dh/drho [-], d^2h/drho^2 [1/m].
    """
    if kind == PLANE:
        return 0.0, 0.0, 0.0
    if kind == FLAT_ARC:
        u = rho - p[0]
        if u <= 0.0:
            return 0.0, 0.0, 0.0
        return arc_profile(u, p[1])
    if kind == FLAT_PARABOLA:
        u = rho - p[0]
        if u <= 0.0:
            return 0.0, 0.0, 0.0
        return parabola_profile(u, p[1])
    if kind == FLAT_PARABOLA_OFFSET:
        if rho <= p[0]:
            return 0.0, 0.0, 0.0
        return offset_parabola(rho, p[0], p[1], p[2])
    if kind == CONE:
        return rho * p[0], p[0], 0.0
    if kind == SPHERE:
        return arc_profile(rho, p[0])
    return math.nan, math.nan, math.nan


@nb.njit(cache=True)
def _profile_many(kind: int, p: np.ndarray, rho: np.ndarray) -> np.ndarray:
    out = np.empty((rho.size, 3))
    for i in range(rho.size):
        out[i, 0], out[i, 1], out[i, 2] = profile_eval(kind, p, rho[i])
    return out


@nb.njit(cache=True, inline="always")
def surface_local(kind: int, p: np.ndarray, x: float, y: float
                  ) -> tuple[float, float, float, float, float, float]:
    """Height, gradient and Hessian of z = h(sqrt(x^2+y^2)) at one point.

    Returns
    -------
    h, hx, hy, hxx, hxy, hyy : float
        Height [m], gradient [-] and Hessian [1/m] in Cartesian coordinates.
    """
    rho = math.sqrt(x * x + y * y)
    h, d1, d2 = profile_eval(kind, p, rho)
    if rho < 1e-12:
        # On the axis the surface is flat (all kinds here but the cone's apex) and
        # h'/rho -> h''(0).
        return h, 0.0, 0.0, d2, 0.0, d2
    ex = x / rho
    ey = y / rho
    t = d1 / rho
    return (h, d1 * ex, d1 * ey, d2 * ex * ex + t * ey * ey, (d2 - t) * ex * ey,
            d2 * ey * ey + t * ex * ex)


@dataclass(frozen=True, eq=False)
class SurfaceOfRevolution:
    """A surface z = h(rho) described by a compiled profile kind.

    Attributes
    ----------
    kind : int
        Profile kind (module constants PLANE, FLAT_ARC, ...).
    params : ndarray
        The kind's parameters [m or 1/m].
    rho_max : float
        Radius up to which the surface exists [m]; past it the ball has left.
    name : str
        Human-readable description.
    """

    kind: int
    params: np.ndarray
    rho_max: float
    name: str = ""

    def __post_init__(self) -> None:
        object.__setattr__(self, "params", np.ascontiguousarray(self.params, dtype=float))

    @property
    def flat_radius(self) -> float:
        """Radius of the flat (h = 0) centre [m]: R, inf for a plane, 0 for cone and sphere."""
        if self.kind in (FLAT_ARC, FLAT_PARABOLA, FLAT_PARABOLA_OFFSET):
            return float(self.params[0])
        return math.inf if self.kind == PLANE else 0.0

    # -- profile ----------------------------------------------------------------
    def profile(self, rho: np.ndarray | float) -> np.ndarray:
        """h, dh/drho, d2h/drho2 at radii ``rho`` [m]; shape ``rho.shape + (3,)``."""
        r = np.asarray(rho, dtype=float)
        out = _profile_many(self.kind, self.params, np.ascontiguousarray(r.ravel()))
        return out.reshape(r.shape + (3,))

    def height_rho(self, rho: np.ndarray | float) -> np.ndarray:
        """Height h(rho) [m]."""
        return self.profile(rho)[..., 0]

    def slope_deg(self, rho: np.ndarray | float) -> np.ndarray:
        """Slope angle alpha(rho) = atan(dh/drho) [deg] (Eq. 2.6)."""
        return np.degrees(np.arctan(self.profile(rho)[..., 1]))

    def curvatures(self, rho: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """Principal curvatures [1/m]: meridional and along the parallel circle."""
        pr = self.profile(rho)
        d1, d2 = pr[..., 1], pr[..., 2]
        q = np.sqrt(1.0 + d1**2)
        r = np.asarray(rho, dtype=float)
        with np.errstate(divide="ignore", invalid="ignore"):
            k_par = np.where(r > 1e-12, d1 / (np.maximum(r, 1e-300) * q), d2)
        return d2 / q**3, k_par

    # -- Cartesian ----------------------------------------------------------------
    def height(self, x: np.ndarray | float, y: np.ndarray | float) -> np.ndarray:
        """Height z = h(x, y) [m]."""
        rho = np.hypot(x, y)
        if type(rho) is np.ndarray and rho.ndim == 1 and rho.flags.c_contiguous:
            # profile()'s kernel without its reshaping (the control step's call, every tick)
            return _profile_many(self.kind, self.params, rho)[:, 0]
        return self.height_rho(rho)

    def gradient(self, x: np.ndarray | float, y: np.ndarray | float) -> np.ndarray:
        """Gradient (dh/dx, dh/dy) [-], shape ``broadcast(x, y).shape + (2,)``."""
        x, y = np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float))
        rho = np.hypot(x, y)
        d1 = self.profile(rho)[..., 1]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(rho > 1e-12, d1 / np.maximum(rho, 1e-300), 0.0)
        return np.stack([t * x, t * y], axis=-1)

    def hessian(self, x: np.ndarray | float, y: np.ndarray | float) -> np.ndarray:
        """Hessian of h(x, y) [1/m], shape ``(..., 2, 2)``."""
        x, y = np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float))
        rho = np.hypot(x, y)
        pr = self.profile(rho)
        d1, d2 = pr[..., 1], pr[..., 2]
        safe = np.maximum(rho, 1e-300)
        with np.errstate(divide="ignore", invalid="ignore"):
            ex = np.where(rho > 1e-12, x / safe, 1.0)
            ey = np.where(rho > 1e-12, y / safe, 0.0)
            t = np.where(rho > 1e-12, d1 / safe, d2)
        hxx = d2 * ex * ex + t * ey * ey
        hyy = d2 * ey * ey + t * ex * ex
        hxy = (d2 - t) * ex * ey
        return np.stack([np.stack([hxx, hxy], -1), np.stack([hxy, hyy], -1)], -2)

    def normal(self, x: np.ndarray | float, y: np.ndarray | float) -> np.ndarray:
        """Unit normal pointing up, away from the solid (-hx, -hy, 1)/norm, shape (..., 3)."""
        g = self.gradient(x, y)
        n = np.concatenate([-g, np.ones(g.shape[:-1] + (1,))], axis=-1)
        return n / np.linalg.norm(n, axis=-1, keepdims=True)

    def contains(self, x: np.ndarray | float, y: np.ndarray | float) -> np.ndarray:
        """True where (x, y) lies on the surface (rho < rho_max)."""
        return np.hypot(x, y) < self.rho_max


# -- constructors -----------------------------------------------------------------

def plane(rho_max: float = math.inf) -> SurfaceOfRevolution:
    """An infinite (or ``rho_max``-bounded) horizontal plane."""
    return SurfaceOfRevolution(PLANE, np.zeros(0), rho_max, "plane")


def cone(alpha_deg: float, rho_max: float = 0.2) -> SurfaceOfRevolution:
    """A cone h = rho tan(alpha), apex at the origin (not smooth there)."""
    a = check_range("cone alpha_deg", alpha_deg, 0.0, 89.0)
    return SurfaceOfRevolution(CONE, np.array([math.tan(math.radians(a))]), rho_max,
                               f"cone {a:g} deg")


def spherical_bowl(radius_m: float, rho_max: float | None = None) -> SurfaceOfRevolution:
    """A spherical bowl of radius ``radius_m`` whose sphere centre is at height radius_m."""
    r = check_positive("sphere radius_m", radius_m)
    return SurfaceOfRevolution(SPHERE, np.array([r]), 0.9 * r if rho_max is None else rho_max,
                               f"sphere r={r:g} m")


def flat_arc(flat_radius: float, side_radius: float, rho_max: float) -> SurfaceOfRevolution:
    """Flat centre of radius R with a circular-arc side of radius r (Eq. 2.3 / 3.8)."""
    return SurfaceOfRevolution(FLAT_ARC, np.array([flat_radius, side_radius]), rho_max,
                               f"flat R={flat_radius:g} + arc r={side_radius:g}")


def flat_parabola(flat_radius: float, a: float, rho_max: float) -> SurfaceOfRevolution:
    """Flat centre of radius R with a parabolic side z = a (rho - R)^2 (Eq. 2.2)."""
    return SurfaceOfRevolution(FLAT_PARABOLA, np.array([flat_radius, a]), rho_max,
                               f"flat R={flat_radius:g} + parabola a={a:g}")


@dataclass(frozen=True)
class Bowl:
    """The printed surface (top face) of a design, and the ball-centre surfaces over it.

    Attributes
    ----------
    params : SurfaceParams
        The design (R, r_s, r_build, profile).
    """

    params: SurfaceParams

    @property
    def physical(self) -> SurfaceOfRevolution:
        """The top face of the printed part, up to r_build."""
        p = self.params
        if p.profile == "arc":
            return flat_arc(p.flat_radius_m, p.side_radius_m, p.build_radius_m)
        return flat_parabola(p.flat_radius_m, p.parabola_a, p.build_radius_m)

    def edge_slope_deg(self) -> float:
        """Slope angle of the top face at r_build [deg]."""
        return float(self.physical.slope_deg(self.params.build_radius_m))

    def centre(self, ball_radius: float) -> SurfaceOfRevolution:
        """The surface on which the centre of a ball of radius ``ball_radius`` moves.

        Heights are measured from the centre's height on the flat region.  The
        surface ends where the contact point reaches r_build.

        Raises
        ------
        ParameterError
            If the ball does not fit the side's curvature (r_b >= r_s for the arc,
            a cusp of the offset parabola).
        """
        rb = check_positive("ball radius_m", ball_radius)
        p = self.params
        big_r, rbuild = p.flat_radius_m, p.build_radius_m
        if p.profile == "arc":
            re = p.side_radius_m - rb
            if re <= 0:
                raise ParameterError(
                    f"ball radius {rb} m >= side radius {p.side_radius_m} m: no rolling contact")
            rho_max = big_r + re * (rbuild - big_r) / p.side_radius_m
            return SurfaceOfRevolution(FLAT_ARC, np.array([big_r, re]), rho_max,
                                       f"centre of arc, r_e={re:g}")
        a = p.parabola_a
        if 2.0 * a * rb >= 1.0:
            raise ParameterError(
                f"surface.parabola_a = {a} 1/m: the offset by r_b = {rb} m has a cusp "
                f"(r_b >= 1/(2a) = {1 / (2 * a):.4g} m, the smallest radius of curvature)")
        zp = 2.0 * a * (rbuild - big_r)
        rho_max = rbuild - rb * zp / math.sqrt(1.0 + zp * zp)
        return SurfaceOfRevolution(FLAT_PARABOLA_OFFSET, np.array([big_r, a, rb]), rho_max,
                                   f"centre of parabola a={a:g}, r_b={rb:g}")


# -- design (Sec 2.3) -------------------------------------------------------------

def h_max_from_v(v: float, g: float = G_EARTH) -> float:
    """Height [m] a rolling ball of speed ``v`` [m/s] can climb: h = 7 v^2 / (10 g) (Eq. 2.5)."""
    check_positive("v", v, allow_zero=True)
    return 0.7 * v * v / g


def side_radius_from_alpha(alpha_max_deg: float, flat_radius: float,
                           build_radius: float) -> float:
    """Arc radius r_s [m] whose slope at r_build is ``alpha_max_deg`` (Eq. 2.7).

    r_s = (r_build - R) csc(alpha_max).
    """
    a = check_finite_open_angle(alpha_max_deg)
    _check_radii(flat_radius, build_radius)
    return (build_radius - flat_radius) / math.sin(math.radians(a))


def side_radius_from_vmax(v_max: float, flat_radius: float, build_radius: float,
                          g: float = G_EARTH) -> float:
    """Arc radius r_s [m] whose edge height equals h_max(v_max) (Eq. 2.8-2.9)."""
    v = check_positive("v_max", v_max)
    _check_radii(flat_radius, build_radius)
    z = h_max_from_v(v, g)
    span = build_radius - flat_radius
    return (span * span + z * z) / (2.0 * z)


def vmax_from_side_radius(side_radius: float, flat_radius: float, build_radius: float,
                          g: float = G_EARTH) -> float:
    """Largest flat-region speed [m/s] that stays below the edge height (Eq. 2.10)."""
    rs = check_positive("side_radius", side_radius)
    _check_radii(flat_radius, build_radius)
    span = build_radius - flat_radius
    if rs <= span:
        raise ParameterError(
            f"side_radius = {rs} m is too small for the slope's span {span:.6g} m")
    h = rs - math.sqrt(rs * rs - span * span)
    return math.sqrt(10.0 * g / 7.0 * h)


def check_finite_open_angle(alpha_deg: float) -> float:
    """Validate a slope angle in (0, 90) degrees."""
    a = check_finite("alpha_max_deg", alpha_deg)
    if not 0.0 < a < 90.0:
        raise ParameterError(f"alpha_max_deg must be in (0, 90) degrees, got {alpha_deg!r}")
    return a


def _check_radii(flat_radius: float, build_radius: float) -> None:
    r = check_positive("flat_radius", flat_radius)
    rb = check_positive("build_radius", build_radius)
    if r >= rb:
        raise ParameterError(
            f"flat_radius = {r} m must be smaller than build_radius = {rb} m")


@dataclass(frozen=True)
class SurfaceDesign:
    """Result of the surface design of Sec 2.3 (Table 2.1).

    Attributes
    ----------
    params : SurfaceParams
        The resulting surface.
    alpha_max_deg : float
        Requested slope at r_build [deg].
    v_max_m_s : float
        Largest flat-region speed below the edge height, thesis's Eq. 2.10 [m/s].
    v_max_centre_m_s : float
        The same with the height the ball's *centre* rises (contact at r_build) [m/s].
    edge_height_m : float
        Height of the top face at r_build [m].
    """

    params: SurfaceParams
    alpha_max_deg: float
    v_max_m_s: float
    v_max_centre_m_s: float
    edge_height_m: float

    def to_dict(self) -> dict[str, float | str]:
        """Machine-readable form (SI units)."""
        p = self.params
        return {"profile": p.profile, "flat_radius_m": p.flat_radius_m,
                "build_radius_m": p.build_radius_m, "side_radius_m": p.side_radius_m,
                "max_slope_deg": self.alpha_max_deg, "v_max_m_s": self.v_max_m_s,
                "v_max_centre_m_s": self.v_max_centre_m_s,
                "edge_height_m": self.edge_height_m}

    def table(self) -> str:
        """The design as Table 2.1, in the thesis's units."""
        a = self.alpha_max_deg
        deg, minutes = int(a), (a - int(a)) * 60
        rows = [("Maximal angle of slope", "alpha_max", f"{deg} deg {minutes:.0f}'"),
                ("Radius of flat region", "R", f"{self.params.flat_radius_m * 1e3:.1f} mm"),
                ("Radius of curved side", "r_s", f"{self.params.side_radius_m * 1e3:.1f} mm"),
                ("Outer (build) radius", "r_build",
                 f"{self.params.build_radius_m * 1e3:.1f} mm"),
                ("Edge height of top face", "h_edge", f"{self.edge_height_m * 1e3:.2f} mm"),
                ("Maximal allowed velocity (Eq. 2.10)", "v_max",
                 f"{self.v_max_m_s * 1e2:.1f} cm/s"),
                ("  with the ball centre's rise (r_b 15 mm)", "v_max,c",
                 f"{self.v_max_centre_m_s * 1e2:.1f} cm/s")]
        w = max(len(r[0]) for r in rows)
        return "\n".join(f"{d:<{w}}  {lab:>9}  {v:>12}" for d, lab, v in rows)


def design_surface(alpha_max_deg: float = 28.5, flat_radius: float = 0.053,
                   build_radius: float = 0.103, ball_radius: float = 0.015,
                   g: float = G_EARTH) -> SurfaceDesign:
    """Dimension the toroidal side from the largest slope at the edge (Sec 2.3).

    Parameters
    ----------
    alpha_max_deg : float
        Slope at r_build [deg], in (0, 90); 28.5 (28 deg 30').
    flat_radius, build_radius : float
        R and r_build [m].
    ball_radius : float
        r_b [m], for the centre-height variant of v_max.
    g : float
        Gravitational acceleration [m/s^2].
    """
    rs = side_radius_from_alpha(alpha_max_deg, flat_radius, build_radius)
    params = SurfaceParams(flat_radius_m=flat_radius, side_radius_m=rs,
                           build_radius_m=build_radius, profile="arc")
    v = vmax_from_side_radius(rs, flat_radius, build_radius, g)
    centre = Bowl(params).centre(ball_radius)
    hc = float(centre.height_rho(centre.rho_max))
    vc = math.sqrt(10.0 * g / 7.0 * hc)
    span = build_radius - flat_radius
    return SurfaceDesign(params=params, alpha_max_deg=float(alpha_max_deg), v_max_m_s=v,
                         v_max_centre_m_s=vc,
                         edge_height_m=rs - math.sqrt(rs * rs - span * span))


@dataclass(frozen=True)
class _ParabolaDesign(SurfaceDesign):
    """A SurfaceDesign whose side is a parabola: reports a instead of r_s."""

    def to_dict(self) -> dict[str, float | str]:
        d = super().to_dict()
        d.pop("side_radius_m", None)
        d["parabola_a"] = self.params.parabola_a
        return d

    def table(self) -> str:
        rows = super().table().splitlines()
        a = f"{self.params.parabola_a:.4g} 1/m"
        # Rows are "label  symbol  value" with widths w, 9 and 12.
        return "\n".join(
            f"{'Steepness of the parabola':<{len(r) - 25}}  {'a':>9}  {a:>12}"
            if "Radius of curved side" in r else r for r in rows)


def design_parabola(alpha_max_deg: float, a: float | None, flat_radius: float,
                    build_radius: float, ball_radius: float) -> SurfaceDesign:
    """A parabolic side z = a (rho - R)^2 (Eq. 2.2) as a SurfaceDesign.

    Without ``a`` the side is as steep at r_build as ``alpha_max_deg``:
    a = tan(alpha) / (2 (r_build - R)).
    """
    span = build_radius - flat_radius
    if a is None:
        alpha = check_finite_open_angle(alpha_max_deg)
        if span <= 0:
            raise ParameterError(f"flat_radius = {flat_radius} m must be smaller than "
                                 f"build_radius = {build_radius} m")
        a = math.tan(math.radians(alpha)) / (2.0 * span)
    params = SurfaceParams(flat_radius_m=flat_radius, build_radius_m=build_radius,
                           profile="parabola", parabola_a=a)
    edge = a * span * span
    centre = Bowl(params).centre(ball_radius)
    hc = float(centre.height_rho(centre.rho_max))
    return _ParabolaDesign(params=params, alpha_max_deg=math.degrees(math.atan(2.0 * a * span)),
                           v_max_m_s=math.sqrt(10.0 * G_EARTH / 7.0 * edge),
                           v_max_centre_m_s=math.sqrt(10.0 * G_EARTH / 7.0 * hc),
                           edge_height_m=edge)
