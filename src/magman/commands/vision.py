"""``magman vision ...``: detect, annotate, tune, render and calibrate (Ch. 4).

* ``detect SOURCE --calibration FILE``: ball positions in platform millimetres
  per frame (CSV on stdout, or ``--json``); SOURCE is a video file, a folder
  of images, or a camera index (an integer);
* ``annotate FOLDER``: automatic ground truth by the Hough transform on the
  saturation channel (Sec 4.5), written as JSON;
* ``tune FOLDER``: HSV thresholds that minimise the detection error against
  the annotations (Sec 4.5);
* ``render --out DIR``: sample frames of the simulated camera with their
  ground truth (``truth.json``);
* ``calibrate --out FILE``: camera and homography from marker image points in
  a file, or from rendered synthetic calibration frames.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

_IMAGE_EXT = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".ppm")


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``vision`` and its subcommands."""
    p = sub.add_parser("vision", help="ball detection, annotation, threshold tuning, "
                       "rendering and calibration")
    vs = p.add_subparsers(dest="vision_command", metavar="SUBCOMMAND")
    vs.required = True

    d = vs.add_parser("detect", help="ball positions [mm] in a video, image folder or camera")
    d.add_argument("source", metavar="VIDEO_OR_FOLDER",
                   help="video file, folder of images, or camera index (integer)")
    d.add_argument("--calibration", required=True, metavar="FILE",
                   help="calibration JSON (magman vision calibrate)")
    _colour_options(d)
    d.add_argument("--detector", choices=("tracking", "projection"), default="tracking",
                   help="tracking (default; several balls, also of one colour) or the thesis's "
                   "projection method (one ball per colour)")
    d.add_argument("--uncorrected", action="store_true",
                   help="map pixels with the homography to z = r_b (the thesis's pipeline) "
                   "even if the calibration has a camera")
    d.add_argument("--max-frames", type=int, default=None, metavar="N",
                   help="stop after N frames")
    d.add_argument("--json", action="store_true", help="print one JSON object instead of CSV")
    d.set_defaults(func=_detect)

    a = vs.add_parser("annotate", help="ground truth by Hough circles on the S channel")
    a.add_argument("folder", metavar="FOLDER", help="folder of images")
    a.add_argument("--out", metavar="FILE", help="annotations JSON (default FOLDER/"
                   "annotations.json)")
    a.add_argument("--radius-px", type=float, default=None, metavar="PX",
                   help="expected ball radius [px] (searched 0.8-1.25 x; default 15-45 px)")
    a.add_argument("--max-circles", type=int, default=8, metavar="N",
                   help="at most N balls per frame (default 8)")
    a.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    a.set_defaults(func=_annotate)

    t = vs.add_parser("tune", help="HSV thresholds minimising the error against annotations")
    t.add_argument("folder", metavar="FOLDER", help="folder of images")
    t.add_argument("--annotations", metavar="FILE",
                   help="annotations JSON (default FOLDER/annotations.json, made if missing)")
    _colour_options(t)
    t.add_argument("--max-evaluations", type=int, default=150, metavar="N",
                   help="objective evaluations (default 150)")
    t.add_argument("--out", metavar="FILE", help="write the tuned rules (for detect --rules)")
    t.add_argument("--json", action="store_true", help="print one JSON object")
    t.set_defaults(func=_tune)

    r = vs.add_parser("render", help="sample frames of the simulated camera with ground truth")
    r.add_argument("--out", required=True, metavar="DIR", help="output folder")
    r.add_argument("--n", type=int, default=10, metavar="N", help="frames (default 10)")
    r.add_argument("--seed", type=int, default=0, metavar="S", help="seed (default 0)")
    r.add_argument("--balls", type=int, default=1, metavar="B", help="balls per frame (1-8)")
    r.add_argument("--region", choices=("any", "flat", "slope"), default="any",
                   help="where the balls are (default any)")
    r.add_argument("--ball-radius", type=float, default=0.015, metavar="M",
                   help="ball radius r_b [m] (default 0.015)")
    r.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    r.set_defaults(func=_render)

    c = vs.add_parser("calibrate", help="camera + homography from markers or a synthetic frame")
    src = c.add_mutually_exclusive_group(required=True)
    src.add_argument("--points", metavar="FILE",
                     help="marker image points: CSV rows u,v (default marker layout) or "
                     "u,v,x,y,z [px, m], or JSON {image_points, world_points}")
    src.add_argument("--synthetic", action="store_true",
                     help="render balls on known positions with the simulated camera, detect "
                     "them and calibrate from the detections")
    c.add_argument("--out", required=True, metavar="FILE", help="calibration JSON to write")
    c.add_argument("--ball-radius", type=float, default=0.015, metavar="M",
                   help="ball radius r_b [m]: plane of the homography (default 0.015)")
    c.add_argument("--image-size", default="640x480", metavar="WxH",
                   help="image size for --points (default 640x480)")
    c.add_argument("--camera-height", type=float, default=0.40, metavar="M",
                   help="--synthetic: height of the simulated overhead camera [m]")
    c.add_argument("--seed", type=int, default=0, metavar="S", help="--synthetic: noise seed")
    c.add_argument("--estimate-intrinsics", action="store_true",
                   help="--synthetic: estimate the focal length too (default: the simulated "
                   "camera's intrinsics are known, as from a checkerboard calibration)")
    c.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    c.set_defaults(func=_calibrate)


