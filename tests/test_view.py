"""The live view's server: streaming, slow and vanishing clients, controls, a busy port."""

from __future__ import annotations

import http.client
import json
import socket
import time

import numpy as np
import pytest

from magman.coilfield import coil_positions
from magman.params import CoilArrayParams
from magman.view import ViewPublisher, ViewServer
from magman.view.layout import coil_centres
from magman.view.publisher import CameraFrame, LoopStatus, snapshot

# reads the wall clock (deadlines of a real-time loop): make test runs it alone
pytestmark = pytest.mark.realtime

LAYOUT = {"type": "layout", "mode": "simulate", "scenario": "test", "model": "simplified",
          "seed": 0, "coils": coil_centres(4, 4, 0.025).tolist(), "coil_radius_m": 0.0125,
          "i_max_a": 0.42, "flat_radius_m": 0.053, "rim_radius_m": 0.103,
          "ball_radius_m": 0.015, "n_balls": 1, "controls": ["stop", "all_off"]}


def _snap(k: int) -> dict:
    x = 0.001 * k
    return snapshot(k, k / 270, np.full(16, 0.5), np.array([[x, 0.0, 0.1, 0.0]]),
                    np.array([[0.02, 0.0]]))


def _events(port: int, n: int, timeout: float = 5.0) -> list[tuple[str, dict]]:
    """Read n SSE events (name, data) from /events."""
    s = socket.create_connection(("127.0.0.1", port), timeout=timeout)
    s.sendall(b"GET /events HTTP/1.1\r\nHost: x\r\n\r\n")
    buf, out = b"", []
    deadline = time.monotonic() + timeout
    while len(out) < n and time.monotonic() < deadline:
        buf += s.recv(65536)
        while b"\n\n" in buf and len(out) < n:
            block, buf = buf.split(b"\n\n", 1)
            name, data = "message", None
            for line in block.split(b"\n"):
                if line.startswith(b"event: "):
                    name = line[7:].decode()
                elif line.startswith(b"data: "):
                    data = json.loads(line[6:])
            if data is not None:
                out.append((name, data))
    s.close()
    return out


def test_snapshot_carries_the_status_and_the_camera_frame_as_the_page_reads_them():
    # view.js reads all_off, faults, health, frame, frame_size and detections_px.
    est = np.array([[0.01, 0.0, 0.1, 0.0], [-0.02, 0.03, 0.0, 0.0]])
    s = snapshot(3, 0.5, np.array([0.2, np.nan]), est, np.zeros((2, 2)),
                 status=LoopStatus(True, ("stuck_coil",), {"tick_rate_hz": 270.0}),
                 camera=CameraFrame("data:image/jpeg;base64,AA", (640, 480),
                                    np.array([[320.0, 240.0], [np.nan, np.nan]])))
    assert (s["all_off"], s["faults"], s["health"]) == (True, ["stuck_coil"],
                                                        {"tick_rate_hz": 270.0})
    assert s["u"] == [0.2, 0.0]  # NaN never reaches the page
    assert s["frame"] == "data:image/jpeg;base64,AA" and s["frame_size"] == [640, 480]
    assert s["detections_px"] == [[320.0, 240.0], None]
    plain = snapshot(3, 0.5, np.zeros(2), est, np.zeros((2, 2)))
    assert (plain["all_off"], plain["faults"], plain["health"]) == (False, [], {})
    assert "frame" not in plain
    json.dumps(s)


def test_layout_coils_match_the_field_model():
    c = CoilArrayParams()
    np.testing.assert_allclose(coil_centres(c.rows, c.cols, c.pitch_m),
                               coil_positions(c)[:, :2], atol=1e-15)


@pytest.fixture()
def served():
    srv = ViewServer(0)
    pub = ViewPublisher(srv, LAYOUT, rate_hz=1000.0)
    yield srv, pub
    srv.close()


def test_stream_sends_layout_then_newest_snapshots_and_controls_come_back(served):
    srv, pub = served
    got = []

    import threading

    done = threading.Event()

    def feed() -> None:
        # Offers go on until the client has its events (not for a fixed wall time,
        # which a loaded machine can spend before the client even connects).
        k = 0
        while not done.is_set() and k < 100_000:
            pub.offer(k / 270, lambda k=k: _snap(k))
            k += 1
            time.sleep(0.002)

    th = threading.Thread(target=feed)
    th.start()
    try:
        got = _events(srv.port, 6)
    finally:
        done.set()
        th.join()
    assert got[0][0] == "layout" and got[0][1]["scenario"] == "test"
    ticks = [d["tick"] for name, d in got if name == "message"]
    assert len(ticks) >= 3 and ticks == sorted(ticks)
    # A control posted by a client reaches the loop's Controls.
    conn = http.client.HTTPConnection("127.0.0.1", srv.port, timeout=5)
    conn.request("POST", "/control", body=json.dumps({"action": "all_off"}),
                 headers={"Content-Type": "application/json"})
    assert conn.getresponse().status == 200
    deadline = time.monotonic() + 3
    while not pub.poll_controls().all_off and time.monotonic() < deadline:
        time.sleep(0.01)
    assert pub.controls.all_off


def test_a_client_that_disconnects_and_a_second_client(served):
    srv, pub = served
    s = socket.create_connection(("127.0.0.1", srv.port), timeout=5)
    s.sendall(b"GET /events HTTP/1.1\r\nHost: x\r\n\r\n")
    s.recv(100)
    s.close()  # gone mid-stream
    for k in range(200):
        pub.offer(k / 270, lambda k=k: _snap(k))
        time.sleep(0.001)
    second = _events(srv.port, 2)
    assert [n for n, _ in second] == ["layout", "message"]
    # The server survived and counts no stale client after the next writes.
    for k in range(200, 400):
        pub.offer(k / 270, lambda k=k: _snap(k))
        time.sleep(0.002)
    conn = http.client.HTTPConnection("127.0.0.1", srv.port, timeout=5)
    conn.request("GET", "/status")
    status = json.loads(conn.getresponse().read())
    assert status["clients"] == 0


