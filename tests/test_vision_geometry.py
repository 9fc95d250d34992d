"""Camera geometry, the thesis's homography error and its correction, calibration.

Reference values are computed independently (OpenCV, tangent-ray geometry,
explicit ray/plane intersections); tolerances are derived in the comments.
"""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest

from magman.params import CoilArrayParams, ParameterError, SurfaceParams
from magman.surface import Bowl, flat_arc
from magman.vision import calibration as cal
from magman.vision.correction import (
    back_project,
    correct_centred,
    correct_centred_xy,
    correction_profile,
    homography_error_centred,
    homography_error_profile,
    pixel_to_world,
    ray_surface_intersection,
)
from magman.vision.pinhole import PinholeCamera, silhouette_centres_normalised

RB = 0.015
SURF = SurfaceParams()
CENTRE = Bowl(SURF).centre(RB)
R_E = SURF.side_radius_m - RB  # 89.5 mm, Eq. 3.8
BIG_R = SURF.flat_radius_m


def oblique_camera(dist: bool = True) -> PinholeCamera:
    """A camera 12 deg off the axis, rolled a little, with barrel distortion."""
    d = [-0.12, 0.04, 4e-4, -3e-4, 0.0] if dist else None
    return PinholeCamera.look_at((0.06, -0.07, 0.37), (0.004, -0.003, 0.0), (0.1, 1.0, 0.0),
                                 640, 480, 820.0, 823.0, 322.0, 236.5, dist_coeffs=d)


def centre_points(n: int, seed: int, rho_lo: float = 0.0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    rho = np.sqrt(rng.uniform(rho_lo**2, CENTRE.rho_max**2, n))
    a = rng.uniform(0, 2 * np.pi, n)
    x, y = rho * np.cos(a), rho * np.sin(a)
    return np.column_stack([x, y, RB + CENTRE.height(x, y)])


# -- pinhole ------------------------------------------------------------------------------

def test_projection_matches_opencv():
    cam = oblique_camera()
    pts = centre_points(200, 1)
    rvec, _ = cv2.Rodrigues(cam.rotation)
    ref, _ = cv2.projectPoints(pts, rvec, cam.translation, cam.camera_matrix, cam.dist_coeffs)
    # Same double-precision formula: differences are rounding, ~1e-13 of ~500 px.
    np.testing.assert_allclose(cam.project(pts), ref[:, 0], rtol=0, atol=1e-9)


def test_rays_back_project_to_the_same_pixels():
    cam = oblique_camera()
    pts = centre_points(200, 2)
    px = cam.project(pts)
    o, d = cam.rays(px)
    # Newton undistortion converges to ~1e-15 in normalised units (~1e-12 px).
    true_d = (pts - o) / np.linalg.norm(pts - o, axis=1, keepdims=True)
    np.testing.assert_allclose(d, true_d, atol=1e-11)
    np.testing.assert_allclose(cam.project(o + 0.3 * d), px, atol=1e-8)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-14)
    # OpenCV's fixed-point undistortion agrees to its stopping criterion (1e-12 here).
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-14)
    if hasattr(cv2, "undistortPointsIter"):  # OpenCV 4.x spells the iterative form so
        und = cv2.undistortPointsIter(px[:, None], cam.camera_matrix, cam.dist_coeffs, None,
                                      None, criteria)
    else:  # OpenCV 5: undistortPoints takes the criteria
        und = cv2.undistortPoints(px[:, None], cam.camera_matrix, cam.dist_coeffs,
                                  criteria=criteria)
    np.testing.assert_allclose(cam.pixels_to_normalised(px), und[:, 0], atol=1e-10)


def test_overhead_default_sees_the_whole_surface_from_40cm():
    cam = PinholeCamera.overhead()
    np.testing.assert_allclose(cam.centre_world, [0, 0, 0.40], atol=1e-15)
    np.testing.assert_allclose(cam.optical_axis, [0, 0, -1], atol=1e-15)
    assert cam.fx == pytest.approx(240 * 0.40 / 0.115)  # disc of 115 mm fills 480 px
    phys = Bowl(SURF).physical
    a = np.linspace(0, 2 * np.pi, 360)
    rim = np.column_stack([SURF.build_radius_m * np.cos(a), SURF.build_radius_m * np.sin(a),
                           np.full_like(a, phys.height_rho(SURF.build_radius_m))])
    assert np.all(cam.in_image(cam.project(rim)))
    # world +x to the right, +y up in the image; the axis at the principal point
    p = cam.project(np.array([[0, 0, 0], [0.05, 0, 0], [0, 0.05, 0]]))
    np.testing.assert_allclose(p[0], [319.5, 239.5])
    assert p[1, 0] > p[0, 0] and p[2, 1] < p[0, 1]