def _colour_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--colours", nargs="+", default=None, metavar="COLOUR",
                   help="ball colours, one word per ball (repeat a colour for several balls "
                   "of it): a preset (red, orange, yellow, green, cyan, blue, magenta) or "
                   "name:hue[:tol[:s_min[:v_min]]]; commas also separate (default red)")
    p.add_argument("--rules", metavar="FILE",
                   help="colour rules JSON written by 'magman vision tune --out' (overrides "
                   "the thresholds of --colours of the same name)")
    p.add_argument("--radius-px", type=float, default=None, metavar="PX",
                   help="apparent ball radius [px] (default: from the calibration's camera "
                   "or the annotations)")
    p.add_argument("--ball-radius", type=float, default=0.015, metavar="M",
                   help="ball radius r_b [m] (default 0.015)")
    p.add_argument("--bits", type=int, default=6, metavar="B",
                   help="bits per channel of the colour lookup table (default 6)")


# --- frame sources ------------------------------------------------------------------------------

def _image_files(folder: Path) -> list[Path]:
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in _IMAGE_EXT)
    if not files:
        raise ValueError(f"{folder}: no images ({', '.join(_IMAGE_EXT)})")
    return files


def read_image(path: Path) -> np.ndarray:
    """An image file as (H, W, 3) uint8 RGB."""
    import cv2

    im = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if im is None:
        raise ValueError(f"{path}: not a readable image")
    return np.ascontiguousarray(cv2.cvtColor(im, cv2.COLOR_BGR2RGB))


