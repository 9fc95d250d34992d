"""``magman vision ...``: detect, annotate, tune, render and calibrate (Ch. 4).

``detect`` gives ball positions on the platform [m] per frame of a video, an
image folder or a camera; ``annotate`` the ground truth by the Hough transform
on the saturation channel and ``tune`` the HSV thresholds against it (Sec 4.5);
``render`` sample frames of the simulated camera with ``truth.json``;
``calibrate`` a camera and homography from marker points or synthetic frames.
Only parsing and printing live here; the work is in :mod:`magman.vision`.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from magman.cli import print_json
from magman.outputs import check_output_dir, check_output_file, make_output_dir, write_atomic
from magman.params import ParameterError

_EXAMPLES = {
    "vision": "magman vision render --n 5 && magman vision calibrate --synthetic "
              "&& magman vision detect out --calibration out/calibration.json",
    "detect": "magman vision detect out --calibration out/calibration.json --colours red,blue",
    "annotate": "magman vision annotate out --calibration out/calibration.json",
    "tune": "magman vision tune out --calibration out/calibration.json --colours red "
            "--out out/rules.json",
    "render": "magman vision render --n 20 --balls 2 --region slope --out out/frames",
    "calibrate": "magman vision calibrate --points markers.csv --camera-matrix "
                 "834.8,834.8,319.5,239.5 --out out/calibration.json",
}


def _parser(sub: argparse._SubParsersAction, name: str, help_: str) -> argparse.ArgumentParser:
    from magman.cli import help_kwargs

    return sub.add_parser(name, help=help_, description=help_, **help_kwargs(_EXAMPLES[name]))


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``vision`` and its subcommands."""
    from magman.cli import locked_output

    p = _parser(sub, "vision", "ball detection, annotation, threshold tuning, rendering and "
                "calibration")
    vs = p.add_subparsers(dest="vision_command", metavar="SUBCOMMAND",
                          parser_class=type(p))
    vs.required = True

    d = _parser(vs, "detect", "ball positions on the platform [m] in a video, image folder "
                "or camera")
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

    a = _parser(vs, "annotate", "ground truth by Hough circles on the S channel")
    a.add_argument("folder", metavar="FOLDER", help="folder of images")
    a.add_argument("--out", metavar="FILE", help="annotations JSON (default FOLDER/"
                   "annotations.json, where tune looks)")
    a.add_argument("--calibration", metavar="FILE",
                   help="calibration JSON with a camera: search only the bowl's image region "
                   "(recommended: the dark floor around the bowl gives false circles)")
    a.add_argument("--radius-px", type=float, default=None, metavar="PX",
                   help="expected ball radius [px] (searched 0.8-1.25 x; default from the "
                   "calibration, else 15-45 px)")
    a.add_argument("--ball-radius", type=float, default=None, metavar="M",
                   help="ball radius r_b [m] (default: the calibration's, else 0.015)")
    a.add_argument("--max-circles", type=int, default=8, metavar="N",
                   help="at most N balls per frame (default 8)")
    a.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    a.set_defaults(func=locked_output(_annotate))

    t = _parser(vs, "tune", "HSV thresholds minimising the error against annotations; "
                "every 4th frame is held out and judges the result, and only the colours "
                "the frames show are tuned")
    t.add_argument("folder", metavar="FOLDER", help="folder of images")
    t.add_argument("--annotations", metavar="FILE",
                   help="annotations JSON (default FOLDER/annotations.json, made if missing)")
    t.add_argument("--calibration", metavar="FILE",
                   help="calibration JSON: annotate (if needed) within the bowl's image region")
    _colour_options(t)
    t.add_argument("--max-evaluations", type=int, default=150, metavar="N",
                   help="objective evaluations (default 150)")
    t.add_argument("--out", metavar="FILE", help="write the tuned rules (for detect --rules)")
    t.add_argument("--json", action="store_true", help="print one JSON object")
    t.set_defaults(func=locked_output(_tune))

    r = _parser(vs, "render", "sample frames of the simulated camera with ground truth")
    r.add_argument("--out", default="out", metavar="DIR", help="output folder (default out)")
    r.add_argument("--n", type=int, default=10, metavar="N", help="frames (default 10)")
    r.add_argument("--seed", type=int, default=0, metavar="S", help="seed (default 0)")
    r.add_argument("--balls", type=int, default=1, metavar="B", help="balls per frame (1-8)")
    r.add_argument("--region", choices=("any", "flat", "slope"), default="any",
                   help="where the balls are (default any)")
    r.add_argument("--ball-radius", type=float, default=0.015, metavar="M",
                   help="ball radius r_b [m] (default 0.015)")
    r.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    r.set_defaults(func=locked_output(_render, folder=True))

    c = _parser(vs, "calibrate", "camera + homography from markers or a synthetic frame")
    src = c.add_mutually_exclusive_group(required=True)
    src.add_argument("--points", metavar="FILE",
                     help="marker image points: CSV rows u,v (the 16 coil markers, or those "
                     "then the 8 slope markers, in this order: row by row from the image's "
                     "bottom edge up, each row left to right, as a camera with world +x to "
                     "the right and +y up sees them; then the slope markers counter-clockwise "
                     "from 22.5 deg; a fit that turns or mirrors the array is refused) or "
                     "labelled rows u,v,x,y,z [px, m] (any order and camera mounting), or JSON "
                     "{image_points, world_points}")
    src.add_argument("--synthetic", action="store_true",
                     help="render balls on known positions with the simulated camera, detect "
                     "them and calibrate from the detections")
    c.add_argument("--camera-matrix", metavar="K",
                   help="--points: known intrinsics, fx,fy,cx,cy [px] or a JSON file (3x3, or "
                   "a calibration); needed for coplanar markers such as the 16 coil markers")
    c.add_argument("--out", default="out/calibration.json", metavar="FILE",
                   help="calibration JSON to write (default out/calibration.json)")
    c.add_argument("--ball-radius", type=float, default=0.015, metavar="M",
                   help="ball radius r_b [m]: plane of the homography (default 0.015)")
    c.add_argument("--image-size", default=None, metavar="WxH",
                   help="--points: image size [px] (default 640x480)")
    c.add_argument("--camera-height", type=float, default=0.40, metavar="M",
                   help="--synthetic: height of the simulated overhead camera [m]")
    c.add_argument("--seed", type=int, default=0, metavar="S", help="--synthetic: noise seed")
    c.add_argument("--estimate-intrinsics", action="store_true",
                   help="estimate the focal length too (default with --synthetic: the "
                   "simulated camera's intrinsics are known, as from a checkerboard "
                   "calibration); needs markers off one plane")
    c.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    c.set_defaults(func=locked_output(_calibrate))


