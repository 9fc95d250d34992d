"""Benchmark of the ball detectors: speed against OpenCV peers, accuracy on rendered frames.

Speed (one thread: ``cv2.setNumThreads(1)``; the numba kernels are serial), all
on the same 20 rendered 640x480 frames of 4 balls of 4 colours circling on the
flat region at 0.2 m/s, 45 frames/s (all effects on: shading, highlight, paint
spots, contact shadow, motion blur, Bayer mosaic, noise), medians of per-call
times, kernels compiled before timing.  The headline figures are steady-state:
each method runs back to back over the 20 frames, many passes (as the reference
figures are taken).  ``methods_taking_turns`` repeats every figure with the
methods taking turns, one pass each, so that each starts with what the others
(Hough's large buffers) left in the caches -- closer to a detector meeting each
camera frame fresh from memory, and a stricter test of the ratios.

Same-work pairs (``same_work`` in ``--json``): each pair finds the same balls
from the same RGB frame, the whole pipeline timed on both sides:

* one ball: the thesis detector for one colour against ``cvtColor`` (HSV) +
  ``inRange`` for that colour + 7x7 blur + ``HoughCircles`` (one ball, one
  colour: ``hough_one_pipeline_ms``);
* four balls: the 4-ball search (and the 4-ball tracking) against ``cvtColor``
  + 7x7 blur of the S channel + ``HoughCircles`` finding the four
  (``hough_pipeline_ms``).

``hough_ms`` (HoughCircles alone on a pre-blurred S channel, all four balls)
against the one-ball thesis detector is kept as ``hough_over_thesis`` but
is not a same-work pair.

* ``copy_ms``: ``np.copyto`` of a frame (the floor of any per-frame work);
* ``inrange_ms``: one ``cv2.inRange`` over the frame;
* ``hough_ms``: ``cv2.HoughCircles`` on the blurred S channel (blur and colour
  conversion done beforehand; radius range 0.8-1.25 x the ball's);
  ``hough_pipeline_ms`` includes ``cvtColor`` and the 7x7 blur;
  ``hough_one_pipeline_ms``: ``cvtColor`` + ``inRange`` of one colour + blur +
  ``HoughCircles`` (one ball);
* ``thesis_one_ball_ms``: :class:`ProjectionDetector` for one of the colours
  (coarse pass over every 16th pixel with a 4-bit table, full-resolution
  projections with the 6-bit table in a window);
  ``thesis_full_frame_ms``: the same method on every pixel (``coarse_step=1``);
* ``search_four_ms``: :class:`TrackingDetector` finding 4 balls of 4 colours
  from scratch (full-frame coarse search every 4th pixel, then windows);
* ``tuning``: rebuilding both colour tables (``colour_tables_build_ms``) and
  150 evaluations of :func:`tune_thresholds` on 20 frames of 2 balls;
* ``track_four_ms``: the same tracker following the 4 balls through the
  sequence (windows around constant-velocity predictions; the first frame of
  each pass, a search, is not timed); ``track_four_same_ms``: the same with 4
  balls of one colour (other frames of the same motion).

Requirements: thesis >= 20x faster than the one-ball Hough pipeline and <= 2x
inRange; search of 4 <= 2x inRange; tracking 4 <= 3x copy.

Independent renderer (``independent_renderer``; needs ``magman[mujoco]`` and
OSMesa, skipped with the reason otherwise): the same detector and correction
on frames drawn by MuJoCo (:mod:`magman.vision.mujoco_render`) with the
presets, 4 balls per frame on the flat region and on the slopes, well exposed
(light gain 1) and over-exposed (1.8: the orange ball's hue turns to ~40 deg);
beside it the peer, ``cv2.HoughCircles`` on the blurred S channel mapped
through the same correction.

Also the tracker's accuracy over 100 frames of 4 balls circling at 0.3 m/s
(4 colours; 4 balls of one colour) and how many full-frame searches it needed.

Accuracy (``--frames`` rendered frames per case, fixed seeds, all effects on,
independent random scenes with speeds up to 0.4 m/s): error of the platform
position (x, y) of :class:`ProjectionDetector` detections against the true
ball centres after :func:`pixel_to_world` (the correction) and after the
thesis's uncorrected homography to z = r_b, for r_b = 15 and 10 mm, on the
flat region (requirement: mean error < 0.1 mm, p95 < 0.3 mm) and on the slopes
(corrected p95 < 0.5 mm; homography several mm).  Rules: from the paint
colour (``HueRule.from_rgb`` defaults) and tuned (:func:`tune_thresholds` on
40 *other* frames against their ground truth).  Also: the cost of the 6-bit
lookup table (fraction of all colours and of frame pixels it labels
differently from the exact rule, and the detection error with the exact
8-bit table), and the annotation error (Hough alone and refined) in pixels
against the exact silhouette centres.

    python benchmarks/vision.py [--json] [--frames N]
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable

import cv2
import numpy as np

from magman.params import SurfaceParams
from magman.vision.annotate import AnnotateOptions, annotate_image
from magman.vision.calibration import homography_from_camera
from magman.vision.colour import ColourClassifier, HueRule
from magman.vision.detectors import ProjectionDetector, TrackingDetector
from magman.vision.evaluate import error_stats, evaluate_frames, match_nearest
from magman.vision.pinhole import PinholeCamera
from magman.vision.render import BallLook, Renderer, default_looks, sample_scenes
from magman.vision.tune import tune_thresholds


def median_ms(fn: Callable[[], object], reps: int) -> float:
    """Median wall time of ``fn()`` over ``reps`` calls [ms]."""
    ts = np.empty(reps)
    for i in range(reps):
        t0 = time.perf_counter_ns()
        fn()
        ts[i] = time.perf_counter_ns() - t0
    return float(np.median(ts) * 1e-6)


def cycle_ms(fns: list[Callable[[], object]], rounds: int) -> float:
    """Median time [ms] of calls cycling through ``fns`` (one per frame) ``rounds`` times."""
    ts = []
    for _ in range(rounds):
        for f in fns:
            t0 = time.perf_counter_ns()
            f()
            ts.append(time.perf_counter_ns() - t0)
    return float(np.median(ts) * 1e-6)


def rules_for(looks: list[BallLook]) -> list[HueRule]:
    """Default rules from the balls' paint."""
    return [HueRule.from_rgb(f"ball{k}", lk.rgb) for k, lk in enumerate(looks)]