def iter_frames(source: str, max_frames: int | None = None) -> Iterator[tuple[str, np.ndarray]]:
    """(name, RGB frame) from a video file, an image folder or a camera index."""
    import cv2

    if max_frames is not None and max_frames < 1:
        raise ValueError(f"--max-frames must be >= 1, got {max_frames}")
    n = 0
    path = Path(source)
    if path.is_dir():
        for f in _image_files(path):
            if max_frames is not None and n >= max_frames:
                return
            yield f.name, read_image(f)
            n += 1
        return
    if source.strip().lstrip("-").isdigit() and not path.exists():
        cap = cv2.VideoCapture(int(source))
        what = f"camera {source}"
    elif path.is_file():
        if path.suffix.lower() in _IMAGE_EXT:
            yield path.name, read_image(path)
            return
        cap = cv2.VideoCapture(str(path))
        what = str(path)
    else:
        raise ValueError(f"{source}: no such file, folder or camera")
    if not cap.isOpened():
        raise ValueError(f"{what}: cannot open as a video")
    try:
        while max_frames is None or n < max_frames:
            ok, bgr = cap.read()
            if not ok:
                break
            yield f"{n:06d}", np.ascontiguousarray(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
            n += 1
    finally:
        cap.release()
    if n == 0:
        raise ValueError(f"{what}: no frames could be read")


# --- colour rules and detectors ------------------------------------------------------------------

def colour_rules(args: argparse.Namespace) -> tuple[list[Any], list[int]]:
    """The distinct colour rules and, per ball, its rule index."""
    from magman.vision.colour import HueRule, parse_rule

    words = []
    for w in args.colours or ["red"]:
        words.extend(x for x in w.split(",") if x)
    tuned: dict[str, HueRule] = {}
    if args.rules:
        d = json.loads(Path(args.rules).read_text())
        for r in d.get("rules", []):
            rule = HueRule.from_dict(r)
            tuned[rule.name] = rule
    rules: list[HueRule] = []
    names: list[str] = []
    balls: list[int] = []
    for w in words:
        rule = parse_rule(w)
        rule = tuned.get(rule.name, rule)
        if rule.name not in names:
            names.append(rule.name)
            rules.append(rule)
        balls.append(names.index(rule.name))
    return rules, balls


def make_detector(kind: str, classifier: Any, balls: Sequence[int], radius_px: float) -> Any:
    """A ProjectionDetector (one ball per colour) or a TrackingDetector for the balls."""
    from magman.vision.detectors import ProjectionDetector, TrackingDetector

    if kind == "projection":
        if len(set(balls)) != len(balls):
            raise ValueError("--detector projection finds one ball per colour; colours repeat")
        return ProjectionDetector(classifier, radius_px, colours=list(balls))
    return TrackingDetector.for_colours(classifier, list(balls), radius_px)


def _radius_from_camera(camera: Any, ball_radius: float) -> float:
    # apparent radius of a ball on the flat region under the camera
    c = camera.centre_world
    sil = camera.silhouette(np.array([[c[0], c[1], ball_radius]]), ball_radius)
    r = float(sil.mean_radius_px[0])
    if not math.isfinite(r):
        raise ValueError("cannot derive the ball's radius in pixels from the calibration; "
                         "give --radius-px")
    return r


def _num(x: float) -> float | None:
    return None if not math.isfinite(x) else float(x)


# --- subcommands ---------------------------------------------------------------------------------

def _detect(args: argparse.Namespace) -> int:
    from magman.vision.calibration import load_calibration
    from magman.vision.colour import ColourClassifier
    from magman.vision.evaluate import pixels_to_platform

    calib = load_calibration(args.calibration)
    cam = None if args.uncorrected else calib.camera
    if cam is None and calib.homography is None:
        raise ValueError(f"{args.calibration}: holds neither a camera nor a homography")
    rb = float(args.ball_radius)
    if rb <= 0:
        raise ValueError(f"--ball-radius must be > 0, got {rb}")
    rules, balls = colour_rules(args)
    radius = args.radius_px
    if radius is None:
        if calib.camera is None:
            raise ValueError("the calibration has no camera: give --radius-px")
        radius = _radius_from_camera(calib.camera, rb)
    classifier = ColourClassifier(rules, args.bits)
    det = make_detector(args.detector, classifier, balls, radius)
    expect = (calib.camera.height, calib.camera.width) if calib.camera is not None else None
    rows = []
    for i, (name, frame) in enumerate(iter_frames(args.source, args.max_frames)):
        if expect is not None and frame.shape[:2] != expect:
            raise ValueError(f"frame {name} is {frame.shape[1]}x{frame.shape[0]} px but the "
                             f"calibration is for {expect[1]}x{expect[0]} px")
        dets = det.detect(frame)
        px = np.array([d.centre_px for d in dets])
        world = pixels_to_platform(px, rb, camera=cam,
                                   homography=None if cam is not None else calib.homography)
        for b, (d, w) in enumerate(zip(dets, world, strict=True)):
            rows.append({"frame": i, "source": name, "ball": b, "colour": rules[balls[b]].name,
                         "found": bool(d.found and np.all(np.isfinite(w))),
                         "u_px": _num(d.centre_px[0]), "v_px": _num(d.centre_px[1]),
                         "x_mm": _num(w[0] * 1e3), "y_mm": _num(w[1] * 1e3),
                         "z_mm": _num(w[2] * 1e3), "confidence": float(d.confidence)})
    if args.json:
        print(json.dumps({"calibration": str(args.calibration), "corrected": cam is not None,
                          "radius_px": radius, "colours": [r.to_dict() for r in rules],
                          "detections": rows}))
        return 0
    fields = ["frame", "source", "ball", "colour", "found", "u_px", "v_px", "x_mm", "y_mm",
              "z_mm", "confidence"]
    w = csv.DictWriter(sys.stdout, fieldnames=fields, lineterminator="\n")
    w.writeheader()
    for row in rows:
        w.writerow({k: ("" if row[k] is None else (f"{row[k]:.4f}" if isinstance(row[k], float)
                                                    else row[k])) for k in fields})
    return 0


def _load_folder(folder: str) -> tuple[list[str], list[np.ndarray]]:
    path = Path(folder)
    if not path.is_dir():
        raise ValueError(f"{folder}: not a folder")
    files = _image_files(path)
    return [f.name for f in files], [read_image(f) for f in files]


def _annotate(args: argparse.Namespace) -> int:
    from magman.vision.annotate import AnnotateOptions, annotate_frames, save_annotations

    names, images = _load_folder(args.folder)
    if args.radius_px is not None:
        opt = AnnotateOptions.for_radius(args.radius_px, max_circles=args.max_circles)
    else:
        opt = AnnotateOptions(max_circles=args.max_circles)
    ann = annotate_frames(images, opt)
    out = Path(args.out) if args.out else Path(args.folder) / "annotations.json"
    save_annotations(out, names, ann, opt)
    radii = [c.radius_px for a in ann for c in a]
    summary = {"frames": len(images), "circles": len(radii),
               "mean_radius_px": _num(float(np.mean(radii))) if radii else None,
               "annotations": str(out)}
    if args.json:
        print(json.dumps(summary))
    else:
        mr = summary["mean_radius_px"]
        print(f"{summary['circles']} circles in {summary['frames']} frames"
              + (f", mean radius {mr:.2f} px" if mr is not None else "")
              + f"; written to {out}")
    return 0


def _tune(args: argparse.Namespace) -> int:
    from magman.vision.annotate import (
        annotate_frames,
        annotations_to_array,
        load_annotations,
        mean_radius,
        save_annotations,
    )
    from magman.vision.tune import tune_thresholds

    names, images = _load_folder(args.folder)
    ann_path = Path(args.annotations) if args.annotations else \
        Path(args.folder) / "annotations.json"
    if ann_path.exists():
        ann_names, ann = load_annotations(ann_path)
        by_name = dict(zip(ann_names, ann, strict=True))
        missing = [n for n in names if n not in by_name]
        if missing:
            raise ValueError(f"{ann_path}: no annotation for {missing[0]} "
                             f"({len(missing)} frames missing)")
        ann = [by_name[n] for n in names]
    elif args.annotations:
        raise ValueError(f"{ann_path}: no such file")
    else:
        ann = annotate_frames(images)
        save_annotations(ann_path, names, ann)
    truth = annotations_to_array(ann)
    if truth.shape[1] == 0:
        raise ValueError("the annotations hold no circles to tune on")
    rules, balls = colour_rules(args)
    radius = args.radius_px if args.radius_px is not None else mean_radius(ann)
    kind = "projection" if len(set(balls)) == len(balls) else "tracking"
    if args.max_evaluations < 1:
        raise ValueError(f"--max-evaluations must be >= 1, got {args.max_evaluations}")
    res = tune_thresholds(images, truth, rules,
                          lambda c: make_detector(kind, c, balls, radius), bits=args.bits,
                          max_evaluations=args.max_evaluations)
    out = res.to_dict()
    out["radius_px"] = radius
    out["annotations"] = str(ann_path)
    if args.out:
        Path(args.out).write_text(json.dumps(out, indent=1))
    if args.json:
        print(json.dumps(out))
        return 0
    print(f"objective {res.initial_objective:.3f} px -> {res.objective:.3f} px "
          f"({res.evaluations} evaluations, radius {radius:.2f} px)")
    for r in res.rules:
        print(f"  {r.name}: hue {r.hue_deg:.1f} +- {r.hue_tol_deg:.1f} deg, s >= {r.s_min:.3f}, "
              f"v >= {r.v_min:.3f}")
    if args.out:
        print(f"rules written to {args.out}")
    return 0


def _render(args: argparse.Namespace) -> int:
    from magman.vision.render import default_looks, render_samples

    if args.n < 1:
        raise ValueError(f"--n must be >= 1, got {args.n}")
    if not 1 <= args.balls <= 8:
        raise ValueError(f"--balls must be in 1..8, got {args.balls}")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {str(out)!r} exists and is not a directory")
    looks = default_looks(args.balls, args.ball_radius)
    path = render_samples(out, args.n, seed=args.seed, n_balls=args.balls, region=args.region,
                          looks=looks)
    summary = {"frames": args.n, "balls": args.balls, "truth": str(path), "folder": str(out)}
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"{args.n} frames with {args.balls} ball(s) and {path.name} written to {out}")
    return 0


