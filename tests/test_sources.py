"""Measurement sources: the lab tracker's shared memory and HTTP, frame folders, URLs.

The raspi-ballpos layout is reproduced as the tracker creates it: a SysV
segment of N structs "ff" (native float32 x, y in pixels, zeroed on
creation) and a SysV semaphore set with the same key, one semaphore at 1;
the writer takes it (-1), copies, and gives it back (+1).
"""

import json
import os
import struct
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import numpy as np
import pytest

from magman.scenario import builtin_scenario
from magman.sources import open_source
from magman.sources.background import ClockMap
from magman.sources.raspi_ballpos import centres_from_json
from magman.vision.calibration import Homography, save_calibration

SCENARIO = builtin_scenario("natural_oscillation")
# 0.1 mm per pixel, image centre (320, 240) over the platform's origin
H = np.array([[1e-4, 0.0, -0.032], [0.0, 1e-4, -0.024], [0.0, 0.0, 1.0]])


def to_m(px):
    px = np.asarray(px, float)
    return px * 1e-4 - np.array([0.032, 0.024])


@pytest.fixture
def calibration(tmp_path):
    return str(save_calibration(tmp_path / "cal.json", Homography(H)))


def poll_until(src, n=1, timeout=3.0):
    out, t_end = [], time.monotonic() + timeout
    while len(out) < n and time.monotonic() < t_end:
        out += src.poll(time.monotonic())
        time.sleep(0.001)
    return out


class Segment:
    """A raspi-ballpos segment + semaphore (a test key, to stay clear of a real tracker)."""

    def __init__(self, n_balls):
        sysv_ipc = pytest.importorskip("sysv_ipc")
        self.key = 0x4D470000 + (os.getpid() & 0xFFFF)
        self.n = n_balls
        self.shm = sysv_ipc.SharedMemory(self.key, sysv_ipc.IPC_CREX, mode=0o666,
                                         size=8 * n_balls, init_character=b"\x00")
        self.sem = sysv_ipc.Semaphore(self.key, sysv_ipc.IPC_CREX, mode=0o666, initial_value=1)

    def write(self, centres):
        data = b"".join(struct.pack("ff", *c) for c in centres)
        self.sem.acquire()
        try:
            self.shm.write(data, 0)
        finally:
            self.sem.release()

    def remove(self):
        self.shm.detach()
        self.shm.remove()
        self.sem.remove()


@pytest.fixture
def segment():
    s = Segment(2)
    yield s
    s.remove()


def test_shm_source_maps_every_new_frame_to_metres(segment, calibration):
    url = f"raspi-ballpos-shm://{segment.key}?balls=2&calibration={calibration}&latency_s=0.02"
    rng = np.random.default_rng(0)
    px = rng.uniform(100, 500, (2, 2)).astype(np.float32)
    segment.write(px)  # the first frame is there before the source opens
    readings = []  # every reading of the source's clock, in order

    def clock():
        readings.append(time.monotonic())
        return readings[-1]

    with open_source(url, SCENARIO, clock=clock) as src:
        for k in range(20):
            if k:
                px = rng.uniform(100, 500, (2, 2)).astype(np.float32)
                if k == 7:
                    px[1] = np.nan  # the tracker writes NaN for a ball it did not find
                segment.write(px)
            got = poll_until(src)
            assert len(got) == 1, f"frame {k}"
            m = got[0]
            assert m.frame_id == k
            expect = to_m(px.astype(float))
            np.testing.assert_allclose(m.positions_m[0], expect[0], atol=1e-9)
            if k == 7:
                assert not m.valid[1]
            else:
                np.testing.assert_allclose(m.positions_m[1], expect[1], atol=1e-9)
            # Stamped on the source's clock: captured latency_s before a reading of it,
            # delivered at that reading or a later one (no wall-clock figure to miss).
            seen = readings[:readings.index(m.delivery_s) + 1]
            assert m.capture_s in {t - 0.02 for t in seen}
        assert src.poll(time.monotonic()) == []  # unchanged memory: no new frame


def test_shm_source_respects_the_semaphore(segment, calibration):
    url = f"raspi-ballpos-shm://{segment.key}?balls=2&calibration={calibration}"
    segment.write([(320, 240), (330, 250)])
    with open_source(url, SCENARIO) as src:
        assert len(poll_until(src)) == 1
        segment.sem.acquire()  # a writer in the middle of its copy
        segment.shm.write(struct.pack("ffff", 400, 240, 330, 250), 0)
        time.sleep(0.15)
        assert src.poll(time.monotonic()) == []
        segment.sem.release()
        got = poll_until(src)
        np.testing.assert_allclose(got[0].positions_m[0], to_m([400, 240]), atol=1e-9)


