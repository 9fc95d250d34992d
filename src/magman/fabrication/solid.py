"""The printable bowl: the designed top face thickened into a watertight solid (Sec 2.4.1).

Radial cross-section (``rho`` from the axis, ``z`` up, flat top face at z = 0):

* **top face** ``z = h(rho)`` of the design (:attr:`magman.surface.Bowl.physical`)
  for ``0 <= rho <= r_build``;
* **wall**: the top face offset by ``t`` along its *outer* normal ``(sin a, -cos a)``
  (``tan a = h'``), so the top face keeps the designed shape (the thesis's "Thicken
  ... along the outer normal so that r_s remains unchanged"); for the arc the
  underside is an arc of radius r_s + t.  It ends at r_build in a cut along the normal;
* **base**: a solid cylinder of radius ``r_base`` on the print bed (``z_bed = -t``),
  clipped by the top face and optionally capped at ``z_bed + H``, so the first,
  nearly horizontal layers of the slopes rest on material, not on supports
  (Sec 2.4.1, 2.4.3);
* an optional vertical **rim** of height ``rim_height`` above the edge (Sec 2.3);
* four **mounting holes** (8.2 mm, 5 mm deep, centres on a 130 mm square) drilled
  up from the bed.

The hole centres are 65 sqrt(2) = 91.9 mm from the axis, under the *slope*
(R = 53 mm), so "under the flat region" can only mean the flat *bottom* (the bed
plane), which reaches past R only where the base widens it.  A hole needs
``min_wall`` on the side (``c + d_poly/2 + min_wall <= max(R, r_base)``) and
above: h rises with rho, so the ceiling's lowest cover is at its point nearest
the axis, ``z_bed + depth + min_wall <= h(c - d_poly/2)`` (d_poly: the polygon
actually cut).  The defaults leave 2.95 mm above each hole.

Faceting.  The section is revolved in N steps ``dtheta``; the top profile is
sampled at radii ``rho_i`` (vertices on the true surface, one at rho = R).
Meridians and parallels are lines of curvature (``k_m = h''/(1 + h'^2)^(3/2)``,
``k_p = sin(a)/rho``), and the linear interpolant on a cell ``ds x rho dtheta``
deviates from the surface by at most, at the cell's centre,

    e = (k_m ds^2 + rho sin(a) dtheta^2) / 8.

(A cell is an isosceles trapezoid, cyclic also in the curvature metric, so
either diagonal's triangles peak at r_c^2/2 <= (H^2 + b^2)/8 while b^2 - a^2 <=
8 H^2 (here ~1 % of it): e with the outer parallel bounds both.)  The top face
is convex, so facets lie on or above it and e is one-sided.  ``dtheta`` takes a
fraction f of the tolerance at the worst parallel (max rho sin a, at r_build),
each radial step the rest, ``k_m ds^2/8 <= tol - rho sin(a) dtheta^2/8``, and f
minimises the facet count.  The bound neglects O(k^2 ds^3), some 3 % of e; the
checks measure the actual deviation.

Parameters and results are SI; the mesh is in millimetres, the unit of slicers and
STL/3MF, also because manifold3d's 2-D booleans (Clipper2) round to 1e-8 of a unit:
1e-11 m in mm, 1e-8 m in metres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

import manifold3d as mf
import numpy as np
import trimesh

from magman.params import ParameterError, SurfaceParams, check_finite, check_positive
from magman.surface import Bowl, SurfaceOfRevolution

MM = 1e3
"""Millimetres per metre (mesh coordinates are in mm)."""

ULTIMAKER2_BUILD_VOLUME_M = (0.230, 0.225, 0.205)
"""Build volume of the Ultimaker 2 [m] (x, y, z), Sec 2.1."""


def polygon_sides(radius: float, tol: float) -> int:
    """Polygon sides for a circle: sagitta ``radius (1 - cos(pi/n)) <= tol``, n >= 12, 4 | n."""
    n = math.ceil(math.pi / math.acos(1.0 - min(tol / radius, 1.0)))
    return max(12, 4 * math.ceil(n / 4))


def manifold_mesh(solid: mf.Manifold) -> trimesh.Trimesh:
    """A manifold3d solid as an unprocessed trimesh (float64 vertices)."""
    m = solid.to_mesh64()
    return trimesh.Trimesh(np.asarray(m.vert_properties)[:, :3].copy(),
                           np.asarray(m.tri_verts).astype(np.int64), process=False)


@dataclass(frozen=True)
class FabricationParams:
    """How the designed top face becomes a printable part (Sec 2.4).

    Attributes
    ----------
    thickness_m : float
        Wall thickness t along the outer normal [m]; 2 mm (the thesis's 1 mm was
        too thin for the slopes, Sec 2.4.3).
    base_radius_m : float
        Radius of the base cylinder under the part [m]; 99 mm, which holds the
        mounting holes (outer edge at 96.0 mm) with 3 mm of wall.  0 (or anything
        <= R) means no base beyond the flat region.
    base_height_m : float or None
        Height of the base cylinder above the bed [m]; None fills it up to the
        top face (no gap between base and slope anywhere inside r_base).
    rim_height_m : float
        Height of the optional vertical safety rim above the edge [m]; 0 = none.
    rim_width_m : float or None
        Horizontal width of the rim [m]; None = ``thickness_m``.
    hole_diameter_m, hole_depth_m, hole_square_m : float
        Mounting holes: diameter 8.2 mm, depth 5 mm, centres on the corners of a
        130 mm square (Sec 2.4.1) [m].
    hole_segments : int or None
        Polygon sides of a hole; None derives it from ``chord_tol_m``.  The
        polygon circumscribes the nominal circle so a hole is never narrower.
    min_wall_m : float
        Smallest wall accepted around the holes (side and ceiling) [m]; 1 mm.
    chord_tol_m : float
        Largest normal deviation of the faceted top face from the design [m];
        0.02 mm.
    density_kg_m3 : float
        Filament density [kg/m^3]; 1240 for PLA.
    build_volume_m : tuple of float
        Printer build volume (x, y, z) [m]; Ultimaker 2.
    support_angle_deg : float
        Overhang angle above which a slicer adds supports [deg]; 45, as the
        thesis's MeshMixer setting (Sec 2.4.1).
    slope_limit_deg : float
        Slope above which the ball stops rolling [deg]; 30 (Sec 2.3).
    """

    thickness_m: float = 0.002
    base_radius_m: float = 0.099
    base_height_m: float | None = None
    rim_height_m: float = 0.0
    rim_width_m: float | None = None
    hole_diameter_m: float = 0.0082
    hole_depth_m: float = 0.005
    hole_square_m: float = 0.130
    hole_segments: int | None = None
    min_wall_m: float = 0.001
    chord_tol_m: float = 2e-5
    density_kg_m3: float = 1240.0
    build_volume_m: tuple[float, float, float] = field(
        default=ULTIMAKER2_BUILD_VOLUME_M)
    support_angle_deg: float = 45.0
    slope_limit_deg: float = 30.0

    def __post_init__(self) -> None:
        pre = "fabrication"
        check_positive(f"{pre}.thickness_m", self.thickness_m)
        check_positive(f"{pre}.base_radius_m", self.base_radius_m, allow_zero=True)
        if self.base_height_m is not None:
            check_positive(f"{pre}.base_height_m", self.base_height_m)
        check_positive(f"{pre}.rim_height_m", self.rim_height_m, allow_zero=True)
        if self.rim_width_m is not None:
            check_positive(f"{pre}.rim_width_m", self.rim_width_m)
        for name in ("hole_diameter_m", "hole_depth_m", "hole_square_m", "min_wall_m",
                     "density_kg_m3"):
            check_positive(f"{pre}.{name}", getattr(self, name))
        tol = check_positive(f"{pre}.chord_tol_m", self.chord_tol_m)
        if tol > 1e-3:
            raise ParameterError(f"{pre}.chord_tol_m = {tol!r} m is coarser than 1 mm")
        if self.hole_segments is not None and (
                isinstance(self.hole_segments, bool) or not isinstance(self.hole_segments, int)
                or self.hole_segments < 6):
            raise ParameterError(
                f"{pre}.hole_segments must be an integer >= 6, got {self.hole_segments!r}")
        if self.hole_diameter_m >= self.hole_square_m:
            raise ParameterError(
                f"{pre}.hole_diameter_m = {self.hole_diameter_m!r} m must be smaller than "
                f"{pre}.hole_square_m = {self.hole_square_m!r} m: neighbouring holes would merge")
        if len(self.build_volume_m) != 3:
            raise ParameterError(f"{pre}.build_volume_m must have 3 sides, got "
                                 f"{self.build_volume_m!r}")
        for v in self.build_volume_m:
            check_positive(f"{pre}.build_volume_m", v)
        for name in ("support_angle_deg", "slope_limit_deg"):
            s = check_finite(f"{pre}.{name}", getattr(self, name))
            if not 0.0 < s < 90.0:
                raise ParameterError(f"{pre}.{name} must be in (0, 90), got {s!r}")

    @property
    def rim_width(self) -> float:
        """Effective rim width [m]."""
        return self.thickness_m if self.rim_width_m is None else self.rim_width_m

    @property
    def z_bed_m(self) -> float:
        """Height of the print bed (underside of the flat region) [m]: -t."""
        return -self.thickness_m

    def hole_centres_m(self) -> np.ndarray:
        """Centres (x, y) of the four holes [m], shape (4, 2), on the square's corners."""
        a = 0.5 * self.hole_square_m
        return np.array([[a, a], [-a, a], [-a, -a], [a, -a]])

    @property
    def hole_centre_distance_m(self) -> float:
        """Distance of each hole's centre from the axis [m]: side / sqrt(2)."""
        return self.hole_square_m / math.sqrt(2.0)

    def n_hole_segments(self) -> int:
        """Polygon sides of a hole (``hole_segments``, else :func:`polygon_sides`)."""
        if self.hole_segments is not None:
            return self.hole_segments
        return polygon_sides(0.5 * self.hole_diameter_m, self.chord_tol_m)

    def hole_poly_radius_m(self) -> float:
        """Circumradius of the hole polygon [m]: r / cos(pi/n) (inradius = nominal r)."""
        return 0.5 * self.hole_diameter_m / math.cos(math.pi / self.n_hole_segments())

    def to_dict(self) -> dict[str, object]:
        """All parameters (SI)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


# -- profile helpers (metres) -----------------------------------------------------

@dataclass(frozen=True, eq=False)
class WallProfile:
    """Top face ``surface`` (z = h(rho) [m]) and the underside of a wall of ``thickness`` t
    [m], in the radial cross-section."""

    surface: SurfaceOfRevolution
    thickness: float

    @property
    def flat_radius(self) -> float:
        """R [m]."""
        return float(self.surface.params[0])

    @property
    def build_radius(self) -> float:
        """r_build [m]."""
        return float(self.surface.rho_max)

    def top(self, rho: np.ndarray | float) -> np.ndarray:
        """h(rho) [m]."""
        return self.surface.height_rho(rho)

    def slope(self, rho: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """sin and cos of the slope angle a(rho) [-]."""
        d1 = self.surface.profile(rho)[..., 1]
        q = np.sqrt(1.0 + d1 * d1)
        return d1 / q, 1.0 / q

    def under_point(self, rho_t: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """Underside point (rho, z) [m] below the top point at ``rho_t``: offset by t."""
        s, c = self.slope(rho_t)
        return np.asarray(rho_t) + self.thickness * s, self.top(rho_t) - self.thickness * c

    def foot_of_under(self, rho: float) -> float:
        """The top radius rho_t whose offset lands at radius ``rho`` [m] (monotone)."""
        from scipy.optimize import brentq

        big_r, rb = self.flat_radius, self.build_radius
        if rho <= big_r:
            return rho
        end = float(self.under_point(rb)[0])
        if rho >= end:
            return rb
        return brentq(lambda r: float(self.under_point(r)[0]) - rho, big_r, rb, xtol=1e-15)

    def under(self, rho: float) -> float:
        """Height of the underside at radius ``rho`` [m] (rho <= its outer end)."""
        return float(self.under_point(self.foot_of_under(rho))[1])

    def meridian_curvature(self, rho: np.ndarray | float) -> np.ndarray:
        """k_m = h'' / (1 + h'^2)^(3/2) [1/m]."""
        pr = self.surface.profile(rho)
        return pr[..., 2] / (1.0 + pr[..., 1] ** 2) ** 1.5

    def parallel_term(self, rho: np.ndarray | float) -> np.ndarray:
        """rho sin(a) [m]: the parallel's normal curvature k_p times rho^2."""
        return np.asarray(rho) * self.slope(rho)[0]


# -- faceting plan ------------------------------------------------------------------

@dataclass(frozen=True)
class FacetPlan:
    """Sampling of the revolution (see the module docstring for the derivation).

    Attributes
    ----------
    n_theta : int
        Angular segments of the revolution.
    rho : ndarray
        Radial samples of the top profile from R to r_build [m].
    predicted_max_dev_m : float
        Leading-order bound on the top face's deviation [m].
    angular_fraction : float
        Share f of the tolerance given to the angular sampling.
    """

    n_theta: int
    rho: np.ndarray
    predicted_max_dev_m: float
    angular_fraction: float


def _march(wall: WallProfile, a: float, b: float, tol: float, dtheta: float,
           out: list[float]) -> float:
    """Radial samples on [a, b] (appended to ``out``, b included); returns the worst e."""
    tiny = 1e-12 * max(1.0, b)

    def kappa(r0: float, r1: float) -> float:
        rr = np.array([r0 + tiny, 0.5 * (r0 + r1), r1])
        return float(np.max(wall.meridian_curvature(rr)))

    def err(r0: float, r1: float) -> float:
        chord = math.hypot(r1 - r0, float(wall.top(r1) - wall.top(r0)))
        ang = float(wall.parallel_term(r1)) * dtheta**2 / 8.0
        return kappa(r0, r1) * chord**2 / 8.0 + ang

    worst = 0.0
    r0 = a
    while r0 < b - tiny:
        budget = tol - float(wall.parallel_term(b)) * dtheta**2 / 8.0
        k = max(kappa(r0, min(b, r0 + 1e-3)), 1e-9)
        slope_c = float(wall.slope(r0)[1])
        step = math.sqrt(8.0 * max(budget, 1e-3 * tol) / k) * slope_c
        r1 = min(b, r0 + step)
        while err(r0, r1) > tol:
            r1 = r0 + 0.85 * (r1 - r0)
        worst = max(worst, err(r0, r1))
        out.append(r1)
        r0 = r1
    return worst


def plan_facets(wall: WallProfile, tol: float, breaks: tuple[float, ...] = ()) -> FacetPlan:
    """Angular and radial sampling of the top face for a chord tolerance ``tol`` [m].

    Parameters
    ----------
    wall : WallProfile
        The design's top face.
    tol : float
        Largest allowed normal deviation of a facet from the surface [m].
    breaks : tuple of float
        Radii in (R, r_build) that must be samples (edges of the base) [m].
    """
    big_r, rb = wall.flat_radius, wall.build_radius
    grid = np.linspace(big_r, rb, 2001)
    m = float(np.max(wall.parallel_term(grid)))
    knots = sorted({big_r, rb, *[b for b in breaks if big_r < b < rb]})
    best: FacetPlan | None = None
    for f in np.linspace(0.1, 0.9, 17):
        n = math.ceil(2.0 * math.pi / math.sqrt(8.0 * f * tol / max(m, 1e-300)))
        n = max(16, 4 * math.ceil(n / 4))  # a multiple of 4: vertices on both axes
        dtheta = 2.0 * math.pi / n
        rho = [big_r]
        worst = 0.0
        for a, b in zip(knots[:-1], knots[1:], strict=True):
            worst = max(worst, _march(wall, a, b, tol, dtheta, rho))
        plan = FacetPlan(n, np.array(rho), worst, float(f))
        if best is None or n * len(rho) < best.n_theta * len(best.rho):
            best = plan
    assert best is not None
    return best


# -- the solid ------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class BowlSolid:
    """A built bowl: the mesh, its design and facet plan, everything needed to check it.

    Attributes
    ----------
    mesh : trimesh.Trimesh
        The solid in millimetres, design frame (flat top face at z = 0, bed at
        z = -t, axis on x = y = 0).
    section_mm : list of ndarray
        The revolved cross-section's contours (rho, z) [mm].
    """

    surface_params: SurfaceParams
    params: FabricationParams
    plan: FacetPlan
    mesh: trimesh.Trimesh
    section_mm: list[np.ndarray]

    @property
    def wall(self) -> WallProfile:
        """The wall profile of the design."""
        return WallProfile(Bowl(self.surface_params).physical, self.params.thickness_m)

    def print_mesh(self) -> trimesh.Trimesh:
        """The mesh in the print frame [mm]: bed at z = 0, axis at x = y = 0."""
        m = self.mesh.copy()
        m.apply_translation([0.0, 0.0, self.params.thickness_m * MM])
        return m


def _ccw(p: np.ndarray) -> np.ndarray:
    x, y = p[:, 0], p[:, 1]
    area2 = float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))
    return p if area2 > 0 else p[::-1]


