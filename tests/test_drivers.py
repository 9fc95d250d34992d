"""Coil drivers: sanitised activations on the wire, the PC side of protocol version 2
(probe, sessions, ACK acceptance, liveness, reboots, version errors, modules), URLs.

The device at the other end is :class:`magman.protocol_device.DeviceEndpoint` served on a
real UDP socket or on the master side of a pseudo-terminal pair, or a deliberately
wrong device whose replies are built here with ``struct`` from the tables of
docs/protocol.md (a version-1 device, a version-3 device, ACKs that lie).
"""

import os
import socket
import struct
import threading
import time
import zlib

import numpy as np
import pytest

from magman import protocol as P
from magman.drivers import open_driver
from magman.drivers.link import ACK_TIMEOUT_S, ProtocolDriver, SerialDriver, UdpDriver
from magman.drivers.null import NullDriver
from magman.protocol_device import DeviceEndpoint

# reads the wall clock (deadlines of a real-time loop): make test runs it alone
pytestmark = pytest.mark.realtime

BAD = np.array([np.nan, -0.5, 0.25, 1.5, np.inf, 0.0, 1.0, 0.5])
SANE = np.array([0.0, 0.0, 0.25, 1.0, 0.0, 0.0, 1.0, 0.5])


class UdpServer:
    """A UDP endpoint on loopback; ``handle(data, now) -> list of (delay_s, reply)``."""

    def __init__(self, handle):
        self.handle = handle
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.005)
        self.port = self.sock.getsockname()[1]
        self.received = []
        self.later = []  # (due, reply, addr)
        self.mute = False
        self.stop = False
        self.lock = threading.Lock()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        while not self.stop:
            now = time.monotonic()
            for item in [x for x in self.later if x[0] <= now]:
                self.later.remove(item)
                self.sock.sendto(item[1], item[2])
            try:
                data, addr = self.sock.recvfrom(65536)
            except TimeoutError:
                continue
            if self.mute:
                continue
            with self.lock:
                self.received.append(data)
                replies = self.handle(data, time.monotonic())
            for delay, r in replies:
                if delay <= 0:
                    self.sock.sendto(r, addr)
                else:
                    self.later.append((time.monotonic() + delay, r, addr))

    def close(self):
        self.stop = True
        self.thread.join(1)
        self.sock.close()


class UdpDevice(UdpServer):
    """A DeviceEndpoint (one or several modules) behind a UdpServer."""

    def __init__(self, n_coils):
        self.dev = DeviceEndpoint(n_coils)
        self.applied = []
        super().__init__(self._answer)

    def _answer(self, data, now):
        n = self.dev.commands_received
        r = self.dev.receive(data, now)
        self.dev.check_watchdog(now)
        if self.dev.commands_received > n:
            self.applied.append(self.dev.activations.copy())
        return [] if r is None else [(0.0, r)]

    def reboot(self):
        with self.lock:
            self.dev = DeviceEndpoint([m.n_coils for m in self.dev.modules])


@pytest.fixture
def udp_device():
    d = UdpDevice(8)
    yield d
    d.close()


def wait_for(cond, timeout=2.0):
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if cond():
            return True
        time.sleep(0.002)
    return False


def frame(version, mtype, flags, seq, payload):
    body = struct.pack("<BBBBI", 0x4D, version, mtype, flags, seq) + payload
    return body + struct.pack("<I", zlib.crc32(body))


def parse_command(data):
    """A v2 COMMAND from the table of docs/protocol.md: (seq, session, host, module, codes)."""
    seq, = struct.unpack_from("<I", data, 4)
    session, host, module, _, k = struct.unpack_from("<IIBBH", data, 8)
    return seq, session, host, module, struct.unpack_from(f"<{k}H", data, 20), bool(data[3] & 1)


def ack_bytes(seq, session, cmd_seq, host, boot=0x5EED, module=0, status=0x04, currents=()):
    k = len(currents)
    payload = struct.pack("<IIIIBBHH", session, cmd_seq, host, boot, module, status, 0, k) + \
        struct.pack(f"<{k}h", *currents)
    return frame(2, 0x02, 0, seq, payload)


