"""``magman vision ...``: render -> calibrate -> detect round trip, annotate, tune, bad input."""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from magman.cli import main
from magman.vision.calibration import default_markers, load_calibration, observe_markers
from magman.vision.pinhole import PinholeCamera


def run(capsys, *argv: str) -> tuple[int, str, str]:
    rc = main(list(argv))
    out, err = capsys.readouterr()
    return rc, out, err


@pytest.fixture(scope="module")
def scene(tmp_path_factory) -> Path:
    """20 rendered frames of a red and a blue ball on the flat region, and a calibration."""
    d = tmp_path_factory.mktemp("vision")
    assert main(["vision", "render", "--out", str(d / "frames"), "--n", "20", "--balls", "2",
                 "--seed", "3", "--region", "flat"]) == 0
    assert main(["vision", "calibrate", "--synthetic", "--out", str(d / "cal.json")]) == 0
    return d


def test_render_writes_frames_and_truth(scene: Path) -> None:
    frames = sorted((scene / "frames").glob("frame_*.png"))
    truth = json.loads((scene / "frames" / "truth.json").read_text())
    assert len(frames) == 20 and len(truth["frames"]) == 20
    assert cv2.imread(str(frames[0])).shape == (480, 640, 3)
    assert len(truth["frames"][0]["balls"]) == 2


def test_synthetic_calibration_recovers_the_camera(scene: Path) -> None:
    cal = load_calibration(scene / "cal.json")
    true = PinholeCamera.overhead()
    # 32 balls detected to ~0.2 px (the stored RMS); with known intrinsics the
    # pose of a camera 0.4 m away is then good to a few millimetres.
    assert cal.rms_px < 0.5
    assert np.linalg.norm(cal.camera.centre_world - true.centre_world) < 5e-3
    assert cal.homography is not None and cal.ball_radius_m == 0.015


def test_detect_gives_platform_metres(scene: Path, capsys) -> None:
    rc, out, _ = run(capsys, "vision", "detect", str(scene / "frames"), "--calibration",
                     str(scene / "cal.json"), "--colours", "red,blue")
    assert rc == 0
    rows = list(csv.DictReader(io.StringIO(out)))
    assert len(rows) == 40
    truth = json.loads((scene / "frames" / "truth.json").read_text())
    err = []
    for r in rows:
        assert r["found"] == "True"
        c = np.array(truth["frames"][int(r["frame"])]["balls"][int(r["ball"])]["centre_m"])
        err.append(np.hypot(float(r["x_m"]) - c[0], float(r["y_m"]) - c[1]) * 1e3)
    # detection p95 < 0.3 mm plus the synthetic calibration's pose error (a few mm
    # at 0.4 m move flat-region points by ~ r / 0.4 m x that along the view: < 0.3 mm)
    assert np.max(err) < 0.6 and np.mean(err) < 0.2
    rc, out, _ = run(capsys, "vision", "detect", str(scene / "frames"), "--calibration",
                     str(scene / "cal.json"), "--colours", "red", "blue", "--json",
                     "--detector", "projection", "--max-frames", "3")
    d = json.loads(out)
    assert rc == 0 and d["corrected"] and len(d["detections"]) == 6
    assert all(x["found"] for x in d["detections"])


def test_detect_reads_videos(scene: Path, tmp_path: Path, capsys) -> None:
    files = sorted((scene / "frames").glob("frame_*.png"))[:5]
    video = tmp_path / "v.avi"
    w = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 45, (640, 480))
    assert w.isOpened()
    for f in files:
        w.write(cv2.imread(str(f)))
    w.release()
    rc, out, _ = run(capsys, "vision", "detect", str(video), "--calibration",
                     str(scene / "cal.json"), "--colours", "red", "blue", "--json")
    assert rc == 0
    rows = json.loads(out)["detections"]
    truth = json.loads((scene / "frames" / "truth.json").read_text())
    assert len(rows) == 10 and all(r["found"] for r in rows)
    for r in rows:
        c = np.array(truth["frames"][r["frame"]]["balls"][r["ball"]]["centre_m"])
        # JPEG changes edge pixels by a few DN, symmetrically: a few tenths of a
        # pixel (0.46 mm/px) on top of the PNG case's 0.6 mm bound
        assert np.hypot(r["x_m"] - c[0], r["y_m"] - c[1]) < 1.0e-3