def _read_points(path: str) -> tuple[np.ndarray, np.ndarray | None]:
    p = Path(path)
    text = p.read_text()
    if p.suffix.lower() == ".json":
        d = json.loads(text)
        img = np.asarray(d["image_points"], dtype=float)
        world = np.asarray(d["world_points"], dtype=float) if d.get("world_points") else None
        return img, world
    rows = []
    for line in text.splitlines():
        line = line.split("#")[0].strip()
        if not line:
            continue
        try:
            rows.append([float(x) for x in line.replace(";", ",").split(",")])
        except ValueError:
            if rows:
                raise ValueError(f"{p}: not numbers: {line!r}") from None
            continue  # a header line
    if not rows or len({len(r) for r in rows}) != 1 or len(rows[0]) not in (2, 5):
        raise ValueError(f"{p}: expected rows of u,v or u,v,x,y,z")
    a = np.asarray(rows)
    return a[:, :2], (a[:, 2:] if a.shape[1] == 5 else None)


def synthetic_calibration_points(camera: Any, ball_radius: float, seed: int = 0
                                 ) -> tuple[np.ndarray, np.ndarray]:
    """Render balls on known centres, detect them: (image points, world centres).

    Balls rest over the 16 coil centres (flat region, z = r_b) and on two rings
    of 8 points on the slope (rho = 0.92 and 0.7 of the centre's reach, up to
    ~8 mm higher), four per frame and of four colours, so that the layout is
    not coplanar and separates focal length from distance.  The detected points
    are silhouette centres; :func:`_calibrate` removes their off-axis bias.
    """
    from magman.params import SurfaceParams
    from magman.surface import Bowl
    from magman.vision.calibration import marker_points
    from magman.vision.colour import ColourClassifier, HueRule
    from magman.vision.detectors import ProjectionDetector
    from magman.vision.render import BALL_COLOURS, BallLook, Renderer, RenderOptions

    rb = float(ball_radius)
    cs = Bowl(SurfaceParams()).centre(rb)
    coils = marker_points(z_m=rb)
    rings = []
    for frac, phase in ((0.92, np.pi / 8), (0.7, 0.0)):
        rho = frac * cs.rho_max
        ang = phase + np.arange(8) * np.pi / 4
        ring = np.column_stack([rho * np.cos(ang), rho * np.sin(ang), np.zeros(8)])
        ring[:, 2] = rb + cs.height(ring[:, 0], ring[:, 1])
        rings.append(ring)
    # groups of 4 far enough apart: coils of one (row, col) parity, alternate ring points
    groups = [coils[[k for k in range(16) if (k // 4) % 2 == a and (k % 4) % 2 == b]]
              for a in (0, 1) for b in (0, 1)]
    groups += [ring[i::2] for ring in rings for i in (0, 1)]
    names = ["red", "blue", "green", "yellow"]
    looks = [BallLook(radius_m=rb, rgb=BALL_COLOURS[n], spots=0) for n in names]
    rules = [HueRule.from_rgb(n, BALL_COLOURS[n], 15.0) for n in names]
    ren = Renderer(camera, options=RenderOptions(motion_blur=False))
    radius = _radius_from_camera(camera, rb)
    det = ProjectionDetector(ColourClassifier(rules), radius)
    img, world = [], []
    for g, centres in enumerate(groups):
        fr = ren.render(centres, looks, seed=seed + g)
        for d, c in zip(det.detect(fr.image), centres, strict=True):
            if d.found:
                img.append(d.centre_px)
                world.append(c)
    return np.asarray(img), np.asarray(world)


def _calibrate(args: argparse.Namespace) -> int:
    from magman.vision.calibration import (
        Calibration,
        calibrate_camera,
        calibrate_from_markers,
        homography_from_camera,
        reprojection_rms,
        save_calibration,
    )
    from magman.vision.pinhole import PinholeCamera

    rb = float(args.ball_radius)
    if rb <= 0:
        raise ValueError(f"--ball-radius must be > 0, got {rb}")
    info: dict[str, Any] = {}
    if args.points:
        try:
            w_, h_ = (int(x) for x in args.image_size.lower().split("x"))
        except ValueError:
            raise ValueError(f"--image-size must be WxH, got {args.image_size!r}") from None
        img, world = _read_points(args.points)
        calib = calibrate_from_markers(img, world, image_size=(w_, h_), ball_radius=rb)
        info = {"source": str(args.points), "points": int(img.shape[0])}
    else:
        true_cam = PinholeCamera.overhead(height_m=args.camera_height)
        img, world = synthetic_calibration_points(true_cam, rb, args.seed)
        if img.shape[0] < 6:
            raise ValueError(f"only {img.shape[0]} balls were detected in the synthetic frames")
        size = (true_cam.width, true_cam.height)
        # intrinsics as from a separate (checkerboard) calibration unless asked to
        # estimate them; the pose comes from the balls
        k = None if args.estimate_intrinsics else true_cam.camera_matrix
        cam = calibrate_camera(img, world, size, k)
        for _ in range(2):
            # detections are silhouette centres: remove their off-axis bias, recalibrate
            bias = cam.silhouette(world, rb).centres_px - cam.project(world)
            cam = calibrate_camera(img - bias, world, size, k)
        bias = cam.silhouette(world, rb).centres_px - cam.project(world)
        calib = Calibration(camera=cam, homography=homography_from_camera(cam, rb),
                            ball_radius_m=rb, rms_px=reprojection_rms(cam, img - bias, world))
        info = {"source": "synthetic", "points": int(img.shape[0]),
                "intrinsics": "estimated" if args.estimate_intrinsics else "known",
                "true_camera_centre_m": true_cam.centre_world.tolist(),
                "camera_centre_error_mm": float(np.linalg.norm(cam.centre_world
                                                               - true_cam.centre_world) * 1e3),
                "focal_error_px": float(cam.fx - true_cam.fx)}
    calib = Calibration(camera=calib.camera, homography=calib.homography,
                        ball_radius_m=calib.ball_radius_m, rms_px=calib.rms_px,
                        info={**calib.info, **info})
    save_calibration(args.out, calib)
    summary = {"out": str(args.out), "rms_px": _num(calib.rms_px), **calib.info}
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"calibration from {summary['points']} points, reprojection RMS "
              f"{calib.rms_px:.3f} px, written to {args.out}")
        if "camera_centre_error_mm" in summary:
            print(f"synthetic check: camera centre off by {summary['camera_centre_error_mm']:.2f}"
                  f" mm, focal length by {summary['focal_error_px']:+.2f} px")
    return 0