def test_null_driver_sanitises_and_quantises():
    d = NullDriver(8)
    d.send(BAD)
    assert np.all(np.isfinite(d.last)) and np.all((d.last >= 0) & (d.last <= 1))
    np.testing.assert_allclose(d.last, SANE, atol=0.5 / 65535)
    d.all_off()
    assert np.all(d.last == 0) and d.all_offs == 1
    with pytest.raises(ValueError, match="3 activations for 8 coils"):
        d.send(np.zeros(3))


def test_udp_driver_round_trip(udp_device):
    with UdpDriver("127.0.0.1", udp_device.port, 8) as drv:  # configure: ALL_OFF + ACK
        assert drv.acked == 1
        drv.send(BAD)
        assert wait_for(lambda: len(udp_device.applied) >= 2)
        np.testing.assert_allclose(udp_device.applied[-1], SANE, atol=0.5 / 65535)
        assert wait_for(lambda: (drv.status(), drv.acked >= 2)[1])
        st = drv.status()
        assert st.ok and st.sent == 2 and st.acked == 2 and st.last_ack_age_s == 0.0
        # currents = u * i_max, in mA on the wire
        np.testing.assert_allclose(st.currents_a, SANE * 0.42, atol=0.6e-3)
        stats = drv.stats()
        assert stats["protocol_version"] == 2 and stats["acks"] == 2
        assert 0 < stats["rtt_p50_s"] <= stats["rtt_max_s"]
    # close() sent ALL_OFF: the device is off and counted it.
    assert wait_for(lambda: udp_device.dev.all_off_commands == 2)
    assert not udp_device.dev.outputs_on
    assert udp_device.dev.command_seq_gaps == 0 and udp_device.dev.commands_received == 3


def test_two_consecutive_runs_against_a_device_that_stayed_powered(udp_device):
    # The v1 failure: the second run's seq 1..N were dropped as stale.
    for run in range(2):
        with UdpDriver("127.0.0.1", udp_device.port, 8) as drv:
            for _ in range(50):
                drv.send(np.full(8, 0.1 * (run + 1)))
                time.sleep(0.001)
            assert wait_for(lambda d=drv: (d.status(), d.acked == 51)[1])
            np.testing.assert_allclose(udp_device.applied[-1], 0.1 * (run + 1), atol=1e-4)
            assert drv.status().ok
        time.sleep(P.SESSION_IDLE_S)
    assert udp_device.dev.commands_stale == 0 and udp_device.dev.sessions == 2
    assert udp_device.dev.commands_received == 2 * 52


def test_udp_driver_without_a_device_is_a_clear_error():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()  # nothing listens there now
    drv = UdpDriver("127.0.0.1", port, 8, check_timeout_s=0.2)
    with pytest.raises(ValueError, match=f"udp://127.0.0.1:{port}: no device answered"):
        drv.configure()


def test_udp_driver_never_raises_on_a_dead_link():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    drv = UdpDriver("127.0.0.1", port, 8, check=False)
    for _ in range(5):
        drv.send(np.full(8, 0.5))  # ICMP "port unreachable" comes back; must not raise
    drv.all_off()
    st = drv.status()
    assert not st.ok and st.acked == 0 and "no acknowledgement" in st.message
    drv.close()


def v1_device(n_coils):
    """A version-1 device from the *Version 1* section: v1 frames only, v2 dropped silently."""
    state = {"last": None, "acks": 0}

    def handle(data, now):
        if len(data) < 12 or zlib.crc32(data[:-4]) != struct.unpack("<I", data[-4:])[0] or \
                data[0] != 0x4D or data[1] != 1 or data[2] != 1:
            return []
        seq, = struct.unpack_from("<I", data, 4)
        host, k = struct.unpack_from("<IH", data, 8)
        if k != n_coils or len(data) != 18 + 2 * k:
            return []
        if state["last"] is not None and not P.seq_newer(seq, state["last"]):
            return []
        state["last"] = seq
        state["acks"] += 1
        payload = struct.pack("<IIBBHH", seq, host, 0x01, 0, 0, 0)
        return [(0.0, frame(1, 0x02, 0, state["acks"], payload))]
    return handle, state


