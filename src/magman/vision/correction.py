"""From image points to ball centres on the curved surface (thesis Sec 4.2-4.3).

A homography maps the image to *one* plane, the plane of ball centres on the
flat region.  A ball on the slopes sits higher, closer to the camera, so the
homography places it too far out: for the centred camera the error is
Eq. 4.3-4.4 (:func:`homography_error_centred`).  The thesis corrects it by
intersecting the ray through the measured point with the arc of possible ball
centres (Eq. 4.5-4.9, :func:`correct_centred`).

:func:`pixel_to_world` does the same for any camera pose and any surface of
:mod:`magman.surface`: it marches along the ray through the slab that holds
the ball-centre surface, takes the first crossing from the camera (the
physical root; NaN if there is none within the surface's radius) and refines
it by the Illinois method to ~1e-13 m.  It also removes the off-axis bias of
the silhouette's centre (:mod:`magman.vision.pinhole`) by a fixed-point
iteration on the exact cone geometry.

Coordinates: the world (platform) frame, origin on the axis on the flat top
face, z up, metres.  The thesis's z0 is the camera's distance to the plane of
ball centres on the flat region, i.e. camera height minus r_b.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numba as nb
import numpy as np

from magman.params import ParameterError, check_positive
from magman.surface import PLANE, SurfaceOfRevolution, profile_eval
from magman.vision.pinhole import PinholeCamera, silhouette_centres_normalised

if TYPE_CHECKING:  # pragma: no cover
    from matplotlib.figure import Figure

_SLAB_MARGIN_M = 1e-9
"""The march ends this far below the surface's lowest point (h >= 0), so that a
ray meeting the flat part exactly still shows a sign change."""


# -- thesis, centred camera (Eq. 4.2-4.9) -------------------------------------------------

def _check_geometry(z0: float, flat_radius: float, r_e: float) -> tuple[float, float, float]:
    return (check_positive("z0", z0), check_positive("flat_radius", flat_radius),
            check_positive("r_e", r_e))


def centre_height_arc(rho: np.ndarray | float, flat_radius: float, r_e: float) -> np.ndarray:
    """Height of the ball's centre above its flat-region plane, r_e - sqrt(r_e^2 - (rho-R)^2).

    Eq. 4.7 (zero for rho <= R) [m]; NaN past the arc's vertical tangent.
    """
    rho = np.asarray(rho, dtype=float)
    u = np.maximum(rho - flat_radius, 0.0)
    with np.errstate(invalid="ignore"):
        return r_e - np.sqrt(r_e * r_e - u * u)


def homography_error_centred(rho_c: np.ndarray | float, z0: float, flat_radius: float,
                             r_e: float) -> np.ndarray:
    """Error of the uncorrected homography for the centred camera, Eq. 4.3-4.4.

    Parameters
    ----------
    rho_c : array_like
        True radial distance of the ball's centre from the axis [m].
    z0 : float
        Camera distance to the plane of ball centres on the flat region [m].
    flat_radius, r_e : float
        R and the radius r_e = r_s - r_b of the ball-centre arc [m].

    Returns
    -------
    ndarray, shape rho_c.shape + (2,)
        (rho_hat - rho_c, z0 - z_c): the radial error of the measured position
        on the plane and the centre's height above it [m]; zero on the flat part.
    """
    z0, big_r, re = _check_geometry(z0, flat_radius, r_e)
    rho = np.asarray(rho_c, dtype=float)
    h = centre_height_arc(rho, big_r, re)
    # Eq. 4.3, rho_hat = rho z0 / (z0 - h), written as rho_hat - rho (exactly 0 for h = 0).
    return np.stack([rho * h / (z0 - h), h], axis=-1)


def correct_centred(rho_m: np.ndarray | float, z0: float, flat_radius: float, r_e: float,
                    rho_max: float | None = None) -> np.ndarray:
    """Corrected radial position rho_w of the ball's centre, thesis Eq. 4.8.

    The ray from the camera (on the axis, z0 above the plane of ball centres)
    through the homography's point rho_m on that plane is intersected with the
    arc of ball centres z = r_e - sqrt(r_e^2 - (rho - R)^2).  Squaring gives the
    full circle of radius r_e about (R, r_e); of its two crossings with the ray
    the larger rho lies on the lower half, the surface (the smaller one, met
    first from the camera, lies on the upper half z > r_e, which does not
    exist).  The thesis's printed Eq. 4.8 lost the sign before the root; it is::

        rho_w = (R rho_m^2 + rho_m z0^2 - r_e rho_m z0
                 + sqrt(rho_m^2 z0 [r_e^2 z0 + 2 r_e rho_m (rho_m - R) - z0 (R - rho_m)^2]))
                / (rho_m^2 + z0^2)

    Parameters
    ----------
    rho_m : array_like
        Radial distance of the homography's point [m].
    z0, flat_radius, r_e : float
        As in :func:`homography_error_centred`.
    rho_max : float, optional
        Largest radius the ball's centre can reach [m]; NaN beyond it.

    Returns
    -------
    ndarray
        rho_w [m]: equal to rho_m on the flat part (rho_m <= R), NaN where the ray
        misses the arc.
    """
    z0, big_r, re = _check_geometry(z0, flat_radius, r_e)
    rm = np.asarray(rho_m, dtype=float)
    with np.errstate(invalid="ignore", divide="ignore"):
        disc = rm * rm * z0 * (re * re * z0 + 2.0 * re * rm * (rm - big_r)
                               - z0 * (big_r - rm) ** 2)
        rw = (big_r * rm * rm + rm * z0 * z0 - re * rm * z0 + np.sqrt(disc)) / (rm * rm + z0 * z0)
    out = np.where(rm <= big_r, rm, rw)
    if rho_max is not None:
        out = np.where(out <= rho_max, out, np.nan)
    return out


def correct_centred_xy(xy_m: np.ndarray, z0: float, flat_radius: float, r_e: float,
                       ball_radius: float = 0.0, rho_max: float | None = None) -> np.ndarray:
    """Eq. 4.5-4.9: homography output (x_m, y_m) -> ball centre (x_w, y_w, z_w) [m].

    ``z_w`` is returned in the world frame (z up): ball_radius plus the centre's
    height above its flat-region plane, z0 (1 - rho_w / rho_m) (the thesis's
    Eq. 4.9 gives the depth z0 rho_w / rho_m below the camera instead).

    Parameters
    ----------
    xy_m : ndarray, shape (..., 2)
        Positions on the plane of ball centres from the homography [m].
    z0, flat_radius, r_e, rho_max : float
        As in :func:`correct_centred`.
    ball_radius : float
        r_b [m]; the flat-region centre height in the world frame.
    """
    xy = np.asarray(xy_m, dtype=float)
    if xy.shape[-1:] != (2,):
        raise ParameterError(f"xy_m must have shape (..., 2), got {xy.shape}")
    rm = np.hypot(xy[..., 0], xy[..., 1])
    rw = correct_centred(rm, z0, flat_radius, r_e, rho_max)
    with np.errstate(invalid="ignore", divide="ignore"):
        scale = np.where(rm > 0.0, rw / np.where(rm > 0.0, rm, 1.0), 1.0)
    z = ball_radius + z0 * (1.0 - scale)
    return np.concatenate([xy * scale[..., None], z[..., None]], axis=-1)


# -- general ray / surface intersection ---------------------------------------------------


RIM_MARGIN_M = 0.002
"""How far past the centre surface's rho_max rays are still intersected [m]."""