def _colour_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--colours", nargs="+", default=None, metavar="COLOUR",
                   help="ball colours, one word per ball (repeat a colour for several balls "
                   "of it): a preset (red, orange, yellow, green, cyan, blue, magenta, purple) "
                   "or name:hue[:tol[:s_min[:v_min]]]; commas also separate (default red)")
    p.add_argument("--rules", metavar="FILE",
                   help="colour rules JSON written by 'magman vision tune --out' (overrides "
                   "the thresholds of --colours of the same name)")
    p.add_argument("--radius-px", type=float, default=None, metavar="PX",
                   help="apparent ball radius [px] (default: from the calibration's camera "
                   "or the annotations)")
    p.add_argument("--ball-radius", type=float, default=None, metavar="M",
                   help="ball radius r_b [m] (default: the calibration's, else 0.015)")
    p.add_argument("--bits", type=int, default=6, metavar="B",
                   help="bits per channel of the colour lookup table (1-8, default 6)")


# --- checks of numbers (one line naming the option and the value) -------------------------------

def _positive(option: str, value: float | None) -> float | None:
    if value is not None and not (math.isfinite(value) and value > 0):
        raise ParameterError(f"{option} must be a finite number > 0, got {value}")
    return value


def _ball_radius_option(value: float | None) -> float | None:
    """``--ball-radius`` checked as a scenario's ``ball.radius_m`` (15 for 0.015 is refused)."""
    from magman.cli import check_option
    from magman.params import BallParams

    return check_option(value, BallParams, "radius_m", "--ball-radius")


def _at_least(option: str, value: int | None, low: int, high: int | None = None) -> None:
    if value is not None and (value < low or (high is not None and value > high)):
        rng = f">= {low}" if high is None else f"in {low}..{high}"
        raise ParameterError(f"{option} must be {rng}, got {value}")