def test_a_version_1_device_is_named_within_half_a_second():
    handle, state = v1_device(8)
    state["last"] = 0x9000_0000  # it stayed powered after an earlier (v1) run
    srv = UdpServer(handle)
    try:
        drv = open_driver(f"twin://127.0.0.1:{srv.port}", 8)  # waits 20 s for silence
        t0 = time.monotonic()
        with pytest.raises(ValueError) as exc:
            drv.configure()
        print(f"v1 device named after {time.monotonic() - t0:.3f} s")
    finally:
        srv.close()
    msg = str(exc.value)
    assert "protocol version 1" in msg and "version 2" in msg, msg
    # Named at the first legacy round (the second probe round, PROBE_INTERVAL_S = 0.1 s
    # after the first), not at the end of the 20 s wait: at most 5 rounds (0.5 s) even if
    # this machine stalls the test for a few rounds.
    v1_frames = [d for d in srv.received if d[1] == 1]
    v2_probes = [d for d in srv.received if d[1] == 2]
    assert v1_frames and len(v1_frames) % 4 == 0 and all(d[3] & 1 for d in v1_frames)
    assert len(v2_probes) - 1 <= 5 and all(d[3] & 1 for d in v2_probes)
    assert state["acks"] >= 1  # it answered (and applied) the legacy ALL_OFF


def test_a_device_of_another_version_answers_with_its_versions_and_the_pc_names_them():
    # A version-3 device: it refuses our v2 frames with ERROR BAD_VERSION (layout frozen).
    def handle(data, now):
        payload = struct.pack("<BBBBII", 1, 0xFF, 3, 3, 0xB007, data[1]) + \
            data[:16].ljust(16, b"\0")
        return [(0.0, frame(3, 0x08, 0, 1, payload))]
    srv = UdpServer(handle)
    try:
        drv = open_driver(f"twin://127.0.0.1:{srv.port}", 8)
        t0 = time.monotonic()
        with pytest.raises(ValueError) as exc:
            drv.configure()
        print(f"v3 device named after {time.monotonic() - t0:.3f} s")
        # Its stop frames reached it: the probe is ALL_OFF, and so is the error path (sent
        # before configure() raised; the server's thread may still be reading it).
        deadline = time.monotonic() + 2.0
        while sum(d[1] == 2 for d in srv.received) < 2 and time.monotonic() < deadline:
            time.sleep(0.01)
        flags = [d[3] & 1 for d in srv.received if d[1] == 2]
    finally:
        srv.close()
    msg = str(exc.value)
    assert "protocol version 3" in msg and "this PC speaks version 2" in msg, msg
    # Named at its first answer (one probe round, then the error path's ALL_OFF; a stalled
    # test may see a second round), not at the end of the 20 s wait.
    assert 2 <= len(flags) <= 3 and all(flags)


def test_wrong_coil_count_and_module_count_are_named(udp_device):
    with pytest.raises(ValueError, match="module 0 has 8 coils, the driver sends it 16"):
        UdpDriver("127.0.0.1", udp_device.port, 16).configure()
    # 16 coils in two modules of 8: module 0 matches, so the only refusal is module 1's
    # (with 8 coils in two of 4, modules 0 and 1 would both refuse, in either order)
    with pytest.raises(ValueError, match=r"serves 1 module\(s\).*addresses 2"):
        open_driver(f"udp://127.0.0.1:{udp_device.port}?modules=2", 16).configure()


def lying_device(mutate):
    """A device that applies nothing and answers every COMMAND with ``mutate``'s ACKs."""
    state = {"n": 0}

    def handle(data, now):
        seq, session, host, module, codes, _ = parse_command(data)
        state["n"] += 1
        return mutate(state["n"], seq, session, host, module)
    return handle


