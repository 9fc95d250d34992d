"""Print checks of a built part: closure, volume, accuracy, overhangs, walls, holes.

Every number is measured on the mesh and, where the design fixes it, compared
with a value computed independently from the design:

* the analytic volume integrates the cross-section of the *design* (not of the
  mesh's polygon) by Pappus's theorem in normal coordinates of the wall (see
  :func:`analytic_volume_m3`);
* the top face's deviation is the exact distance of points of the mesh's top
  facets from the surface of revolution, found in the point's meridian plane,
  at random points and maximised over every facet (where it is concave, so a
  tangent plane bounds what the search can miss);
* overhangs, top slopes and wall thicknesses are read off the facets and by
  casting rays through the mesh (a compiled Moller-Trumbore kernel: trimesh's
  ray casting and ``contains`` need rtree or embree, not dependencies here);
* point containment uses the generalised winding number (sum of the triangles'
  solid angles, van Oosterom & Strackee), exact for a closed mesh.

The mesh is in millimetres (see :mod:`magman.fabrication.solid`); the report is
SI unless a key says ``_mm``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass

import numba as nb
import numpy as np
import trimesh
from scipy.integrate import quad

from magman.fabrication.solid import MM, BowlSolid, FabricationParams, WallProfile
from magman.params import SurfaceParams
from magman.surface import Bowl, SurfaceOfRevolution

# -- compiled kernels ------------------------------------------------------------------


@nb.njit(cache=True)
def _first_hits(orig: np.ndarray, dirs: np.ndarray, v0: np.ndarray, e1: np.ndarray,
                e2: np.ndarray, t_min: float) -> tuple[np.ndarray, np.ndarray]:
    # Moller-Trumbore against every triangle; fine for the few thousand rays here.
    n_r = orig.shape[0]
    n_t = v0.shape[0]
    dist = np.full(n_r, np.inf)
    face = np.full(n_r, -1, dtype=np.int64)
    for i in range(n_r):
        ox, oy, oz = orig[i, 0], orig[i, 1], orig[i, 2]
        dx, dy, dz = dirs[i, 0], dirs[i, 1], dirs[i, 2]
        best = np.inf
        bf = -1
        for k in range(n_t):
            ax, ay, az = e1[k, 0], e1[k, 1], e1[k, 2]
            bx, by, bz = e2[k, 0], e2[k, 1], e2[k, 2]
            px = dy * bz - dz * by
            py = dz * bx - dx * bz
            pz = dx * by - dy * bx
            det = ax * px + ay * py + az * pz
            if abs(det) < 1e-18:
                continue
            inv = 1.0 / det
            sx, sy, sz = ox - v0[k, 0], oy - v0[k, 1], oz - v0[k, 2]
            u = (sx * px + sy * py + sz * pz) * inv
            if u < 0.0 or u > 1.0:
                continue
            qx = sy * az - sz * ay
            qy = sz * ax - sx * az
            qz = sx * ay - sy * ax
            v = (dx * qx + dy * qy + dz * qz) * inv
            if v < 0.0 or u + v > 1.0:
                continue
            t = (bx * qx + by * qy + bz * qz) * inv
            if t > t_min and t < best:
                best = t
                bf = k
        dist[i] = best
        face[i] = bf
    return dist, face


def first_hits(mesh: trimesh.Trimesh, origins: np.ndarray, directions: np.ndarray,
               t_min: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Distance to the first facet hit along each ray (inf if none), and its face index.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        The mesh (any unit; distances come out in it).
    origins, directions : ndarray, shape (n, 3)
        Rays; directions need not be unit (distances are in units of |d|).
    t_min : float
        Hits closer than this are ignored.
    """
    tri = mesh.triangles
    v0 = np.ascontiguousarray(tri[:, 0])
    e1 = np.ascontiguousarray(tri[:, 1] - tri[:, 0])
    e2 = np.ascontiguousarray(tri[:, 2] - tri[:, 0])
    return _first_hits(np.ascontiguousarray(origins, float),
                       np.ascontiguousarray(directions, float), v0, e1, e2, t_min)