def test_look_at_centres_the_target_and_keeps_up_upwards():
    eye, target = np.array([0.1, -0.2, 0.3]), np.array([0.01, 0.02, 0.0])
    cam = PinholeCamera.look_at(eye, target, (0, 0, 1), 800, 600, 700.0)
    np.testing.assert_allclose(cam.project(target), [399.5, 299.5], atol=1e-9)
    np.testing.assert_allclose(cam.centre_world, eye, atol=1e-15)
    above = cam.project(target + np.array([0, 0, 0.01]))
    assert above[1] < 299.5  # world up (given as 'up') appears above the target
    with pytest.raises(ParameterError, match="parallel"):
        PinholeCamera.look_at(eye, target, target - eye, 640, 480, 700.0)


def test_camera_json_round_trip_and_bad_input():
    cam = oblique_camera()
    back = PinholeCamera.from_dict(json.loads(json.dumps(cam.to_dict())))
    pts = centre_points(20, 3)
    np.testing.assert_array_equal(back.project(pts), cam.project(pts))
    d = cam.to_dict()
    del d["fx"]
    with pytest.raises(ParameterError, match="fx"):
        PinholeCamera.from_dict(d)
    with pytest.raises(ParameterError, match="rotation"):
        PinholeCamera(640, 480, 800, 800, 320, 240, np.diag([1.0, 1.0, -1.0]), np.zeros(3))
    with pytest.raises(ParameterError, match="fx"):
        PinholeCamera(640, 480, -1.0, 800, 320, 240, np.eye(3), np.zeros(3))


def test_silhouette_on_axis_is_a_circle_of_radius_f_tan_alpha():
    cam = PinholeCamera.overhead()
    dist = 0.40 - RB
    s = cam.silhouette(np.array([[0, 0, RB]]), RB)
    np.testing.assert_allclose(s.centres_px[0], [cam.cx, cam.cy], atol=1e-9)
    # Tangent cone half-angle alpha = asin(r/D): image radius f tan(alpha) = f r/sqrt(D^2-r^2).
    np.testing.assert_allclose(s.semi_axes_px[0], cam.fx * RB / math.sqrt(dist**2 - RB**2),
                               rtol=1e-12)


def test_silhouette_boundary_rays_are_tangent_to_the_sphere():
    cam = oblique_camera(dist=False)
    pts = centre_points(30, 4)
    s = cam.silhouette(pts, RB)
    t = np.linspace(0, 2 * np.pi, 64)
    for c, (a, b), phi, p in zip(s.centres_px, s.semi_axes_px, s.angle_rad, pts, strict=True):
        e = np.column_stack([a * np.cos(t), b * np.sin(t)])
        rot = np.array([[np.cos(phi), -np.sin(phi)], [np.sin(phi), np.cos(phi)]])
        o, d = cam.rays(c + e @ rot.T)
        w = p - o
        miss = np.linalg.norm(w - (d @ w)[:, None] * d, axis=1)
        # Every boundary ray passes at exactly r from the centre (double rounding).
        np.testing.assert_allclose(miss, RB, rtol=1e-9)


def test_silhouette_centre_bias_formula():
    cam = PinholeCamera.overhead()
    x = np.linspace(0.0, 0.095, 20)
    pts = np.column_stack([x, np.zeros_like(x), RB + CENTRE.height(x, 0 * x)])
    pc = cam.to_camera(pts)
    d = np.linalg.norm(pc, axis=1)
    tt, ta = pc[:, 0] / pc[:, 2], np.tan(np.arcsin(RB / d))
    # Mid-point of tan(theta -+ alpha): tan(theta)(1 + tan^2 a)/(1 - tan^2 theta tan^2 a).
    ref = tt * (1 + ta**2) / (1 - tt**2 * ta**2)
    np.testing.assert_allclose(silhouette_centres_normalised(pc, RB)[:, 0], ref, rtol=1e-10,
                               atol=1e-15)
    # The conic's centre (PinholeCamera.silhouette, checked by tangent rays) agrees,
    # also off the axes for an oblique camera.
    np.testing.assert_allclose(cam.silhouette(pts, RB).centres_px[:, 0],
                               cam.cx + cam.fx * ref, atol=1e-9)
    ob = oblique_camera(dist=False)
    q = centre_points(50, 12)
    n = silhouette_centres_normalised(ob.to_camera(q), RB)
    np.testing.assert_allclose(ob.silhouette(q, RB).centres_px,
                               ob.normalised_to_pixels(n, distorted=False), atol=1e-9)
    bias_px = (ref - tt) * cam.fx
    # ~0.3 px (0.15 mm) at 95 mm: comparable to the 0.1 mm accuracy target.
    assert 0.25 < bias_px[-1] < 0.4