def _colour_args(args: argparse.Namespace) -> tuple[list[Any], list[int]]:
    from magman.vision.pipeline import colour_rules, load_rules

    _positive("--radius-px", args.radius_px)
    _ball_radius_option(args.ball_radius)
    _at_least("--bits", args.bits, 1, 8)
    tuned = load_rules(args.rules) if args.rules else None
    return colour_rules(args.colours, tuned)


def _num(x: float) -> float | None:
    return None if not math.isfinite(x) else float(x)


def _load_calibration(path: str | None, option: str = "--calibration") -> Any:
    from magman.vision.calibration import load_calibration

    if path is None:
        return None
    p = Path(path)
    if not p.is_file():
        raise ParameterError(f"{option} {path!r}: no such file")
    try:
        return load_calibration(p)
    except UnicodeDecodeError:
        raise ParameterError(f"{option} {path!r}: not a text file") from None
    except ParameterError as exc:
        msg = str(exc).removeprefix(f"{p}: ")
        raise ParameterError(f"{option} {path!r}: {msg}") from None


def _ball_radius(args: argparse.Namespace, calib: Any) -> float:
    if args.ball_radius is not None:
        return float(args.ball_radius)
    if calib is not None and calib.ball_radius_m is not None:
        return float(calib.ball_radius_m)
    return 0.015


class _ProgressBar:
    """A progress bar on stderr for work of known size (stdout stays clean for --json)."""

    def __init__(self, label: str, width: int = 30) -> None:
        self.label = label
        self.width = width
        self.tty = sys.stderr.isatty()
        self._last = -1

    def __call__(self, done: int, total: int) -> None:
        frac = min(max(done / total, 0.0), 1.0) if total else 1.0
        pct = int(100 * frac)
        if not self.tty and pct // 10 == self._last // 10 and done < total:
            return  # in a log, one line per 10 %
        self._last = pct
        bar = "#" * int(self.width * frac) + "-" * (self.width - int(self.width * frac))
        end = "\n" if done >= total or not self.tty else ""
        start = "\r" if self.tty else ""
        print(f"{start}{self.label} [{bar}] {done}/{total}", end=end, file=sys.stderr,
              flush=True)


# --- subcommands ---------------------------------------------------------------------------------

def _detect(args: argparse.Namespace) -> int:
    from magman.vision.colour import ColourClassifier
    from magman.vision.evaluate import pixels_to_platform
    from magman.vision.frames import frame_count, iter_frames
    from magman.vision.pipeline import make_detector, radius_from_camera

    _at_least("--max-frames", args.max_frames, 1)
    rules, balls = _colour_args(args)
    calib = _load_calibration(args.calibration)
    cam = None if args.uncorrected else calib.camera
    if cam is None and calib.homography is None:
        raise ParameterError(f"--calibration {args.calibration!r}: holds neither a camera nor a "
                             "homography")
    rb = _ball_radius(args, calib)
    if cam is None and calib.ball_radius_m is not None \
            and not math.isclose(rb, calib.ball_radius_m, rel_tol=1e-9):
        # the homography maps to the plane z = r_b of the calibration's ball
        raise ParameterError(f"--ball-radius {rb} differs from the calibration's "
                             f"{calib.ball_radius_m} m, whose plane --uncorrected maps to; "
                             "recalibrate for this ball or leave --ball-radius out")
    radius = args.radius_px
    if radius is None:
        if calib.camera is None:
            raise ParameterError("--radius-px: the calibration has no camera to derive it from; "
                                 "give --radius-px")
        radius = radius_from_camera(calib.camera, rb)
    det = make_detector(args.detector, ColourClassifier(rules, args.bits), balls, radius)
    expect = (calib.camera.height, calib.camera.width) if calib.camera is not None else None
    rows = []
    total = frame_count(args.source, args.max_frames)
    bar = _ProgressBar("detecting") if total is not None and total > 20 else None
    for i, (name, frame) in enumerate(iter_frames(args.source, args.max_frames)):
        if bar is not None:
            bar(i + 1, total)
        if expect is not None and frame.shape[:2] != expect:
            raise ParameterError(f"{args.source}: frame {name} is {frame.shape[1]}x"
                                 f"{frame.shape[0]} px but the calibration is for "
                                 f"{expect[1]}x{expect[0]} px")
        dets = det.detect(frame)
        px = np.array([d.centre_px for d in dets])
        world = pixels_to_platform(px, rb, camera=cam,
                                   homography=None if cam is not None else calib.homography)
        for b, (d, w) in enumerate(zip(dets, world, strict=True)):
            rows.append({"frame": i, "source": name, "ball": b, "colour": rules[balls[b]].name,
                         "found": bool(d.found and np.all(np.isfinite(w))),
                         "u_px": _num(d.centre_px[0]), "v_px": _num(d.centre_px[1]),
                         "x_m": _num(w[0]), "y_m": _num(w[1]), "z_m": _num(w[2]),
                         "confidence": float(d.confidence)})
    if args.json:
        print_json({"calibration": str(args.calibration), "corrected": cam is not None,
                          "ball_radius_m": rb, "radius_px": radius,
                          "colours": [r.to_dict() for r in rules], "detections": rows})
        return 0
    fields = ["frame", "source", "ball", "colour", "found", "u_px", "v_px", "x_m", "y_m",
              "z_m", "confidence"]
    digits = {"x_m": 7, "y_m": 7, "z_m": 7}  # 0.1 um: below the detector's resolution
    w = csv.DictWriter(sys.stdout, fieldnames=fields, lineterminator="\n")
    w.writeheader()
    for row in rows:
        w.writerow({k: ("" if row[k] is None else (f"{row[k]:.{digits.get(k, 4)}f}"
                                                    if isinstance(row[k], float) else row[k]))
                    for k in fields})
    return 0