def test_annotate_and_tune(scene: Path, capsys) -> None:
    rc, out, _ = run(capsys, "vision", "annotate", str(scene / "frames"), "--json")
    s = json.loads(out)
    assert rc == 0 and s["frames"] == 20 and s["circles"] == 40
    # ball radius on the flat region: f r_b / (0.4 m - r_b) = 32.5 px
    assert abs(s["mean_radius_px"] - 32.5) < 1.0
    rules = scene / "rules.json"
    rc, out, _ = run(capsys, "vision", "tune", str(scene / "frames"), "--colours", "red", "blue",
                     "--max-evaluations", "25", "--json", "--out", str(rules))
    t = json.loads(out)
    assert rc == 0 and t["objective_px"] <= t["initial_objective_px"]
    assert [r["name"] for r in t["rules"]] == ["red", "blue"]
    rc, out, _ = run(capsys, "vision", "detect", str(scene / "frames"), "--calibration",
                     str(scene / "cal.json"), "--colours", "red", "blue", "--rules",
                     str(rules), "--json", "--max-frames", "2")
    assert rc == 0 and all(x["found"] for x in json.loads(out)["detections"])


def test_calibrate_from_marker_points(tmp_path: Path, capsys) -> None:
    cam = PinholeCamera.overhead()
    world = default_markers()
    img = observe_markers(cam, world, noise_px=0.05, seed=1)
    pts = tmp_path / "markers.csv"
    pts.write_text("u,v\n" + "\n".join(f"{u},{v}" for u, v in img))
    rc, out, _ = run(capsys, "vision", "calibrate", "--points", str(pts), "--out",
                     str(tmp_path / "c.json"), "--json")
    assert rc == 0
    cal = load_calibration(tmp_path / "c.json")
    assert json.loads(out)["rms_px"] < 0.2
    assert np.linalg.norm(cal.camera.centre_world - cam.centre_world) < 0.01


def test_bad_input_is_one_line_exit_2(scene: Path, tmp_path: Path, capsys) -> None:
    cal = str(scene / "cal.json")
    rc, _, err = run(capsys, "vision", "detect", str(tmp_path / "nothing"), "--calibration", cal)
    assert rc == 2 and "no such file" in err and err.count("\n") == 1
    small = tmp_path / "small"
    small.mkdir()
    cv2.imwrite(str(small / "a.png"), np.full((240, 320, 3), 200, np.uint8))
    rc, _, err = run(capsys, "vision", "detect", str(small), "--calibration", cal)
    assert rc == 2 and "calibration is for 640x480" in err and err.count("\n") == 1
    rc, _, err = run(capsys, "vision", "detect", str(small), "--calibration", cal,
                     "--colours", "mauve")
    assert rc == 2 and "unknown colour" in err
    rc, _, err = run(capsys, "vision", "detect", str(small), "--calibration",
                     str(tmp_path / "missing.json"))
    assert rc == 2 and err.count("\n") == 1
    (tmp_path / "bad.png").write_bytes(b"not an image")
    rc, _, err = run(capsys, "vision", "detect", str(tmp_path / "bad.png"), "--calibration", cal)
    assert rc == 2 and "not a readable image" in err


@pytest.fixture(scope="module")
def anywhere(tmp_path_factory, scene: Path) -> Path:
    """4 frames of 4 balls anywhere on the bowl, up to its rim (next to the dark floor)."""
    d = tmp_path_factory.mktemp("anywhere")
    assert main(["vision", "render", "--out", str(d), "--n", "4", "--balls", "4",
                 "--seed", "11", "--region", "slope"]) == 0
    return d


def test_annotate_within_the_bowl_finds_every_ball(anywhere: Path, scene: Path,
                                                    capsys) -> None:
    truth = json.loads((anywhere / "truth.json").read_text())
    n_visible = sum(b["visible"] for f in truth["frames"] for b in f["balls"])
    rc, out, _ = run(capsys, "vision", "annotate", str(anywhere), "--calibration",
                     str(scene / "cal.json"), "--out", str(anywhere / "a.json"), "--json")
    s = json.loads(out)
    assert rc == 0 and s["bowl_region"] and s["circles"] == n_visible
    # f r_b / (0.4 m - z): 32.5 px on the flat region, up to ~33 px on the slopes
    assert abs(s["mean_radius_px"] - 32.8) < 1.0


def test_tune_says_when_it_could_not_improve(scene: Path, capsys) -> None:
    # one evaluation: only the start is measured, so nothing can improve
    rc, out, err = run(capsys, "vision", "tune", str(scene / "frames"), "--colours", "red",
                       "blue", "--max-evaluations", "1", "--json")
    t = json.loads(out)
    assert rc == 0 and t["improved"] is False and "could not improve" in err
    assert "tuning [" in err  # the progress bar


