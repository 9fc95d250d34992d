"""The twin as hardware: device side of the protocol, camera stream, held ball, bad ports.

The twin runs in its own process (``magman twin serve``), on its own clock; the
tests talk to it only through the wire, as ``magman run`` does.
"""

import socket
import time

import numpy as np
import pytest

from magman import protocol as P
from magman.cli import main
from magman.drivers.link import UdpDriver
from magman.scenario import builtin_scenario
from twin_helpers import TwinProcess

# reads the wall clock (deadlines of a real-time loop): make test runs it alone
pytestmark = pytest.mark.realtime

SC = builtin_scenario("natural_oscillation")
CAM = SC.platform.camera


def read_stream(sock, n):
    buf = bytearray()

    def recv_exact(k):
        while len(buf) < k:
            chunk = sock.recv(1 << 16)
            if not chunk:
                raise EOFError
            buf.extend(chunk)
        out = bytes(buf[:k])
        del buf[:k]
        return out
    return [P.decode(P.read_length_prefixed(recv_exact)) for _ in range(n)]


def test_twin_device_and_camera_behave_like_the_hardware():
    twin = TwinProcess(duration=4.0)
    try:
        cam = socket.create_connection(("127.0.0.1", twin.port), timeout=5)
        # Before any command the operator's hand holds the ball: 1 s of frames, in which
        # the 0.5 deg tilt alone would roll a free ball ~1 cm ((5/7) g sin(0.5 deg) t^2 / 2).
        held = read_stream(cam, 45)
        drv = UdpDriver("127.0.0.1", twin.port, 16)
        drv.configure()
        # Coil 10 at (12.5, 12.5) mm, 7.9 mm from the ball at (20, 15) mm (near its
        # strongest pull, 0.7 N at 6.5 mm): fully on, it captures the ball within ~0.1 s,
        # against the tilt, which pulls away from it (azimuth 30 deg).
        u = np.zeros(16)
        u[10] = 1.0
        sent_at = []
        for _ in range(60):
            drv.send(u)
            sent_at.append(time.monotonic())
            time.sleep(0.004)
        drv.send(np.full(16, np.nan))  # sanitised to zeros by the driver
        time.sleep(0.02)
        st = drv.status()
        moving = read_stream(cam, 40)
        drv.close()
        cam.close()
        rep = twin.report()
    finally:
        twin.kill()

    # Camera: frame k exposed at k T, captured mid-exposure, never sent before the latency.
    frames = held + moving
    assert all(isinstance(m, P.PositionsMsg) for m in frames)
    ks = np.array([m.seq for m in frames])
    assert np.all(np.diff(ks) == 1)
    cap = np.array([m.capture_us for m in frames])
    np.testing.assert_allclose(cap, np.rint((ks * CAM.period_s + CAM.exposure_s / 2) * 1e6),
                               atol=1)
    send = np.array([m.send_us for m in frames])
    assert np.all(send - cap >= (CAM.latency_s - CAM.exposure_s / 2) * 1e6 - 1)

    # Held: positions are the initial ones plus the camera noise (5 sigma per axis).
    pos0 = SC.initial.arrays()[0]
    for m in held:
        assert np.all(np.abs(m.positions_m - pos0) < 5 * CAM.noise_std_m + 1e-6)
    # Released and commanded: the plant integrates the held activations -> at the coil.
    d = [np.hypot(*(m.positions_m[0] - [0.0125, 0.0125])) for m in moving]
    assert min(d) < 0.002

    # Device: every command applied and acknowledged, with the currents it drives.
    assert st.ok and st.acked == st.sent
    assert rep["commands_received"] == 63  # configure's ALL_OFF, 60 + 1 commands, close's ALL_OFF
    assert rep["command_seq_gaps"] == 0 and rep["frames_rejected"] == 0
    # The watchdog stays quiet while commands come every 4 ms; it may trip only where
    # this process stalled for its 50 ms between two sends (a loaded machine).
    stalled = np.max(np.diff(sent_at)) >= P.WATCHDOG_S
    assert rep["watchdog_trips"] == 0 or stalled
    assert rep["max_command_silence_to_all_off_s"] == 0.0 or stalled
    assert rep["all_off_commands"] == 2
    for key in ("scenario", "seed", "model", "version"):
        assert key in rep


def test_twin_counts_gaps_stale_and_bad_frames_and_trips_its_watchdog():
    twin = TwinProcess(duration=5.0)
    try:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.connect(("127.0.0.1", twin.port))
        s.settimeout(0.02)  # an ACK comes within microseconds; stale frames get none
        u = np.full(16, 0.2)
        for seq in (1, 2, 5, 5, 3, 6):  # 3 and 4 lost, then a duplicate and a late one
            s.send(P.encode_command(seq, u))
        acks = []
        try:
            while True:
                acks.append(P.decode(s.recv(4096)).cmd_seq)
        except TimeoutError:
            pass
        s.send(b"\x4d\x01garbage")
        s.send(P.encode_command(7, np.zeros(3)))  # wrong number of coils
        time.sleep(0.3)  # silence with coils on: the watchdog trips after 50 ms
        s.close()
        rep = twin.report()
    finally:
        twin.kill()
    assert acks == [1, 2, 5, 6]
    assert rep["commands_received"] == 4 and rep["command_seq_gaps"] == 2
    assert rep["commands_stale"] == 2 and rep["frames_rejected"] == 2
    assert rep["watchdog_trips"] == 1
    assert rep["max_command_silence_to_all_off_s"] >= P.WATCHDOG_S


def test_port_in_use_is_exit_2_one_line(capsys):
    t = socket.socket()
    t.bind(("127.0.0.1", 0))
    t.listen()
    port = t.getsockname()[1]
    try:
        rc = main(["twin", "serve", "--port", str(port), "--duration", "1"])
    finally:
        t.close()
    out, err = capsys.readouterr()
    assert rc == 2
    assert err.strip().count("\n") == 0 and f"TCP port {port}" in err and "in use" in err
    assert out == ""


@pytest.mark.parametrize("args, needle", [
    (["--port", "0"], "--port must be in 1..65535"),
    (["--port", "7000", "--duration", "-1"], "--duration: must be a finite number > 0"),
    (["nope", "--port", "7000"], "unknown scenario 'nope'"),
])
def test_twin_bad_input(args, needle, capsys):
    rc = main(["twin", "serve", *args])
    err = capsys.readouterr().err
    assert rc == 2 and needle in err and err.strip().count("\n") == 0