def _annotate_options(args: argparse.Namespace, calib: Any) -> Any:
    from magman.vision.annotate import AnnotateOptions
    from magman.vision.pipeline import radius_from_camera

    _at_least("--max-circles", getattr(args, "max_circles", 8), 1)
    radius = _positive("--radius-px", args.radius_px)
    if radius is not None and radius < 3.0:
        raise ParameterError(f"--radius-px must be >= 3 for the Hough search, got {radius}")
    if radius is None and calib is not None and calib.camera is not None:
        radius = radius_from_camera(calib.camera, _ball_radius(args, calib))
    kw = {"max_circles": getattr(args, "max_circles", 8)}
    return AnnotateOptions.for_radius(radius, **kw) if radius is not None else \
        AnnotateOptions(**kw)


def _bowl_mask(calib: Any, shape: tuple[int, int]) -> np.ndarray | None:
    from magman.vision.annotate import bowl_region

    if calib is None:
        return None
    if calib.camera is None:
        raise ParameterError("--calibration: has no camera, so the bowl's image region is "
                             "unknown")
    if (calib.camera.height, calib.camera.width) != shape:
        raise ParameterError(f"--calibration is for {calib.camera.width}x{calib.camera.height} "
                             f"px, the images are {shape[1]}x{shape[0]} px")
    return bowl_region(calib.camera)


def _annotate(args: argparse.Namespace) -> int:
    from magman.vision.annotate import annotate_frames, save_annotations
    from magman.vision.frames import load_folder

    _ball_radius_option(args.ball_radius)
    out = check_output_file(args.out, "--out", (".json",)) if args.out else \
        check_output_file(Path(args.folder) / "annotations.json", "FOLDER")
    calib = _load_calibration(args.calibration)
    opt = _annotate_options(args, calib)
    names, images = load_folder(args.folder)
    mask = _bowl_mask(calib, images[0].shape[:2])
    ann = annotate_frames(images, opt, mask=mask, progress=_ProgressBar("annotating"))
    make_output_dir(out.parent)
    save_annotations(out, names, ann, opt)
    radii = [c.radius_px for a in ann for c in a]
    summary = {"frames": len(images), "circles": len(radii),
               "mean_radius_px": _num(float(np.mean(radii))) if radii else None,
               "bowl_region": mask is not None, "annotations": str(out)}
    if args.json:
        print_json(summary)
    else:
        mr = summary["mean_radius_px"]
        print(f"{summary['circles']} circles in {summary['frames']} frames"
              + (f", mean radius {mr:.2f} px" if mr is not None else "")
              + f"; written to {out}")
        if mask is None:
            print("warning: no --calibration, so the whole image was searched; the floor "
                  "around the bowl may give false circles", file=sys.stderr)
    return 0