def test_a_slow_client_gets_the_newest_snapshot_not_a_queue(served):
    srv, pub = served
    s = socket.create_connection(("127.0.0.1", srv.port), timeout=5)
    s.sendall(b"GET /events HTTP/1.1\r\nHost: x\r\n\r\n")
    for k in range(300):  # the client reads nothing meanwhile
        pub.offer(k / 270, lambda k=k: _snap(k))
    time.sleep(0.3)
    s.close()
    got = _events(srv.port, 2)
    assert got[1][1]["tick"] >= 290  # the newest, not the first ones queued


def test_a_port_in_use_is_a_one_line_error():
    blocker = socket.socket()
    blocker.bind(("127.0.0.1", 0))
    blocker.listen()
    port = blocker.getsockname()[1]
    with pytest.raises(ValueError, match=f"--view {port}: cannot listen") as exc:
        ViewServer(port)
    assert "\n" not in str(exc.value)
    blocker.close()


def test_publisher_rate_is_bounded(served):
    srv, _ = served
    pub = ViewPublisher(srv, LAYOUT, rate_hz=30.0)
    sent = sum(pub.offer(k / 270, lambda k=k: _snap(k)) for k in range(270 * 2))
    assert sent == 60  # 2 s of loop time at 30 Hz, whatever the tick rate


def test_cli_view_on_a_busy_port_is_exit_2_one_line_and_writes_nothing(tmp_path, capsys):
    from magman.cli import main

    blocker = socket.socket()
    blocker.bind(("127.0.0.1", 0))
    blocker.listen()
    port = blocker.getsockname()[1]
    out = tmp_path / "out"
    rc = main(["demo", "--duration", "0.5", "--view", str(port), "--out", str(out),
               "--no-plots"])
    err = capsys.readouterr().err.strip().splitlines()
    blocker.close()
    assert rc == 2
    assert len(err) == 1 and f"--view {port}" in err[0] and "Traceback" not in err[0]
    assert not out.exists()


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    from magman.cli import main

    d = tmp_path_factory.mktemp("rec")
    log = d / "run.mcap"
    assert main(["demo", "--duration", "3", "--record", str(log), "--out", str(d / "out"),
                 "--no-plots", "--json"]) == 0
    return log


def test_recording_document_follows_the_log(recording):
    from magman.recording import result_from_log
    from magman.view.replay import recording_document

    doc = recording_document(recording, rate_hz=30.0)
    run = result_from_log(recording)
    snaps = doc["snapshots"]
    assert doc["layout"]["mode"] == "replay"
    assert len(snaps) == pytest.approx(3.0 * 30, abs=2)  # 30 per second of run time
    for s in snaps[::10]:
        k = s["tick"]
        assert s["t"] == pytest.approx(run.t[k], abs=1e-6)
        np.testing.assert_allclose(s["balls"][0]["true"], run.positions[k, 0, :2], atol=6e-7)
        np.testing.assert_allclose(s["u"], run.activations[k], atol=5e-5)


def test_animate_writes_a_video_with_the_frames_it_says(recording, tmp_path):
    import cv2

    from magman.view.session import animate_recording

    info = animate_recording(recording, tmp_path / "run.mp4", fps=10.0, progress=lambda f: None)
    cap = cv2.VideoCapture(str(tmp_path / "run.mp4"))  # an independent reader (OpenCV)
    n = 0
    while cap.read()[0]:
        n += 1
    assert n == info["frames"] == 30  # 3 s at 10 frames per second
    gif = animate_recording(recording, tmp_path / "run.gif", fps=5.0, progress=lambda f: None)
    from PIL import Image

    with Image.open(tmp_path / "run.gif") as im:
        assert im.n_frames == gif["frames"] == 15


def test_animate_checks_its_output_before_reading_the_log(tmp_path):
    from magman.view.session import animate_recording

    with pytest.raises(ValueError, match="--out"):
        animate_recording(tmp_path / "missing.mcap", tmp_path / "x.avi")


def test_a_control_is_answered_before_it_is_passed_on():
    # A "stop" ends the run, and the run's end terminates the server process: a reply
    # written after the action left could be cut off (the page's stop got "Remote end
    # closed connection without response" on a busy machine).  The stand-in for the
    # loop's socket waits for the client to hold its reply before taking the action.
    import threading
    from http.server import ThreadingHTTPServer

    from magman.view.server import _handler, _State

    replied = threading.Event()
    seen: list[bool] = []

    class LoopSocket:
        def sendto(self, data: bytes, addr: tuple) -> None:
            seen.append(replied.wait(2.0))

    state = _State()
    state.controls_out, state.controls_addr = LoopSocket(), ("127.0.0.1", 9)
    httpd = ThreadingHTTPServer(("127.0.0.1", 0), _handler(state))
    threading.Thread(target=httpd.serve_forever, daemon=True).start()
    try:
        conn = http.client.HTTPConnection("127.0.0.1", httpd.server_address[1], timeout=10)
        conn.request("POST", "/control", body=json.dumps({"action": "stop"}),
                     headers={"Content-Type": "application/json"})
        resp = conn.getresponse()
        replied.set()
        assert resp.status == 200 and json.loads(resp.read()) == {"ok": True}
        deadline = time.monotonic() + 5.0
        while not seen and time.monotonic() < deadline:
            time.sleep(0.01)
        assert seen == [True], "the action was passed on before the reply was written"
    finally:
        httpd.shutdown()
        httpd.server_close()