@pytest.mark.parametrize("name, mutate", [
    ("cmd_seq 1000 ahead", lambda n, q, s, h, m: [(0, ack_bytes(n, s, q + 1000, h))]),
    ("cmd_seq 50 behind", lambda n, q, s, h, m: [(0, ack_bytes(n, s, (q - 50) % 2**32, h))]),
    ("echoed time 0.5 s old", lambda n, q, s, h, m: [(0, ack_bytes(n, s, q, h - 500_000))]),
    ("another session", lambda n, q, s, h, m: [(0, ack_bytes(n, s ^ 1, q, h))]),
    ("another module", lambda n, q, s, h, m: [(0, ack_bytes(n, s, q, h, module=m + 1))]),
    ("delayed 300 ms", lambda n, q, s, h, m: [(0.3, ack_bytes(n, s, q, h))]),
])
def test_acks_that_do_not_answer_this_runs_newest_commands_in_time_are_not_liveness(name, mutate):
    srv = UdpServer(lying_device(mutate))
    try:
        drv = UdpDriver("127.0.0.1", srv.port, 4, check=False)
        t_end = time.monotonic() + 0.8
        while time.monotonic() < t_end:  # 270 Hz for 0.8 s
            drv.send(np.full(4, 0.5))
            time.sleep(1 / 270)
        st = drv.status()
        stats = drv.stats()
        drv.close()
    finally:
        srv.close()
    assert not st.ok, name
    if name == "delayed 300 ms":  # accepted (they answer real commands) but never in time
        assert stats["acks"] > 0 and stats["acks_late"] == stats["acks"]
        assert st.last_ack_age_s > ACK_TIMEOUT_S and stats["rtt_p50_s"] >= 0.29
    else:
        assert stats["acks"] == 0 and stats["acks_rejected"] > 100, stats


def test_a_duplicated_ack_counts_once():
    def handle(data, now):
        seq, session, host, module, codes, _ = parse_command(data)
        a = ack_bytes(seq, session, seq, host, currents=(0,) * len(codes))
        return [(0, a), (0, a)]
    srv = UdpServer(handle)
    try:
        with UdpDriver("127.0.0.1", srv.port, 4) as drv:
            for _ in range(20):
                drv.send(np.full(4, 0.5))
                time.sleep(0.002)
            assert wait_for(lambda: (drv.status(), drv.stats()["acks_duplicate"] == 21)[1])
            st, stats = drv.status(), drv.stats()
    finally:
        srv.close()
    assert st.ok and stats["acks"] == 21 == stats["commands_sent"]


def test_a_device_that_goes_silent_is_reported_within_the_ack_timeout(udp_device):
    with UdpDriver("127.0.0.1", udp_device.port, 8) as drv:
        for _ in range(10):
            drv.send(np.full(8, 0.5))
            time.sleep(0.002)
        assert wait_for(lambda: drv.status().ok)
        udp_device.mute = True  # the cable is pulled
        t_cut = time.monotonic()
        drv.send(np.full(8, 0.5))
        states = []
        while time.monotonic() < t_cut + 0.2:
            states.append((time.monotonic() - t_cut, drv.status()))
            drv.send(np.full(8, 0.5))
            time.sleep(0.003)
        udp_device.mute = False
    ok_after = [t for t, s in states if s.ok]
    assert ok_after and max(ok_after) <= ACK_TIMEOUT_S + 0.005  # wait <= timeout is ok
    last = states[-1][1]
    assert not last.ok and "no acknowledgement from module 0" in last.message
    assert not last.fatal  # a link that comes back (same boot id) is ok again


