"""Ball detection: colour table, thesis projection detector, tracker, annotation, tuning.

Synthetic frames (anti-aliased discs on white with noise) check the geometry
exactly; rendered frames (:mod:`magman.vision.render`, all effects on) check
the accuracy requirements against the exact silhouette centres and the true
3D centres.  Tolerances are derived in the comments.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from magman.params import ParameterError, SurfaceParams
from magman.vision.annotate import AnnotateOptions, annotate_image, fit_circle
from magman.vision.calibration import homography_from_camera
from magman.vision.colour import PRESETS, ColourClassifier, HueRule, parse_rule, rgb_to_hsv
from magman.vision.detectors import (
    BallSpec,
    Detection,
    ProjectionDetector,
    RansacParams,
    TrackingDetector,
    secant_mask,
)
from magman.vision.evaluate import error_stats, evaluate_frames, match_nearest
from magman.vision.pinhole import PinholeCamera
from magman.vision.render import BallLook, Renderer, RenderOptions, default_looks, sample_scenes
from magman.vision.tune import TuneSettings, detection_objective, tune_thresholds

CAM = PinholeCamera.overhead()
BLUE = (30, 60, 200)
RED = (200, 40, 30)
# 1 px on the flat region's ball-centre plane (15 mm ball, 0.385 m away) [mm]
MM_PER_PX = (0.40 - 0.015) / CAM.fx * 1e3


@pytest.fixture(scope="module")
def ren() -> Renderer:
    return Renderer(CAM, SurfaceParams())


def discs(centres, radii, colours, shape=(480, 640), noise=2.0, seed=0, bg=(235, 235, 235),
          ss=4) -> np.ndarray:
    """Discs with exact area coverage (ss x ss supersampling) on ``bg``, Gaussian noise [DN]."""
    rng = np.random.default_rng(seed)
    h, w = shape
    img = np.empty((h, w, 3))
    img[:] = bg
    o = (np.arange(ss) + 0.5) / ss - 0.5
    for (u, v), r, c in zip(centres, radii, colours, strict=True):
        x0, x1 = max(int(u - r - 2), 0), min(int(u + r + 3), w)
        y0, y1 = max(int(v - r - 2), 0), min(int(v + r + 3), h)
        if x1 <= x0 or y1 <= y0:
            continue
        ys = (np.arange(y0, y1)[:, None] + o).ravel()
        xs = (np.arange(x0, x1)[:, None] + o).ravel()
        cov = ((xs[None] - u) ** 2 + (ys[:, None] - v) ** 2 <= r * r)
        cov = cov.reshape(y1 - y0, ss, x1 - x0, ss).mean(axis=(1, 3))[..., None]
        img[y0:y1, x0:x1] = img[y0:y1, x0:x1] * (1 - cov) + np.asarray(c, float) * cov
    img += rng.normal(0.0, noise, img.shape)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def classifier2(bits: int = 6) -> ColourClassifier:
    return ColourClassifier([PRESETS["blue"], PRESETS["red"]], bits)


# --- colour -------------------------------------------------------------------------------------

def test_hsv_matches_opencv() -> None:
    rgb = np.random.default_rng(0).integers(0, 256, (20000, 3)).astype(np.uint8)
    ours = rgb_to_hsv(rgb)
    ref = cv2.cvtColor(rgb[None].astype(np.float32) / 255.0, cv2.COLOR_RGB2HSV_FULL)[0]
    # OpenCV computes in float32 (relative rounding 6e-8 per operation: a few
    # operations stay below 1e-6 on values <= 1 and 1e-3 deg on hues) and divides
    # by V + FLT_EPSILON, which lowers S by up to 1.2e-7 / V.
    dh = np.abs((ours[:, 0] - ref[:, 0] + 180.0) % 360.0 - 180.0)
    assert dh[ours[:, 1] > 0].max() < 1e-3
    v = np.maximum(ours[:, 2], 1 / 255)
    assert np.all(np.abs(ours[:, 1] - ref[:, 1]) < 1e-6 + 1.2e-7 / v)
    assert np.abs(ours[:, 2] - ref[:, 2]).max() < 1e-6


def test_full_table_equals_exact_rule(ren: Renderer) -> None:
    # 8 bits: every colour has its own entry, so the table must reproduce the rule
    # exactly (checks that table building and look-up index the same way).
    cl = ColourClassifier([PRESETS["red"], PRESETS["blue"], PRESETS["green"]], bits=8)
    assert cl.table_error().fraction_all_colours == 0.0
    looks = default_looks(3)
    c, q, v = next(sample_scenes(1, looks, "any", seed=2))
    img = ren.render(c, looks, q, v).image
    assert np.array_equal(cl.classify(img), cl.classify_exact(img))


def test_majority_table_is_never_worse_than_centre_table() -> None:
    # The majority label minimises the mismatches of every bin, hence of the table.
    rules = [PRESETS["red"], PRESETS["yellow"]]
    centre = ColourClassifier(rules, 5, "centre").table_error()
    major = ColourClassifier(rules, 5, "majority").table_error()
    assert major.fraction_all_colours <= centre.fraction_all_colours
    assert 0.0 < major.fraction_all_colours < 0.1


def test_rule_parsing_and_validation() -> None:
    r = parse_rule("ball:200:12:0.4:0.2")
    assert (r.hue_deg, r.hue_tol_deg, r.s_min, r.v_min) == (200.0, 12.0, 0.4, 0.2)
    assert parse_rule("blue") == PRESETS["blue"]
    with pytest.raises(ParameterError, match="unknown colour"):
        parse_rule("chartreuse")
    with pytest.raises(ParameterError, match="s_min"):
        HueRule("x", 10.0, 10.0, 1.5)
    with pytest.raises(ParameterError, match="grey"):
        HueRule.from_rgb("g", (100, 100, 100))
    assert abs(HueRule.from_rgb("b", BLUE).hue_deg - rgb_to_hsv(np.array(BLUE))[0]) < 1e-9


# --- projection detector ------------------------------------------------------------------------

def test_secant_mask_is_the_disc_by_rows() -> None:
    for r in (5.3, 21.0, 32.6):
        m = secant_mask(r)
        assert abs(m.sum() - math.pi * r * r) < 1e-9 * r * r
        assert np.allclose(m, m[::-1])
        # central row: integral of 2 sqrt(r^2 - t^2) over |t| < 1/2 = 2r (1 - 1/(24 r^2) + ...)
        k = len(m) // 2
        assert abs(m[k] - 2 * r * (1 - 1 / (24 * r * r))) < 1e-3 / r


@pytest.mark.parametrize("mode", ["edge", "filled", "centroid", "parabola"])
def test_projection_locates_ideal_discs(mode: str) -> None:
    # Exact-coverage discs with 2 DN noise.  The thresholded disc's boundary is
    # quantised by +-1/2 px per row and column; over the ~8 r boundary samples
    # the centre error is a few hundredths of a pixel (0.04 px RMS measured);
    # 0.2 px bounds it for every sub-pixel mode.
    rng = np.random.default_rng(1)
    for r in (21.0, 31.0):
        det = ProjectionDetector(classifier2(), r, subpixel=mode)
        for k in range(25):
            c = rng.uniform([80, 80], [560, 400])
            while True:
                c2 = rng.uniform([80, 80], [560, 400])
                if np.hypot(*(c - c2)) > 2 * r + 2:
                    break
            d = det.detect(discs([c, c2], [r, r], [BLUE, RED], seed=k))
            assert d[0].found and d[1].found
            assert np.hypot(*(d[0].centre_px - c)) < 0.2
            assert np.hypot(*(d[1].centre_px - c2)) < 0.2
            # radius estimate: classified area -> r within the +-1/2 px boundary quantisation
            assert abs(d[0].radius_px - r) < 1.0
            assert d[0].confidence > 0.95


def rendered(ren: Renderer, looks, region: str, n: int, seed: int):
    return [ren.render(c, looks, q, v, seed=seed + k)
            for k, (c, q, v) in enumerate(sample_scenes(n, looks, region, seed=seed))]


def test_thesis_detector_meets_accuracy_requirement(ren: Renderer) -> None:
    # Requirement: on the flat region mean |error| < 0.1 mm and p95 < 0.3 mm of
    # the platform position; on the slopes the corrected p95 < 0.5 mm, while the
    # uncorrected homography errs by millimetres (Eq. 4.3-4.4: ~2.9 mm at the rim).
    looks = [BallLook(radius_m=0.015, rgb=(200, 35, 35), spot_seed=3)]
    rules = [HueRule.from_rgb("red", looks[0].rgb)]
    flat = rendered(ren, looks, "flat", 60, 100)
    r_px = float(np.mean([f.radii_px[0] for f in flat]))
    det = ProjectionDetector(ColourClassifier(rules), r_px)
    hom = homography_from_camera(CAM, 0.015)
    ev = evaluate_frames(det, flat, CAM, 0.015, homography=hom)
    assert ev.pixels.n_found == 60
    assert ev.corrected.mean_norm < 0.1 and ev.corrected.p95_norm < 0.3
    slope = rendered(ren, looks, "slope", 40, 200)
    # balls at the top and bottom of the rim reach out of the 480 px frame; such a
    # cut ball is rightly refused (its outline is incomplete), so keep whole ones
    inside = [f for f in slope
              if np.all(f.silhouette_px - f.semi_axes_px[:, :1] > 0)
              and np.all(f.silhouette_px + f.semi_axes_px[:, :1] < (639, 479))]
    assert len(inside) >= 30
    ev = evaluate_frames(det, inside, CAM, 0.015, homography=hom)
    assert ev.pixels.n_found == len(inside)
    assert ev.corrected.p95_norm < 0.5
    assert ev.homography.p95_norm > 1.0


# --- tracker -------------------------------------------------------------------------------------

def circling(ren: Renderer, looks, n: int, speed: float = 0.25, fps: float = 45.0):
    rb = looks[0].radius_m
    out = []
    for k in range(n):
        a = speed / 0.035 * k / fps + 2 * np.pi * np.arange(len(looks)) / len(looks)
        c = np.column_stack([0.035 * np.cos(a), 0.035 * np.sin(a), np.full(len(looks), rb)])
        v = np.column_stack([-speed * np.sin(a), speed * np.cos(a), np.zeros(len(looks))])
        out.append(ren.render(c, looks, velocities=v, seed=k))
    return out


def test_tracker_follows_moving_balls_in_windows(ren: Renderer) -> None:
    # 4 balls circling at 0.25 m/s (12 px per frame at 45 fps).  After the first
    # frame every ball must be found in its window (no full-frame search), within
    # the p95 requirement of 0.3 mm (0.65 px) of the silhouette centre.  The
    # velocity estimate is the last displacement, so it must equal the true
    # displacement within twice that error.
    looks = default_looks(4)
    frames = circling(ren, looks, 25)
    det = TrackingDetector.for_colours(ColourClassifier([HueRule.from_rgb(f"c{k}", lk.rgb)
                                                         for k, lk in enumerate(looks)]),
                                       [0, 1, 2, 3], float(frames[0].radii_px.mean()))
    errs = []
    for k, f in enumerate(frames):
        d = det.detect(f.image)
        assert all(x.found for x in d)
        errs.extend(np.hypot(*(x.centre_px - s)) for x, s in zip(d, f.silhouette_px,
                                                                  strict=True))
        if k == 0:
            assert det.n_searched == 4
        else:
            step = f.silhouette_px - frames[k - 1].silhouette_px
            assert np.abs(det.velocities_px - step).max() < 2 * 0.65
    assert det.n_searched == 4
    assert np.percentile(errs, 95) < 0.3 / MM_PER_PX


def test_tracker_separates_touching_balls_of_one_colour(ren: Renderer) -> None:
    # Two red balls 0.2 mm apart (their silhouettes merge into one blob) plus two
    # more: all four found, each within 0.65 px (0.3 mm) of a true silhouette
    # centre, from scratch and again when tracked.
    rb = 0.015
    looks = [BallLook(rgb=(200, 35, 35), spot_seed=k) for k in range(4)]
    c = np.array([[-0.0151, 0.0, rb], [0.0151, 0.0, rb], [0.0, -0.04, rb], [0.0, 0.045, rb]])
    fr = ren.render(c, looks, seed=5)
    det = TrackingDetector.for_colours(ColourClassifier([HueRule.from_rgb("red",
                                                                          looks[0].rgb)]),
                                       [0, 0, 0, 0], float(fr.radii_px.mean()))
    for _ in range(2):
        d = det.detect(fr.image)
        assert all(x.found for x in d)
        est = np.array([x.centre_px for x in d])[None]
        m = match_nearest(est, fr.silhouette_px[None])[0]
        assert np.all(np.isfinite(m))
        assert np.hypot(*(m - fr.silhouette_px).T).max() < 0.3 / MM_PER_PX


# --- robustness: never a wrong position with high confidence ----------------------------------

def both_detectors(r: float = 31.0):
    cl = classifier2()
    return [ProjectionDetector(cl, r), TrackingDetector.for_colours(cl, [0, 1], r),
            TrackingDetector.for_colours(cl, [0, 0], r)]


def test_no_ball_is_not_found(ren: Renderer) -> None:
    empty = ren.render(np.zeros((0, 3)), []).image
    for det in both_detectors(32.5):
        for d in det.detect(empty):
            assert not d.found and d.confidence == 0.0 and np.all(np.isnan(d.centre_px))


def test_half_ball_at_the_frame_edge_is_not_found() -> None:
    # A blue disc centred on the frame's edge: half of it is outside, so its
    # position cannot be measured and must not be reported; the whole red disc
    # next to it still is.
    for u in (0.0, 639.0):
        img = discs([(u, 200.0), (300.0, 300.0)], [31, 31], [BLUE, RED])
        proj, track, track_blue = both_detectors()
        for det in (proj, track):
            d = det.detect(img)
            assert not d[0].found
            assert d[1].found and np.hypot(*(d[1].centre_px - (300, 300))) < 0.2
        assert not any(d.found for d in track_blue.detect(img))


def test_two_touching_balls_of_one_colour() -> None:
    # The one-ball-per-colour projection detector sees two touching discs of its
    # colour: it may report one of them, or nothing, but never a point between.
    r = 31.0
    for ang in (0.0, 45.0, 90.0):
        a = math.radians(ang)
        c1 = np.array([300.0, 240.0])
        c2 = c1 + (2 * r + 0.5) * np.array([math.cos(a), math.sin(a)])
        img = discs([c1, c2], [r, r], [BLUE, BLUE])
        d = ProjectionDetector(classifier2(), r).detect(img)[0]
        if d.found:
            assert min(np.hypot(*(d.centre_px - c1)), np.hypot(*(d.centre_px - c2))) < 0.5
        t = TrackingDetector.for_colours(classifier2(), [0, 0], r).detect(img)
        est = np.array([x.centre_px for x in t])[None]
        m = match_nearest(est, np.array([[c1, c2]]))[0]
        assert np.hypot(*(m - [c1, c2]).T).max() < 0.5


def test_frame_of_zeros_is_not_found() -> None:
    zeros = np.zeros((480, 640, 3), np.uint8)
    for det in both_detectors():
        assert not any(d.found for d in det.detect(zeros))


@pytest.mark.parametrize("bad", [np.zeros((480, 640), np.uint8),
                                 np.zeros((480, 640, 4), np.uint8),
                                 np.zeros((480, 640, 3), np.float32),
                                 np.zeros((0, 640, 3), np.uint8),
                                 [[0, 0, 0]]])
def test_frame_of_wrong_shape_or_dtype_is_a_clear_error(bad) -> None:
    for det in both_detectors():
        with pytest.raises(ParameterError, match="image must"):
            det.detect(bad)


def test_confidence_is_the_visible_fraction() -> None:
    # A disc partly covered by background: confidence ~ the classified fraction of
    # the expected disc (within the boundary quantisation ~ 2 / r); found only
    # above min_confidence = 0.6.
    r = 31.0
    img = discs([(300.0, 240.0)], [r], [BLUE], noise=0.0)
    det = ProjectionDetector(ColourClassifier([PRESETS["blue"]]), r)
    full = det.detect(img)[0]
    assert full.found and full.confidence > 1 - 2 / r
    for cover in (0.1, 0.45):
        im = img.copy()
        # hide the rows of the top `cover` fraction of the disc's area
        ys = np.arange(240 - 40, 240 + 40)
        area = np.array([secant_mask(r)[:k].sum() for k in range(len(secant_mask(r)))])
        k = int(np.searchsorted(area, cover * math.pi * r * r))
        top = 240 - (len(secant_mask(r)) // 2) + k
        im[ys[0]:top] = 235
        d = det.detect(im)[0]
        if cover < 0.3:
            assert d.found and abs(d.confidence - (1 - cover)) < 0.05
        else:
            assert not d.found


def test_detector_parameters_are_validated() -> None:
    cl = classifier2()
    with pytest.raises(ParameterError, match="one ball per colour"):
        ProjectionDetector(cl, 30.0, colours=[0, 0])
    with pytest.raises(ParameterError, match="too coarse"):
        ProjectionDetector(cl, 10.0, coarse_step=8)
    with pytest.raises(ParameterError, match="not in the classifier"):
        TrackingDetector(cl, [BallSpec(5, 30.0)])
    with pytest.raises(ParameterError, match="radius_px"):
        BallSpec(0, 1.0)
    with pytest.raises(ParameterError, match="ransac iterations.*got 0"):
        RansacParams(iterations=0)
    with pytest.raises(ParameterError, match="ransac tol_px"):
        RansacParams(tol_px=20.0)
    with pytest.raises(ParameterError, match="ransac must be a RansacParams"):
        TrackingDetector(cl, [BallSpec(0, 30.0)], ransac=48)
    t = TrackingDetector(cl, [BallSpec(0, 30.0)], ransac=RansacParams(iterations=7, tol_px=2.0))
    assert (t.ransac_iterations, t.ransac_tol_px) == (7, 2.0)
    d = Detection.missing(3)
    assert d.to_dict() == {"found": False, "label": 3, "u": None, "v": None,
                           "radius_px": None, "confidence": 0.0}


# --- annotation, evaluation, tuning ---------------------------------------------------------------

def test_circle_fit_recovers_a_circle() -> None:
    rng = np.random.default_rng(3)
    t = rng.uniform(0, 2 * np.pi, 300)
    p = np.column_stack([100 + 30 * np.cos(t), 50 + 30 * np.sin(t)]) + rng.normal(0, 0.1,
                                                                                   (300, 2))
    p[:30] *= 0.97  # outliers: the soft-L1 loss must not follow them
    c, r, _ = fit_circle(p)
    # 270 inliers with 0.1 px noise: centre sigma ~ 0.1 sqrt(2/270) = 0.009 px
    assert np.hypot(*(c - (100, 50))) < 0.1 and abs(r - 30) < 0.1


def test_annotation_is_exact_on_ideal_frames_and_refines_hough(ren: Renderer) -> None:
    looks = default_looks(4)
    ideal = ren.with_options(RenderOptions.ideal())
    frames = rendered(ideal, looks, "any", 8, 40)
    opt = AnnotateOptions.for_radius(32.8)

    def errors(frs, refined: bool) -> np.ndarray:
        est = np.full((len(frs), 8, 2), np.nan)
        for i, f in enumerate(frs):
            for j, a in enumerate(annotate_image(f.image, opt)[:8]):
                est[i, j] = a.centre_px if refined else a.hough_centre_px
        truth = np.stack([f.silhouette_px for f in frs])
        return error_stats(match_nearest(est, truth, 5.0), truth)

    # Ideal frames: symmetric anti-aliased outlines, sub-pixel edges on ~200 points:
    # hundredths of a pixel (0.04 px measured); 0.1 px mean, 0.3 px worst.
    st = errors(frames, True)
    assert st.n_found == st.n_truth and st.mean_norm < 0.1 and st.max_norm < 0.3
    # All effects on: the refinement must beat the Hough centre (quantised, blurred).
    full = rendered(ren, looks, "any", 8, 60)
    assert errors(full, True).mean_norm < 0.7 * errors(full, False).mean_norm


def test_error_statistics_and_matching() -> None:
    rng = np.random.default_rng(4)
    truth = rng.uniform(0, 100, (50, 3, 2))
    e = rng.normal(0, 1, truth.shape)
    est = truth + e
    est[3, 1] = np.nan
    st = error_stats(est, truth)
    ok = np.isfinite(est[..., 0]).ravel()
    ee = e.reshape(-1, 2)[ok]
    assert st.n_truth == 150 and st.n_found == 149
    assert np.allclose(st.mean, ee.mean(axis=0))
    assert math.isclose(st.p95_norm, np.percentile(np.hypot(*ee.T), 95))
    shuffled = est[:, ::-1]
    assert np.allclose(match_nearest(shuffled, truth), est, equal_nan=True)


def test_tuner_recovers_from_bad_thresholds(ren: Renderer) -> None:
    # s_min = 0.93 keeps only the most saturated paint: most frames lose the ball.
    # Against the frames' true centres the tuner must find thresholds that detect
    # every ball, with a mean error within the 0.1 mm requirement (0.22 px).
    looks = [BallLook(rgb=(30, 60, 190), spot_seed=1)]
    frames = rendered(ren, looks, "flat", 12, 300)
    truth = np.stack([f.silhouette_px for f in frames])
    r_px = float(np.mean([f.radii_px for f in frames]))
    bad = [HueRule.from_rgb("blue", looks[0].rgb, 20.0, 0.93, 0.3)]

    def make(c):
        return ProjectionDetector(c, r_px)

    images = [f.image for f in frames]
    before = detection_objective(make(ColourClassifier(bad)), images, truth, match="index")
    res = tune_thresholds(images, truth, bad, make, match="index", max_evaluations=60)
    assert before > 1.0 and res.initial_objective == pytest.approx(before)
    assert res.objective < 0.1 / MM_PER_PX
    # The settings object and the keywords are one search (the keywords override it).
    same = tune_thresholds(images, truth, bad, make, TuneSettings(match="index", bits=5),
                           max_evaluations=60, bits=6)
    assert (same.rules, same.objective, same.evaluations) == (res.rules, res.objective,
                                                               res.evaluations)
    with pytest.raises(TypeError, match="max_evaluation"):
        tune_thresholds(images, truth, bad, make, max_evaluation=60)
    det = make(ColourClassifier(list(res.rules)))
    assert all(det.detect(im)[0].found for im in images)


def test_presets_are_derived_from_the_paints() -> None:
    from magman.vision.colour import PAINTS, derive_preset, hue_spread

    for name, rgb in PAINTS.items():
        assert PRESETS[name] == derive_preset(name, rgb)
        centre, half, s_min = hue_spread(rgb)
        # the whole spread, plus the paint margin, lies inside the preset's interval
        d = abs((centre - PRESETS[name].hue_deg + 180.0) % 360.0 - 180.0)
        assert d + half + 8.0 <= PRESETS[name].hue_tol_deg + 0.05
        assert s_min > PRESETS[name].s_min


def test_orange_preset_accepts_over_exposed_orange() -> None:
    # 1.8 x over-exposed orange (230, 110, 30): red clips, hue 43 deg (the old preset ended at 40)
    cl = ColourClassifier([PRESETS["orange"]], bits=8)
    img = np.array([[[255, 198, 54], [230, 110, 30], [69, 33, 9]]], np.uint8)
    assert np.all(cl.classify(img) == 1)


def test_coarse_table_labels_every_pure_bin_exactly() -> None:
    # the coarse table is the majority of the fine bins inside each of its bins; where all
    # 16^3 colours of a coarse bin share one exact label, so do its fine bins' centres,
    # and the coarse label must be that label
    cl = ColourClassifier([PRESETS["red"], PRESETS["orange"], PRESETS["blue"]], bits=6)
    v = np.arange(256, dtype=np.uint8)
    r, g, b = np.meshgrid(v, v, v, indexing="ij")
    img = np.stack([r, g, b], axis=-1).reshape(4096, 4096, 3)
    exact = cl.classify_exact(img).reshape(16, 16, 16, 16, 16, 16)
    exact = exact.transpose(0, 2, 4, 1, 3, 5).reshape(4096, 4096)  # coarse bin x colour
    pure = np.all(exact == exact[:, :1], axis=1)
    assert pure.sum() > 3000  # most bins are pure
    assert np.array_equal(cl.coarse_lut[pure], exact[pure, 0])