# -- thesis Eq. 4.3-4.9 ------------------------------------------------------------------

def plane_hit(cam_height: float, p: np.ndarray, plane_z: float) -> np.ndarray:
    """Where the ray from the axis camera through p meets z = plane_z (independent of Eq 4.3)."""
    o = np.array([0.0, 0.0, cam_height])
    s = (plane_z - cam_height) / (p[:, 2] - cam_height)
    return o + s[:, None] * (p - o)


def test_homography_error_matches_ray_plane_geometry_and_fig_4_1():
    z0 = 0.40  # thesis Fig. 4.1: camera 40 cm above the ball-centre plane
    rho = np.linspace(0, CENTRE.rho_max, 50)
    p = np.column_stack([rho, 0 * rho, RB + CENTRE.height_rho(rho)])
    hit = plane_hit(z0 + RB, p, RB)
    e = homography_error_centred(rho, z0, BIG_R, R_E)
    np.testing.assert_allclose(e[:, 0], hit[:, 0] - rho, atol=1e-15)
    np.testing.assert_allclose(e[:, 1], p[:, 2] - RB, atol=1e-15)
    assert np.all(e[rho <= BIG_R] == 0.0)
    assert np.all(np.diff(e[rho > BIG_R, 0]) > 0)
    # At rho = 90 mm the centre is 8.01 mm up and appears 1.84 mm too far out.
    e90 = homography_error_centred(0.09, z0, BIG_R, R_E)
    assert e90[1] == pytest.approx(R_E - math.sqrt(R_E**2 - 0.037**2))
    assert e90[0] == pytest.approx(0.09 * e90[1] / (z0 - e90[1]))
    assert 1.8e-3 < e90[0] < 1.9e-3
    prof = homography_error_profile(z0)
    assert prof.error_at(0.09) == pytest.approx(float(e90[0]))
    assert set(prof.to_dict()) >= {"rho_c_m", "radial_error_m"}


@pytest.mark.parametrize("z0", [0.385, 0.40])
def test_eq_4_8_agrees_with_the_general_intersection(z0):
    prof = correction_profile(z0, BIG_R, R_E, rho_end=0.103, n=400)
    # Both are exact; the quadratic's cancellation costs ~1e-15 m.
    assert prof.max_disagreement_m < 1e-9
    assert np.all(np.isfinite(prof.rho_w))
    # Eq. 4.8 inverts Eq. 4.3: the measured rho_hat of a true rho_c corrects back to it.
    rho_c = np.linspace(0.0, CENTRE.rho_max, 100)
    rho_hat = rho_c + homography_error_centred(rho_c, z0, BIG_R, R_E)[:, 0]
    np.testing.assert_allclose(correct_centred(rho_hat, z0, BIG_R, R_E), rho_c, atol=1e-12)
    xyz = correct_centred_xy(np.column_stack([rho_hat, 0 * rho_hat]), z0, BIG_R, R_E, RB)
    np.testing.assert_allclose(xyz[:, 2], RB + CENTRE.height_rho(rho_c), atol=1e-12)


def test_correction_with_the_overhead_camera_end_to_end():
    """Project true centres with the 40 cm camera, homography -> Eq. 4.8 -> truth."""
    cam = PinholeCamera.overhead(0.40)
    pts = centre_points(100, 5, rho_lo=BIG_R)
    hom = cal.homography_from_camera(cam, RB)
    xy = hom.apply(cam.project(pts))
    err_h = np.linalg.norm(xy - pts[:, :2], axis=1)
    assert np.all(err_h > 0) and err_h.max() > 2e-3  # several mm near the top
    z0 = 0.40 - RB  # thesis's z0: camera to the plane of ball centres
    xyz = correct_centred_xy(xy, z0, BIG_R, R_E, RB)
    np.testing.assert_allclose(xyz, pts, atol=1e-11)