def test_a_device_that_reboots_mid_run_ends_in_all_off_and_says_so(udp_device):
    drv = UdpDriver("127.0.0.1", udp_device.port, 8)
    drv.configure()
    for _ in range(10):
        drv.send(np.full(8, 0.5))
        time.sleep(0.002)
    assert wait_for(lambda: drv.status().ok)
    udp_device.reboot()  # a power cycle: new boot id, no session
    drv.send(np.full(8, 0.5))  # the rebooted board applies it as a new session ...
    assert wait_for(lambda: drv.status().fatal)
    st = drv.status()
    assert not st.ok and "module 0" in st.message and "rebooted mid-run" in st.message
    n = len(udp_device.received)
    for _ in range(5):
        drv.send(np.full(8, 0.5))  # ... and from then on the driver sends only ALL_OFF
    assert wait_for(lambda: len(udp_device.received) >= n + 5)
    assert all(parse_command(d)[5] for d in udp_device.received[n:])
    assert not udp_device.dev.outputs_on
    assert drv.stats()["fault"].startswith("module 0 of udp://")
    drv.close()


def test_a_second_pc_is_refused_while_the_first_drives(udp_device):
    with UdpDriver("127.0.0.1", udp_device.port, 8) as first:
        stop = threading.Event()

        def drive():
            while not stop.is_set():
                first.send(np.full(8, 0.3))
                time.sleep(1 / 270)
        th = threading.Thread(target=drive, daemon=True)
        th.start()
        try:
            time.sleep(0.05)
            with pytest.raises(ValueError, match="module 0 is in use by session 0x"):
                UdpDriver("127.0.0.1", udp_device.port, 8).configure()
        finally:
            stop.set()
            th.join(1)


def test_modules_of_one_endpoint_get_their_own_coils_and_one_silent_module_fails_the_link():
    dev = UdpDevice([2, 2, 2, 2])
    try:
        drv = open_driver(f"udp://127.0.0.1:{dev.port}?modules=0,1,4,5/2,3,6,7", 8)
        with pytest.raises(ValueError, match="module [01] has 2 coils, the driver sends it 4"):
            drv.configure()  # the endpoint has four modules of 2 coils, not two of 4
        drv = open_driver(f"udp://127.0.0.1:{dev.port}?modules=8", 8)
        with pytest.raises(ValueError, match=r"serves 4 module\(s\) \(ids 0..3\).*addresses 8"):
            drv.configure()
        url = f"udp://127.0.0.1:{dev.port}?modules=0,4/1,5/2,6/3,7"
        with open_driver(url, 8) as drv:
            u = np.arange(8) / 10.0
            drv.send(u)
            assert wait_for(lambda: dev.dev.commands_received == 8)
            # module m drives platform coils m and m + 4, in that order
            np.testing.assert_allclose(dev.dev.activations, [0, .4, .1, .5, .2, .6, .3, .7],
                                       atol=1e-4)
            assert wait_for(lambda: (drv.status(), drv.acked == 8)[1]) and drv.status().ok
            np.testing.assert_allclose(drv.status().currents_a, u * 0.42, atol=0.6e-3)
            # Module 2 stops answering: the whole link is not ok (all coils off).
            dev.handle = lambda data, now, h=dev._answer: [] if data[16] == 2 else h(data, now)
            t0 = time.monotonic()
            while time.monotonic() < t0 + 0.1:
                drv.send(u)
                time.sleep(0.003)
            st = drv.status()
            assert not st.ok and "module 2" in st.message
            acks = [m["acks"] for m in drv.stats()["modules"]]
            assert acks[2] < acks[0]
    finally:
        dev.close()


def test_several_endpoints_as_one_driver():
    a, b = UdpDevice(4), UdpDevice([2, 2])
    try:
        url = (f"udp://127.0.0.1:{a.port}?modules=0-3 "
               f"udp://127.0.0.1:{b.port}?modules=4,5/6,7")
        drv = open_driver(url, 8)
        assert isinstance(drv, ProtocolDriver) and len(drv.links) == 2
        with drv:
            drv.send(np.linspace(0, 0.7, 8))
            assert wait_for(lambda: a.dev.commands_received == 2 and b.dev.commands_received == 4)
            np.testing.assert_allclose(np.concatenate([a.dev.activations, b.dev.activations]),
                                       np.linspace(0, 0.7, 8), atol=1e-4)
        assert not a.dev.outputs_on and not b.dev.outputs_on
    finally:
        a.close()
        b.close()