@nb.njit(cache=True, inline="always")
def _gap(kind: int, p: np.ndarray, z_off: float, ox: float, oy: float, oz: float,
         dx: float, dy: float, dz: float, s: float) -> float:
    # Height of the ray point above the (offset) surface [m].
    x = ox + s * dx
    y = oy + s * dy
    h, _, _ = profile_eval(kind, p, math.sqrt(x * x + y * y))
    return oz + s * dz - z_off - h


@nb.njit(cache=True)
def _first_crossing(kind: int, p: np.ndarray, z_off: float, rho_max: float, z_top: float,
                    o: tuple[float, float, float], d: tuple[float, float, float], ds: float
                    ) -> float:
    """Distance along the ray o + s d to its first downward crossing of z = z_off + h(rho)."""
    ox, oy, oz = o
    dx, dy, dz = d
    z_bot = z_off - _SLAB_MARGIN_M
    # Part of the ray inside the slab z_bot <= z <= z_top ...
    if abs(dz) < 1e-15:
        if oz < z_bot or oz > z_top:
            return math.nan
        s_lo, s_hi = 0.0, math.inf
    else:
        s1 = (z_top - oz) / dz
        s2 = (z_bot - oz) / dz
        s_lo = max(0.0, min(s1, s2))
        s_hi = max(s1, s2)
    # ... and inside the cylinder rho <= rho_max.
    a = dx * dx + dy * dy
    b = ox * dx + oy * dy
    c = ox * ox + oy * oy - rho_max * rho_max
    if a < 1e-30:
        if c > 0.0:
            return math.nan
    elif math.isfinite(rho_max):
        disc = b * b - a * c
        if disc < 0.0:
            return math.nan
        r = math.sqrt(disc)
        s_lo = max(s_lo, (-b - r) / a)
        s_hi = min(s_hi, (-b + r) / a)
    if not s_hi > s_lo or not math.isfinite(s_hi):
        return math.nan
    n = max(1, int(math.ceil((s_hi - s_lo) / ds)))
    step = (s_hi - s_lo) / n
    sa = s_lo
    ga = _gap(kind, p, z_off, ox, oy, oz, dx, dy, dz, sa)
    for k in range(1, n + 1):
        sb = s_hi if k == n else s_lo + k * step
        gb = _gap(kind, p, z_off, ox, oy, oz, dx, dy, dz, sb)
        if ga > 0.0 and gb <= 0.0:
            if gb == 0.0:
                return sb
            # Illinois (modified regula falsi): superlinear, keeps the bracket.
            side = 0
            sc_prev = sa
            for _ in range(200):
                sc = (sa * gb - sb * ga) / (gb - ga)
                gc = _gap(kind, p, z_off, ox, oy, oz, dx, dy, dz, sc)
                if gc == 0.0 or abs(sc - sc_prev) < 1e-14:
                    return sc
                sc_prev = sc
                if gc > 0.0:
                    sa, ga = sc, gc
                    if side == 1:
                        gb *= 0.5
                    side = 1
                else:
                    sb, gb = sc, gc
                    if side == -1:
                        ga *= 0.5
                    side = -1
            return 0.5 * (sa + sb)
        sa, ga = sb, gb
    return math.nan