# -- general back-projection -------------------------------------------------------------

def test_pixel_to_world_recovers_centres_for_an_oblique_distorted_camera():
    cam = oblique_camera()
    pts = centre_points(300, 6)
    got = pixel_to_world(cam, cam.project(pts), CENTRE, RB, silhouette=False)
    # Illinois refinement stops at |ds| < 1e-14 m; the undistortion adds ~1e-15 rad * 0.4 m.
    np.testing.assert_allclose(got, pts, atol=1e-10)


def test_flat_region_is_exact_and_misses_are_nan():
    cam = oblique_camera()
    xy = np.random.default_rng(7).uniform(-0.035, 0.035, (50, 2))
    pts = np.column_stack([xy, np.full(50, RB)])
    got = pixel_to_world(cam, cam.project(pts), CENTRE, RB, silhouette=False)
    np.testing.assert_allclose(got, pts, atol=1e-12)
    # A ray far outside the bowl and one that starts in the frame corner.
    far = cam.project(np.array([[0.2, 0.2, RB]]))
    out = pixel_to_world(cam, np.vstack([far, [0.0, 0.0]]), CENTRE, RB, silhouette=False)
    assert np.all(np.isnan(out[0]))


def test_ray_casting_finds_the_first_crossing_by_brute_force():
    """The root lies on the surface and no sample of the ray before it is below the surface."""
    cam = oblique_camera()
    surf = Bowl(SURF).physical
    rng = np.random.default_rng(11)
    px = np.column_stack([rng.uniform(0, 640, 100), rng.uniform(0, 480, 100)])
    o, d = cam.rays(px)
    p, s = ray_surface_intersection(o, d, surf)
    hit = np.isfinite(s)
    assert hit.sum() > 20 and (~hit).sum() > 0  # both the bowl and the floor in view
    np.testing.assert_allclose(p[hit, 2], surf.height(p[hit, 0], p[hit, 1]), atol=1e-13)
    for k in np.flatnonzero(hit):
        pts = o + np.linspace(0, s[k], 20001)[:-1, None] * d[k]
        inside = np.hypot(pts[:, 0], pts[:, 1]) <= surf.rho_max
        gap = pts[inside, 2] - surf.height(pts[inside, 0], pts[inside, 1])
        assert np.all(gap > 0)
    # misses: the ray ends beyond r_build on the floor plane z = 0
    for k in np.flatnonzero(~hit):
        t = -o[2] / d[k, 2]
        assert np.hypot(*(o + t * d[k])[:2]) > surf.rho_max - 0.02


def test_silhouette_bias_is_removed_exactly():
    cam = oblique_camera()
    pts = centre_points(100, 8, rho_lo=0.07)
    sil = cam.silhouette(pts, RB).centres_px
    bp = back_project(cam, sil, CENTRE, RB, silhouette=True)
    # The fixed point contracts by ~1e-3 per step: 1e-8 px in a handful of iterations.
    assert bp.iterations <= 6
    np.testing.assert_allclose(bp.centres_m, pts, atol=1e-9)
    naive = pixel_to_world(cam, sil, CENTRE, RB, silhouette=False)
    err = np.linalg.norm(naive - pts, axis=1)
    assert np.median(err) > 5e-5  # the bias matters at the 0.1 mm level
    assert json.dumps(bp.to_dict())


# -- calibration --------------------------------------------------------------------------

def true_camera() -> PinholeCamera:
    return PinholeCamera.look_at((0.006, -0.004, 0.402), (0.001, 0.002, 0.0), (0.05, 1.0, 0.0),
                                 640, 480, 834.78)


def pose_sigma(cam: PinholeCamera, w: np.ndarray, sigma_px: float, with_f: bool
               ) -> np.ndarray:
    """Linearised standard deviations of (rvec, tvec[, f]) for pixel noise sigma_px."""
    rvec, _ = cv2.Rodrigues(cam.rotation)
    _, jac = cv2.projectPoints(w, rvec, cam.translation, cam.camera_matrix, cam.dist_coeffs)
    j = jac[:, :6]
    if with_f:
        j = np.column_stack([j, jac[:, 6] + jac[:, 7]])  # fx = fy
    return sigma_px * np.sqrt(np.diag(np.linalg.inv(j.T @ j)))