def serial_device(master_fd, dev, stop):
    """The device side on the pty master: COBS frames in, COBS ACKs out."""
    stream = P.CobsStream()
    os.set_blocking(master_fd, False)
    while not stop.is_set():
        try:
            data = os.read(master_fd, 4096)
        except BlockingIOError:
            time.sleep(0.001)
            continue
        except OSError:
            return
        for f in stream.feed(data):
            ack = dev.receive(f, time.monotonic())
            if ack is not None:
                os.write(master_fd, P.cobs_encode_frame(ack))


def test_serial_driver_over_a_pty_pair():
    pytest.importorskip("serial")
    master, slave = os.openpty()
    path = os.ttyname(slave)
    dev = DeviceEndpoint(8)
    stop = threading.Event()
    th = threading.Thread(target=serial_device, args=(master, dev, stop), daemon=True)
    th.start()
    try:
        drv = open_driver(f"serial://{path}?baud=921600", 8)
        assert isinstance(drv, SerialDriver)
        with drv:
            assert drv.acked == 1
            for k in range(20):
                drv.send(np.full(8, k / 19))
            assert wait_for(lambda: dev.commands_received == 21)
            np.testing.assert_allclose(dev.activations, np.ones(8))
            assert wait_for(lambda: (drv.status(), drv.acked == 21)[1])
        assert wait_for(lambda: not dev.outputs_on)
        assert dev.command_seq_gaps == 0 and dev.rx_errors == 0
    finally:
        stop.set()
        th.join(1)
        os.close(master)
        os.close(slave)


@pytest.mark.parametrize("url, needle", [
    ("foo://x", "unknown driver URL scheme 'foo'"),
    ("/dev/ttyUSB0", "unknown driver URL scheme"),
    ("udp://127.0.0.1", "expected udp://HOST:PORT"),
    ("twin://127.0.0.1:99999", "expected twin://HOST:PORT"),
    ("udp://127.0.0.1:7000?speed=3", "unknown option 'speed'"),
    ("serial:///dev/ttyS0?baud=fast", "baud must be an integer"),
    ("serial:///dev/ttyS0?baud=-1", "baud must be positive"),
    ("serial:///dev/no-such-tty", "cannot open '/dev/no-such-tty'"),
    ("null://?x=1", "unknown option 'x'"),
    ("udp://127.0.0.1:7000?check=maybe", "check must be 0 or 1"),
    ("udp://127.0.0.1:7000?modules=3", "modules=3 must be in 1..255 and divide the 16 coils"),
    ("udp://127.0.0.1:7000?modules=0-7/8-16", "coil 16 is not one of the platform's 0..15"),
    ("udp://127.0.0.1:7000?modules=0-8/8-15", "coil 8 is given twice"),
    ("udp://127.0.0.1:7000?modules=0-7/9-15", "coil 8 belongs to no module"),
    ("udp://127.0.0.1:7000?modules=a,b", "expected a number of modules or coil lists"),
    ("udp://127.0.0.1:7000 udp://127.0.0.1:7001", "each needs modules="),
    ("udp://127.0.0.1:7000?modules=0-7 udp://127.0.0.1:7001?modules=8-14",
     "must cover coils 0..15 once each"),
])
def test_bad_driver_urls(url, needle):
    with pytest.raises(ValueError, match=needle.replace("?", r"\?").replace("(", r"\(")
                       .replace(")", r"\)").replace(".", r"\.")):
        open_driver(url, 16)


def test_driver_factory_kinds():
    assert isinstance(open_driver("null://", 16), NullDriver)
    d = open_driver("twin://127.0.0.1:7000?check=0", 16)
    assert isinstance(d, UdpDriver) and not d.check and d.check_timeout_s == 20.0
    d.close()
    d = open_driver("twin://127.0.0.1:7000?modules=4", 16)
    assert [m.spec.coils for m in d.mods] == [(0, 1, 2, 3), (4, 5, 6, 7), (8, 9, 10, 11),
                                              (12, 13, 14, 15)]
    d.close()
