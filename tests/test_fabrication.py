"""The printable bowl and connector (Sec 2.4): geometry against the design, files, errors."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import trimesh

from magman import cli
from magman.fabrication import (
    ConnectorParams,
    FabricationParams,
    build_bowl,
    build_connector,
    check_bowl,
    check_connector,
    read_3mf,
    write_mesh,
)
from magman.fabrication.checks import (
    analytic_volume_m3,
    c1_jump,
    profile_distance,
    triangle_maxima,
    winding_number,
)
from magman.fabrication.solid import MM, WallProfile
from magman.params import ParameterError, SurfaceParams
from magman.surface import Bowl, design_surface

DESIGN = design_surface().params  # Table 2.1: R 53 mm, r_s 104.8 mm, r_build 103 mm
PARABOLA = SurfaceParams(profile="parabola", parabola_a=5.43)  # 28.5 deg at r_build too


@pytest.fixture(scope="module")
def default():
    solid = build_bowl(DESIGN, FabricationParams())
    return solid, check_bowl(solid, n_samples=10_000)


@pytest.fixture(scope="module")
def parabola():
    solid = build_bowl(PARABOLA, FabricationParams(rim_height_m=0.006))
    return solid, check_bowl(solid, n_samples=10_000)


def run_cli(argv, monkeypatch, capsys):
    # Only this package's commands, so the test does not depend on other modules' state.
    monkeypatch.setattr(cli, "COMMAND_MODULES", ("surface", "connector"))
    rc = cli.main(argv)
    out = capsys.readouterr()
    return rc, out.out, out.err


# -- the default export ---------------------------------------------------------------

def test_default_export_is_watertight_accurate_and_fits(default):
    _, r = default
    assert r.watertight and r.winding_consistent
    assert r.euler_number == 2  # a ball with blind holes: genus 0
    assert r.volume_rel_err < 0.005
    assert r.max_top_deviation_mm <= 0.02  # at 10 000 random points of the top facets
    assert r.max_top_deviation_true_mm + r.max_top_deviation_miss_mm <= 0.02
    assert r.fits_build_volume
    assert r.c1_continuous
    assert r.top_slope_ok and r.max_top_slope_deg == pytest.approx(28.5, abs=1e-9)
    # Mass is density x volume (PLA 1.24 g/cm^3).
    assert r.filament_mass_g == pytest.approx(r.volume_m3 * 1240.0 * 1e3, rel=1e-12)


def test_faceting_bound_is_met_and_tight(default, parabola):
    # Each facet's largest distance from the design is found by maximising it over
    # the facet (concave there), with a certificate: the true maximum lies in
    # [true, true + miss].  The plan's leading-order sagitta
    # e = (k_m ds^2 + rho sin(a) dtheta^2)/8 is the interpolation error of the
    # local quadratic at the midpoint of a rectangular cell's diagonal; the cells
    # are isosceles trapezoids (cyclic in the curvature metric), whose triangles
    # peak at the common circumcentre, slightly more than at the diagonal's
    # midpoint but less than e taken with the cell's longer parallel, while the
    # plan's curvature and rho at the outer end over-estimate by the variation
    # across one cell (ds/rho ~ 3 %).  So the maximum lies in [0.9, 1] x predicted.
    for solid, r in (default, parabola):
        assert r.max_top_deviation_true_mm + r.max_top_deviation_miss_mm \
            <= r.predicted_max_deviation_mm
        assert r.max_top_deviation_true_mm >= 0.9 * r.predicted_max_deviation_mm
        assert r.predicted_max_deviation_mm <= solid.params.chord_tol_m * MM
        # The certificate is worth having: it is far below the 3 % margin above.
        assert r.max_top_deviation_miss_mm <= 1e-4 * r.predicted_max_deviation_mm
        # Random points cannot beat the true maximum by more than it can miss.
        assert r.max_top_deviation_mm <= r.max_top_deviation_true_mm \
            + r.max_top_deviation_miss_mm


def test_triangle_maxima_match_the_analytic_sphere():
    # Inside a sphere of radius r about o the distance to it, f = r - |p - o|, is
    # concave, and its maximum over a triangle is r - dist(o, T): trimesh's
    # closest point of each triangle to o is an independent route to it.  Small
    # triangles of every shape: some with the maximiser inside (the foot of o on
    # the plane inside T), some on an edge.
    rng = np.random.default_rng(5)
    r, o = 100.0, np.array([1.0, -2.0, 3.0])
    m = 400
    axis = rng.normal(size=(m, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    u = np.cross(axis, rng.normal(size=(m, 3)))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    w = np.cross(axis, u)
    ang = rng.uniform(0, 2 * np.pi, (m, 3))
    spread = rng.uniform(0.005, 0.05, (m, 3))  # angular radius of each vertex [rad]
    off = spread[..., None] * (np.cos(ang)[..., None] * u[:, None]
                               + np.sin(ang)[..., None] * w[:, None])
    d = axis[:, None] + off
    tri = o + r * d / np.linalg.norm(d, axis=2, keepdims=True)

    def value(p):
        return r - np.linalg.norm(p - o, axis=1)

    def gradient(p):
        return -(p - o) / np.linalg.norm(p - o, axis=1, keepdims=True)

    best, pts, gap = triangle_maxima(tri, value, gradient)
    expect = r - np.linalg.norm(trimesh.triangles.closest_point(tri, np.tile(o, (m, 1))) - o,
                                axis=1)
    # Rounding of f: |p - o| ~ r to a few ulp.
    eps = 8 * np.spacing(r)
    assert np.all(best <= expect + eps)          # a point of the triangle: not above
    assert np.all(expect <= best + gap + eps)    # the certificate holds
    # The search resolves f to its rounding: a point off the maximiser by x costs
    # about M x^2/2 (M = 1/(r - f), the distance's largest curvature), so it stops
    # within x = sqrt(2 eps / M) + step_tol * diam, where the gradient is at most
    # M x (interior) or meets the edge within x (on an edge); the certificate's
    # excess is then at most (M diam + 1) x.
    diam = np.max(np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2), axis=1)
    big_m = 1.0 / (r - expect)
    x = np.sqrt(2 * eps / big_m) + 1e-7 * diam
    assert np.all(gap <= (big_m * diam + 1.0) * x)
    # The shapes cover both cases: maximiser inside, and on an edge.
    inside = trimesh.triangles.points_to_barycentric(tri, pts).min(axis=1) > 1e-6
    assert 0 < inside.sum() < m


def test_top_facets_lie_on_or_above_the_convex_design(default):
    # h is convex and non-decreasing in rho, so h(|x|) is convex in the plane and
    # every linear interpolant of its samples lies above it: no facet point is
    # below the design by more than rounding (Clipper2 rounds to 1e-8 mm).
    solid, _ = default
    mesh = solid.mesh
    surf = Bowl(DESIGN).physical
    rng = np.random.default_rng(3)
    v = mesh.vertices
    rho_v = np.hypot(v[:, 0], v[:, 1]) / MM
    on = np.abs(v[:, 2] / MM - surf.height_rho(np.minimum(rho_v, surf.rho_max))) < 1e-9
    top = np.flatnonzero(on[mesh.faces].all(axis=1) & (mesh.face_normals[:, 2] > 0))
    tri = mesh.triangles[top[rng.integers(0, top.size, 5000)]]
    w = rng.dirichlet(np.ones(3), 5000)
    p = np.einsum("ij,ijk->ik", w, tri)
    d = profile_distance(surf, np.hypot(p[:, 0], p[:, 1]) / MM, p[:, 2] / MM)
    assert d.min() >= -1e-10
    assert d.max() <= 2e-5


def test_bounding_box_is_the_designed_extent(default):
    solid, r = default
    wall = WallProfile(Bowl(DESIGN).physical, 0.002)
    rho_e = float(wall.under_point(DESIGN.build_radius_m)[0])
    h_e = float(wall.top(DESIGN.build_radius_m))
    bx, by, bz = r.bounding_box_mm
    # The revolution has vertices on both axes (n_theta is a multiple of 4), so the box
    # is exactly the outer radius; the height is edge height + bed.
    assert bx == pytest.approx(2 * rho_e * MM, abs=1e-6)
    assert by == pytest.approx(2 * rho_e * MM, abs=1e-6)
    assert bz == pytest.approx((h_e + 0.002) * MM, abs=1e-6)
    assert bx < 225 and bz < 205


def test_holes_where_specified(default):
    solid, r = default
    fab = solid.params
    mesh = solid.mesh
    n = fab.n_hole_segments()
    rr = fab.hole_diameter_m / 2 * MM
    r_out = rr / math.cos(math.pi / n)  # the polygon lies between rr and r_out (0.02 mm)
    z_bed = fab.z_bed_m * MM
    z_mid = z_bed + 0.5 * fab.hole_depth_m * MM
    z_ceil = z_bed + fab.hole_depth_m * MM
    pts, expect = [], []
    for x, y in fab.hole_centres_m() * MM:
        assert math.hypot(x, y) == pytest.approx(65 * math.sqrt(2), abs=1e-9)
        pts += [(x, y, z_mid), (x, y, z_ceil - 0.05), (x, y, z_ceil + 0.05),
                (x, y, z_bed - 0.05)]
        expect += [0, 0, 1, 0]
        for ang in np.linspace(0, 2 * np.pi, 8, endpoint=False):
            c, s = math.cos(ang), math.sin(ang)
            pts += [(x + (rr - 0.05) * c, y + (rr - 0.05) * s, z_mid),
                    (x + (r_out + 0.05) * c, y + (r_out + 0.05) * s, z_mid)]
            expect += [0, 1]
    # No hole anywhere else at that radius and depth: the base is solid there.
    for ang in np.radians([0, 90, 180, 270, 20]):
        pts.append((91.92 * math.cos(ang), 91.92 * math.sin(ang), z_mid))
        expect.append(1)
    w = winding_number(mesh, np.array(pts))
    np.testing.assert_allclose(w, expect, atol=1e-6)
    # The report's ray casts agree.
    for h in r.holes:
        assert h.depth_mm == pytest.approx(fab.hole_depth_m * MM, abs=1e-9)
        assert h.diameter_min_mm == pytest.approx(2 * rr, abs=1e-9)
        assert h.diameter_max_mm == pytest.approx(2 * r_out, abs=1e-9)


def test_hole_clearance_is_exact_and_min_wall_is_the_thickness(default):
    solid, r = default
    fab = solid.params
    h = float(Bowl(DESIGN).physical.height_rho(fab.hole_centre_distance_m
                                               - fab.hole_poly_radius_m()))
    assert r.hole_clearance_above_mm == pytest.approx(
        (h - fab.z_bed_m - fab.hole_depth_m) * MM, abs=1e-12)
    assert r.hole_clearance_above_mm > fab.min_wall_m * MM
    # Top and underside facets each deviate from their surfaces by <= ~tol, so the
    # thinnest wall (the slope outside the base) is t within 2 tol.
    assert r.min_wall_mm == pytest.approx(fab.thickness_m * MM, abs=2 * fab.chord_tol_m * MM)


def test_overhang_is_where_the_wall_leaves_the_base(default):
    # The facet after the base's edge is the chord of an underside segment
    # [rho_i, rho_i+1] (offsets of consecutive top samples); its slope lies between
    # the tangents at its ends, steepened by 1/cos(dtheta/2) because a revolved
    # triangle's run is measured across the chord of the parallel.
    solid, r = default
    wall = solid.wall
    plan = solid.plan
    under_rho = np.asarray(wall.under_point(plan.rho)[0])
    i = int(np.searchsorted(under_rho, solid.params.base_radius_m)) - 1
    s_a, _ = wall.slope(plan.rho[i])
    s_b, _ = wall.slope(plan.rho[i + 1])
    a_a = math.asin(float(s_a))
    a_b = math.atan(math.tan(math.asin(float(s_b))) / math.cos(math.pi / plan.n_theta))
    assert 90 - math.degrees(a_b) - 1e-9 <= r.max_overhang_deg <= 90 - math.degrees(a_a) + 1e-9
    assert 90 - math.degrees(a_b) <= r.analytic_max_overhang_deg <= 90 - math.degrees(a_a)
    assert r.max_overhang_at_mm["rho"] == pytest.approx(solid.params.base_radius_m * MM, abs=3.0)


def test_wider_base_lowers_the_overhang():
    # Sec 2.4.3: the base should be wider to support the first, flat layers of the
    # slopes.  Without a base the underside leaves the bed tangentially (90 deg).
    ov = []
    for base, square, depth in ((0.0, 0.05, 0.0008), (0.090, 0.115, 0.003),
                                (0.099, 0.13, 0.005)):
        fab = FabricationParams(base_radius_m=base, hole_square_m=square, hole_depth_m=depth,
                                chord_tol_m=1e-4)
        r = check_bowl(build_bowl(DESIGN, fab), n_samples=500, n_wall_rays=200)
        ov.append(r.max_overhang_deg)
    assert ov[0] > 88.0 and ov[0] > ov[1] > ov[2]


# -- volume ----------------------------------------------------------------------------

def test_analytic_volume_against_closed_form_for_the_arc():
    # Without base and holes' effect the arc's wall is an annular sector between
    # radii r_s and r_s + t around (R, r_s): V = 2 pi [R a ((r_s+t)^2 - r_s^2)/2
    # + (1 - cos a)((r_s+t)^3 - r_s^3)/3] + pi R^2 t (flat disc), a the edge angle.
    fab = FabricationParams(base_radius_m=0.0, hole_square_m=0.04, hole_depth_m=0.0008)
    big_r, rs, rb, t = 0.053, DESIGN.side_radius_m, 0.103, 0.002
    a = math.asin((rb - big_r) / rs)
    v = 2 * math.pi * (big_r * a * ((rs + t) ** 2 - rs**2) / 2
                       + (1 - math.cos(a)) * ((rs + t) ** 3 - rs**3) / 3)
    v += math.pi * big_r**2 * t - 4 * math.pi * 0.0041**2 * 0.0008
    assert analytic_volume_m3(DESIGN, fab) == pytest.approx(v, rel=1e-11)


def test_mesh_volume_converges_to_the_analytic_volume():
    # Sagittas scale with ds^2 and dtheta^2, both proportional to the tolerance, so
    # the volume error is O(tol): a quarter of the tolerance must at least halve it
    # (factor 4 at leading order; the integer sample counts shift it).
    for sp, rim in ((DESIGN, 0.0), (PARABOLA, 0.006)):
        errs = []
        for tol in (8e-5, 2e-5):
            solid = build_bowl(sp, FabricationParams(chord_tol_m=tol, rim_height_m=rim))
            v = float(solid.mesh.volume) / MM**3
            errs.append(abs(v - analytic_volume_m3(sp, solid.params)))
        assert errs[1] < 0.5 * errs[0]


def test_parabola_with_rim(parabola):
    solid, r = parabola
    assert r.watertight and r.volume_rel_err < 0.005
    assert r.max_top_deviation_mm <= 0.02 and r.c1_continuous
    assert r.max_top_slope_deg == pytest.approx(
        math.degrees(math.atan(2 * 5.43 * 0.05)), abs=1e-9)
    h_e = 5.43 * 0.05**2
    assert r.bounding_box_mm[2] == pytest.approx((h_e + 0.006 + 0.002) * MM, abs=1e-6)
    assert r.bounding_box_mm[0] == pytest.approx(2 * (0.103 + 0.002) * MM, abs=1e-6)


def test_c1_check_detects_a_kink():
    class Kinked:
        # Flat, then a straight 10 deg cone from R: continuous, slope jumps.
        def height_rho(self, rho):
            return np.maximum(np.asarray(rho) - 0.053, 0.0) * math.tan(math.radians(10))

        def profile(self, rho):
            r = np.asarray(rho, float)
            return np.stack([self.height_rho(r), np.zeros_like(r), np.zeros_like(r)], -1)

    jump, bound = c1_jump(Kinked(), 0.053)
    assert jump == pytest.approx(math.tan(math.radians(10)), rel=1e-6) and jump > bound
    for sp in (DESIGN, PARABOLA):
        jump, bound = c1_jump(Bowl(sp).physical, 0.053)
        assert jump <= bound


def test_steep_design_is_reported_not_refused():
    sp = design_surface(alpha_max_deg=35.0).params
    r = check_bowl(build_bowl(sp, FabricationParams(chord_tol_m=1e-4)), n_samples=500,
                   n_wall_rays=200)
    assert r.max_top_slope_deg == pytest.approx(35.0, abs=1e-9) and not r.top_slope_ok


# -- files -----------------------------------------------------------------------------

def test_stl_read_back_by_numpy_stl(default, tmp_path):
    from stl import mesh as npstl

    solid, r = default
    path = write_mesh(solid.print_mesh(), tmp_path / "bowl.stl")
    m = npstl.Mesh.from_file(str(path))
    vol, _, _ = m.get_mass_properties()
    # float32 vertices (rel. 6e-8) change the volume by far less than 1e-6.
    assert vol / MM**3 == pytest.approx(r.volume_m3, rel=1e-6)
    assert m.min_[2] == pytest.approx(0.0, abs=1e-5)  # bed at z = 0 in the file


def test_3mf_read_back(default, tmp_path):
    solid, r = default
    path = write_mesh(solid.print_mesh(), tmp_path / "bowl.3mf")
    v, f, unit = read_3mf(path)
    assert unit == "millimeter"
    m = trimesh.Trimesh(v, f, process=False)
    assert m.is_watertight
    # 9 significant digits: coordinates exact to 1e-9 relative.
    assert m.volume / MM**3 == pytest.approx(r.volume_m3, rel=1e-7)


def test_3mf_bytes_do_not_depend_on_the_clock(default, tmp_path, monkeypatch):
    import time

    mesh = default[0].print_mesh()
    a = write_mesh(mesh, tmp_path / "a.3mf").read_bytes()
    monkeypatch.setattr(time, "time", lambda: 2e9)  # 2033: another zip time stamp
    assert write_mesh(mesh, tmp_path / "b.3mf").read_bytes() == a


def test_3mf_read_by_lib3mf(default, tmp_path):
    # An independent reader: lib3mf, the 3MF Consortium's reference implementation,
    # in strict mode (warnings are errors of the file).
    lib3mf = pytest.importorskip("lib3mf", reason="lib3mf not installed (pip install lib3mf)")
    solid, r = default
    mesh = solid.print_mesh()
    path = write_mesh(mesh, tmp_path / "bowl.3mf", title="bowl <A&B>")
    model = lib3mf.get_wrapper().CreateModel()
    reader = model.QueryReader("3mf")
    reader.SetStrictModeActive(True)
    reader.ReadFromFile(str(path))
    assert reader.GetWarningCount() == 0
    assert model.GetUnit() == lib3mf.ModelUnit.MilliMeter
    assert model.GetBuildItems().Count() == 1
    meta = model.GetMetaDataGroup()
    assert [(meta.GetMetaData(i).GetName(), meta.GetMetaData(i).GetValue())
            for i in range(meta.GetMetaDataCount())] == [("Title", "bowl <A&B>")]
    objects = model.GetMeshObjects()
    assert objects.Count() == 1 and objects.MoveNext()
    obj = objects.GetCurrentMeshObject()
    assert obj.IsManifoldAndOriented()
    v = np.array([q.Coordinates[:] for q in obj.GetVertices()])
    f = np.array([t.Indices[:] for t in obj.GetTriangleIndices()])
    np.testing.assert_array_equal(f, mesh.faces)
    # lib3mf stores float32: a 200 mm part to ~1e-5 mm (the file has 9 digits)
    np.testing.assert_allclose(v, mesh.vertices, rtol=0, atol=2e-5)
    assert trimesh.Trimesh(v, f, process=False).volume / MM**3 == pytest.approx(
        r.volume_m3, rel=1e-6)


# -- bad input -------------------------------------------------------------------------

BAD = [
    (dict(hole_square_m=0.150), "hole_square_m", ["--hole-square", "0.15"]),
    (dict(hole_depth_m=0.012), "hole_depth_m", ["--hole-depth", "0.012"]),
    (dict(thickness_m=0.0), "thickness_m", ["--thickness", "0"]),
    (dict(thickness_m=-0.001), "thickness_m", ["--thickness", "-0.001"]),
    (dict(hole_diameter_m=0.13), "hole_diameter_m", ["--hole-diameter", "0.13"]),
    (dict(hole_diameter_m=0.2), "hole_diameter_m", ["--hole-diameter", "0.2"]),
    (dict(base_radius_m=0.05), "hole_square_m", ["--base-radius", "0.05"]),
    (dict(base_height_m=0.004), "base_height_m", ["--base-height", "0.004"]),
]


@pytest.mark.parametrize("kw, name, argv", BAD)
def test_bad_fabrication_input(kw, name, argv, monkeypatch, capsys, tmp_path):
    with pytest.raises(ParameterError, match=name):
        build_bowl(DESIGN, FabricationParams(**kw))
    out = tmp_path / "x.stl"
    rc, _, err = run_cli(["surface", "export", "--out", str(out), *argv], monkeypatch, capsys)
    option = "--" + name.removesuffix("_m").replace("_", "-")  # as typed, not the field
    assert rc == 2 and option in err and name not in err and err.count("\n") == 1
    assert not out.exists()


def test_part_larger_than_build_volume(monkeypatch, capsys, tmp_path):
    big = design_surface(build_radius=0.115).params  # 232 mm across > 225 mm
    with pytest.raises(ParameterError, match="build volume"):
        build_bowl(big, FabricationParams())
    rc, _, err = run_cli(["surface", "export", "--build-radius", "0.115", "--out",
                          str(tmp_path / "x.stl")], monkeypatch, capsys)
    assert rc == 2 and "build volume" in err and err.count("\n") == 1
    with pytest.raises(ParameterError, match="build volume"):
        build_bowl(DESIGN, FabricationParams(rim_height_m=0.2))


def test_bad_output_suffix(monkeypatch, capsys, tmp_path):
    rc, _, err = run_cli(["surface", "export", "--out", str(tmp_path / "x.obj")],
                         monkeypatch, capsys)
    assert rc == 2 and ".stl or .3mf" in err


# -- CLI -------------------------------------------------------------------------------

def test_cli_export_json_and_pictures(monkeypatch, capsys, tmp_path):
    out = tmp_path / "bowl.3mf"
    rc, text, _ = run_cli(["surface", "export", "--profile", "parabola", "--chord-tol", "1e-4",
                           "--samples", "1000", "--out", str(out), "--json", "--pictures",
                           str(tmp_path / "pics")], monkeypatch, capsys)
    assert rc == 0
    d = json.loads(text)
    for key in ("watertight", "volume_m3", "analytic_volume_m3", "volume_rel_err",
                "max_top_deviation_mm", "filament_mass_g", "bounding_box_mm",
                "fits_build_volume", "max_overhang_deg", "max_overhang_at_mm",
                "max_top_slope_deg", "c1_continuous", "min_wall_mm"):
        assert key in d
    assert d["watertight"] and d["design"]["profile"] == "parabola"
    assert out.exists() and len(d["pictures"]) == 2
    import matplotlib.image as mpimg

    for p in d["pictures"]:
        img = mpimg.imread(p)
        assert img.shape[0] > 300 and img[..., :3].std() > 0.05  # not blank


def test_surface_design_unchanged(monkeypatch, capsys):
    rc, text, _ = run_cli(["surface", "design", "--json"], monkeypatch, capsys)
    record_keys = ("scenario", "seed", "model", "version")  # every --json record has them
    d = {k: v for k, v in json.loads(text).items() if k not in record_keys}
    assert rc == 0 and d == design_surface().to_dict()
    rc, text, _ = run_cli(["surface", "design", "--profile", "parabola", "--json"],
                          monkeypatch, capsys)
    d = json.loads(text)
    assert rc == 0 and d["max_slope_deg"] == pytest.approx(28.5)
    assert d["parabola_a"] == pytest.approx(math.tan(math.radians(28.5)) / 0.1)
    rc, _, err = run_cli(["surface", "design", "--parabola-a", "5"], monkeypatch, capsys)
    assert rc == 2 and "--profile parabola" in err


# -- connector -------------------------------------------------------------------------

@pytest.mark.parametrize("opposite, length", [(True, 0.030), (False, 0.050)])
def test_connector(opposite, length):
    p = ConnectorParams(link_length_m=length, opposite=opposite)
    r = check_connector(build_connector(p))
    assert r.watertight and r.euler_number == 2
    # Inscribed polygons of n sides lose 1 - sin(2 pi/n) n/(2 pi) <= (2 pi/n)^2/6 of
    # a disc, and n follows r (1 - cos(pi/n)) <= tol, so (pi/n)^2 <= 2 tol/r: the
    # relative volume deficit is at most 4 tol / (3 r_min) (r_min = the peg radius).
    assert r.volume_rel_err <= 4 * p.chord_tol_m / (3 * p.peg_diameter_m / 2)
    assert r.link_length_mm == pytest.approx(length * MM, abs=1e-6)
    n = p.segments(p.peg_diameter_m / 2)
    assert r.peg_diameter_max_mm == pytest.approx(8.0, abs=1e-6)
    assert r.peg_diameter_min_mm == pytest.approx(8.0 * math.cos(math.pi / n), abs=1e-6)
    assert r.radial_clearance_mm >= 0.1 - 1e-6  # 8.0 mm peg in the 8.2 mm hole
    assert r.fits_build_volume
    assert r.bounding_box_mm == pytest.approx(tuple(x * MM for x in p.extents_m()), abs=1e-6)


@pytest.mark.parametrize("kw, name", [(dict(peg_diameter_m=0.0082), "peg_diameter_m"),
                                      (dict(peg_length_m=0.006), "peg_length_m"),
                                      (dict(link_length_m=0.0), "link_length_m"),
                                      (dict(link_length_m=0.3), "link_length_m")])
def test_connector_bad_input(kw, name, monkeypatch, capsys, tmp_path):
    with pytest.raises(ParameterError, match=name):
        ConnectorParams(**kw)
    flag = "--" + name.removesuffix("_m").replace("_", "-")
    rc, _, err = run_cli(["connector", "export", "--out", str(tmp_path / "c.stl"), flag,
                          str(next(iter(kw.values())))], monkeypatch, capsys)
    assert rc == 2 and flag in err and name not in err  # the option typed, not the field


def test_connector_cli(monkeypatch, capsys, tmp_path):
    from stl import mesh as npstl

    out = tmp_path / "c.stl"
    rc, text, _ = run_cli(["connector", "export", "--out", str(out), "--link-length", "0.04",
                           "--json"], monkeypatch, capsys)
    d = json.loads(text)
    assert rc == 0 and d["watertight"] and d["link_length_mm"] == pytest.approx(40.0)
    vol, _, _ = npstl.Mesh.from_file(str(out)).get_mass_properties()
    assert vol / MM**3 == pytest.approx(d["volume_m3"], rel=1e-6)


def test_output_under_a_file_fails_before_the_work(monkeypatch, capsys, tmp_path):
    # A missing folder is created when the file is written (magman.outputs); a path
    # under a file cannot be, and is refused before the bowl is built.
    (tmp_path / "afile").write_text("x")
    rc, _, err = run_cli(["surface", "export", "--out", str(tmp_path / "afile" / "x.stl")],
                         monkeypatch, capsys)
    assert rc == 2 and "--out" in err and "is a file" in err


def test_pictures_and_model_figures_leave_the_backend_alone(tmp_path):
    # A notebook user's backend survives drawing: no module here calls matplotlib.use.
    import subprocess
    import sys

    code = (
        "import matplotlib; matplotlib.use('pdf')\n"
        "import numpy as np\n"
        "from magman.fabrication import pictures\n"
        "from magman.fabrication.connector import build_connector\n"
        "from magman.model_figures import thesis_spec\n"
        "from magman.dynamics.rolling import RollingModel, simulate_ensemble\n"
        f"pictures.render_connector(build_connector(), {str(tmp_path / 'c.png')!r})\n"
        "spec = thesis_spec()\n"
        "x0 = RollingModel(spec).initial_state([[0.03, 0.0]], [[0.0, 0.1]])\n"
        "simulate_ensemble(spec, x0, 0.1, sample_dt=0.01).plot()\n"
        "print(matplotlib.get_backend())\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout
    assert out.strip() == "pdf"
    assert (tmp_path / "c.png").stat().st_size > 1000