@nb.njit(cache=True)
def _winding(points: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    out = np.zeros(points.shape[0])
    for i in range(points.shape[0]):
        s = 0.0
        for k in range(a.shape[0]):
            ax, ay, az = a[k, 0] - points[i, 0], a[k, 1] - points[i, 1], a[k, 2] - points[i, 2]
            bx, by, bz = b[k, 0] - points[i, 0], b[k, 1] - points[i, 1], b[k, 2] - points[i, 2]
            cx, cy, cz = c[k, 0] - points[i, 0], c[k, 1] - points[i, 1], c[k, 2] - points[i, 2]
            la = math.sqrt(ax * ax + ay * ay + az * az)
            lb = math.sqrt(bx * bx + by * by + bz * bz)
            lc = math.sqrt(cx * cx + cy * cy + cz * cz)
            det = (ax * (by * cz - bz * cy) - ay * (bx * cz - bz * cx)
                   + az * (bx * cy - by * cx))
            den = (la * lb * lc + (ax * bx + ay * by + az * bz) * lc
                   + (bx * cx + by * cy + bz * cz) * la + (cx * ax + cy * ay + cz * az) * lb)
            s += 2.0 * math.atan2(det, den)
        out[i] = s / (4.0 * math.pi)
    return out


def winding_number(mesh: trimesh.Trimesh, points: np.ndarray) -> np.ndarray:
    """Generalised winding number of a closed mesh at ``points``: 1 inside, 0 outside."""
    tri = mesh.triangles
    return _winding(np.ascontiguousarray(points, float), np.ascontiguousarray(tri[:, 0]),
                    np.ascontiguousarray(tri[:, 1]), np.ascontiguousarray(tri[:, 2]))


# -- geometry helpers ------------------------------------------------------------------

def profile_foot(surface: SurfaceOfRevolution, rho: np.ndarray, z: np.ndarray,
                 iterations: int = 12) -> np.ndarray:
    """Foot point s [m] on the profile z = h(rho) nearest to the points (rho, z) [m].

    The nearest point of a surface of revolution lies in the point's meridian
    plane.  Newton's method on g(s) = (s - rho) + (h(s) - z) h'(s) = 0, started at
    s = rho and kept in [0, rho_max].
    """
    rho = np.asarray(rho, float)
    z = np.asarray(z, float)
    s = rho.copy()
    for _ in range(iterations):
        pr = surface.profile(s)
        h, d1, d2 = pr[..., 0], pr[..., 1], pr[..., 2]
        g = (s - rho) + (h - z) * d1
        dg = 1.0 + d1 * d1 + (h - z) * d2
        s = np.clip(s - g / dg, 0.0, surface.rho_max)
    return s


def profile_distance(surface: SurfaceOfRevolution, rho: np.ndarray, z: np.ndarray,
                     iterations: int = 12) -> np.ndarray:
    """Signed distance [m] of points (rho, z) [m] from the profile z = h(rho), rho <= rho_max.

    The 3-D distance from the surface of revolution (see :func:`profile_foot`);
    positive above.
    """
    s = profile_foot(surface, rho, z, iterations)
    rho, z = np.asarray(rho, float), np.asarray(z, float)
    h = surface.height_rho(s)
    d = np.hypot(s - rho, h - z)
    return np.where(z >= h, d, -d)


def triangle_maxima(triangles: np.ndarray,
                    value: Callable[[np.ndarray], np.ndarray],
                    gradient: Callable[[np.ndarray], np.ndarray],
                    n_lattice: int = 6, step_tol: float = 1e-7, max_iter: int = 400
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Maximum of a concave function over each triangle, with a certificate.

    For every triangle the best point of a barycentric lattice (``n_lattice``
    steps per edge) is refined by a compass search whose six directions are the
    triangle's edges, halving the step until it is below ``step_tol`` (in
    barycentric units): for a smooth concave function on a triangle this
    converges to the maximiser, interior or on an edge.

    What the search can miss is bounded, whatever it found: a concave f lies
    below its tangent plane at the point y reached, so over the triangle
    ``max f <= f(y) + max_i grad f(y) . (v_i - y)`` (a linear function is largest
    at a vertex v_i).  That excess is returned as ``gap``; the true maximum lies
    in [value, value + gap].

    Parameters
    ----------
    triangles : ndarray, shape (m, 3, 3)
    value : callable
        f at points of shape (k, 3), returning shape (k,); concave on each triangle.
    gradient : callable
        Its gradient at points of shape (k, 3), returning shape (k, 3).
    step_tol : float
        Final step of the compass search [barycentric units].

    Returns
    -------
    best, points, gap : ndarray, shapes (m,), (m, 3), (m,)
        f at the point found, the point, and the certificate's excess (>= 0).
    """
    tri = np.asarray(triangles, float)
    m = tri.shape[0]
    i, j = np.meshgrid(np.arange(n_lattice + 1), np.arange(n_lattice + 1), indexing="ij")
    keep = (i + j <= n_lattice).ravel()
    lam = np.column_stack([n_lattice - i.ravel() - j.ravel(), i.ravel(), j.ravel()])[keep]
    lam = lam / n_lattice
    vals = value(np.einsum("lk,mkd->mld", lam, tri).reshape(-1, 3)).reshape(m, -1)
    k = np.argmax(vals, axis=1)
    bary = lam[k].copy()
    best = vals[np.arange(m), k]
    step = np.full(m, 1.0 / n_lattice)
    # Moves along the three edges, both ways, in barycentric coordinates.
    moves = np.array([[-1, 1, 0], [1, -1, 0], [-1, 0, 1], [1, 0, -1], [0, -1, 1], [0, 1, -1]],
                     dtype=float)
    for _ in range(max_iter):
        act = np.flatnonzero(step > step_tol)
        if act.size == 0:
            break
        cand = bary[act, None, :] + step[act, None, None] * moves[None]
        inside = (cand >= 0.0).all(axis=2)
        cand = np.clip(cand, 0.0, 1.0)
        cand /= cand.sum(axis=2, keepdims=True)
        fc = value(np.einsum("akl,ald->akd", cand, tri[act]).reshape(-1, 3)).reshape(
            act.size, moves.shape[0])
        fc[~inside] = -np.inf
        kk = np.argmax(fc, axis=1)
        fk = fc[np.arange(act.size), kk]
        up = fk > best[act]
        bary[act[up]] = cand[up, kk[up]]
        best[act[up]] = fk[up]
        step[act[~up]] *= 0.5
    pts = np.einsum("mk,mkd->md", bary, tri)
    g = gradient(pts)
    gap = np.max(np.einsum("md,mkd->mk", g, tri - pts[:, None, :]), axis=1)
    return best, pts, np.maximum(gap, 0.0)


def top_deviation_maxima(surface: SurfaceOfRevolution, triangles_mm: np.ndarray
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Largest distance [mm] of each top facet from the design, by :func:`triangle_maxima`.

    A facet whose vertices lie on the convex top face lies in the convex set
    above it, where the distance to the boundary is concave; its gradient is
    the unit normal at the foot point, ``(-h' e_rho + e_z) / sqrt(1 + h'^2)``.

    Parameters
    ----------
    surface : SurfaceOfRevolution
        The design's top face [m].
    triangles_mm : ndarray, shape (m, 3, 3)
        Top facets [mm], vertices on the surface.

    Returns
    -------
    best, points, gap : ndarray
        Distance at the point found [mm], the point [mm], and how much more the
        true maximum can be [mm] (the certificate of :func:`triangle_maxima`).
    """

    def value(p: np.ndarray) -> np.ndarray:
        return profile_distance(surface, np.hypot(p[:, 0], p[:, 1]) / MM, p[:, 2] / MM) * MM

    def gradient(p: np.ndarray) -> np.ndarray:
        rho = np.hypot(p[:, 0], p[:, 1])
        s = profile_foot(surface, rho / MM, p[:, 2] / MM)
        d1 = surface.profile(s)[..., 1]
        q = np.sqrt(1.0 + d1 * d1)
        safe = np.where(rho > 0.0, rho, 1.0)  # h'(0) = 0: no radial part on the axis
        return np.column_stack([-d1 / q * p[:, 0] / safe, -d1 / q * p[:, 1] / safe, 1.0 / q])

    return triangle_maxima(triangles_mm, value, gradient)


def sample_faces(mesh: trimesh.Trimesh, faces: np.ndarray, n: int,
                 rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """``n`` points uniform by area on the given faces; returns (points, face index)."""
    area = mesh.area_faces[faces]
    pick = faces[rng.choice(faces.size, size=n, p=area / area.sum())]
    tri = mesh.triangles[pick]
    r1 = np.sqrt(rng.random(n))[:, None]
    r2 = rng.random(n)[:, None]
    pts = (1 - r1) * tri[:, 0] + r1 * (1 - r2) * tri[:, 1] + r1 * r2 * tri[:, 2]
    return pts, pick


def wall_thickness(mesh: trimesh.Trimesh, points: np.ndarray, faces: np.ndarray,
                   max_angle_deg: float = 60.0) -> np.ndarray:
    """Wall thickness at surface points: distance along the inward normal to the far side.

    A ray that leaves the solid through a facet nearly parallel to it (the far
    facet's normal more than ``max_angle_deg`` from the ray) measures the
    distance to an adjacent face across an edge, not a wall; such points get
    inf, as in the opposing-faces rule of print-preparation tools.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        A closed mesh (any unit; thickness comes out in it).
    points : ndarray, shape (n, 3)
        Points on the surface.
    faces : ndarray, shape (n,)
        The facet each point lies on.
    max_angle_deg : float
        Largest angle between the ray and the exit facet's normal [deg].
    """
    fn = mesh.face_normals
    eps = 1e-5 * max(1.0, float(mesh.scale))  # start inside so the ray misses its own facet
    d = -fn[faces]
    dist, hit = first_hits(mesh, points + eps * d, d)
    thick = dist + eps
    ok = hit >= 0
    cos_exit = np.zeros(len(points))
    cos_exit[ok] = np.einsum("ij,ij->i", fn[hit[ok]], d[ok])
    thick[~ok | (cos_exit < math.cos(math.radians(max_angle_deg)))] = np.inf
    return thick


def fits_build_volume(extents_m: np.ndarray, build_volume_m: tuple[float, float, float]
                      ) -> bool:
    """Whether a box of ``extents_m`` fits the build volume, turned about z if needed."""
    ex, ey, ez = (float(v) for v in extents_m)
    bx, by, bz = build_volume_m
    xy = (ex <= bx and ey <= by) or (ex <= by and ey <= bx)
    return bool(xy and ez <= bz)


def overhang_deg(normals: np.ndarray) -> np.ndarray:
    """Overhang angle of faces [deg] (0 vertical, 90 horizontal facing down, as Sec 2.1).

    Faces that face up (n_z >= 0) get 0 - they need no support.
    """
    return np.degrees(np.arcsin(np.clip(-normals[:, 2], 0.0, 1.0)))


def c1_jump(surface: SurfaceOfRevolution, rho0: float, delta: float = 1e-5
            ) -> tuple[float, float]:
    """Slope jump of the profile at ``rho0`` by one-sided differences, and its C^1 bound.

    For a C^1 profile the one-sided differences (h(r0 + d) - h(r0))/d and
    (h(r0) - h(r0 - d))/d both tend to h'(r0); each differs from it by at most
    d max|h''|/2, so |jump| <= d max|h''| (plus rounding 4 eps max|h|/d).  A
    slope discontinuity leaves a jump that does not shrink with d.

    Returns
    -------
    jump, bound : float
        |D+ - D-| [-] and the bound it must stay under for C^1 [-].
    """
    h = surface.height_rho
    r = np.array([rho0 - delta, rho0, rho0 + delta])
    hm, h0, hp = (float(v) for v in h(r))
    jump = abs((hp - h0) / delta - (h0 - hm) / delta)
    grid = np.linspace(rho0 - delta, rho0 + delta, 41)
    d2 = float(np.max(np.abs(surface.profile(grid)[..., 2])))
    eps = np.finfo(float).eps
    return jump, delta * d2 + 4.0 * eps * max(abs(hm), abs(hp), 1e-3) / delta


# -- analytic volume -------------------------------------------------------------------

def _rim_corners(wall: WallProfile, fab: FabricationParams) -> list[tuple[float, float]]:
    """The rim section's corners (rho, z) [m] from the wall's slope at r_build.

    Computed here, not by the mesh builder's ``rim_section_m`` (which takes the
    wall's underside point), so that a wrong corner in either shows as a mismatch
    between the mesh and these analytic figures.
    """
    rb, t = wall.build_radius, fab.thickness_m
    h_e = float(wall.top(rb))
    sa, ca = (float(x) for x in wall.slope(rb))
    rho_e, z_e = rb + t * sa, h_e - t * ca
    r_o = rb + fab.rim_width
    z_top = h_e + fab.rim_height_m
    z_d = z_e + (r_o - rho_e)  # the 45 deg chamfer from the wall's end
    poly = [(rb, h_e), (rho_e, z_e)]
    if z_d < z_top and r_o > rho_e:
        poly.append((r_o, z_d))
    return poly + [(r_o, z_top), (rb, z_top)]


def analytic_volume_m3(surface: SurfaceParams, fab: FabricationParams) -> float:
    """Volume of the designed part [m^3], independent of the mesh.

    The wall is the set ``P(rho_t) - s n(rho_t)``, 0 <= s <= t, swept by the
    top face's outer normals; in these coordinates the cross-section's area
    element is ``(1 + s k_m) ds dl`` (dl = sqrt(1 + h'^2) drho_t: arc length of
    the top profile, k_m its curvature; offsets away from the centre of
    curvature grow) and the point's radius is ``rho_t + s sin a``.  Pappus's
    theorem then gives the slope's wall exactly as

        V = 2 pi int [rho_t t + (rho_t k_m + sin a) t^2/2 + sin a k_m t^3/3] dl,

    plus the flat disc pi R^2 t.  The base adds the part of its cylinder below
    the wall, ``[z_bed, min(cap, z_u)]`` at the underside point ``rho_u(rho_t)``,
    integrated in rho_t with d rho_u = (1 + t k_m) d rho_t; the rim is a polygon
    whose corners are analytic; the holes subtract pi r^2 depth each.
    """
    wall = WallProfile(Bowl(surface).physical, fab.thickness_m)
    surf = wall.surface
    big_r, rb, t = wall.flat_radius, wall.build_radius, fab.thickness_m

    def slope_wall(rt: float) -> float:
        h, d1, d2 = surf.profile(rt)
        q = math.sqrt(1.0 + d1 * d1)
        k, sa = d2 / q**3, d1 / q
        return (rt * t + (rt * k + sa) * t * t / 2 + sa * k * t**3 / 3) * q

    pts = [big_r + (rb - big_r) * f for f in (0.25, 0.5, 0.75)]
    v = math.pi * big_r**2 * t
    v += 2 * math.pi * quad(slope_wall, big_r, rb, points=pts, limit=400,
                            epsabs=0.0, epsrel=1e-12)[0]
    z_bed = fab.z_bed_m
    if fab.base_radius_m > big_r:
        cap = math.inf if fab.base_height_m is None else z_bed + fab.base_height_m
        rt_end = wall.foot_of_under(fab.base_radius_m)

        def base(rt: float) -> float:
            h, d1, d2 = surf.profile(rt)
            q = math.sqrt(1.0 + d1 * d1)
            k, sa, ca = d2 / q**3, d1 / q, 1.0 / q
            ru, zu = rt + t * sa, h - t * ca
            return ru * max(min(cap, zu) - z_bed, 0.0) * (1.0 + t * k)

        if rt_end > big_r:
            v += 2 * math.pi * quad(base, big_r, rt_end, limit=400, epsabs=0.0,
                                    epsrel=1e-12)[0]
    if fab.rim_height_m > 0:
        v += abs(_pappus_polygon(np.array(_rim_corners(wall, fab))))
    v -= 4 * math.pi * (0.5 * fab.hole_diameter_m) ** 2 * fab.hole_depth_m
    return v


def _pappus_polygon(p: np.ndarray) -> float:
    # V = 2 pi int int rho dA = pi oint rho^2 dz (Green), exact for straight edges:
    # int rho^2 dz over a segment = (z1 - z0)(r0^2 + r0 r1 + r1^2)/3.
    r0, z0 = p[:, 0], p[:, 1]
    r1, z1 = np.roll(r0, -1), np.roll(z0, -1)
    return float(math.pi * np.sum((z1 - z0) * (r0 * r0 + r0 * r1 + r1 * r1) / 3.0))


# -- the report ------------------------------------------------------------------------

@dataclass(frozen=True)
class HoleMeasurement:
    """One mounting hole as measured by ray casts.

    Attributes
    ----------
    centre_mm : tuple of float
        Nominal centre (x, y) [mm].
    depth_mm : float
        Bed to ceiling along the hole's axis [mm].
    diameter_min_mm, diameter_max_mm : float
        Smallest and largest diameter seen at mid-depth [mm], through the
        polygon's vertices and the middles of its sides.
    """

    centre_mm: tuple[float, float]
    depth_mm: float
    diameter_min_mm: float
    diameter_max_mm: float


@dataclass(frozen=True)
class BowlReport:
    """Print checks of a bowl.  SI, except where the name ends in _mm, _deg or _g.

    Attributes (the less obvious ones)
    ----------------------------------
    analytic_volume_m3 : float
        The design's volume by :func:`analytic_volume_m3` (holes subtracted).
    max_top_deviation_mm : float
        Largest distance from the design of random points on the top facets.
    max_top_deviation_true_mm : float
        The largest distance of any point of the top facets, maximised over each
        facet (see :func:`top_deviation_maxima`; attained at a point found).
    max_top_deviation_miss_mm : float
        How much the true maximum can exceed ``max_top_deviation_true_mm``: the
        facets' concavity certificate (true max <= true + miss).
    predicted_max_deviation_mm : float
        The sampling plan's leading-order bound (see :mod:`~magman.fabrication.solid`).
    max_overhang_deg, max_overhang_at_mm : float, dict
        Steepest downward facet off the bed (0 vertical, 90 horizontal) and where
        its centroid is (rho, z); hole ceilings are bridges, listed separately.
    analytic_max_overhang_deg : float
        The design's value: 90 deg minus the slope where the wall leaves the base.
    support_area_m2 : float
        Area of facets over the support angle (the thesis generated the supports
        with a separate tool, MeshMixer).
    max_top_slope_deg : float
        Slope of the design at r_build (the largest), against ``slope_limit_deg``.
    c1_continuous, c1_slope_jump, c1_bound : bool, float, float
        One-sided difference quotients of the top profile at rho = R (see
        :func:`c1_jump`).
    min_wall_mm, min_wall_at_mm : float, dict
        Thinnest wall by rays along the inward normal from points all over the
        surface (see :func:`wall_thickness`), and where.
    hole_clearance_above_mm : float
        Exact material between a hole's ceiling and the top face, at the
        ceiling's point nearest the axis (the top face rises outwards).
    """

    watertight: bool
    winding_consistent: bool
    euler_number: int
    n_faces: int
    volume_m3: float
    analytic_volume_m3: float
    volume_rel_err: float
    max_top_deviation_mm: float
    max_top_deviation_true_mm: float
    max_top_deviation_miss_mm: float
    predicted_max_deviation_mm: float
    chord_tol_mm: float
    n_theta: int
    n_radial: int
    filament_mass_g: float
    density_kg_m3: float
    bounding_box_mm: tuple[float, float, float]
    build_volume_mm: tuple[float, float, float]
    fits_build_volume: bool
    max_overhang_deg: float
    max_overhang_at_mm: dict[str, float]
    analytic_max_overhang_deg: float
    support_angle_deg: float
    support_area_m2: float
    bridge_spans_mm: tuple[float, ...]
    max_top_slope_deg: float
    max_top_slope_mesh_deg: float
    slope_limit_deg: float
    top_slope_ok: bool
    c1_continuous: bool
    c1_slope_jump: float
    c1_bound: float
    min_wall_mm: float
    min_wall_at_mm: dict[str, float]
    hole_clearance_above_mm: float
    holes: tuple[HoleMeasurement, ...]

    def to_dict(self) -> dict[str, object]:
        """Machine-readable form (JSON-serialisable)."""
        d = asdict(self)
        d["holes"] = [asdict(h) for h in self.holes]
        return d

    def text(self) -> str:
        """The report for a person."""
        ok = {True: "yes", False: "NO"}
        bx, by, bz = self.bounding_box_mm
        vx, vy, vz = self.build_volume_mm
        at = self.max_overhang_at_mm
        w = self.min_wall_at_mm
        lines = [
            f"watertight                 {ok[self.watertight]} (winding consistent "
            f"{ok[self.winding_consistent]}, Euler number {self.euler_number}, "
            f"{self.n_faces} triangles)",
            f"volume                     {self.volume_m3 * 1e6:.3f} cm^3 (analytic "
            f"{self.analytic_volume_m3 * 1e6:.3f} cm^3, rel. error {self.volume_rel_err:.2e})",
            f"filament                   {self.filament_mass_g:.1f} g at "
            f"{self.density_kg_m3 / 1e3:g} g/cm^3",
            f"top face deviation         {self.max_top_deviation_mm:.4f} mm max at random "
            f"points, {self.max_top_deviation_true_mm:.4f} mm maximised over every facet "
            f"(tolerance {self.chord_tol_mm:g} mm, predicted "
            f"{self.predicted_max_deviation_mm:.4f} mm; {self.n_theta} x {self.n_radial} "
            f"samples)",
            f"bounding box               {bx:.2f} x {by:.2f} x {bz:.2f} mm, build volume "
            f"{vx:g} x {vy:g} x {vz:g} mm: fits {ok[self.fits_build_volume]}",
            f"max overhang               {self.max_overhang_deg:.1f} deg at rho = "
            f"{at['rho']:.2f} mm, z = {at['z']:.2f} mm (analytic "
            f"{self.analytic_max_overhang_deg:.1f} deg); "
            f"{self.support_area_m2 * 1e4:.1f} cm^2 over {self.support_angle_deg:g} deg "
            f"need supports",
            "bridges                    hole ceilings "
            + ", ".join(f"{s:.2f}" for s in self.bridge_spans_mm) + " mm",
            f"max top slope              {self.max_top_slope_deg:.2f} deg (facets "
            f"{self.max_top_slope_mesh_deg:.2f} deg), limit {self.slope_limit_deg:g} deg: "
            f"ok {ok[self.top_slope_ok]}",
            f"C1 at rho = R              {ok[self.c1_continuous]} (slope jump "
            f"{self.c1_slope_jump:.2e} <= {self.c1_bound:.2e})",
            f"min wall                   {self.min_wall_mm:.3f} mm at rho = {w['rho']:.2f} mm, "
            f"z = {w['z']:.2f} mm; {self.hole_clearance_above_mm:.3f} mm above the holes",
        ]
        for h in self.holes:
            lines.append(
                f"hole at ({h.centre_mm[0]:+.1f}, {h.centre_mm[1]:+.1f}) mm  depth "
                f"{h.depth_mm:.3f} mm, diameter {h.diameter_min_mm:.3f}-"
                f"{h.diameter_max_mm:.3f} mm")
        return "\n".join(lines)


def _analytic_overhang_deg(wall: WallProfile, fab: FabricationParams) -> float:
    """Largest overhang of the design's underside [deg]: where the wall leaves the base.

    The underside below the top radius rho_t slopes at the top's angle a(rho_t),
    so its overhang is 90 - a; it is largest at the innermost exposed point: the
    foot of the base's edge (rho = max(R, r_base)), or lower, where the wall's
    underside rises past a capped base's top.  A rim adds its chamfer (45 deg).
    """
    from scipy.optimize import brentq

    big_r = wall.flat_radius
    r0 = max(big_r, fab.base_radius_m)
    rt = wall.foot_of_under(r0) if r0 > big_r else big_r
    if fab.base_height_m is not None and r0 > big_r:
        cap = fab.z_bed_m + fab.base_height_m
        if cap < float(wall.under_point(rt)[1]):
            rt = brentq(lambda r: float(wall.under_point(r)[1]) - cap, big_r, rt, xtol=1e-15)
    s, _ = wall.slope(rt)
    ang = 90.0 - math.degrees(math.asin(float(s)))
    if fab.rim_height_m > 0:
        rim = _rim_corners(wall, fab)
        (rho_e, z_e), (r_o, z_top) = rim[1], rim[-2]
        if r_o > rho_e:
            rise = min(r_o - rho_e, z_top - z_e)  # the 45 deg chamfer, or steeper if cut
            ang = max(ang, 90.0 - math.degrees(math.atan2(rise, r_o - rho_e)))
    return ang


def check_bowl(solid: BowlSolid, n_samples: int = 10_000, seed: int = 0,
               n_wall_rays: int = 3000) -> BowlReport:
    """Measure a built bowl against its design.

    Parameters
    ----------
    n_samples : int
        Random points of the top face for the deviation.
    n_wall_rays : int
        Random surface points from which the wall thickness is measured (plus the
        centroids of every facet around the holes).
    """
    mesh = solid.mesh
    fab = solid.params
    wall = solid.wall
    surf = wall.surface
    rng = np.random.default_rng(seed)
    v = mesh.vertices
    rho_v = np.hypot(v[:, 0], v[:, 1]) / MM
    on_top = np.abs(v[:, 2] / MM - surf.height_rho(np.minimum(rho_v, wall.build_radius))) \
        < 1e-9
    on_top &= rho_v <= wall.build_radius * (1 + 1e-12)
    fn = mesh.face_normals
    top_faces = np.flatnonzero(on_top[mesh.faces].all(axis=1) & (fn[:, 2] > 0))

    # Top face deviation: random points, and each facet's maximum.
    pts, _ = sample_faces(mesh, top_faces, n_samples, rng)
    dev = profile_distance(surf, np.hypot(pts[:, 0], pts[:, 1]) / MM, pts[:, 2] / MM)
    dev_t, _, gap_t = top_deviation_maxima(surf, mesh.triangles[top_faces])
    dev_true = float(np.max(dev_t))

    vol = float(mesh.volume) / MM**3
    vol_a = analytic_volume_m3(solid.surface_params, fab)
    ext = mesh.extents / MM

    # Overhangs: downward faces off the bed; horizontal hole ceilings are bridges.
    z_bed = fab.z_bed_m * MM
    on_bed = (np.abs(v[:, 2] - z_bed) < 1e-6)[mesh.faces].all(axis=1)
    cen = mesh.triangles_center
    centres = fab.hole_centres_m() * MM
    d_hole = np.min(np.hypot(cen[:, None, 0] - centres[None, :, 0],
                             cen[:, None, 1] - centres[None, :, 1]), axis=1)
    in_hole = d_hole <= fab.hole_poly_radius_m() * MM + 1e-6
    ceiling = in_hole & (fn[:, 2] < -1 + 1e-9)
    ov = overhang_deg(fn)
    ov[on_bed | ceiling] = 0.0
    k = int(np.argmax(ov))
    sup = ov > fab.support_angle_deg
    top_slope_mesh = float(np.degrees(np.arccos(np.clip(fn[top_faces, 2], -1, 1))).max())
    top_slope = float(surf.slope_deg(wall.build_radius))
    jump, bound = c1_jump(surf, wall.flat_radius)

    # Wall thickness along the inward normal from points all over the surface.
    pts_w, f_w = sample_faces(mesh, np.arange(len(mesh.faces)), n_wall_rays, rng)
    near = np.flatnonzero(d_hole <= (fab.hole_poly_radius_m() + 2 * fab.min_wall_m) * MM)
    pts_w = np.vstack([pts_w, cen[near]])
    f_w = np.concatenate([f_w, near])
    thick = wall_thickness(mesh, pts_w, f_w)
    j = int(np.argmin(thick))
    c = fab.hole_centre_distance_m
    clearance = float(wall.top(max(c - fab.hole_poly_radius_m(), 0.0))) \
        - (fab.z_bed_m + fab.hole_depth_m)

    holes = tuple(_measure_hole(mesh, fab, xy) for xy in centres)
    return BowlReport(
        watertight=bool(mesh.is_watertight), winding_consistent=bool(mesh.is_winding_consistent),
        euler_number=int(mesh.euler_number), n_faces=int(len(mesh.faces)),
        volume_m3=vol, analytic_volume_m3=vol_a, volume_rel_err=abs(vol - vol_a) / vol_a,
        max_top_deviation_mm=float(np.max(np.abs(dev))) * MM,
        max_top_deviation_true_mm=dev_true,
        max_top_deviation_miss_mm=float(np.max(dev_t + gap_t)) - dev_true,
        predicted_max_deviation_mm=solid.plan.predicted_max_dev_m * MM,
        chord_tol_mm=fab.chord_tol_m * MM, n_theta=solid.plan.n_theta,
        n_radial=int(len(solid.plan.rho)),
        filament_mass_g=vol * fab.density_kg_m3 * 1e3, density_kg_m3=fab.density_kg_m3,
        bounding_box_mm=tuple(float(x) for x in mesh.extents),
        build_volume_mm=tuple(float(x) * MM for x in fab.build_volume_m),
        fits_build_volume=fits_build_volume(ext, fab.build_volume_m),
        max_overhang_deg=float(ov[k]),
        max_overhang_at_mm={"rho": float(np.hypot(cen[k, 0], cen[k, 1])), "z": float(cen[k, 2])},
        analytic_max_overhang_deg=_analytic_overhang_deg(wall, fab),
        support_angle_deg=fab.support_angle_deg,
        support_area_m2=float(mesh.area_faces[sup].sum()) / MM**2,
        bridge_spans_mm=(fab.hole_diameter_m * MM,) * 4,
        max_top_slope_deg=top_slope, max_top_slope_mesh_deg=top_slope_mesh,
        slope_limit_deg=fab.slope_limit_deg, top_slope_ok=top_slope < fab.slope_limit_deg,
        c1_continuous=bool(jump <= bound), c1_slope_jump=jump, c1_bound=bound,
        min_wall_mm=float(thick[j]),
        min_wall_at_mm={"rho": float(np.hypot(pts_w[j, 0], pts_w[j, 1])),
                        "z": float(pts_w[j, 2])},
        hole_clearance_above_mm=clearance * MM, holes=holes)


def _measure_hole(mesh: trimesh.Trimesh, fab: FabricationParams, xy: np.ndarray
                  ) -> HoleMeasurement:
    z_bed = fab.z_bed_m * MM
    up = first_hits(mesh, np.array([[xy[0], xy[1], z_bed - 1.0]]),
                    np.array([[0.0, 0.0, 1.0]]))[0][0]
    # The first hit from below the bed at the axis is the ceiling (the bed is open there).
    depth = float(up) - 1.0
    # Twice the polygon's sides: every other ray meets a vertex, the rest a side's middle.
    ang = np.linspace(0.0, 2 * np.pi, 2 * fab.n_hole_segments(), endpoint=False)
    d = np.column_stack([np.cos(ang), np.sin(ang), np.zeros_like(ang)])
    o = np.tile([xy[0], xy[1], z_bed + 0.5 * fab.hole_depth_m * MM], (ang.size, 1))
    r = first_hits(mesh, o, d)[0]
    # Opposite rays sum to a diameter.
    dia = r[: ang.size // 2] + r[ang.size // 2:]
    return HoleMeasurement((float(xy[0]), float(xy[1])), depth, float(dia.min()),
                           float(dia.max()))
