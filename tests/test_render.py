"""The camera renderer: exact sphere images, truth, spots, blur, sensor, scenes.

Geometry is checked on noise-free renders against the analytic silhouette
(:meth:`PinholeCamera.silhouette`, itself tested against tangent rays);
tolerances are derived in the comments.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from magman.params import ParameterError, SurfaceParams
from magman.surface import Bowl
from magman.vision.correction import pixel_to_world
from magman.vision.pinhole import PinholeCamera
from magman.vision.render import (
    BallLook,
    Renderer,
    RenderOptions,
    default_looks,
    quat_to_matrix,
    sample_scenes,
)
from magman.vision.samples import render_samples

RB = 0.015
SURF = SurfaceParams()
CENTRE = Bowl(SURF).centre(RB)
LOOK = BallLook(rgb=(200, 35, 35), spots=0)
CAM = PinholeCamera.overhead()


@pytest.fixture(scope="module")
def ideal() -> Renderer:
    return Renderer(CAM, SURF, RenderOptions.ideal())


def alpha_map(fr_image: np.ndarray, bg: np.ndarray, rgb: tuple[int, int, int]) -> np.ndarray:
    """Per-pixel ball coverage from a flat-colour render: least squares over the channels."""
    d = np.asarray(rgb, float) - bg
    a = np.sum((fr_image.astype(float) - bg) * d, axis=-1) / np.maximum(np.sum(d * d, -1), 1e-9)
    return np.clip(a, 0.0, 1.0)


def moments(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    ii, jj = np.mgrid[0:a.shape[0], 0:a.shape[1]]
    m0 = a.sum()
    c = np.array([(a * jj).sum(), (a * ii).sum()]) / m0
    var = np.array([(a * (jj - c[0]) ** 2).sum(), (a * (ii - c[1]) ** 2).sum()]) / m0
    return c, var


def on_surface(rho: float, phi: float) -> np.ndarray:
    x, y = rho * math.cos(phi), rho * math.sin(phi)
    return np.array([[x, y, RB + float(CENTRE.height(x, y))]])


def test_silhouette_centroid_matches_the_analytic_ellipse(ideal):
    bg = ideal.background().astype(float)
    rng = np.random.default_rng(0)
    err_soft, err_bin = [], []
    for _ in range(25):
        c = on_surface(math.sqrt(rng.uniform(0, CENTRE.rho_max**2)), rng.uniform(0, 2 * np.pi))
        fr = ideal.render(c, [LOOK])
        a = alpha_map(fr.image, bg, LOOK.rgb)
        cen, _ = moments(a)
        err_soft.append(cen - fr.silhouette_px[0])
        ii, jj = np.nonzero(a > 0.5)  # thresholding the known colour
        err_bin.append(np.array([jj.mean(), ii.mean()]) - fr.silhouette_px[0])
        # Coverage-weighted area = ellipse area: the 1-px linear ramp is antisymmetric
        # about the true edge, leaving only its curvature term pi w^2 / 12 = 0.26 px^2
        # (1e-4 of 3300 px^2); 8-bit alpha adds ~1e-5.  Allow 1e-3.
        assert a.sum() == pytest.approx(math.pi * np.prod(fr.semi_axes_px[0]), rel=1e-3)
    err_soft, err_bin = np.array(err_soft), np.array(err_bin)
    # Soft centroid: 8-bit alpha (step 1/165) on ~200 edge pixels of a 33 px ball:
    # < 0.01 px.  Binary: digitisation noise per axis 1/sqrt(12 pi r) = 0.028 px rms.
    assert np.abs(err_soft).max() < 0.01
    assert math.sqrt(np.mean(err_bin**2)) < 0.05
    assert np.abs(err_bin).max() < 0.15


def test_projected_radius_is_f_r_over_distance(ideal):
    fr = ideal.render(np.array([[0.0, 0.0, RB]]), [LOOK])
    dist = 0.40 - RB
    exact = CAM.fx * RB / math.sqrt(dist**2 - RB**2)  # f tan(asin(r/D))
    assert fr.radii_px[0] == pytest.approx(exact, rel=1e-12)
    # r f / D differs by (r/D)^2 / 2 = 7.6e-4 relative.
    assert fr.radii_px[0] == pytest.approx(CAM.fx * RB / dist, rel=1e-3)
    a = alpha_map(fr.image, ideal.background().astype(float), LOOK.rgb)
    assert math.sqrt(a.sum() / math.pi) == pytest.approx(exact, abs=0.02)
    np.testing.assert_allclose(fr.centres_px[0], [CAM.cx, CAM.cy], atol=1e-12)
    np.testing.assert_allclose(fr.silhouette_px[0], [CAM.cx, CAM.cy], atol=1e-9)


def test_truth_is_the_projection_and_visibility_follows_the_frame(ideal):
    c = np.array([[0.05, 0.02, RB], [0.0, 0.2, RB]])  # second one outside the image
    fr = ideal.render(c, [LOOK, LOOK])
    np.testing.assert_allclose(fr.centres_px, CAM.project(c))
    assert fr.visible.tolist() == [True, False]
    off = fr.silhouette_px[0] - fr.centres_px[0]
    # Off axis the ellipse centre lies further out along the radial direction.
    radial = fr.centres_px[0] - [CAM.cx, CAM.cy]
    cross = off[0] * radial[1] - off[1] * radial[0]
    assert off @ radial > 0 and abs(cross) < 1e-9 * np.linalg.norm(radial)


@pytest.mark.parametrize("lens", [False, True])
def test_back_projection_of_the_rendered_silhouette(ideal, lens):
    """Renderer -> centroid -> pixel_to_world recovers the 3D centre (slopes included).

    With a barrel lens (k1 = -0.12, k2 = 0.04: 2.7 px at the image corner) the
    silhouette is no longer an ellipse; its centroid is predicted from the
    distorted boundary.
    """
    cam = CAM.with_distortion([-0.12, 0.04, 0, 0, 0]) if lens else CAM
    ren = Renderer(cam, SURF, RenderOptions.ideal()) if lens else ideal
    bg = ren.background().astype(float)
    for rho, phi in [(0.02, 0.3), (0.07, 2.0), (0.09, -1.0), (0.095, 4.0)]:
        c = on_surface(rho, phi)
        fr = ren.render(c, [LOOK])
        cen, _ = moments(alpha_map(fr.image, bg, LOOK.rgb))
        np.testing.assert_allclose(cen, fr.silhouette_px[0], atol=0.01)
        got = pixel_to_world(cam, cen[None], CENTRE, RB)
        naive = pixel_to_world(cam, cen[None], CENTRE, RB, silhouette=False)
        # 0.01 px of centroid error maps to (dX/du) * 0.01 px; dX/du is ~Z/f = 0.46 mm/px
        # on the flat part and grows on the slope as 1/cos(slope)/(1 - tan(slope) tan(ray)).
        du = 0.01
        j = pixel_to_world(cam, cen[None] + [du, 0], CENTRE, RB) - got
        tol = max(np.linalg.norm(j), 0.01 * 0.46e-3) * 1.5
        assert np.linalg.norm(got - c) < tol
        if rho > 0.06:
            assert np.linalg.norm(naive - c) > 3 * tol  # the bias is real


def test_determinism_and_noise_statistics():
    ren = Renderer(CAM, SURF, RenderOptions(bayer=False, shadow=False, noise_std=2.0))
    looks = default_looks(2)
    (c, q, v), = list(sample_scenes(1, looks, seed=4))
    a = ren.render(c, looks, q, v, seed=7)
    b = ren.render(c, looks, q, v, seed=7)
    d = ren.render(c, looks, q, v, seed=8)
    np.testing.assert_array_equal(a.image, b.image)
    assert np.any(a.image != d.image)
    np.testing.assert_array_equal(a.centres_px, d.centres_px)
    # Background pixels: noisy 8-bit value minus the noise-free DN, variance
    # sigma^2 + 1/12 (rounding) = 4.083; 300k samples: relative sd 0.3 %.
    clean = ren.background_dn
    ii, jj = np.mgrid[0:CAM.height, 0:CAM.width]
    mask = np.ones((CAM.height, CAM.width), bool)
    for (u, v_), r in zip(a.silhouette_px, a.radii_px, strict=True):
        mask &= (jj - u) ** 2 + (ii - v_) ** 2 > (r + 10) ** 2  # away from the (blurred) balls
    diff = (a.image.astype(float) - clean)[mask]
    assert np.var(diff) == pytest.approx(4.0 + 1 / 12, rel=0.02)
    assert abs(np.mean(diff)) < 0.02


def test_bayer_pattern_is_rggb():
    """A big uniform patch survives mosaic + bilinear demosaic unchanged, channels not swapped."""
    opts = RenderOptions(shading=False, specular=False, spots=False, noise_std=0.0,
                         bayer=True, motion_blur=False, shadow=False)
    ren = Renderer(CAM, SURF, opts)
    look = BallLook(rgb=(210, 90, 20), spots=0)
    fr = ren.render(np.array([[0.0, 0.0, RB]]), [look])
    patch = fr.image[230:250, 310:330].reshape(-1, 3)
    np.testing.assert_array_equal(patch, np.tile([210, 90, 20], (patch.shape[0], 1)))


def test_spots_turn_with_the_quaternion():
    opts = RenderOptions(shading=False, specular=False, spots=True, noise_std=0.0, bayer=False,
                         motion_blur=False, shadow=False)
    ren = Renderer(CAM, SURF, opts)
    look = BallLook(rgb=(200, 35, 35), spots=1, spot_seed=3, spot_radius_rad=(0.12, 0.12))
    s_body = look.spot_geometry()[0][0]
    c = np.array([[0.0, 0.0, RB]])
    bg = ren.background().astype(float)
    for tilt in (0.0, 0.5):
        target = np.array([math.sin(tilt), 0.0, math.cos(tilt)])  # tilted towards +x
        q = _quat_from_to(s_body, target)
        np.testing.assert_allclose(quat_to_matrix(q) @ s_body, target, atol=1e-12)
        fr = ren.render(c, [look], q[None])
        grey = np.all(np.abs(fr.image.astype(int) - look.spot_rgb) <= 1, axis=-1)
        assert grey.sum() > 20
        ii, jj = np.nonzero(grey)
        got = np.array([jj.mean(), ii.mean()])
        want = CAM.project(c[0] + RB * target)
        # A cap of angular radius s = 0.12 rad (1.8 mm, ~3.9 px): its image centroid lies
        # within r s^2 tan(tilt) / 4 (foreshortening) = 0.03 px of the projected cap centre,
        # plus the binary digitisation ~1/sqrt(12 pi 3.9) = 0.08 px: allow 0.35 px.
        assert np.linalg.norm(got - want) < 0.35
        assert not np.any(np.all(np.abs(bg - look.spot_rgb) <= 1, axis=-1))
    # Rotating the ball by 90 deg about the vertical axis rotates its image about the
    # principal point (pixel centres map onto pixel centres for the 640x480 grid).
    q0 = _quat_from_to(s_body, np.array([0.4, 0.2, 0.89]))
    qz = np.array([math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)])
    a = ren.render(c, [look], q0[None]).image
    b = ren.render(c, [look], _qmul(qz, q0)[None]).image
    for i in range(200, 280):
        for j in range(280, 360):
            # world (dx, dy) -> (-dy, dx); image (du, dv) -> (dv, -du)
            du, dv = j - CAM.cx, i - CAM.cy
            j2, i2 = int(round(CAM.cx + dv)), int(round(CAM.cy - du))
            assert np.all(np.abs(a[i, j].astype(int) - b[i2, j2]) <= 1), (i, j)


def _quat_from_to(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    a, b = a / np.linalg.norm(a), b / np.linalg.norm(b)
    w = 1.0 + a @ b
    xyz = np.cross(a, b)
    q = np.concatenate([[w], xyz])
    return q / np.linalg.norm(q)


def _qmul(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    w1, v1, w2, v2 = p[0], p[1:], q[0], q[1:]
    return np.concatenate([[w1 * w2 - v1 @ v2], w1 * v2 + w2 * v1 + np.cross(v1, v2)])


@pytest.mark.parametrize("k", [5, 2])
def test_motion_blur_stretches_the_blob_by_v_times_exposure(k):
    base = RenderOptions(shading=False, specular=False, spots=False, noise_std=0.0,
                         bayer=False, shadow=False, blur_step_px=0.0, blur_samples=k,
                         keep_linear=True)
    ren = Renderer(CAM, SURF, base)
    still = ren.with_options(RenderOptions(**{**base.__dict__, "motion_blur": False}))
    bg = ren.background_dn
    c = np.array([[0.0, 0.0, RB]])
    v = np.array([[0.4, 0.0, 0.0]])
    fr = ren.render(c, [LOOK], velocities=v)
    assert int(fr.blur_samples[0]) == k
    # The exposure is the mean of K still frames at the mid-points of K equal intervals
    # (float32 arithmetic: 1e-4 DN).
    tk = ((np.arange(k) + 0.5) / k - 0.5) * base.exposure_s
    stills = [still.render(c + v * t, [LOOK]) for t in tk]
    np.testing.assert_allclose(fr.linear, np.mean([s.linear for s in stills], axis=0),
                               atol=1e-3)
    a1 = alpha_map(fr.linear, bg, LOOK.rgb)
    mom = [moments(alpha_map(s.linear, bg, LOOK.rgb)) for s in stills]
    # The still members sit where the ball is at t_k: centroid = silhouette centre to
    # 0.01 px (the 1-px coverage ramp's sampling error).
    for (cen, _), s in zip(mom, stills, strict=True):
        np.testing.assert_allclose(cen, s.silhouette_px[0], atol=0.01)
    length_px = 0.4 * base.exposure_s * CAM.fx / (0.40 - RB)  # v T f / Z = 6.5 px
    # Variance of an equal mixture = mean of the members' variances + variance of their
    # centres (exact; float32 frames: 2e-3 px^2).  The centres are L / K apart along v,
    # so the growth is L^2 (K^2 - 1) / (12 K^2), up to the members' 0.01 px centroid
    # errors: <= 2 * 0.01 px * L / 2 = 0.065 px^2.
    c1, var1 = moments(a1)
    var_members = np.mean([m[1] for m in mom], axis=0)
    var_centres = np.var([m[0] for m in mom], axis=0)
    np.testing.assert_allclose(var1, var_members + var_centres, atol=2e-3)
    assert var1[0] - var_members[0] == pytest.approx(length_px**2 * (k * k - 1) / (12 * k * k),
                                                     abs=2 * 0.01 * length_px / 2)
    # On the 8-bit image: the centroid is the mid-exposure silhouette centre (8-bit
    # alpha on ~500 edge px: < 0.01 px) and the support grows by L (K - 1)/K, +-1 px.
    a8 = alpha_map(fr.image, bg, LOOK.rgb)
    np.testing.assert_allclose(moments(a8)[0], fr.silhouette_px[0], atol=0.01)
    a0 = alpha_map(still.render(c, [LOOK]).image, bg, LOOK.rgb)
    w0 = np.ptp(np.nonzero(a0.sum(axis=0) > 0.01)[0])
    w1 = np.ptp(np.nonzero(a8.sum(axis=0) > 0.01)[0])
    assert abs((w1 - w0) - length_px * (k - 1) / k) <= 1.0


def test_blur_samples_follow_the_image_speed():
    ren = Renderer(CAM, SURF, RenderOptions.ideal())
    ren = ren.with_options(RenderOptions(**{**RenderOptions.ideal().__dict__,
                                            "motion_blur": True}))
    c = np.array([[0.0, 0.0, RB]] * 3) + np.array([[-0.05, 0, 0], [0, 0, 0], [0.05, 0, 0]])
    v = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.4, 0.0, 0.0]])
    fr = ren.render(c, [LOOK] * 3, velocities=v)
    # Steps <= 1 px: ceil(v T f / Z / 1 px) sub-frames, at most blur_samples = 5.
    assert fr.blur_samples.tolist() == [1, 2, 5]


def test_contact_shadow_darkens_only_near_the_ball_and_away_from_the_light():
    opts = RenderOptions(specular=False, spots=False, noise_std=0.0, bayer=False,
                         motion_blur=False, shadow=True, keep_linear=True)
    lit = Renderer(CAM, SURF, opts)
    dark = lit.with_options(RenderOptions(**{**opts.__dict__, "shadow": False}))
    c = np.array([[0.02, -0.01, RB]])
    fr = lit.render(c, [LOOK])
    d = fr.linear - dark.render(c, [LOOK]).linear
    assert d.max() <= 1e-3  # a shadow only removes light
    # Reach: ambient occlusion is cut at 2 r_b from the centre and the umbra + penumbra
    # lie within r_b (1/L_z + 0.2) of the point below the centre along the light.
    o = CAM.centre_world
    dirs = CAM.pixel_rays()
    ground = o + dirs * ((0.0 - o[2]) / dirs[..., 2])[..., None]  # flat region: z = 0
    lu = lit.lighting.light_unit
    far_ao = np.linalg.norm(ground - c[0], axis=-1) > 2 * RB
    foot = c[0] - lu * RB / lu[2]
    far_cast = np.linalg.norm(ground - foot, axis=-1) > RB * (1 / lu[2] + 0.2)
    np.testing.assert_array_equal(d[far_ao & far_cast], 0.0)
    # It is real (tens of DN next to the ball), and it falls away from the light.
    shade = -d.sum(axis=-1)
    sil = fr.silhouette_px[0]
    ii, jj = np.mgrid[0:CAM.height, 0:CAM.width]
    outside = (jj - sil[0]) ** 2 + (ii - sil[1]) ** 2 > (fr.radii_px[0] + 1.5) ** 2
    assert shade[outside].max() > 30
    w = np.where(outside, shade, 0.0)
    cen = np.array([(w * jj).sum(), (w * ii).sum()]) / w.sum() - sil
    away = CAM.project(c[0] - 0.01 * np.array([lu[0], lu[1], 0.0])) - CAM.project(c[0])
    assert cen @ away > 0


def test_nearer_ball_occludes_the_farther_one():
    cam = PinholeCamera.look_at((-0.25, 0.0, 0.20), (0.05, 0.0, 0.0), (1.0, 0.0, 1.0), 640, 480,
                                700.0)
    ren = Renderer(cam, SURF, RenderOptions.ideal())
    near, far = BallLook(rgb=(30, 60, 190), spots=0), LOOK
    c = np.array([[-0.01, 0.0, RB], [0.03, 0.0, RB]])
    fr = ren.render(c, [near, far])
    # The line of sight to the far ball's centre passes 0.44 r_b (< r_b) from the near one.
    u, v = np.round(fr.centres_px[0]).astype(int)
    np.testing.assert_array_equal(fr.image[v, u], near.rgb)
    fr_rev = ren.render(c[::-1], [far, near])  # order of the balls does not matter
    np.testing.assert_array_equal(fr_rev.image, fr.image)


def test_sample_scenes_are_valid():
    looks = default_looks(3)
    scenes = list(sample_scenes(30, looks, region="any", seed=5, max_speed=0.4))
    again = list(sample_scenes(30, looks, region="any", seed=5, max_speed=0.4))
    for (c, q, v), (c2, _, _) in zip(scenes, again, strict=True):
        np.testing.assert_array_equal(c, c2)
        rho = np.hypot(c[:, 0], c[:, 1])
        assert np.all(rho <= CENTRE.rho_max)
        np.testing.assert_allclose(c[:, 2], RB + CENTRE.height_rho(rho), atol=1e-15)
        d = np.linalg.norm(c[:, None] - c[None], axis=-1) + np.eye(3)
        assert np.all(d >= 2 * RB)
        np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)
        n = CENTRE.normal(c[:, 0], c[:, 1])
        np.testing.assert_allclose(np.sum(n * v, axis=1), 0.0, atol=1e-15)
        assert np.all(np.linalg.norm(v, axis=1) <= 0.4)
    flat = next(sample_scenes(1, looks, region="flat", seed=1))[0]
    slope = next(sample_scenes(1, looks, region="slope", seed=1))[0]
    assert np.all(np.hypot(flat[:, 0], flat[:, 1]) <= SURF.flat_radius_m)
    assert np.all(np.hypot(slope[:, 0], slope[:, 1]) > SURF.flat_radius_m)
    with pytest.raises(ParameterError, match="region"):
        next(sample_scenes(1, looks, region="rim"))
    with pytest.raises(ParameterError, match="could not place"):
        next(sample_scenes(1, default_looks(40), region="flat", max_tries=50))


def test_default_render_and_samples_on_disk(tmp_path):
    ren = Renderer(CAM)
    looks = default_looks(4)
    (c, q, v), = list(sample_scenes(1, looks, seed=2))
    fr = ren.render(c, looks, q, v, seed=1)
    assert fr.image.shape == (480, 640, 3) and fr.image.dtype == np.uint8
    assert fr.image.flags.c_contiguous
    # Each ball's paint dominates near its image centre (blur <= 6.5 px, r = 33 px).
    for b, lk in enumerate(looks):
        u, v_ = np.round(fr.silhouette_px[b]).astype(int)
        px = fr.image[v_ - 5:v_ + 6, u - 5:u + 6].reshape(-1, 3).astype(float).mean(0)
        assert np.argmax(px) == np.argmax(lk.rgb)
    path = render_samples(tmp_path, 2, seed=3, n_balls=2)
    import json
    truth = json.loads(path.read_text())
    assert len(truth["frames"]) == 2 and (tmp_path / "frame_0001.png").exists()
    assert PinholeCamera.from_dict(truth["camera"]).fx == CAM.fx
    with pytest.raises(ParameterError, match="looks"):
        ren.render(c, looks[:2])