def _cap_crossing(wall: WallProfile, cap: float) -> float | None:
    """Radius where the top face reaches the base cap height ``cap`` [m], if on the slope."""
    from scipy.optimize import brentq

    big_r, rb = wall.flat_radius, wall.build_radius
    if cap <= 0.0 or cap >= float(wall.top(rb)):
        return None
    return brentq(lambda r: float(wall.top(r)) - cap, big_r, rb, xtol=1e-15)


def extent_radius_m(surface: SurfaceParams, fab: FabricationParams) -> float:
    """Largest distance of the part from the axis [m] (wall end or rim)."""
    wall = WallProfile(Bowl(surface).physical, fab.thickness_m)
    rho_e = float(wall.under_point(wall.build_radius)[0])
    r = max(rho_e, fab.base_radius_m)
    if fab.rim_height_m > 0:
        r = max(r, wall.build_radius + fab.rim_width)
    return r


def validate(surface: SurfaceParams, fab: FabricationParams) -> None:
    """Check that the part can be built and printed; raise ParameterError naming the value.

    Raises
    ------
    ParameterError
        The base is wider than the top face; the rim does not cover the wall's
        end; a hole leaves the flat bottom or breaks through the top face (or the
        base's cap); the part exceeds the build volume.
    """
    wall = WallProfile(Bowl(surface).physical, fab.thickness_m)
    big_r, rb, t = wall.flat_radius, wall.build_radius, fab.thickness_m
    if fab.base_radius_m > rb:
        raise ParameterError(
            f"fabrication.base_radius_m = {fab.base_radius_m!r} m exceeds the build radius "
            f"r_build = {rb:g} m: the base would stand out of the top face")
    s_e, _ = wall.slope(rb)
    if fab.rim_height_m > 0 and fab.rim_width < t * float(s_e) - 1e-12:
        raise ParameterError(
            f"fabrication.rim_width_m = {fab.rim_width!r} m does not cover the wall's end "
            f"(t sin(alpha_edge) = {t * float(s_e):.4g} m)")
    # Holes: footprint within the flat bottom, wall of min_wall around.
    c = fab.hole_centre_distance_m
    r_poly = fab.hole_poly_radius_m()
    w = fab.min_wall_m
    z_bed = fab.z_bed_m
    flat_bottom = max(big_r, fab.base_radius_m)
    if c + r_poly + w > flat_bottom:
        raise ParameterError(
            f"fabrication.hole_square_m = {fab.hole_square_m!r} m puts the holes' outer edges "
            f"at {(c + r_poly) * MM:.2f} mm from the axis, outside the flat bottom of radius "
            f"max(R, base_radius) = {flat_bottom * MM:.2f} mm less the {w * MM:g} mm wall; "
            f"widen fabrication.base_radius_m or shrink the square")
    top_of_hole = z_bed + fab.hole_depth_m
    h_min = float(wall.top(max(c - r_poly, 0.0)))  # h rises with rho: lowest over the disc
    cap = math.inf if fab.base_height_m is None else z_bed + fab.base_height_m
    # The column over the hole is solid from the bed to the top face when the base
    # reaches the wall's underside everywhere over the hole's footprint and wall.
    rho_out = c + r_poly + w
    column_solid = cap >= (wall.under(rho_out) if rho_out > big_r else z_bed + t)
    if top_of_hole + w > h_min:
        raise ParameterError(
            f"fabrication.hole_depth_m = {fab.hole_depth_m!r} m: the holes reach "
            f"z = {top_of_hole * MM:.3f} mm, through or within {w * MM:g} mm of the top face "
            f"(h = {h_min * MM:.3f} mm at the holes' inner edge, rho = "
            f"{(c - r_poly) * MM:.2f} mm)")
    if not column_solid and top_of_hole + w > cap:
        raise ParameterError(
            f"fabrication.base_height_m = {fab.base_height_m!r} m: the base's top "
            f"(z = {cap * MM:.3f} mm) is within {w * MM:g} mm of the hole tops "
            f"(z = {top_of_hole * MM:.3f} mm) and does not reach the wall above them")
    # Build volume: a round part fits iff its diameter fits the smaller side.
    diam = 2.0 * extent_radius_m(surface, fab)
    height = float(wall.top(rb)) + fab.rim_height_m - z_bed
    bx, by, bz = fab.build_volume_m
    if diam > min(bx, by) or height > bz:
        raise ParameterError(
            f"part of {diam * MM:.1f} x {diam * MM:.1f} x {height * MM:.1f} mm does not fit the "
            f"build volume {bx * MM:g} x {by * MM:g} x {bz * MM:g} mm "
            f"(surface.build_radius_m = {rb!r} m, fabrication.rim_height_m = "
            f"{fab.rim_height_m!r} m)")