def test_calibrate_from_the_16_coplanar_coil_markers(tmp_path: Path, capsys) -> None:
    from magman.vision.calibration import marker_points

    cam = PinholeCamera.overhead()
    img = observe_markers(cam, marker_points(), noise_px=0.05, seed=2)
    pts = tmp_path / "coils.csv"
    pts.write_text("\n".join(f"{u},{v}" for u, v in img))
    out = tmp_path / "c.json"
    rc, _, err = run(capsys, "vision", "calibrate", "--points", str(pts), "--out", str(out))
    assert rc == 2 and "--camera-matrix" in err and err.count("\n") == 1 and not out.exists()
    k = f"{cam.fx},{cam.fy},{cam.cx},{cam.cy}"
    rc, o, _ = run(capsys, "vision", "calibrate", "--points", str(pts), "--camera-matrix", k,
                   "--out", str(out), "--json")
    assert rc == 0 and json.loads(o)["points"] == 16
    # 0.05 px noise over markers spanning ~250 px at 0.4 m: the pose to well under 1 mm
    assert np.linalg.norm(load_calibration(out).camera.centre_world - cam.centre_world) < 1e-3


def test_uncorrected_detect_refuses_a_second_ball_radius(scene: Path, capsys) -> None:
    rc, _, err = run(capsys, "vision", "detect", str(scene / "frames"), "--calibration",
                     str(scene / "cal.json"), "--uncorrected", "--ball-radius", "0.01")
    assert rc == 2 and "--ball-radius 0.01" in err and err.count("\n") == 1
    rc, out, _ = run(capsys, "vision", "detect", str(scene / "frames"), "--calibration",
                     str(scene / "cal.json"), "--uncorrected", "--colours", "red,blue",
                     "--max-frames", "1", "--json")
    d = json.loads(out)
    assert rc == 0 and d["ball_radius_m"] == 0.015
    assert all(abs(x["z_m"] - 0.015) < 1e-12 for x in d["detections"])


def test_render_checks_its_folder_first_and_defaults_to_out(tmp_path: Path, capsys,
                                                            monkeypatch) -> None:
    afile = tmp_path / "afile"
    afile.write_text("x")
    rc, _, err = run(capsys, "vision", "render", "--out", str(afile / "r"), "--n", "1")
    assert rc == 2 and "--out" in err and err.count("\n") == 1
    monkeypatch.chdir(tmp_path)
    rc, _, _ = run(capsys, "vision", "render", "--n", "1")
    assert rc == 0 and (tmp_path / "out" / "truth.json").is_file()