@nb.njit(cache=True)
def _intersect_many(kind: int, p: np.ndarray, z_off: float, rho_max: float, z_top: float,
                    origin: np.ndarray, dirs: np.ndarray, ds: float, out_s: np.ndarray) -> None:
    for i in range(dirs.shape[0]):
        out_s[i] = _first_crossing(kind, p, z_off, rho_max, z_top,
                                   (origin[0], origin[1], origin[2]),
                                   (dirs[i, 0], dirs[i, 1], dirs[i, 2]), ds)


def ray_surface_intersection(origin: np.ndarray, directions: np.ndarray,
                             surface: SurfaceOfRevolution, z_offset: float = 0.0,
                             step_m: float = 2.5e-4) -> tuple[np.ndarray, np.ndarray]:
    """First crossing of rays with the surface z = z_offset + h(rho), rho <= rho_max.

    The ray is sampled every ``step_m`` through the slab between the surface's
    lowest and highest points (inside the cylinder rho <= rho_max); the first
    sign change of z_ray - z_offset - h(rho_ray) from above to below brackets
    the root, refined to ~1e-13 m.  Two crossings closer than ``step_m`` (a ray
    grazing the surface) are missed; for the bowl's curvature radii (~0.1 m)
    that needs the ray within ~1e-4 rad of tangency.

    Parameters
    ----------
    origin : ndarray, shape (3,)
        Common origin of the rays (the camera centre) [m].
    directions : ndarray, shape (..., 3)
        Unit ray directions.
    surface : SurfaceOfRevolution
        Profile h(rho) >= 0, non-decreasing up to ``surface.rho_max``.
    z_offset : float
        Height of the surface's flat part [m] (r_b for a ball-centre surface).
    step_m : float
        Sampling step along the ray [m].

    Returns
    -------
    points : ndarray, shape (..., 3)
        Intersection points [m], NaN where the ray misses.
    distance : ndarray, shape (...)
        Distance from the origin [m], NaN where the ray misses.
    """
    o = np.ascontiguousarray(np.asarray(origin, dtype=float).reshape(3))
    d = np.asarray(directions, dtype=float)
    if d.shape[-1:] != (3,):
        raise ParameterError(f"directions must have shape (..., 3), got {d.shape}")
    check_positive("step_m", step_m)
    rho_max = float(surface.rho_max)
    if not math.isfinite(rho_max) and surface.kind != PLANE:
        raise ParameterError(f"surface {surface.name!r} needs a finite rho_max for ray casting")
    z_top = float(z_offset) + (0.0 if surface.kind == PLANE
                               else float(surface.height_rho(rho_max)))
    flat = np.ascontiguousarray(d.reshape(-1, 3))
    s = np.empty(flat.shape[0])
    _intersect_many(surface.kind, surface.params, float(z_offset), rho_max, z_top, o, flat,
                    float(step_m), s)
    s = s.reshape(d.shape[:-1])
    return o + s[..., None] * d, s