def _tune(args: argparse.Namespace) -> int:
    from magman.vision.annotate import (
        annotate_frames,
        annotations_to_array,
        load_annotations,
        mean_radius,
        save_annotations,
    )
    from magman.vision.frames import load_folder
    from magman.vision.pipeline import make_detector
    from magman.vision.tune import TuneSettings, tune_thresholds

    _at_least("--max-evaluations", args.max_evaluations, 1)
    rules, balls = _colour_args(args)
    out_path = check_output_file(args.out, "--out", (".json",)) if args.out else None
    calib = _load_calibration(args.calibration)
    ann_path = Path(args.annotations) if args.annotations else \
        Path(args.folder) / "annotations.json"
    if args.annotations and not ann_path.is_file():
        raise ParameterError(f"--annotations {args.annotations!r}: no such file")
    if not ann_path.exists():
        check_output_file(ann_path, "FOLDER")
    names, images = load_folder(args.folder)
    if ann_path.exists():
        try:
            ann_names, ann = load_annotations(ann_path)
        except ParameterError as exc:
            msg = str(exc).removeprefix(f"{ann_path}: ")
            raise ParameterError(f"--annotations {str(ann_path)!r}: {msg}") from None
        by_name = dict(zip(ann_names, ann, strict=True))
        missing = [n for n in names if n not in by_name]
        if missing:
            raise ParameterError(f"--annotations {str(ann_path)!r}: no annotation for "
                                 f"{missing[0]} ({len(missing)} frames missing)")
        ann = [by_name[n] for n in names]
    else:
        opt = _annotate_options(args, calib)
        ann = annotate_frames(images, opt, mask=_bowl_mask(calib, images[0].shape[:2]),
                              progress=_ProgressBar("annotating"))
        save_annotations(ann_path, names, ann, opt)
    truth = annotations_to_array(ann)
    if truth.shape[1] == 0:
        raise ParameterError(f"--annotations {str(ann_path)!r}: holds no circles to tune on")
    radius = args.radius_px if args.radius_px is not None else mean_radius(ann)
    kind = "projection" if len(set(balls)) == len(balls) else "tracking"
    res = tune_thresholds(images, truth, rules,
                          lambda c: make_detector(kind, c, balls, radius),
                          TuneSettings(bits=args.bits, max_evaluations=args.max_evaluations),
                          progress=_ProgressBar("tuning"))
    out = res.to_dict()
    out["radius_px"] = radius
    out["annotations"] = str(ann_path)
    untouched = out["untouched_colours"]
    if untouched:
        print(f"note: no ball of {', '.join(untouched)} in the tuning frames: "
              f"{'that rule is' if len(untouched) == 1 else 'those rules are'} kept as given",
              file=sys.stderr)
    if res.rejected:
        print(f"warning: the tuned rules did worse on the {len(res.held_out)} held-out frames "
              f"(objective {res.held_out_initial_objective:.3f} px -> "
              f"{res.held_out_objective:.3f} px); the starting rules are kept", file=sys.stderr)
    elif not res.improved:
        print(f"warning: tuning could not improve on the starting rules (objective "
              f"{res.initial_objective:.3f} px after {res.evaluations} evaluations); check the "
              "annotations (annotate --calibration) and --colours", file=sys.stderr)
    if out_path is not None:
        make_output_dir(out_path.parent)
        write_atomic(out_path, json.dumps(out, indent=1))
    if args.json:
        print_json(out)
        return 0
    print(f"objective {res.initial_objective:.3f} px -> {res.objective:.3f} px "
          f"({res.evaluations} evaluations, radius {radius:.2f} px)")
    if res.held_out:
        h = out["held_out"]
        h0, h1 = h["initial_objective_px"], h["objective_px"]
        print(f"held out {len(res.held_out)} frames: objective "
              + (f"{h0:.3f} px -> {h1:.3f} px" if h0 is not None and h1 is not None
                 else "undefined (no ball in them)")
              + (" (rejected)" if res.rejected else ""))
    for r in res.rules:
        print(f"  {r.name}: hue {r.hue_deg:.1f} +- {r.hue_tol_deg:.1f} deg, s >= {r.s_min:.3f}, "
              f"v >= {r.v_min:.3f}")
    if out_path is not None:
        print(f"rules written to {out_path}")
    return 0