@pytest.mark.parametrize("argv, option", [
    (["detect", "x", "--calibration", "c.json", "--bits", "9"], "--bits"),
    (["detect", "x", "--calibration", "c.json", "--radius-px", "-1"], "--radius-px"),
    (["detect", "x", "--calibration", "c.json", "--radius-px", "nan"], "--radius-px"),
    (["detect", "x", "--calibration", "c.json", "--max-frames", "0"], "--max-frames"),
    (["render", "--n", "0"], "--n"),
    (["render", "--balls", "9"], "--balls"),
    (["render", "--seed", "-1"], "--seed"),
    (["render", "--ball-radius", "0"], "--ball-radius"),
    (["calibrate", "--synthetic", "--camera-height", "-2"], "--camera-height"),
    (["calibrate", "--points", "p.csv", "--camera-matrix", "1,2,x,4"], "--camera-matrix"),
    (["calibrate", "--synthetic", "--out", ""], "--out"),
    (["tune", "x", "--max-evaluations", "0"], "--max-evaluations"),
])
def test_bad_numbers_name_the_option(argv: list[str], option: str, tmp_path: Path, capsys,
                                     monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    rc, out, err = run(capsys, "vision", *argv)
    assert rc == 2 and option in err and err.count("\n") == 1 and out == ""
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("sub", ["detect", "annotate", "tune", "render", "calibrate"])
def test_help_has_an_example(sub: str, capsys) -> None:
    rc, out, _ = run(capsys, "vision", sub, "--help")
    assert rc == 0 and "example: magman vision" in out


def test_bad_files_name_the_option(scene: Path, tmp_path: Path, capsys) -> None:
    binary = tmp_path / "bin.dat"
    binary.write_bytes(b"\x00\x01\xff\xfe")
    few = tmp_path / "few.csv"
    few.write_text("1,2\n3,4\n5,6\n")
    cal = str(scene / "cal.json")
    cases = [
        (["detect", "-5", "--calibration", cal], "camera index"),  # OpenCV crashed on it
        (["detect", str(scene / "frames"), "--calibration", str(binary)], "--calibration"),
        (["detect", str(scene / "frames"), "--calibration", cal, "--rules", str(binary)],
         "--rules"),
        (["detect", str(scene / "frames"), "--calibration", cal, "--colours", "red:400"],
         "--colours"),
        (["calibrate", "--points", str(few), "--out", str(tmp_path / "c.json")], "--points"),
        (["tune", str(scene / "frames"), "--annotations", str(binary)], "--annotations"),
        (["render", "--ball-radius", "0.5", "--out", str(tmp_path / "r")], "--ball-radius"),
    ]
    for argv, option in cases:
        rc, out, err = run(capsys, "vision", *argv)
        assert rc == 2 and option in err and err.count("\n") == 1 and out == "", argv
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bin.dat", "few.csv"]


# -- no silent wrong answer: marker order, mirrored or failed fits, tuning -------------------

def _coil_grid_order(kind: str) -> np.ndarray:
    k = np.arange(16).reshape(4, 4)
    return {"row-major": k.ravel(), "column-major": k.T.ravel(),
            "turned 90 deg": np.rot90(k).ravel(), "upside down": k[::-1].ravel(),
            "shuffled": np.random.default_rng(0).permutation(16),
            "two swapped": np.array([1, 0, *range(2, 16)])}[kind]


@pytest.mark.parametrize("kind, needle", [("column-major", "below the surface"),
                                          ("upside down", "below the surface"),
                                          ("turned 90 deg", "turns the coil array"),
                                          ("shuffled", "reprojection RMS nan"),
                                          ("two swapped", "exceeds")])
def test_plain_marker_rows_in_another_order_are_refused(kind: str, needle: str, tmp_path: Path,
                                                        capsys) -> None:
    # The 16 coil markers as plain u,v rows, listed in another order than the stated one:
    # before, column-major gave 'RMS 0.000 px' and a camera 0.4 m below the board, shuffled
    # rows 'RMS nan px', both exit 0.  Now: exit 2, one line naming --points, nothing written.
    from magman.vision.calibration import marker_points

    cam = PinholeCamera.overhead()
    img = observe_markers(cam, marker_points(), noise_px=0.05, seed=2)[_coil_grid_order(kind)]
    pts = tmp_path / "coils.csv"
    pts.write_text("\n".join(f"{u},{v}" for u, v in img))
    k = f"{cam.fx},{cam.fy},{cam.cx},{cam.cy}"
    rc, _, err = run(capsys, "vision", "calibrate", "--points", str(pts), "--camera-matrix", k,
                     "--out", str(tmp_path / "o" / "c.json"))
    lines = err.strip().splitlines()
    assert rc == 2 and len(lines) == 1, err
    assert "--points" in lines[0] and needle in lines[0], lines[0]
    assert "row by row" in lines[0]  # the message states the order it expects
    assert sorted(p.name for p in tmp_path.iterdir()) == ["coils.csv"]


@pytest.mark.parametrize("kind", ["column-major", "turned 90 deg", "shuffled"])
def test_labelled_marker_rows_in_any_order_give_the_same_camera(kind: str, tmp_path: Path,
                                                               capsys) -> None:
    # u,v,x,y,z rows carry their own correspondence: any order is the same fit, above the board
    from magman.vision.calibration import marker_points

    cam = PinholeCamera.overhead()
    world = marker_points()
    img = observe_markers(cam, world, noise_px=0.05, seed=2)
    k = f"{cam.fx},{cam.fy},{cam.cx},{cam.cy}"
    centres = []
    for name, order in (("ref", np.arange(16)), (kind, _coil_grid_order(kind))):
        pts = tmp_path / f"{name}.csv"
        pts.write_text("\n".join(",".join(map(str, (*img[i], *world[i]))) for i in order))
        out = tmp_path / f"{name}.json"
        rc, _, err = run(capsys, "vision", "calibrate", "--points", str(pts), "--camera-matrix",
                         k, "--out", str(out))
        assert rc == 0, err
        centres.append(load_calibration(out).camera.centre_world)
    # the same least-squares problem in another row order: equal to the solver's precision
    assert np.linalg.norm(centres[0] - centres[1]) < 1e-6
    assert centres[1][2] > 0.3


def test_a_camera_turned_on_its_mount_needs_labelled_points(tmp_path: Path, capsys) -> None:
    # a camera turned 90 deg sees the array turned: plain rows in the stated order
    # (as the image shows the coils) would be a silent wrong answer, so they are refused
    from magman.vision.calibration import marker_points

    cam = PinholeCamera.overhead(yaw_deg=90.0)
    world = marker_points()
    img = observe_markers(cam, world, noise_px=0.05, seed=2)
    k = f"{cam.fx},{cam.fy},{cam.cx},{cam.cy}"
    plain = tmp_path / "plain.csv"
    plain.write_text("\n".join(f"{u},{v}" for u, v in img))
    rc, _, err = run(capsys, "vision", "calibrate", "--points", str(plain), "--camera-matrix",
                     k, "--out", str(tmp_path / "c.json"))
    assert rc == 2 and "labelled" in err and not (tmp_path / "c.json").exists()
    labelled = tmp_path / "labelled.csv"
    labelled.write_text("\n".join(",".join(map(str, (*p, *w))) for p, w in zip(img, world,
                                                                             strict=True)))
    rc, _, err = run(capsys, "vision", "calibrate", "--points", str(labelled),
                     "--camera-matrix", k, "--out", str(tmp_path / "c.json"))
    assert rc == 0, err
    got = load_calibration(tmp_path / "c.json").camera
    # 0.05 px noise over a ~250 px span: height and yaw to ~2e-4 relative (the tilt of a
    # view of coplanar markers is the weak direction, not checked here)
    assert abs(got.centre_world[2] - cam.centre_world[2]) < 1e-3
    yaw_err = math.degrees(math.acos(min(1.0, float(got.rotation[0] @ cam.rotation[0]))))
    assert yaw_err < 0.5


def test_tune_changes_only_the_colours_its_frames_show(scene: Path, tmp_path: Path,
                                                       capsys) -> None:
    # The frames show red and blue balls, no orange one.  Before, tune narrowed the orange
    # rule (to +-4 deg, 'improved: true') and missed every orange ball afterwards.
    from magman.vision.appearance import BallLook
    from magman.vision.colour import PAINTS
    from magman.vision.samples import render_samples

    rules = tmp_path / "rules.json"
    rc, out, err = run(capsys, "vision", "tune", str(scene / "frames"), "--colours", "red",
                       "orange", "blue", "--max-evaluations", "40", "--json", "--out",
                       str(rules))
    t = json.loads(out)
    assert rc == 0 and t["tuned_colours"] == ["red", "blue"]
    assert t["untouched_colours"] == ["orange"] and "orange" in err
    assert t["rules"][1] == t["initial_rules"][1]  # the orange rule as given
    # every 4th of the 20 frames is held out, and the result there is reported
    assert t["held_out"]["frames"] == [3, 7, 11, 15, 19]
    assert t["held_out"]["initial_objective_px"] is not None
    assert t["held_out"]["objective_px"] is not None
    assert t["improved"] == (t["objective_px"] < t["initial_objective_px"]
                             and not t["held_out"]["rejected"])
    # frames of an orange ball: the tuned rules find every ball the presets find
    orange = tmp_path / "orange"
    render_samples(orange, 6, seed=11, region="flat", looks=[BallLook(rgb=PAINTS["orange"])])
    found = []
    for extra in ([], ["--rules", str(rules)]):
        rc, out, _ = run(capsys, "vision", "detect", str(orange), "--calibration",
                         str(scene / "cal.json"), "--colours", "orange", *extra, "--json")
        assert rc == 0
        found.append(sum(d["found"] for d in json.loads(out)["detections"]))
    assert found == [6, 6]


def test_tune_rejects_rules_that_do_worse_on_the_held_out_frames() -> None:
    # An independent check of the hold-out: a 'detector' whose error is the rule's hue
    # tolerance on the tuning frames and its opposite on the held-out ones (fake images
    # carry their frame index); the search narrows the tolerance, the held-out frames
    # say that is worse, and the starting rule is kept.
    from magman.vision.colour import HueRule
    from magman.vision.tune import held_out_frames, tune_thresholds

    images = [np.full((8, 8, 3), i, np.uint8) for i in range(8)]
    truth = np.full((8, 1, 2), 4.0)
    held = held_out_frames(8)
    assert held == (3, 7)

    class Fake:
        def __init__(self, c):
            self.tol = c.rules[0].hue_tol_deg

        def reset(self):
            pass

        def detect(self, image):
            from magman.vision.detectors.base import Detection

            i = int(image[0, 0, 0])
            err = self.tol / 60.0 if i not in held else 1.0 - self.tol / 60.0
            return [Detection(found=True, centre_px=np.array([4.0 + err, 4.0]),
                              radius_px=3.0, confidence=1.0, label=0)]

    start = HueRule("red", 0.0, 30.0)
    res = tune_thresholds(images, truth, [start], Fake, max_evaluations=30, tune_rules=[True])
    assert res.searched_rules[0].hue_tol_deg < 30.0  # narrowed on the tuning frames
    assert res.held_out_objective > res.held_out_initial_objective
    assert res.rejected and not res.improved and res.rules == (start,)