def test_pose_from_markers_within_its_derived_uncertainty():
    cam0 = true_camera()
    w = cal.default_markers()
    exact = cal.calibrate_camera(cal.observe_markers(cam0, w), w, (640, 480),
                                 cam0.camera_matrix)
    np.testing.assert_allclose(exact.centre_world, cam0.centre_world, atol=1e-12)
    noisy_px = cal.observe_markers(cam0, w, noise_px=0.1, seed=1)
    cam = cal.calibrate_camera(noisy_px, w, (640, 480), cam0.camera_matrix)
    sig = pose_sigma(cam0, w, 0.1, with_f=False)
    r0, _ = cv2.Rodrigues(cam0.rotation)
    r1, _ = cv2.Rodrigues(cam.rotation)
    # Maximum likelihood pose: 5 sigma of the linearised covariance per component.
    assert np.all(np.abs(r1.ravel() - r0.ravel()) < 5 * sig[:3])
    assert np.all(np.abs(cam.translation - cam0.translation) < 5 * sig[3:])
    # 48 residual coordinates, 6 fitted: rms = 0.1 px sqrt(2 (1 - 6/48)) = 0.132 px for
    # the 2D distance; chi-square with 42 dof: relative sd 1/sqrt(84) = 11 %, so 3 sd.
    rms = cal.reprojection_rms(cam, noisy_px, w)
    assert 0.132 * (1 - 0.33) < rms < 0.132 * (1 + 0.33)


def test_focal_length_needs_markers_off_the_plane():
    cam0 = true_camera()
    flat = cal.marker_points()
    with pytest.raises(ParameterError, match="coplanar"):
        cal.calibrate_camera(cal.observe_markers(cam0, flat), flat, (640, 480))
    w = cal.default_markers()
    px = cal.observe_markers(cam0, w, noise_px=0.1, seed=2)
    cam = cal.calibrate_camera(px, w, (640, 480))
    sig = pose_sigma(cam0, w, 0.1, with_f=True)
    # The 6.8 mm ring height leaves f weakly determined (sigma_f ~ 10s of px): 5 sigma.
    assert abs(cam.fx - cam0.fx) < 5 * sig[6]
    assert sig[6] > 1.0  # and it really is weak: a checkerboard K is worth having


def test_homography_exact_on_the_flat_region_and_wrong_on_the_slopes():
    cam0 = true_camera()
    ball_on_coils = cal.marker_points(z_m=RB)  # ball centres with the ball on each coil
    h = cal.fit_homography(cam0.project(ball_on_coils), ball_on_coils[:, :2], RB)
    flat = centre_points(200, 9)
    flat = flat[np.hypot(flat[:, 0], flat[:, 1]) <= BIG_R]
    # Noise-free pairs: exact up to the stopping rule of OpenCV's Levenberg-Marquardt
    # (~1e-5 px, i.e. ~5e-9 m here).
    np.testing.assert_allclose(h.apply(cam0.project(flat)), flat[:, :2], atol=3e-8)
    slope = centre_points(200, 10, rho_lo=0.085)
    xy = h.apply(cam0.project(slope))
    o = cam0.centre_world
    s = (RB - o[2]) / (slope[:, 2] - o[2])
    ray_plane = o[:2] + s[:, None] * (slope[:, :2] - o[:2])
    np.testing.assert_allclose(xy, ray_plane, atol=3e-8)  # the homography IS ray/plane
    err = np.linalg.norm(xy - slope[:, :2], axis=1)
    assert err.min() > 1.0e-3 and err.max() > 2.3e-3  # 1-3 mm, as Fig. 4.1
    # With 0.1 px marker noise the flat-region error stays at the noise level: the
    # fit's prediction std is ~ sigma_w sqrt(8/N) (8 parameters, N = 16 points),
    # sigma_w = 0.1 px * Z/f = 0.046 mm; 4 sigma.
    noisy = cal.fit_homography(cal.observe_markers(cam0, ball_on_coils, 0.1, seed=3),
                               ball_on_coils[:, :2], RB)
    sigma_w = 0.1 * (0.402 - RB) / cam0.fx
    flat_err = np.linalg.norm(noisy.apply(cam0.project(flat)) - flat[:, :2], axis=1)
    assert flat_err.max() < 4 * sigma_w * math.sqrt(8 / 16) * math.sqrt(2)