def test_missing_segment_is_a_clear_error(calibration):
    pytest.importorskip("sysv_ipc")
    src = open_source(f"raspi-ballpos-shm://987654321?calibration={calibration}", SCENARIO)
    with pytest.raises(ValueError, match="no shared-memory segment with key 987654321"):
        src.configure()


class Centres(BaseHTTPRequestHandler):
    data = [None]

    def do_GET(self):  # noqa: N802 - http.server API
        if self.path != "/centers":
            self.send_error(404)
            return
        body = json.dumps(type(self).data).encode()
        self.send_response(200)
        self.send_header("Content-Type", "application/json")
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        self.wfile.write(body)

    def log_message(self, *args):
        pass


@pytest.fixture
def http_tracker():
    handler = type("H", (Centres,), {"data": [None, None]})
    srv = ThreadingHTTPServer(("127.0.0.1", 0), handler)
    th = threading.Thread(target=srv.serve_forever, daemon=True)
    th.start()
    yield srv, handler
    srv.shutdown()
    srv.server_close()


def test_http_source_reads_centers_json(http_tracker, calibration):
    srv, handler = http_tracker
    port = srv.server_address[1]
    url = f"raspi-ballpos-http://127.0.0.1:{port}?balls=2&calibration={calibration}"
    frames = [[[320.0, 240.0], None], [[330.5, 241.0], [100.0, 50.0, 0.3]],
              [None, [110.0, 60.0]]]
    handler.data = frames[0]  # there before the source opens
    with open_source(url, SCENARIO) as src:
        for k, data in enumerate(frames):
            handler.data = data
            got = poll_until(src)
            assert len(got) == 1 and got[0].frame_id == k
            for b, c in enumerate(data):
                if c is None:
                    assert not got[0].valid[b]
                else:
                    np.testing.assert_allclose(got[0].positions_m[b], to_m(c[:2]), atol=1e-12)


def test_http_source_without_a_tracker_is_a_clear_error(calibration):
    src = open_source(f"raspi-ballpos-http://127.0.0.1:9?calibration={calibration}", SCENARIO)
    with pytest.raises(ValueError, match="GET http://127.0.0.1:9/centers failed"):
        src.configure()


def test_centres_json_is_read_defensively():
    out = centres_from_json([[1, 2], None, "x", [3], [float("nan"), 1], [5, 6]], 5)
    assert out[0].tolist() == [1, 2]
    assert np.all(np.isnan(out[1:5]))
    assert np.all(np.isnan(centres_from_json({"a": 1}, 2)))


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


@pytest.mark.slow
def test_runtime_reads_the_tracker_at_the_camera_rate(segment, calibration):
    """`magman run` against the shared memory written at 45 Hz: every frame is read."""
    from magman.runtime import run_session

    url = f"raspi-ballpos-shm://{segment.key}?balls=1&calibration={calibration}"
    sc = SCENARIO
    state = {"run": False, "writes": 0, "stop": False}

    def writer():
        k = 0
        while not state["stop"]:
            x = 320 + 150 * np.sin(2 * np.pi * k / 95)  # the ball oscillates across the image
            segment.write([(x, 240.0), (0.0, 0.0)])
            if state["run"]:
                state["writes"] += 1
            k += 1
            time.sleep(1 / 45)

    th = threading.Thread(target=writer, daemon=True)
    th.start()
    try:
        rep = run_session(sc, url, "null://", duration_s=3.0, realtime=True,
                          ready=lambda: state.update(run=True))
    finally:
        state["stop"] = True
        th.join(1)
    # Polling at 100 Hz misses a 45 Hz frame only if a read is delayed by a whole frame.
    assert rep["measurements"] >= 0.9 * state["writes"] - 2
    # Age at a tick = latency (0.026 s) + time since the newest delivery: half a frame
    # period (11.1 ms) on average, plus the polling lag, on average half the 10 ms poll.
    assert 0.026 + 0.0111 - 0.002 <= rep["frame_age_mean_s"] <= 0.026 + 0.0111 + 0.010
