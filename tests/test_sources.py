"""Measurement sources: frame folders, video files, URLs (the lab tracker: its own file)."""

import time

import numpy as np
import pytest

from magman.scenario import builtin_scenario
from magman.sources import open_source
from magman.sources.background import ClockMap

# reads the wall clock (deadlines of a real-time loop): make test runs it alone
pytestmark = pytest.mark.realtime

SCENARIO = builtin_scenario("natural_oscillation")


def poll_until(src, n=1, timeout=3.0):
    out, t_end = [], time.monotonic() + timeout
    while len(out) < n and time.monotonic() < t_end:
        out += src.poll(time.monotonic())
        time.sleep(0.001)
    return out


def test_folder_source_detects_rendered_frames(tmp_path):
    import cv2

    from magman.vision.pinhole import PinholeCamera
    from magman.vision.render import Renderer, default_looks

    sc = builtin_scenario("natural_oscillation_rendered")
    rb = sc.platform.ball.radius_m
    r = Renderer(PinholeCamera.overhead(), sc.platform.surface)
    truth = [(0.0, 0.0), (0.02, -0.01), (-0.03, 0.015)]
    for k, (x, y) in enumerate(truth):  # on the flat region: centre height r_b
        img = r.render(np.array([[x, y, rb]]), default_looks(1, rb), seed=k).image
        cv2.imwrite(str(tmp_path / f"f{k}.png"), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    with open_source(f"folder://{tmp_path}?fps=100", sc) as src:
        got = poll_until(src, 3, timeout=20)
    assert [m.frame_id for m in got] == [0, 1, 2]
    # 0.5 mm: seven times the detector's mean error on rendered frames (0.07 mm, docs/vision.md)
    for m, xy in zip(got, truth, strict=True):
        np.testing.assert_allclose(m.positions_m[0], xy, atol=5e-4)


def test_video_source_paces_and_detects_a_file(tmp_path):
    import cv2

    from magman.vision.pinhole import PinholeCamera
    from magman.vision.render import Renderer, default_looks

    sc = builtin_scenario("natural_oscillation_rendered")
    rb = sc.platform.ball.radius_m
    r = Renderer(PinholeCamera.overhead(), sc.platform.surface)
    path = tmp_path / "run.avi"
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 45.0, (640, 480))
    if not vw.isOpened():
        pytest.skip("this OpenCV cannot write MJPG/AVI")
    xs = np.linspace(-0.03, 0.03, 6)
    for k, x in enumerate(xs):
        img = r.render(np.array([[x, 0.0, rb]]), default_looks(1, rb), seed=k).image
        vw.write(cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    vw.release()
    with open_source(f"video://{path}", sc) as src:
        got = poll_until(src, 6, timeout=20)
    assert [m.frame_id for m in got] == list(range(6))
    # Paced at the file's 45 fps on an absolute schedule: never faster than the file
    # (from frame 1: the first read also opens the decoder).
    assert got[-1].capture_s - got[1].capture_s >= 4 / 45 - 1e-3
    # MJPEG blurs colour edges: 1 mm (the detector alone is 0.07 mm on lossless frames).
    np.testing.assert_allclose([m.positions_m[0, 0] for m in got], xs, atol=1e-3)


def test_gstreamer_source_says_when_opencv_lacks_it():
    from magman.sources.frames import opencv_has_gstreamer

    if opencv_has_gstreamer():
        pytest.skip("this OpenCV has GStreamer")
    with pytest.raises(ValueError, match="built without GStreamer"):
        open_source("gst://videotestsrc ! appsink", SCENARIO)


def test_genicam_source_names_a_missing_producer():
    pytest.importorskip("harvesters", reason="the optional extra 'genicam' is not installed")
    src = open_source("genicam:///no/such/producer.cti", SCENARIO)
    with pytest.raises(ValueError, match="no GenTL producer file '/no/such/producer.cti'"):
        src.configure()


def test_clock_map_takes_the_smallest_transit():
    cm = ClockMap(window=4)
    for arrival, send in [(10.0030, 0.0), (10.0212, 0.02), (10.0401, 0.04)]:
        cm.update(arrival, send)
    assert cm.offset_s == pytest.approx(10.0001)
    for k in range(4):  # the window forgets the old minimum
        cm.update(20.0 + k, 10.0 + k - 0.0005)
    assert cm.offset_s == pytest.approx(10.0005)


@pytest.mark.parametrize("url, needle", [
    ("foo://x", "unknown source URL scheme 'foo'"),
    ("twin://localhost", "expected twin://HOST:PORT"),
    ("twin://127.0.0.1:7000?calib=x", "unknown option 'calib'"),
    ("camera://front", "expected camera://N"),
    ("video:///no/such/file.mp4", "no video file"),
    ("raspi-ballpos-shm://3145914", "needs ?calibration=FILE"),
    ("raspi-ballpos-shm://key?calibration=/x", "No such file|not found|/x"),
    ("folder:///tmp?fps=-3", "fps must be positive"),
])
def test_bad_source_urls(url, needle):
    with pytest.raises((ValueError, FileNotFoundError), match=needle.replace("?", r"\?")):
        open_source(url, SCENARIO)


def test_missing_folder_is_a_clear_error(tmp_path):
    src = open_source(f"folder://{tmp_path}/none", SCENARIO)
    with pytest.raises(ValueError, match="is not a folder"):
        src.configure()