def test_calibration_json_round_trip(tmp_path):
    cam0 = true_camera()
    c = cal.calibrate_from_markers(cal.observe_markers(cam0, cal.default_markers(), 0.05, 4),
                                   camera_matrix_guess=cam0.camera_matrix, ball_radius=RB)
    path = cal.save_calibration(tmp_path / "cal.json", c)
    back = cal.load_calibration(path)
    px = np.array([[100.0, 200.0], [400.0, 300.0]])
    np.testing.assert_array_equal(back.homography.apply(px), c.homography.apply(px))
    np.testing.assert_array_equal(back.camera.project(cal.default_markers()),
                                  c.camera.project(cal.default_markers()))
    assert back.ball_radius_m == RB and back.rms_px == pytest.approx(c.rms_px)
    # A bare camera or homography file loads too; garbage is a clear error.
    cal.save_calibration(tmp_path / "cam.json", cam0)
    assert cal.load_calibration(tmp_path / "cam.json").homography is None
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(ParameterError, match="JSON"):
        cal.load_calibration(tmp_path / "bad.json")
    with pytest.raises(ParameterError, match="at least 4"):
        cal.fit_homography(np.zeros((3, 2)), np.zeros((3, 2)))


def test_markers_lie_on_the_flat_region_and_the_slope():
    m = cal.marker_points(CoilArrayParams())
    rho = np.hypot(m[:, 0], m[:, 1])
    # The corner coils sit at 37.5 sqrt(2) = 53.03 mm, 0.03 mm past R, where the top
    # face is r_s - sqrt(r_s^2 - 0.03 mm^2) = 5 nm high: flat for any purpose.
    assert m.shape == (16, 3) and rho.max() == pytest.approx(0.0375 * math.sqrt(2))
    assert Bowl(SURF).physical.height_rho(rho.max()) < 1e-8
    ring = cal.ring_marker_points(SURF, 0.09)
    np.testing.assert_allclose(ring[:, 2], Bowl(SURF).physical.height_rho(0.09))
    with pytest.raises(ParameterError, match="outside"):
        cal.ring_marker_points(SURF, 0.2)


# -- figures ------------------------------------------------------------------------------

def test_figures_render(tmp_path):
    from magman.vision.figures import fig_4_1, fig_4_2, save_figures
    f1, f2 = fig_4_1(), fig_4_2()
    assert len(f1.axes) == 2 and len(f2.axes) == 3
    paths = save_figures(tmp_path)
    assert all(p.stat().st_size > 10_000 for p in paths)


def test_flat_arc_used_by_the_profile_is_the_centre_surface():
    # correction_profile builds the arc from (R, r_e); it must be the package's centre surface.
    s = flat_arc(BIG_R, R_E, CENTRE.rho_max)
    rho = np.linspace(0, CENTRE.rho_max, 50)
    np.testing.assert_allclose(s.height_rho(rho), CENTRE.height_rho(rho), atol=1e-15)


def test_ball_at_the_rim_back_projects():
    # A ball whose centre is just inside rho_max images slightly farther out (the
    # silhouette bias); its centre must still be recovered, not reported missing.
    from magman.params import SurfaceParams
    from magman.surface import Bowl
    from magman.vision.correction import pixel_to_world
    from magman.vision.pinhole import PinholeCamera

    cam = PinholeCamera.overhead()
    rb = 0.015
    cs = Bowl(SurfaceParams()).centre(rb)
    rho = cs.rho_max - 1e-5
    c = np.array([[rho * np.cos(0.3), rho * np.sin(0.3), rb + float(cs.height_rho(rho))]])
    got = pixel_to_world(cam, cam.silhouette(c, rb).centres_px, cs, rb)
    np.testing.assert_allclose(got, c, atol=1e-9)


def test_more_than_five_distortion_coefficients_are_refused_by_name():
    cam0 = true_camera()
    w = cal.default_markers()
    with pytest.raises(ParameterError, match=r"dist_coeffs holds at most 5 values .* got 6"):
        cal.calibrate_camera(cal.observe_markers(cam0, w), w, (640, 480), cam0.camera_matrix,
                             dist_coeffs=np.zeros(6))