def _render(args: argparse.Namespace) -> int:
    from magman.params import SurfaceParams
    from magman.surface import Bowl
    from magman.vision.render import default_looks
    from magman.vision.samples import render_samples

    _at_least("--n", args.n, 1)
    _at_least("--balls", args.balls, 1, 8)
    _at_least("--seed", args.seed, 0)
    _ball_radius_option(args.ball_radius)
    out = check_output_dir(args.out, "--out")
    try:
        looks = default_looks(args.balls, args.ball_radius)
        Bowl(SurfaceParams()).centre(args.ball_radius)
    except ParameterError as exc:
        raise ParameterError(f"--ball-radius {args.ball_radius}: {exc}") from None
    path = render_samples(out, args.n, seed=args.seed, n_balls=args.balls, region=args.region,
                          looks=looks, progress=_ProgressBar("rendering"))
    summary = {"frames": args.n, "balls": args.balls, "seed": args.seed,
               "truth": str(path), "folder": str(out)}
    if args.json:
        print_json(summary)
    else:
        print(f"{args.n} frames with {args.balls} ball(s) and {path.name} written to {out}")
    return 0


def _image_size(text: str | None) -> tuple[int, int]:
    """``--image-size WxH`` [px] (None: 640x480)."""
    if text is None:
        return 640, 480
    parts = text.lower().split("x")
    try:
        w, h = (int(x) for x in parts)
    except ValueError:
        raise ParameterError(f"--image-size must be WxH in pixels (e.g. 640x480), "
                             f"got {text!r}") from None
    if not (1 <= w <= 100_000 and 1 <= h <= 100_000):
        raise ParameterError(f"--image-size must be WxH with W and H in 1..100000 px, "
                             f"got {text!r}")
    return w, h


def _calibrate(args: argparse.Namespace) -> int:
    from magman.vision.calibration import (
        calibrate_from_markers,
        calibrate_synthetic,
        read_camera_matrix,
        read_marker_points,
        save_calibration,
    )

    _ball_radius_option(args.ball_radius)
    _positive("--camera-height", args.camera_height)
    _at_least("--seed", args.seed, 0)
    size = _image_size(args.image_size)
    if not args.points and args.image_size is not None:
        raise ParameterError(f"--image-size {args.image_size!r} goes with --points (the "
                             "synthetic camera's image size is known)")
    out = check_output_file(args.out, "--out", (".json",))
    if args.points:
        k = read_camera_matrix(args.camera_matrix) if args.camera_matrix else None
        img, world = read_marker_points(args.points)
        try:
            calib = calibrate_from_markers(img, world, image_size=size,
                                           camera_matrix_guess=k, ball_radius=args.ball_radius,
                                           estimate_intrinsics=args.estimate_intrinsics)
        except ParameterError as exc:
            raise ParameterError(f"--points {args.points!r}: {exc}") from None
        info = {"source": str(args.points), "points": int(img.shape[0]),
                "intrinsics": "given" if k is not None and not args.estimate_intrinsics
                else "estimated"}
        calib = dataclasses.replace(calib, info={**calib.info, **info})
    else:
        if args.camera_matrix:
            raise ParameterError("--camera-matrix goes with --points (the synthetic camera's "
                                 "matrix is known)")
        calib = calibrate_synthetic(args.camera_height, args.ball_radius, args.seed,
                                    args.estimate_intrinsics)
    make_output_dir(out.parent)
    save_calibration(out, calib)
    summary = {"out": str(out), "rms_px": _num(calib.rms_px), **calib.info}
    if args.json:
        print_json(summary)
    else:
        print(f"calibration from {summary['points']} points, reprojection RMS "
              f"{calib.rms_px:.3f} px, written to {out}")
        if "camera_centre_error_m" in summary:
            print(f"synthetic check: camera centre off by "
                  f"{summary['camera_centre_error_m'] * 1e3:.2f} mm, focal length by "
                  f"{summary['focal_error_px']:+.2f} px")
    return 0