def cross_section_mm(surface: SurfaceParams, fab: FabricationParams, plan: FacetPlan
                     ) -> list[np.ndarray]:
    """Contours (rho, z) [mm] of the part's radial cross-section, before the holes.

    Three overlapping CCW polygons whose union is the section: wall, base, rim.
    """
    wall = WallProfile(Bowl(surface).physical, fab.thickness_m)
    t = fab.thickness_m
    rho = plan.rho
    top = np.column_stack([rho, wall.top(rho)])
    ur, uz = wall.under_point(rho)
    under = np.column_stack([ur, uz])
    shell = np.vstack([[[0.0, -t]], under, top[::-1], [[0.0, 0.0]]])
    polys = [shell]
    z_bed = fab.z_bed_m
    r_base = fab.base_radius_m
    if r_base > wall.flat_radius:
        cap = math.inf if fab.base_height_m is None else z_bed + fab.base_height_m
        inner = top[rho <= r_base + 1e-15]
        ztop = np.minimum(inner[:, 1], cap)
        base = np.vstack([[[0.0, z_bed], [r_base, z_bed]],
                          np.column_stack([inner[::-1, 0], ztop[::-1]]),
                          [[0.0, min(0.0, cap)]]])
        if inner[-1, 0] < r_base - 1e-15:  # r_base is a plan break, so this is a guard
            raise AssertionError("base radius is not a radial sample")
        polys.append(base)
    if fab.rim_height_m > 0:
        polys.append(np.array(rim_section_m(wall, fab)))
    return [_ccw(p * MM) for p in polys]