@dataclass(frozen=True, eq=False)
class BackProjection:
    """Ball centres recovered from image points by :func:`pixel_to_world`.

    Attributes
    ----------
    centres_m : ndarray, shape (N, 3)
        Ball centres in the world frame [m]; NaN rows where the ray misses.
    ray_pixels : ndarray, shape (N, 2)
        Pixels of the rays finally used, i.e. the projections of the recovered
        centres [px] (in the camera's image, through its distortion).
    bias_px : ndarray, shape (N, 2)
        Silhouette-centre minus centre-projection offset removed [px] (zero when
        ``silhouette=False``).
    iterations : int
        Fixed-point iterations done.
    """

    centres_m: np.ndarray
    ray_pixels: np.ndarray
    bias_px: np.ndarray
    iterations: int

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (metres, pixels; NaN as null)."""
        def clean(a: np.ndarray) -> list:
            return [[None if not math.isfinite(v) else float(v) for v in row] for row in a]
        return {"centres_m": clean(self.centres_m), "ray_pixels": clean(self.ray_pixels),
                "bias_px": clean(self.bias_px), "iterations": self.iterations}


def back_project(camera: PinholeCamera, pixels: np.ndarray, centre_surface: SurfaceOfRevolution,
                 ball_radius: float, silhouette: bool = True, max_iter: int = 10,
                 tol_px: float = 1e-8, step_m: float = 2.5e-4) -> BackProjection:
    """:func:`pixel_to_world` with the diagnostics (:class:`BackProjection`)."""
    rb = check_positive("ball_radius", ball_radius)
    px = np.asarray(pixels, dtype=float)
    if px.shape[-1:] != (2,):
        raise ParameterError(f"pixels must have shape (N, 2), got {px.shape}")
    px = px.reshape(-1, 2)
    # A ball at the very rim images a little beyond it (the silhouette bias and
    # the detector's error), so rays are intersected out to rho_max + 2 mm.
    centre_surface = SurfaceOfRevolution(centre_surface.kind, centre_surface.params,
                                         centre_surface.rho_max + RIM_MARGIN_M,
                                         centre_surface.name)
    if camera.has_distortion:
        # With a lens the measured centroid is that of the distorted silhouette: iterate
        # in the camera's own pixels, predicting that centroid (PinholeCamera.silhouette).
        def bias_px(centres: np.ndarray) -> np.ndarray:
            return camera.silhouette(centres, rb).centres_px - camera.project(centres)

        centres, ray_px, bias, it = _fixed_point(px, camera.rays, bias_px, 1.0, centre_surface,
                                                 rb, silhouette, max_iter, tol_px, step_m)
        return BackProjection(centres, ray_px, bias, it)

    def bias_normalised(centres: np.ndarray) -> np.ndarray:
        # Exact cone geometry; the bias changes by ~1e-3 of the centre's displacement,
        # so the iteration contracts by ~1e-3 per step.
        pc = camera.to_camera(centres)
        with np.errstate(invalid="ignore", divide="ignore"):
            proj = pc[:, :2] / pc[:, 2:3]
        return silhouette_centres_normalised(pc, rb) - proj

    centres, xy, bias, it = _fixed_point(camera.pixels_to_normalised(px), camera.rays_normalised,
                                         bias_normalised, 0.5 * (camera.fx + camera.fy),
                                         centre_surface, rb, silhouette, max_iter, tol_px, step_m)
    return BackProjection(centres, camera.normalised_to_pixels(xy),
                          bias * np.array([camera.fx, camera.fy]), it)


def _fixed_point(meas: np.ndarray, rays: Callable, bias_of: Callable, px_scale: float,
                 surface: SurfaceOfRevolution, rb: float, silhouette: bool, max_iter: int,
                 tol_px: float, step_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    # Ray through ``meas - bias``, bias predicted at the centre found; ``px_scale`` turns
    # a change of the ray's coordinates into pixels.
    ray, bias, it, done = meas.copy(), np.zeros_like(meas), 0, False
    while True:
        o, d = rays(ray)
        centres, _ = ray_surface_intersection(o, d, surface, rb, step_m)
        if done or not silhouette or it >= max_iter:
            return centres, ray, bias, it
        new_bias = bias_of(centres)
        new_bias = np.where(np.isfinite(new_bias), new_bias, 0.0)
        new_ray = meas - new_bias
        done = np.max(np.abs(new_ray - ray), initial=0.0) * px_scale < tol_px
        ray, bias = new_ray, new_bias
        it += 1


def pixel_to_world(camera: PinholeCamera, pixels: np.ndarray, centre_surface: SurfaceOfRevolution,
                   ball_radius: float, silhouette: bool = True, max_iter: int = 10,
                   tol_px: float = 1e-8) -> np.ndarray:
    """Ball centres [m] from their image centres, for any camera pose and surface.

    Parameters
    ----------
    camera : PinholeCamera
        Calibrated camera (distortion is undone first).
    pixels : ndarray, shape (N, 2)
        Image centres (u, v) of the balls [px].  With ``silhouette=True`` these
        are centres of the silhouettes (what a detector measures), otherwise
        projections of the ball centres.  With lens distortion the silhouette
        centre is the area centroid of the distorted silhouette.
    centre_surface : SurfaceOfRevolution
        The surface the ball's centre moves on, e.g. ``Bowl(params).centre(r_b)``;
        in the world frame the centre is at z = r_b + h(rho).
    ball_radius : float
        r_b [m].
    silhouette : bool
        Remove the off-axis bias of the silhouette centre (fixed-point iteration
        on the tangent cone; converges to ``tol_px`` in 2-3 steps).
    max_iter : int
        Cap on the fixed-point iterations.
    tol_px : float
        Convergence threshold on the ray's pixel [px].

    Returns
    -------
    ndarray, shape (N, 3)
        World coordinates of the ball centres [m]; NaN rows where the ray does
        not meet the ball-centre surface within rho_max + 2 mm.
    """
    return back_project(camera, pixels, centre_surface, ball_radius, silhouette, max_iter,
                        tol_px).centres_m


# -- profiles for the thesis's figures -------------------------------------------------------

@dataclass(frozen=True, eq=False)
class HomographyErrorProfile:
    """Eq. 4.3-4.4 along rho for the centred camera (thesis Fig. 4.1).

    Attributes
    ----------
    rho_c : ndarray
        True radial positions of the ball's centre [m].
    height : ndarray
        Centre height above its flat-region plane, z0 - z_c [m].
    rho_hat : ndarray
        Radial position the homography reports [m].
    z0, flat_radius, r_e : float
        Geometry [m].
    """

    rho_c: np.ndarray
    height: np.ndarray
    rho_hat: np.ndarray
    z0: float
    flat_radius: float
    r_e: float

    @property
    def radial_error(self) -> np.ndarray:
        """rho_hat - rho_c [m]."""
        return self.rho_hat - self.rho_c

    def error_at(self, rho: float) -> float:
        """Radial error at radius ``rho`` [m] (exact, not interpolated)."""
        return float(homography_error_centred(rho, self.z0, self.flat_radius, self.r_e)[0])

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form [m]."""
        return {"z0_m": self.z0, "flat_radius_m": self.flat_radius, "r_e_m": self.r_e,
                "rho_c_m": self.rho_c.tolist(), "height_m": self.height.tolist(),
                "rho_hat_m": self.rho_hat.tolist(),
                "radial_error_m": self.radial_error.tolist()}

    def plot(self) -> Figure:
        """Fig. 4.1: deprecated (warns), use :func:`magman.vision.figures.plot_homography_error`."""
        return _deprecated_plot("plot_homography_error", self)