def circling_sequence(ren: Renderer, looks: list[BallLook], n: int, speed: float = 0.2,
                      fps: float = 45.0, frames: bool = False) -> list:
    """Images (or RenderedFrames) of balls circling on the flat region at ``speed`` [m/s]."""
    nb_ = len(looks)
    rb = looks[0].radius_m
    rho = 0.035
    om = speed / rho
    out = []
    for k in range(n):
        a = om * k / fps + 2 * np.pi * np.arange(nb_) / nb_
        c = np.column_stack([rho * np.cos(a), rho * np.sin(a), np.full(nb_, rb)])
        v = np.column_stack([-speed * np.sin(a), speed * np.cos(a), np.zeros(nb_)])
        fr = ren.render(c, looks, velocities=v, seed=1000 + k)
        out.append(fr if frames else fr.image)
    return out


def timing(ren: Renderer, reps: int) -> dict[str, float]:
    """The speed figures (module docstring)."""
    cv2.setNumThreads(1)
    four = default_looks(4)
    # one set of frames for every method: 4 balls of 4 colours circling (20 frames,
    # 18 MB: all methods see them equally cached); the thesis detector looks for
    # one of the colours, Hough finds all four circles
    seq = circling_sequence(ren, four, 20)
    f1 = seq
    same = [BallLook(rgb=four[0].rgb, spot_seed=k) for k in range(4)]
    seq_same = circling_sequence(ren, same, 20)
    one = four[:1]
    r_px = float(ren.camera.silhouette(np.array([[0.0, 0.0, 0.015]]), 0.015).mean_radius_px[0])
    dst = np.empty_like(f1[0])
    lo = np.array([120, 0, 0], np.uint8)
    hi = np.array([255, 90, 90], np.uint8)
    s_blur = [cv2.GaussianBlur(cv2.cvtColor(f, cv2.COLOR_RGB2HSV)[:, :, 1], (7, 7), 0)
              for f in f1]

    def hough(s: np.ndarray) -> object:
        return cv2.HoughCircles(s, cv2.HOUGH_GRADIENT, dp=1, minDist=1.8 * r_px, param1=60,
                                param2=20, minRadius=int(0.8 * r_px),
                                maxRadius=int(1.25 * r_px) + 1)

    # the peers' pipelines write into preallocated buffers (their strongest form: no
    # allocation of fresh frame-sized arrays per call)
    hsv_buf = np.empty_like(f1[0])
    ch_buf = np.empty(f1[0].shape[:2], np.uint8)
    m_buf = np.empty_like(ch_buf)
    blur_buf = np.empty_like(ch_buf)

    def hough_pipeline(f: np.ndarray) -> object:
        cv2.cvtColor(f, cv2.COLOR_RGB2HSV, dst=hsv_buf)
        cv2.extractChannel(hsv_buf, 1, dst=ch_buf)
        cv2.GaussianBlur(ch_buf, (7, 7), 0, dst=blur_buf)
        return hough(blur_buf)

    # one colour (the thesis detector's, ball 0): OpenCV's HSV has H in 0-180 (2 deg)
    rule = rules_for(one)[0]
    h0, tol = rule.hue_deg / 2.0, rule.hue_tol_deg / 2.0
    one_lo = np.array([max(h0 - tol, 0), int(255 * rule.s_min), int(255 * rule.v_min)],
                      np.uint8)
    one_hi = np.array([min(h0 + tol, 180), 255, 255], np.uint8)
    wrap = (h0 - tol < 0) or (h0 + tol > 180)
    wrap_lo = np.array([(h0 - tol) % 180 if h0 - tol < 0 else 0, one_lo[1], one_lo[2]],
                       np.uint8)
    wrap_hi = np.array([255 if h0 - tol < 0 else (h0 + tol) % 180, 255, 255], np.uint8)

    def hough_one_pipeline(f: np.ndarray) -> object:
        cv2.cvtColor(f, cv2.COLOR_RGB2HSV, dst=hsv_buf)
        cv2.inRange(hsv_buf, one_lo, one_hi, dst=ch_buf)
        if wrap:
            cv2.inRange(hsv_buf, wrap_lo, wrap_hi, dst=m_buf)
            cv2.bitwise_or(ch_buf, m_buf, dst=ch_buf)
        cv2.GaussianBlur(ch_buf, (7, 7), 0, dst=blur_buf)
        return hough(blur_buf)

    thesis = ProjectionDetector(ColourClassifier(rules_for(one)), r_px)
    thesis_full = ProjectionDetector(ColourClassifier(rules_for(one)), r_px, coarse_step=1)
    f4 = seq
    cl4 = ColourClassifier(rules_for(four))
    search = TrackingDetector.for_colours(cl4, [0, 1, 2, 3], r_px)
    track = TrackingDetector.for_colours(cl4, [0, 1, 2, 3], r_px)
    track_same = TrackingDetector.for_colours(ColourClassifier(rules_for(same[:1])),
                                              [0, 0, 0, 0], r_px)
    for det, fr in ((thesis, f1), (thesis_full, f1), (search, f4), (track, seq),
                    (track_same, seq_same)):
        det.detect(fr[0])  # compile / load the kernels
    # the peers do the work they are compared for: one circle for one colour, four for four
    n_one = [0 if (c := hough_one_pipeline(f)) is None else c.shape[1] for f in f1]
    n_four = [0 if (c := hough_pipeline(f)) is None else c.shape[1] for f in f1]
    if min(n_one) < 1 or min(n_four) < 4:
        print(f"warning: Hough found {min(n_one)}-{max(n_one)} circles for one colour and "
              f"{min(n_four)}-{max(n_four)} for four balls")

    def search_one(f: np.ndarray) -> None:
        search.reset()
        search.detect(f)

    methods: dict[str, Callable[[int], object]] = {
        "copy_ms": lambda i: np.copyto(dst, f1[i]),
        "inrange_ms": lambda i: cv2.inRange(f1[i], lo, hi),
        "hough_ms": lambda i: hough(s_blur[i]),
        "hough_pipeline_ms": lambda i: hough_pipeline(f1[i]),
        "hough_one_pipeline_ms": lambda i: hough_one_pipeline(f1[i]),
        "thesis_one_ball_ms": lambda i: thesis.detect(f1[i]),
        "thesis_full_frame_ms": lambda i: thesis_full.detect(f1[i]),
        "search_four_ms": lambda i: search_one(f4[i]),
        "track_four_ms": lambda i: track.detect(seq[i]),
        "track_four_same_ms": lambda i: track_same.detect(seq_same[i]),
    }
    trackers = {"track_four_ms": track, "track_four_same_ms": track_same}
    rounds = max(1, reps // 20)
    lost = [0]

    def block(name: str, times: list[int]) -> None:
        # one pass over the 20 frames; a tracker restarts and its first frame (a
        # full-frame search) is not counted
        if name in trackers:
            trackers[name].reset()
        for i in range(len(f1)):
            t0 = time.perf_counter_ns()
            res = methods[name](i)
            dt = time.perf_counter_ns() - t0
            if name in trackers:
                lost[0] += sum(not d.found for d in res)
                if i == 0:
                    continue
            times.append(dt)

    # Steady state: each method back to back, `rounds` passes over the frames (its code,
    # tables and the frames as warm as they get) -- how the reference figures are taken.
    steady: dict[str, list[int]] = {k: [] for k in methods}
    for name in methods:
        for _ in range(rounds):
            block(name, steady[name])
    # Methods taking turns: rounds in which every method makes one pass in turn, so each
    # starts with what the others (Hough's large buffers) left in the caches -- closer to
    # a detector that meets each camera frame fresh from memory.
    cold: dict[str, list[int]] = {k: [] for k in methods}
    for _ in range(rounds):
        for name in methods:
            block(name, cold[name])
    if lost[0]:
        print(f"warning: {lost[0]} balls lost while tracking")

    def summary(times: dict[str, list[int]]) -> dict[str, float]:
        out = {k: float(np.median(v) * 1e-6) for k, v in times.items()}
        out["hough_over_thesis"] = out["hough_ms"] / out["thesis_one_ball_ms"]
        out["same_work"] = {
            "one_ball_hough_pipeline_over_thesis":
                out["hough_one_pipeline_ms"] / out["thesis_one_ball_ms"],
            "four_balls_hough_pipeline_over_search":
                out["hough_pipeline_ms"] / out["search_four_ms"],
            "four_balls_hough_pipeline_over_tracking":
                out["hough_pipeline_ms"] / out["track_four_ms"]}
        out["thesis_over_inrange"] = out["thesis_one_ball_ms"] / out["inrange_ms"]
        out["search_four_over_inrange"] = out["search_four_ms"] / out["inrange_ms"]
        out["track_four_over_copy"] = out["track_four_ms"] / out["copy_ms"]
        out["track_four_same_over_copy"] = out["track_four_same_ms"] / out["copy_ms"]
        return out

    return {**summary(steady), "methods_taking_turns": summary(cold)}


def tuning_speed(ren: Renderer) -> dict[str, float]:
    """Rebuilding the colour tables and 150 tuning evaluations on 20 frames of 2 balls."""
    looks = default_looks(2)
    rules = rules_for(looks)
    ColourClassifier(rules)  # compile
    ts = []
    for _ in range(10):
        t0 = time.perf_counter()
        ColourClassifier(rules)
        ts.append(time.perf_counter() - t0)
    frames = [ren.render(c, looks, q, v, seed=k)
              for k, (c, q, v) in enumerate(sample_scenes(20, looks, "any", seed=5))]
    truth = np.stack([np.where(f.visible[:, None], f.silhouette_px, np.nan) for f in frames])
    r_px = float(np.mean([f.radii_px for f in frames]))
    t0 = time.perf_counter()
    res = tune_thresholds([f.image for f in frames], truth, rules,
                          lambda c: ProjectionDetector(c, r_px), match="index",
                          max_evaluations=150, min_step_fraction=1e-9)
    dt = time.perf_counter() - t0
    return {"colour_tables_build_ms": float(np.median(ts) * 1e3),
            "tune_evaluations": res.evaluations, "tune_s": dt,
            "tune_ms_per_evaluation": dt / res.evaluations * 1e3}


def accuracy(ren: Renderer, n: int) -> dict[str, object]:
    """The accuracy figures (module docstring)."""
    cam = ren.camera
    out: dict[str, object] = {}
    for rb in (0.015, 0.010):
        looks = [BallLook(radius_m=rb, rgb=default_looks(1)[0].rgb)]
        hom = homography_from_camera(cam, rb)
        train = [ren.render(c, looks, q, v, seed=50_000 + k)
                 for k, (c, q, v) in enumerate(sample_scenes(40, looks, "any", seed=99))]
        r_px = float(np.mean([f.radii_px[0] for f in train]))
        truth = np.stack([np.where(f.visible[:, None], f.silhouette_px, np.nan) for f in train])
        base = rules_for(looks)
        tuned = tune_thresholds([f.image for f in train], truth, base,
                                lambda c, r=r_px: ProjectionDetector(c, r), match="index",
                                max_evaluations=120)
        case: dict[str, object] = {"radius_px": r_px,
                                   "tuned_rule": tuned.rules[0].to_dict(),
                                   "default_rule": base[0].to_dict()}
        for region in ("flat", "slope"):
            frames = [ren.render(c, looks, q, v, seed=10_000 * (1 + int(rb * 1e3)) + k)
                      for k, (c, q, v) in enumerate(sample_scenes(n, looks, region,
                                                                   seed=7 + int(rb * 1e3)))]
            for name, rules in (("default", base), ("tuned", list(tuned.rules))):
                det = ProjectionDetector(ColourClassifier(rules), r_px)
                ev = evaluate_frames(det, frames, cam, rb, homography=hom)
                case[f"{region}_{name}"] = ev.to_dict()
            if region == "flat":
                cl6 = ColourClassifier(list(tuned.rules), 6)
                cl8 = ColourClassifier(list(tuned.rules), 8)
                ev8 = evaluate_frames(ProjectionDetector(cl8, r_px), frames, cam, rb)
                case["lut"] = {
                    "bits": 6, "table_bytes": int(cl6.lut.nbytes),
                    "fraction_all_colours_differing": cl6.table_error().fraction_all_colours,
                    "fraction_frame_pixels_differing": cl6.pixel_error(
                        [f.image for f in frames[:40]]),
                    "flat_mean_norm_mm_bits8": ev8.corrected.mean_norm,
                    "flat_p95_norm_mm_bits8": ev8.corrected.p95_norm}
        out[f"r{int(round(rb * 1e3))}mm"] = case
    # the tracker following 4 balls of 4 colours and 4 of one colour (100 frames)
    four = default_looks(4)
    same = [BallLook(rgb=four[0].rgb, spot_seed=k) for k in range(4)]
    for name, looks, colours in (("tracker_four_colours", four, [0, 1, 2, 3]),
                                 ("tracker_one_colour", same, [0, 0, 0, 0])):
        seq = circling_sequence(ren, looks, 100, speed=0.3, frames=True)
        det = TrackingDetector.for_colours(ColourClassifier(rules_for(looks[:max(colours) + 1])),
                                           colours, float(seq[0].radii_px.mean()))
        ev = evaluate_frames(det, seq, cam, 0.015, match="nearest", reset=False)
        out[name] = {**ev.to_dict(), "full_frame_searches": det.n_searched}
    # annotation accuracy, 4 balls anywhere
    looks4 = default_looks(4)
    frames = [ren.render(c, looks4, q, v, seed=k)
              for k, (c, q, v) in enumerate(sample_scenes(min(n, 50), looks4, "any", seed=3))]
    truth = np.stack([np.where(f.visible[:, None], f.silhouette_px, np.nan) for f in frames])
    opt = AnnotateOptions.for_radius(float(np.mean([f.radii_px for f in frames])))
    ref = np.full((len(frames), 8, 2), np.nan)
    hou = np.full((len(frames), 8, 2), np.nan)
    for i, f in enumerate(frames):
        for j, a in enumerate(annotate_image(f.image, opt)[:8]):
            ref[i, j] = a.centre_px
            hou[i, j] = a.hough_centre_px
    out["annotation_px"] = {
        "refined": error_stats(match_nearest(ref, truth, 5.0), truth).to_dict(),
        "hough": error_stats(match_nearest(hou, truth, 5.0), truth).to_dict()}
    return out


def independent(n: int) -> dict[str, object]:
    """Accuracy on MuJoCo frames (module docstring); ``{"skipped": reason}`` without MuJoCo."""
    from magman.vision.mujoco_render import mujoco_accuracy, mujoco_available

    ok, why = mujoco_available()
    if not ok:
        return {"skipped": why}
    out: dict[str, object] = {}
    for gain in (1.0, 1.8):
        for i, colours in enumerate((("red", "orange", "yellow", "blue"),
                                     ("green", "magenta", "cyan", "purple"))):
            acc = mujoco_accuracy(n, colours, light_gain=gain, seed=100 + i, peer=True)
            out[f"gain{gain:g}_{'_'.join(colours)}"] = acc.to_dict()
    flat = [v["flat_mm"] for v in out.values()]
    slope = [v["slope_mm"] for v in out.values()]

    def pooled(st: list[dict], key: str) -> float:
        return float(max(x[key] for x in st))

    out["worst"] = {"flat_mean_norm_mm": pooled(flat, "mean_norm"),
                    "flat_p95_norm_mm": pooled(flat, "p95_norm"),
                    "slope_mean_norm_mm": pooled(slope, "mean_norm"),
                    "slope_p95_norm_mm": pooled(slope, "p95_norm"),
                    "hough_flat_mean_norm_mm": pooled([v["hough_flat_mm"] for v in out.values()],
                                                      "mean_norm"),
                    "hough_slope_p95_norm_mm": pooled([v["hough_slope_mm"] for v in out.values()],
                                                      "p95_norm"),
                    "missed": int(sum(sum(v["missed"].values()) for v in out.values()
                                      if isinstance(v, dict) and "missed" in v)),
                    "balls": int(sum(v["flat_mm"]["n_truth"] + v["slope_mm"]["n_truth"]
                                     for v in out.values()
                                     if isinstance(v, dict) and "flat_mm" in v))}
    return out


def checks(t: dict[str, float], a: dict[str, object]) -> dict[str, bool]:
    """The requirements, evaluated."""
    c = {}
    for label, tt in (("", t), ("methods taking turns: ", t["methods_taking_turns"])):
        c[f"{label}thesis >= 20x faster than the one-ball Hough pipeline"] = \
            tt["same_work"]["one_ball_hough_pipeline_over_thesis"] >= 20.0
        c[f"{label}thesis <= 2x inRange"] = tt["thesis_over_inrange"] <= 2.0
        c[f"{label}search 4 <= 2x inRange"] = tt["search_four_over_inrange"] <= 2.0
        c[f"{label}track 4 <= 3x copy"] = tt["track_four_over_copy"] <= 3.0
    for key in ("r15mm", "r10mm"):
        case = a[key]
        for rules in ("default", "tuned"):
            flat = case[f"flat_{rules}"]["corrected_mm"]
            slope = case[f"slope_{rules}"]
            c[f"{key} {rules}: flat mean < 0.1 mm"] = flat["mean_norm"] < 0.1
            c[f"{key} {rules}: flat p95 < 0.3 mm"] = flat["p95_norm"] < 0.3
            c[f"{key} {rules}: slope corrected p95 < 0.5 mm"] = \
                slope["corrected_mm"]["p95_norm"] < 0.5
            c[f"{key} {rules}: slope homography p95 > 1 mm"] = \
                slope["homography_mm"]["p95_norm"] > 1.0
    ind = a.get("independent_renderer", {})
    if "worst" in ind:
        w = ind["worst"]
        c["MuJoCo frames: no ball missed"] = w["missed"] == 0
        c["MuJoCo frames: flat mean < 0.1 mm"] = w["flat_mean_norm_mm"] < 0.1
        c["MuJoCo frames: flat p95 < 0.3 mm"] = w["flat_p95_norm_mm"] < 0.3
        c["MuJoCo frames: slope p95 < 0.5 mm"] = w["slope_p95_norm_mm"] < 0.5
        c["MuJoCo frames: flat mean below HoughCircles'"] = \
            w["flat_mean_norm_mm"] < w["hough_flat_mean_norm_mm"]
    return c


def _timing_text(t: dict) -> str:
    turns = t["methods_taking_turns"]
    rows = [f"  {'':40s} {'steady':>9s} {'in turns':>9s}"]
    rows += [f"  {k:40s} {v:9.4f} {turns[k]:9.4f}" for k, v in t.items()
             if not isinstance(v, dict)]
    rows.append("  tuning: " + ", ".join(f"{k} {v:.3g}" for k, v in t["tuning"].items()))
    rows.append("  same work (the whole pipeline on both sides):")
    rows += [f"  {k:40s} {v:9.2f} {turns['same_work'][k]:9.2f}"
             for k, v in t["same_work"].items()]
    return "\n".join(rows)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--frames", type=int, default=200, help="accuracy frames per case")
    ap.add_argument("--reps", type=int, default=400, help="timing repetitions per method")
    ap.add_argument("--timing-only", action="store_true", help="skip the accuracy figures")
    args = ap.parse_args()
    ren = Renderer(PinholeCamera.overhead(), SurfaceParams())
    t = timing(ren, args.reps)
    t["tuning"] = tuning_speed(ren)
    if args.timing_only:
        print(json.dumps(t) if args.json else _timing_text(t))
        return
    a = accuracy(ren, args.frames)
    a["independent_renderer"] = independent(max(1, args.frames // 8))
    c = checks(t, a)
    if args.json:
        # The timing figures also at the top level, with the headline accuracy figures,
        # so that a machine needs no knowledge of the nested structure.
        head: dict[str, float] = {}
        for key in [k for k in a if "flat_default" in a[k]]:  # r15mm, r10mm
            flat, slope = a[key]["flat_default"], a[key]["slope_default"]
            head[f"{key}_flat_mean_mm"] = flat["corrected_mm"]["mean_norm"]
            head[f"{key}_flat_p95_mm"] = flat["corrected_mm"]["p95_norm"]
            head[f"{key}_slope_corrected_p95_mm"] = slope["corrected_mm"]["p95_norm"]
            head[f"{key}_slope_homography_p95_mm"] = slope["homography_mm"]["p95_norm"]
        ind = a["independent_renderer"]
        if "worst" in ind:
            head["mujoco_flat_mean_mm"] = ind["worst"]["flat_mean_norm_mm"]
            head["mujoco_flat_p95_mm"] = ind["worst"]["flat_p95_norm_mm"]
            head["mujoco_slope_p95_mm"] = ind["worst"]["slope_p95_norm_mm"]
            head["mujoco_missed"] = ind["worst"]["missed"]
            head["mujoco_hough_flat_mean_mm"] = ind["worst"]["hough_flat_mean_norm_mm"]
            head["mujoco_hough_slope_p95_mm"] = ind["worst"]["hough_slope_p95_norm_mm"]
        print(json.dumps({**t, **head, "all_requirements_met": all(c.values()), "timing": t,
                          "accuracy": a, "requirements": c}))
        return
    print("speed (640x480, one thread, medians):")
    print(_timing_text(t))
    print("accuracy (platform x, y error [mm]; mean = mean |e|):")
    for key in ("r15mm", "r10mm"):
        case = a[key]
        print(f"  {key}: radius {case['radius_px']:.2f} px, tuned rule {case['tuned_rule']}")
        for region in ("flat", "slope"):
            for rules in ("default", "tuned"):
                ev = case[f"{region}_{rules}"]
                cm, hm, px = ev["corrected_mm"], ev["homography_mm"], ev["pixels"]
                print(f"    {region:5s} {rules:7s}: corrected mean {cm['mean_norm']:.3f} p95 "
                      f"{cm['p95_norm']:.3f} bias ({cm['mean_x']:+.3f}, {cm['mean_y']:+.3f}) | "
                      f"homography mean {hm['mean_norm']:.3f} p95 {hm['p95_norm']:.3f} | "
                      f"px mean {px['mean_norm']:.3f} p95 {px['p95_norm']:.3f} | found "
                      f"{px['n_found']}/{px['n_truth']}")
        lut = case["lut"]
        print(f"    LUT 6 bit ({lut['table_bytes']} B): {lut['fraction_all_colours_differing']:.4%}"
              f" of all colours, {lut['fraction_frame_pixels_differing']:.5%} of frame pixels "
              f"differ from the exact rule; flat with 8 bits: mean "
              f"{lut['flat_mean_norm_mm_bits8']:.3f} p95 {lut['flat_p95_norm_mm_bits8']:.3f} mm")
    for name in ("tracker_four_colours", "tracker_one_colour"):
        ev = a[name]
        cm = ev["corrected_mm"]
        print(f"  {name} (100 frames, 0.3 m/s): corrected mean {cm['mean_norm']:.3f}"
              f" p95 {cm['p95_norm']:.3f} mm, found {ev['pixels']['n_found']}/"
              f"{ev['pixels']['n_truth']}, full-frame searches {ev['full_frame_searches']}")
    ind = a["independent_renderer"]
    if "worst" in ind:
        w = ind["worst"]
        print(f"  independent renderer (MuJoCo, presets, light gain 1 and 1.8, {w['balls']} "
              f"balls): flat mean {w['flat_mean_norm_mm']:.3f} p95 {w['flat_p95_norm_mm']:.3f}"
              f" mm, slopes mean {w['slope_mean_norm_mm']:.3f} p95 "
              f"{w['slope_p95_norm_mm']:.3f} mm (worst of the cases), missed {w['missed']}; "
              f"HoughCircles through the same correction: flat mean "
              f"{w['hough_flat_mean_norm_mm']:.3f}, slopes p95 {w['hough_slope_p95_norm_mm']:.3f}"
              " mm")
    else:
        print(f"  independent renderer: skipped ({ind['skipped']})")
    an = a["annotation_px"]
    print(f"  annotation [px]: refined mean {an['refined']['mean_norm']:.3f} p95 "
          f"{an['refined']['p95_norm']:.3f}; Hough alone mean {an['hough']['mean_norm']:.3f} "
          f"p95 {an['hough']['p95_norm']:.3f}")
    print("requirements:")
    for k, v in c.items():
        print(f"  {'PASS' if v else 'FAIL'}  {k}")


if __name__ == "__main__":
    main()