def rim_section_m(wall: WallProfile, fab: FabricationParams) -> list[tuple[float, float]]:
    """Corners (rho, z) [m] of the rim's section: edge, wall's end, 45 deg chamfer, top."""
    rb = wall.build_radius
    h_e = float(wall.top(rb))
    rho_e, z_e = (float(v) for v in wall.under_point(rb))
    r_o = rb + fab.rim_width
    z_top = h_e + fab.rim_height_m
    z_d = z_e + (r_o - rho_e)  # 45 deg chamfer from the wall's end to the rim
    pts = [(rb, h_e), (rho_e, z_e)]
    if z_d < z_top and r_o > rho_e:
        pts.append((r_o, z_d))
    return pts + [(r_o, z_top), (rb, z_top)]


def build_bowl(surface: SurfaceParams | None = None,
               fab: FabricationParams | None = None) -> BowlSolid:
    """Build the printable bowl of a design (arc or parabola) as a watertight mesh [mm].

    ``surface`` and ``fab`` default to the package's design and :class:`FabricationParams`.

    Raises
    ------
    ParameterError
        See :func:`validate`.
    """
    surface = SurfaceParams() if surface is None else surface
    fab = FabricationParams() if fab is None else fab
    validate(surface, fab)
    wall = WallProfile(Bowl(surface).physical, fab.thickness_m)
    breaks: list[float] = []
    if wall.flat_radius < fab.base_radius_m < wall.build_radius:
        breaks.append(fab.base_radius_m)
        if fab.base_height_m is not None:
            x = _cap_crossing(wall, fab.z_bed_m + fab.base_height_m)
            if x is not None and x < fab.base_radius_m:
                breaks.append(x)
    plan = plan_facets(wall, fab.chord_tol_m, tuple(breaks))
    section = cross_section_mm(surface, fab, plan)
    solid = mf.CrossSection(section).revolve(plan.n_theta)
    n_h = fab.n_hole_segments()
    # The nominal circle is the polygon's incircle; cylinder() puts a vertex at angle 0.
    r_poly = fab.hole_poly_radius_m() * MM
    margin = 1.0  # mm below the bed, so the cut is clean
    depth = fab.hole_depth_m * MM + margin
    holes = [mf.Manifold.cylinder(depth, r_poly, r_poly, n_h).translate(
        (float(x) * MM, float(y) * MM, fab.z_bed_m * MM - margin))
        for x, y in fab.hole_centres_m()]
    solid = mf.Manifold.batch_boolean([solid, *holes], mf.OpType.Subtract)
    return BowlSolid(surface, fab, plan, manifold_mesh(solid), section)