def homography_error_profile(z0: float = 0.40, flat_radius: float = 0.053,
                             r_e: float = 0.0895, rho_end: float = 0.103,
                             n: int = 101) -> HomographyErrorProfile:
    """Eq. 4.3-4.4 from the axis to ``rho_end`` (r_build in the thesis) [m]."""
    rho = np.linspace(0.0, check_positive("rho_end", rho_end), int(n))
    e = homography_error_centred(rho, z0, flat_radius, r_e)
    return HomographyErrorProfile(rho, e[:, 1], rho + e[:, 0], float(z0), float(flat_radius),
                                  float(r_e))


@dataclass(frozen=True, eq=False)
class CorrectionProfile:
    """Eq. 4.8 applied to homography outputs rho_m (thesis Fig. 4.2).

    Attributes
    ----------
    rho_m : ndarray
        Homography's radial positions on the plane of ball centres [m].
    rho_w : ndarray
        Corrected radial positions (Eq. 4.8) [m].
    height : ndarray
        Corrected centre heights above the flat-region plane [m].
    rho_w_general, height_general : ndarray
        The same from the general ray/surface intersection [m].
    z0, flat_radius, r_e : float
        Geometry [m].
    """

    rho_m: np.ndarray
    rho_w: np.ndarray
    height: np.ndarray
    rho_w_general: np.ndarray
    height_general: np.ndarray
    z0: float
    flat_radius: float
    r_e: float

    @property
    def max_disagreement_m(self) -> float:
        """Largest |Eq. 4.8 - general intersection| in rho or height [m]."""
        d = np.concatenate([np.abs(self.rho_w - self.rho_w_general),
                            np.abs(self.height - self.height_general)])
        return float(np.nanmax(d))

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form [m]."""
        return {"z0_m": self.z0, "flat_radius_m": self.flat_radius, "r_e_m": self.r_e,
                "rho_m": self.rho_m.tolist(), "rho_w": self.rho_w.tolist(),
                "height_m": self.height.tolist(),
                "max_disagreement_m": self.max_disagreement_m}

    def plot(self) -> Figure:
        """Fig. 4.2: deprecated (warns), use :func:`magman.vision.figures.plot_correction`."""
        return _deprecated_plot("plot_correction", self)


def correction_profile(z0: float = 0.40, flat_radius: float = 0.053, r_e: float = 0.0895,
                       rho_end: float = 0.103, n: int = 101) -> CorrectionProfile:
    """Eq. 4.8 for homography outputs rho_m in [0, rho_end], checked by ray casting."""
    from magman.surface import flat_arc
    rho_m = np.linspace(0.0, check_positive("rho_end", rho_end), int(n))
    rho_w = correct_centred(rho_m, z0, flat_radius, r_e)
    with np.errstate(invalid="ignore", divide="ignore"):
        height = np.where(rho_m > 0, z0 * (1.0 - rho_w / np.where(rho_m > 0, rho_m, 1.0)), 0.0)
    # General intersection: camera on the axis z0 above the plane z = 0 of ball centres.
    surf = flat_arc(flat_radius, r_e, flat_radius + r_e * (1.0 - 1e-9))
    origin = np.array([0.0, 0.0, z0])
    d = np.stack([rho_m, np.zeros_like(rho_m), -np.full_like(rho_m, z0)], axis=-1)
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    pts, _ = ray_surface_intersection(origin, d, surf, 0.0)
    return CorrectionProfile(rho_m, rho_w, height, pts[:, 0], pts[:, 2], float(z0),
                             float(flat_radius), float(r_e))


def _deprecated_plot(name: str, profile: Any) -> Figure:
    import importlib
    import warnings

    warnings.warn(f"profile.plot() is deprecated: use magman.vision.figures.{name}(profile); "
                  "it goes in the next release", DeprecationWarning, stacklevel=3)
    return getattr(importlib.import_module("magman.vision.figures"), name)(profile)
