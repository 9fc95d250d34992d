"""The PC side (``magman run``) against a coil-module device written from docs/protocol.md alone.

``tests/independent_device.py`` is that device (no magman import). The first tests
check it against the specification's own hex examples and rules (so a failure of
the integration tests below is the PC's or the specification's, not a slip of the
device); the integration tests then run ``magman run`` as a subprocess against it,
read the device's JSON-lines log of what it applied, and the run's ``--json``
report. Bounds asserted are the specification's: ``ACK_TIMEOUT_S`` (§9) measured on
the PC's own clock (the ``host_time_us`` it stamps into every COMMAND) and the
0.5 s exit after an ERROR reply.
"""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
import zlib
from pathlib import Path

import pytest

import independent_device as dev

# reads the wall clock (deadlines of a real-time loop): make test runs it alone
pytestmark = pytest.mark.realtime

ROOT = Path(__file__).resolve().parents[1]
DEVICE = Path(__file__).with_name("independent_device.py")
BOOT = 0x1D2C3B4A
SESSION = 0xA1B2C3D4
ACK_TIMEOUT_US = 50_000  # §9 / §15


def hx(s: str) -> bytes:
    return bytes.fromhex(s.replace("\n", " "))


# §13, copied from docs/protocol.md
EX_CMD = hx("4d 02 01 00 01 00 00 00 d4 c3 b2 a1 78 56 34 12 00 00 04 00 00 00 00 80 ff ff 00 40"
            " 3a ca 27 db")
EX_CMD_COBS = hx("04 4d 02 01 02 01 01 01 09 d4 c3 b2 a1 78 56 34 12 01 02 04 01 01 01 04 80 ff"
                 " ff 06 40 3a ca 27 db 00")
EX_CMD_M2 = hx("4d 02 01 00 01 00 00 00 d4 c3 b2 a1 78 56 34 12 02 00 04 00 00 00 00 80 ff ff 00"
               " 40 a5 54 1c 37")
EX_ALL_OFF = hx("4d 02 01 01 02 00 00 00 d4 c3 b2 a1 00 5a 34 12 00 00 04 00 00 00 00 00 00 00 00"
                " 00 b0 b5 95 68")
EX_ACK = hx("4d 02 02 00 07 00 00 00 d4 c3 b2 a1 01 00 00 00 78 56 34 12 4a 3b 2c 1d 00 0c 00 00"
            " 04 00 00 00 d2 00 a4 01 69 00 e4 dc 95 00")
EX_ERR_VERSION = hx("4d 02 08 00 01 00 00 00 01 ff 02 02 4a 3b 2c 1d 01 00 00 00 4d 01 01 00 01 00"
                    " 00 00 78 56 34 12 04 00 00 00 26 57 91 9a")
EX_ERR_COILS = hx("4d 02 08 00 02 00 00 00 05 00 02 02 4a 3b 2c 1d 10 00 00 00 4d 02 01 00 01 00 00"
                  " 00 d4 c3 b2 a1 78 56 34 12 ba 26 0d d1")
EX_POSITIONS = hx("4d 02 03 00 03 00 00 00 40 42 0f 00 00 00 00 00 34 a8 0f 00 00 00 00 00 01 00"
                  " 00 00 0a d7 a3 3c 8f c2 75 bc 50 9e 61 24")
EX_LEGACY_PROBE = hx("4d 01 01 01 00 00 00 40 d4 c3 b2 a1 04 00 00 00 00 00 00 00 00 00 85 71 3d"
                     " cb")
EX_V1_CMD = hx("4d 01 01 00 01 00 00 00 78 56 34 12 04 00 00 00 00 80 ff ff 00 40 14 1b e2 ba")
CODES = [0, 32768, 65535, 16384]


def crc32_bitwise(data: bytes) -> int:
    """CRC-32/ISO-HDLC from its definition in §2 (reflected polynomial, bit by bit)."""
    crc = 0xFFFFFFFF
    for b in data:
        crc ^= b
        for _ in range(8):
            crc = (crc >> 1) ^ (0xEDB88320 if crc & 1 else 0)
    return crc ^ 0xFFFFFFFF


# --- the device against the specification's examples ---------------------------------
def test_crc_definition_and_every_example_crc() -> None:
    assert crc32_bitwise(b"123456789") == 0xCBF43926 == zlib.crc32(b"123456789")
    documented = {EX_CMD: 0xDB27CA3A, EX_CMD_M2: 0x371C54A5, EX_ALL_OFF: 0x6895B5B0,
                  EX_ACK: 0x0095DCE4, EX_ERR_VERSION: 0x9A915726, EX_ERR_COILS: 0xD10D26BA,
                  EX_POSITIONS: 0x24619E50, EX_LEGACY_PROBE: 0xCB3D7185}
    for frame, crc in documented.items():
        assert struct.unpack("<I", frame[-4:])[0] == crc == crc32_bitwise(frame[:-4])
    assert dev.crc_ok(EX_V1_CMD)


def test_device_encodes_the_documented_frames() -> None:
    from cobs import cobs

    assert dev.command_frame(1, SESSION, 0x12345678, 0, CODES) == EX_CMD
    assert len(EX_CMD) == 24 + 2 * 4
    assert cobs.encode(EX_CMD) + b"\0" == EX_CMD_COBS
    assert dev.command_frame(1, SESSION, 0x12345678, 2, CODES) == EX_CMD_M2
    assert dev.command_frame(2, SESSION, 0x12345A00, 0, [0] * 4, all_off=True) == EX_ALL_OFF
    assert dev.v1_command_frame(0x40000000, SESSION, [0] * 4, all_off=True) == EX_LEGACY_PROBE
    assert dev.v1_command_frame(1, 0x12345678, CODES) == EX_V1_CMD
    assert dev.error_frame(1, 1, 0xFF, 2, 2, BOOT, 1, EX_V1_CMD) == EX_ERR_VERSION
    assert dev.error_frame(2, 5, 0, 2, 2, BOOT, 16, EX_CMD) == EX_ERR_COILS


def test_device_answers_the_documented_command_with_the_documented_ack() -> None:
    ep = dev.Endpoint([4], boot_id=BOOT)
    ep.modules[0].ack_counter = 6  # the example is ACK 7
    (out,) = ep.handle(EX_CMD, now=10.0, sender="pc")
    assert out.frame == EX_ACK and out.dest == "pc"
    assert ep.modules[0].codes == CODES


def test_device_answers_the_documented_errors() -> None:
    ep = dev.Endpoint([16], boot_id=BOOT)
    (e1,) = ep.handle(EX_V1_CMD, now=1.0)
    assert e1.frame == EX_ERR_VERSION
    (e2,) = ep.handle(EX_CMD, now=1.1)  # a 4-coil command to a 16-coil module
    assert e2.frame == EX_ERR_COILS
    assert ep.rx_errors == 2 and not ep.modules[0].on


def test_device_rejection_steps_reasons_and_details() -> None:
    ep = dev.Endpoint([4, 4], boot_id=BOOT)
    cmd = dev.command_frame

    def reason(frame: bytes) -> tuple[int, int, int] | None:
        outs = ep.handle(frame, now=1.0)
        if not outs:
            return None
        e = dev.parse_error(outs[0].frame)
        assert e["crc_ok"] and e["length"] == 40 and e["echo"] == frame[:16].ljust(16, b"\0")
        return e["reason"], e["module"], e["detail"]

    good = cmd(1, SESSION, 0, 0, CODES)
    assert reason(good[:-1] + bytes([good[-1] ^ 1])) is None  # CRC: no answer
    assert reason(b"\x4d\x02\x01") is None
    assert reason(dev.seal(b"\x4e" + good[1:-4])) is None  # magic
    assert reason(dev.seal(b"\x4d\x03" + good[2:-4])) == (1, 0xFF, 3)
    assert reason(dev.error_frame(1, 1, 0xFF, 2, 2, 1, 1, b"")) is None  # no error loops
    assert reason(dev.seal(b"\x4d\x02\x02" + good[3:-4])) == (2, 0xFF, 2)
    assert reason(cmd(1, SESSION, 0, 0, CODES, n_coils=5)) == (3, 0xFF, 32)
    assert reason(cmd(1, SESSION, 0, 2, CODES)) == (4, 0xFF, 2)
    assert reason(cmd(1, SESSION, 0, 1, CODES, flags=0x02)) == (6, 1, 3)
    assert reason(cmd(1, SESSION, 0, 1, CODES, reserved=1)) == (6, 1, 17)
    assert reason(cmd(1, 0, 0, 1, CODES)) == (6, 1, 8)
    assert reason(cmd(1, SESSION, 0, 1, CODES[:3])) == (5, 1, 4)
    assert ep.rx_errors == 12 and all(m.session == 0 for m in ep.modules)


def test_device_sessions_all_off_watchdog_and_busy() -> None:
    ep = dev.Endpoint([4], boot_id=BOOT)
    m = ep.modules[0]

    def ack(outs: list) -> dict:
        (o,) = outs
        return dev.parse_ack(o.frame)

    a = ack(ep.handle(dev.command_frame(5, SESSION, 100, 0, CODES), 1.0))
    assert a["status"] & dev.ST_NEW_SESSION and a["cmd_seq"] == 5 and a["host_time_us"] == 100
    assert ep.handle(dev.command_frame(5, SESSION, 101, 0, [9] * 4), 1.01) == []  # stale
    assert ep.handle(dev.command_frame(4, SESSION, 102, 0, [9] * 4), 1.02) == []  # reordered
    assert m.codes == CODES and m.commands_stale == 2
    ack(ep.handle(dev.command_frame(8, SESSION, 103, 0, [7] * 4), 1.03))
    assert m.command_seq_gaps == 2 and m.codes == [7] * 4
    # ALL_OFF with an old seq: obeyed, acknowledged, last_seq kept
    a = ack(ep.handle(dev.command_frame(3, SESSION, 104, 0, [0] * 4, all_off=True), 1.04))
    assert a["status"] & dev.ST_OUTPUTS_OFF and not m.on and m.last_seq == 8
    ack(ep.handle(dev.command_frame(9, SESSION, 105, 0, [7] * 4), 1.05))
    # a second PC while the session is live: refused; its ALL_OFF still switches off
    (busy,) = ep.handle(dev.command_frame(1, 77, 0, 0, [1] * 4), 1.06)
    e = dev.parse_error(busy.frame)
    assert (e["reason"], e["module"], e["detail"]) == (7, 0, SESSION) and m.codes == [7] * 4
    (busy,) = ep.handle(dev.command_frame(1, 77, 0, 0, [0] * 4, all_off=True), 1.07)
    assert dev.parse_error(busy.frame)["reason"] == 7 and not m.on
    # watchdog: 50 ms after the last applied command (1.05), not after the refused ones
    ack(ep.handle(dev.command_frame(10, SESSION, 106, 0, [7] * 4), 1.08))
    ep.tick(1.08 + dev.WATCHDOG_S - 1e-6)
    assert m.on
    ep.tick(1.08 + dev.WATCHDOG_S)
    assert not m.on
    # the old session is idle: the next PC's first frame starts a new session
    a = ack(ep.handle(dev.command_frame(1, 78, 0, 0, [2] * 4), 1.2))
    assert a["status"] & dev.ST_NEW_SESSION and a["status"] & dev.ST_WATCHDOG_TRIPPED
    assert a["session"] == 78 and m.codes == [2] * 4
    # a version-1 ALL_OFF (the legacy probe) stops every module of a v2 endpoint
    (e,) = ep.handle(EX_LEGACY_PROBE, 1.21)
    assert dev.parse_error(e.frame)["reason"] == 1 and not m.on


def test_version_1_firmware_mode_answers_the_legacy_probe_with_a_v1_ack() -> None:
    ep = dev.Endpoint([4], boot_id=BOOT)
    ep.speak = 1
    assert ep.handle(EX_CMD, 1.0) == []  # a v1 device drops v2 frames without an answer
    (o,) = ep.handle(EX_LEGACY_PROBE, 1.01)
    a = o.frame
    assert len(a) == 26 + 2 * 4 and a[:3] == b"\x4d\x01\x02" and dev.crc_ok(a)
    cmd_seq, host_time, status = struct.unpack_from("<IIB", a, 8)
    assert (cmd_seq, host_time, status & dev.ST_OUTPUTS_OFF) == (0x40000000, SESSION, 1)
    assert struct.unpack_from("<H", a, 20)[0] == 4
    assert ep.handle(EX_LEGACY_PROBE, 1.02) == []  # v1: not newer, dropped


def test_device_reboot_draws_a_new_boot_id_and_forgets_the_session() -> None:
    ep = dev.Endpoint([4], boot_id=BOOT)
    ep.handle(dev.command_frame(1, SESSION, 0, 0, CODES), 1.0)
    ep.reboot(1.001)
    (o,) = ep.handle(dev.command_frame(2, SESSION, 0, 0, CODES), 1.002)
    a = dev.parse_ack(o.frame)
    assert a["boot_id"] not in (0, BOOT) and a["seq"] == 1 and a["status"] & dev.ST_NEW_SESSION


# --- processes ---------------------------------------------------------------------------
def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT / "src"), env.get("PYTHONPATH", "")])
    return env


class Device:
    """tests/independent_device.py as a process, its control port and its log."""

    def __init__(self, tmp: Path, *args: str) -> None:
        self.log_path = tmp / f"device-{time.monotonic_ns()}.jsonl"
        self.proc = subprocess.Popen(
            [sys.executable, str(DEVICE), *args, "--json-log", str(self.log_path)],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.hello = json.loads(self.proc.stdout.readline())
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.settimeout(2.0)

    @property
    def url(self) -> str:
        if self.hello["serial"]:
            return f"serial://{self.hello['serial']}?baud=921600"
        return f"udp://127.0.0.1:{self.hello['udp']}"

    def control(self, **req: object) -> dict:
        self.sock.sendto(json.dumps(req).encode(), ("127.0.0.1", self.hello["control"]))
        ans = json.loads(self.sock.recv(1 << 20))
        assert ans["ok"], ans
        return ans

    def events(self, ev: str | None = None, **match: object) -> list[dict]:
        out = []
        for line in self.log_path.read_text().splitlines():
            e = json.loads(line)
            if (ev is None or e["ev"] == ev) and all(e.get(k) == v for k, v in match.items()):
                out.append(e)
        return out

    def close(self) -> None:
        alive = self.proc.poll() is None
        self.proc.send_signal(signal.SIGTERM)
        try:
            _, err = self.proc.communicate(timeout=5)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            _, err = self.proc.communicate()
        self.sock.close()
        assert alive and self.proc.returncode == 0 and not err, f"the device failed: {err}"


@pytest.fixture(scope="module")
def camera(tmp_path_factory: pytest.TempPathFactory):
    """A `magman twin serve` used for its CAMERA only (TCP); nothing drives its device."""
    port = _free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "magman.cli", "twin", "serve", "natural_oscillation", "--port",
         str(port), "--duration", "600"], env=_env(), stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE, text=True)
    line = proc.stderr.readline()  # "magman twin: serving ..." once it listens
    assert "serving" in line, line
    yield f"twin://127.0.0.1:{port}"
    proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(10)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def _free_port() -> int:
    while True:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as u:
            u.bind(("127.0.0.1", 0))
            port = u.getsockname()[1]
            with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as t:
                try:
                    t.bind(("127.0.0.1", port))
                except OSError:
                    continue
            return port


@pytest.fixture
def device(tmp_path: Path):
    made: list[Device] = []

    def make(*args: str) -> Device:
        d = Device(tmp_path, *args)
        made.append(d)
        return d

    yield make
    for d in made:
        d.close()


class Run:
    """`magman run` as a subprocess: exit code, report, stderr, its exit time (monotonic).

    Output goes to files and one thread only waits for the process, so ``t_exit`` is
    when the process ended (not when a child that inherited its pipes let go).
    """

    _n = 0

    def __init__(self, source: str, driver: str, duration: float = 1.0,
                 *extra: str) -> None:
        Run._n += 1
        base = Path("/tmp") / f"magman-run-{os.getpid()}-{Run._n}"
        self._out, self._err = open(f"{base}.out", "w+"), open(f"{base}.err", "w+")  # noqa: SIM115
        self.t_start = time.monotonic()
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "magman.cli", "run", "natural_oscillation", "--source",
             source, "--driver", driver, "--duration", str(duration), "--json", *extra],
            env=_env(), stdout=self._out, stderr=self._err, text=True)
        self.t_exit: float | None = None
        self._t = threading.Thread(target=self._wait, daemon=True)
        self._t.start()

    def _wait(self) -> None:
        # also stamp when the one-line error reached stderr (5 ms polls), to tell the
        # report's latency from the process's teardown
        self.t_error_line: float | None = None
        while self.proc.poll() is None:
            if self.t_error_line is None and "error" in Path(self._err.name).read_text():
                self.t_error_line = time.monotonic()
            time.sleep(0.005)
        self.t_exit = time.monotonic()

    def wait(self, timeout: float = 60.0) -> Run:
        self._t.join(timeout)
        assert self.t_exit is not None, "magman run did not exit"
        self._out.seek(0)
        self._err.seek(0)
        self.out, self.err = self._out.read(), self._err.read()
        self._out.close()
        self._err.close()
        return self

    @property
    def rc(self) -> int:
        return self.proc.returncode

    @property
    def report(self) -> dict:
        return json.loads(self.out)

    def describe(self) -> str:
        return f"rc={self.rc}\nstderr:\n{self.err}\nstdout:\n{self.out[:3000]}"


def _sessions(d: Device) -> dict[int, list[dict]]:
    out: dict[int, list[dict]] = {}
    for e in d.events("apply"):
        out.setdefault(e["session"], []).append(e)
    return out


def _rel_us(ht_us: int, ref_us: int) -> int:
    """``ht_us - ref_us`` on the PC's wrapping u32 µs clock, signed."""
    return ((ht_us - ref_us + (1 << 31)) & 0xFFFFFFFF) - (1 << 31)


def _off_window(applied: list[dict], ht_fault_us: int, ht_end_us: int | None = None) -> list:
    """The commands the PC must have sent as ALL_OFF, judged on its own clock (§9).

    The first command whose ACK is missing (or not accepted, or late) was sent at
    ``ht_fault_us``; from ``ht_fault_us + ACK_TIMEOUT_S`` on the module is not ok and
    every module gets ALL_OFF. The PC stamps a command when it sends it, after
    deciding it, so the first command stamped past the deadline may have been decided
    just before it: every later one up to ``ht_end_us`` (the first command answered
    normally again, itself decided before its ACK) must be ALL_OFF.
    """
    late = [e for e in applied if _rel_us(e["host_time_us"], ht_fault_us) > ACK_TIMEOUT_US
            and (ht_end_us is None or _rel_us(e["host_time_us"], ht_end_us) <= 0)]
    return late[1:]


# --- the device's own rule over the wire, the test as the PC ------------------------
def test_all_off_with_an_old_seq_switches_the_running_device_off(device) -> None:
    d = device("--udp", "0", "--modules", "2", "--coils-per-module", "4")
    pc = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    pc.settimeout(1.0)
    addr = ("127.0.0.1", d.hello["udp"])
    for mod in (0, 1):
        pc.sendto(dev.command_frame(100, SESSION, 1, mod, CODES), addr)
        assert dev.parse_ack(pc.recv(600))["cmd_seq"] == 100
    assert [m["on"] for m in d.control(op="state")["modules"]] == [True, True]
    pc.sendto(dev.command_frame(7, SESSION, 2, 1, [0] * 4, all_off=True), addr)  # old seq 7
    a = dev.parse_ack(pc.recv(600))
    assert a["cmd_seq"] == 7 and a["module"] == 1 and a["status"] & dev.ST_OUTPUTS_OFF
    state = d.control(op="state")["modules"]
    assert [m["on"] for m in state] == [True, False] and state[1]["last_seq"] == 100
    pc.close()


# --- integration: magman run against the independent device --------------------------
def test_two_consecutive_runs_drive_one_powered_device(device, camera) -> None:
    d = device("--udp", "0", "--modules", "1", "--coils-per-module", "16")
    runs = [Run(camera, d.url).wait(), Run(camera, d.url).wait()]
    for r in runs:
        assert r.rc == 0, r.describe()
    sessions = _sessions(d)
    assert len(sessions) == 2, sorted(sessions)
    for r, (sid, applied) in zip(runs, sessions.items(), strict=True):
        stats = r.report["driver_stats"]
        assert int(stats["session"], 16) == sid
        assert d.events("stale", session=sid) == []
        drive = [e for e in applied if not e["all_off"]]
        # the first applied command of the session opened it (NEW_SESSION) and the
        # first control ticks that followed were applied with non-zero codes
        assert applied[0]["new_session"] and applied[0]["all_off"]  # the probe
        assert drive and drive[0]["seq"] <= applied[0]["seq"] + 3, [e["seq"] for e in applied[:6]]
        assert any(any(e["codes"]) for e in drive[:3])
        # every command applied (none stale, none lost on loopback) and acknowledged, but
        # for the ACKs of the closing ALL_OFFs that may arrive after the 20 ms close wait
        assert stats["commands_sent"] == len(applied)
        assert stats["commands_sent"] - 2 <= stats["acks"] <= stats["commands_sent"]
        # stop path: the run ended in ALL_OFF commands, after its last driving command
        assert applied[-1]["all_off"] and applied[-2]["all_off"]
        assert not any(any(e["codes"]) for e in applied if e["seq"] > drive[-1]["seq"])


def test_module_coil_lists_quantisation_and_acks_without_currents(device, camera,
                                                                 tmp_path: Path) -> None:
    """§9 ``?modules=`` lists (each module's coils in its own order, here of 4 and 12
    coils) and §3's quantisation, against the run's own record of its activations; the
    device measures no current (34-byte ACKs)."""
    np = pytest.importorskip("numpy")
    d = device("--udp", "0", "--coils", "4,12", "--no-currents")
    lists = [[3, 2, 1, 0], list(range(4, 16))]
    url = d.url + "?modules=" + "/".join(",".join(map(str, c)) for c in lists)
    r = Run(camera, url, 1.0, "--record", str(tmp_path / "run.mcap")).wait()
    assert r.rc == 0, r.describe()
    assert [m["acks"] > 0 for m in r.report["driver_stats"]["modules"]] == [True, True]
    rec = np.load(tmp_path / "run.npz")
    u, all_off = rec["activations"], rec["all_off"]
    q = np.rint(np.clip(np.nan_to_num(u, nan=0.0, posinf=0.0, neginf=0.0), 0, 1) * 65535)
    by_seq: dict[int, dict[int, dict]] = {}
    for e in d.events("apply"):
        by_seq.setdefault(e["seq"], {})[e["m"]] = e
    first = min(by_seq)

    def tick_matches(k: int, seq: int) -> bool:
        cmds = by_seq.get(seq, {})
        return len(cmds) == 2 and all(
            cmds[m]["all_off"] == bool(all_off[k])
            and (all_off[k] or cmds[m]["codes"] == [int(q[k, c]) for c in lists[m]])
            for m in (0, 1))

    # tick k is the command `first + offset + k` (the probe's ALL_OFFs come first):
    # exactly one offset explains every tick's codes on both modules
    offsets = [o for o in range(6)
               if all(tick_matches(k, first + o + k) for k in range(len(u)))]
    assert len(offsets) == 1 and len(u) > 100 and q.any(), (offsets, len(u))


def _first_error_sent(d: Device, echo_version: int | None = None) -> dict:
    errs = [e for e in d.events("error")
            if echo_version is None or e["echo_version"] == echo_version]
    assert errs, d.events()[:20]
    return errs[0]


def _one_error_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert "Traceback" not in err, err
    errors = [ln for ln in lines if "error" in ln.lower()]
    assert len(errors) == 1, err
    return errors[0]


def _exit_after(r: Run, t_reply: float) -> str:
    line_s = None if r.t_error_line is None else round(r.t_error_line - t_reply, 3)
    return f"exit {r.t_exit - t_reply:.3f} s, error line {line_s} s after the reply"


def test_future_version_device_exit_2_naming_both_versions(device, camera) -> None:
    d = device("--udp", "0", "--modules", "1", "--coils-per-module", "16", "--speak", "4",
               "--speak-min", "3")
    r = Run(camera, d.url).wait()
    assert r.rc == 2, r.describe()
    line = _one_error_line(r.err)
    assert re.search(r"\b3\.\.4\b", line) and re.search(r"\b2\b", line), line
    sent = _first_error_sent(d, echo_version=2)
    assert sent["reason"] == "BAD_VERSION"
    # "stops at once" (§9): the one-line error is out within 0.5 s of the reply
    # (10 ms for this test's 5 ms polls of stderr and the device log's stamp)
    assert r.t_error_line - sent["t"] < 0.5 + 0.010, (_exit_after(r, sent["t"]), line)


# The whole process, teardown included: bad input ends the process without the
# interpreter's finalisation (magman.cli.console_main), which took 0.6-0.9 s at load 8.
def test_wrong_version_process_exits_within_half_a_second_of_the_error(device, camera) -> None:
    d = device("--udp", "0", "--modules", "1", "--coils-per-module", "16", "--speak", "3")
    r = Run(camera, d.url).wait()
    assert r.rc == 2, r.describe()
    sent = _first_error_sent(d, echo_version=2)
    # exit, the process's own teardown included; 10 ms for the 5 ms polls and the stamp
    assert r.t_exit - sent["t"] < 0.5 + 0.010, _exit_after(r, sent["t"])


@pytest.mark.slow
def test_version_1_device_exit_2_naming_both_versions(device, camera) -> None:
    d = device("--udp", "0", "--modules", "1", "--coils-per-module", "16", "--speak", "1")
    r = Run(camera, d.url).wait()
    assert r.rc == 2, r.describe()
    line = _one_error_line(r.err)
    assert re.search(r"version 1\b", line) and re.search(r"version 2\b", line), line
    acks = d.events("v1_ack")
    assert acks, d.events()[:20]
    assert r.t_error_line - acks[0]["t"] < 0.5 + 0.010, (_exit_after(r, acks[0]["t"]), line)


@pytest.mark.slow
def test_wrong_coil_count_exit_2_naming_module_reason_detail(device, camera) -> None:
    d = device("--udp", "0", "--modules", "1", "--coils-per-module", "8")
    r = Run(camera, d.url).wait()
    assert r.rc == 2, r.describe()
    line = _one_error_line(r.err)
    sent = _first_error_sent(d, echo_version=2)
    assert sent["reason"] == "BAD_COIL_COUNT"
    assert "module 0" in line and re.search(r"\b8\b", line), line
    assert r.t_error_line - sent["t"] < 0.5 + 0.010, (_exit_after(r, sent["t"]), line)


def test_four_modules_one_silent_takes_every_module_off(device, camera) -> None:
    d = device("--udp", "0", "--modules", "4", "--coils-per-module", "4")
    d.control(op="arm", module=2, after=80, set={"silent": True})
    r = Run(camera, d.url + "?modules=4", 1.5).wait()
    drops = d.events("silent_drop", m=2)
    assert drops, r.describe()
    ht_fault = drops[0]["host_time_us"]
    t_silent = drops[0]["t"]
    sessions = _sessions(d)
    assert len(sessions) == 1
    (applied,) = sessions.values()
    for mod in (0, 1, 3):
        mine = [e for e in applied if e["m"] == mod]
        window = _off_window(mine, ht_fault)
        assert len(window) >= 10, r.describe()
        on = [(e["seq"], e["host_time_us"] - ht_fault) for e in window if not e["all_off"]]
        assert on == [], f"module {mod} still driven after the liveness deadline: {on[:5]}"
    # the silent module's own watchdog switched it off (the device's side)
    trips = [e for e in d.events("watchdog", m=2) if e["t"] >= t_silent - dev.WATCHDOG_S]
    assert trips, d.events("off", m=2)
    text = r.err + json.dumps(r.report.get("driver_message"))
    assert re.search(r"module 2\b", text), r.describe()
    assert r.report["driver_ok_at_end"] is False
    stats = {m["module"]: m for m in r.report["driver_stats"]["modules"]}
    assert stats[2]["acks"] < stats[0]["acks"]


def _forged_run(d: Device, camera: str, phases: list[tuple[str, dict, int, bool]],
                duration: float) -> tuple[Run, list[dict]]:
    """Script module 0's ACKs: ``(count, knobs, after, is_fault)`` steps; run.

    Returns the fired steps, each with ``ht_first`` (the host time of the first command
    answered under its knobs) and ``fault``.
    """
    for count, knobs, after, _ in phases:
        d.control(op="arm", module=0, after=after, count=count, set=knobs)
    r = Run(camera, d.url, duration).wait()
    fired = d.events("armed_fired")
    assert len(fired) == len(phases), (fired, r.describe())
    (applied,) = _sessions(d).values()
    for f, (_, _, _, fault) in zip(fired, phases, strict=True):
        nxt = [e for e in applied if _rel_us(e["seq"], f["after_seq"]) > 0]
        f["ht_first"] = nxt[0]["host_time_us"] if nxt else None
        f["fault"] = fault
    return r, fired


def _assert_off_in_phases(d: Device, fired: list[dict], r: Run) -> None:
    """In every fault phase, every module went to ALL_OFF by the liveness deadline."""
    (applied,) = _sessions(d).values()
    for i, f in enumerate(fired):
        if not f["fault"]:
            continue
        end = fired[i + 1]["ht_first"] if i + 1 < len(fired) else None
        window = _off_window(applied, f["ht_first"], end)
        assert len(window) >= 5, (f, r.describe())
        on = [e["seq"] for e in window if not e["all_off"]]
        assert on == [], f"driven on {f['set']} ACKs after the liveness deadline: {on[:5]}"


def test_forged_acks_are_not_liveness(device, camera) -> None:
    d = device("--udp", "0", "--modules", "1", "--coils-per-module", "16")
    forged = ["seq_ahead_1000", "seq_behind_50", "stale_host_time", "wrong_session"]
    phases: list[tuple[str, dict, int, bool]] = []
    for i, mode in enumerate(forged):
        phases.append(("driving" if i == 0 else "any", {"ack_mode": mode}, 60, True))
        phases.append(("any", {"ack_mode": "normal"}, 40, False))
    r, fired = _forged_run(d, camera, phases, 2.2)
    _assert_off_in_phases(d, fired, r)
    n_forged = len([e for e in d.events("ack") if e["mode"] in forged])
    stats = r.report["driver_stats"]
    assert stats["acks_rejected"] >= n_forged, (n_forged, stats)
    assert stats["acks"] <= stats["commands_sent"] - n_forged


def test_late_and_duplicated_acks_are_not_liveness(device, camera) -> None:
    d = device("--udp", "0", "--modules", "1", "--coils-per-module", "16")
    phases = [("driving", {"ack_mode": "duplicate"}, 40, False),   # every ACK twice: alive
              ("any", {"ack_mode": "replay_last"}, 60, True),      # copies of an old ACK only
              ("any", {"ack_mode": "normal"}, 60, False),
              ("any", {"ack_mode": "replay_behind_50"}, 60, True),  # good ACK, 50 commands old
              ("any", {"ack_mode": "normal"}, 60, False),
              ("any", {"ack_delay_s": 0.3}, 40, True)]             # 300 ms late to the end
    r, fired = _forged_run(d, camera, phases, 2.2)
    (applied,) = _sessions(d).values()
    # duplicated ACKs of answered commands keep the link alive and count once per command
    dup_end = fired[1]["ht_first"]
    dup = [e for e in applied if fired[0]["ht_first"] <= e["host_time_us"] < dup_end]
    assert dup and not any(e["all_off"] for e in dup[:-1])
    _assert_off_in_phases(d, fired, r)
    stats = r.report["driver_stats"]
    n_dup = len([e for e in d.events("ack") if e.get("copy") == 2])
    assert stats["acks_duplicate"] >= n_dup + 1, (n_dup, stats)
    assert stats["acks_late"] >= 1, stats
    assert stats["acks"] <= stats["commands_sent"], stats
    assert r.report["driver_ok_at_end"] is False, r.describe()


@pytest.mark.slow
def test_reboot_mid_run_ends_the_run_in_all_off(device, camera) -> None:
    d = device("--udp", "0", "--modules", "1", "--coils-per-module", "16")
    d.control(op="arm", module=0, after=60, set={"reboot": "endpoint"})
    r = Run(camera, d.url, 3.0).wait()
    assert r.rc == 1, r.describe()
    (reboot,) = d.events("reboot")
    old, new = reboot["old_boot_ids"][0], reboot["boot_id"]
    err = r.err.lower()
    assert "rebooted" in err and f"{new:x}" in err and f"{old:x}" in err, r.err
    after = [e for e in d.events("apply") if e["t"] > reboot["t"]]
    assert after and after[0]["new_session"]
    assert all(e["all_off"] for e in after[1:]), [e["seq"] for e in after if not e["all_off"]]


@pytest.mark.slow
def test_error_after_the_probe_is_a_latched_fault_all_off_everywhere(device, camera) -> None:
    d = device("--udp", "0", "--modules", "2", "--coils-per-module", "8")
    d.control(op="arm", module=1, after=60, set={"refuse": True})
    r = Run(camera, d.url + "?modules=2", 3.0).wait()
    assert r.rc == 1, r.describe()
    (busy,) = d.events("refused")[:1]
    assert re.search(r"module 1\b", r.err) and f"{dev.FOREIGN_SESSION:x}" in r.err.lower(), r.err
    assert r.report["stopped_by"] == "driver fault" and r.report["driver_stats"]["fault"]
    # from the first command after the ERROR reached the PC, every command is ALL_OFF; the
    # commands of the tick in flight when it arrived may still drive
    after = [e for e in d.events("apply") if e["t"] > busy["t"]]
    assert after, r.describe()
    first_tick = after[0]["seq"]
    on = [(e["m"], e["seq"]) for e in after if e["seq"] > first_tick and not e["all_off"]]
    assert on == [], on[:5]


@pytest.mark.slow
def test_module_in_use_at_the_probe_exit_2_naming_the_session(device, camera) -> None:
    d = device("--udp", "0", "--modules", "1", "--coils-per-module", "16")
    d.control(op="set", module=0, refuse=True)  # another PC's session holds the module
    r = Run(camera, d.url).wait()
    assert r.rc == 2, r.describe()
    line = _one_error_line(r.err)
    assert "module 0" in line and f"{dev.FOREIGN_SESSION:x}" in line.lower(), line
    # §9: SESSION_BUSY is waited out for two more probe rounds before it is named
    assert len(d.events("refused")) >= 3, d.events("refused")
    assert d.events("apply") == []


@pytest.mark.slow
def test_serial_device_driven_then_sigterm_ends_in_all_off(device, camera) -> None:
    d = device("--serial", "--modules", "1", "--coils-per-module", "16")
    r = Run(camera, d.url, 20.0)
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and len(d.events("apply")) < 100:
        time.sleep(0.05)
    t_term = time.monotonic()
    r.proc.send_signal(signal.SIGTERM)
    r.wait()
    (applied,) = _sessions(d).values()
    drive = [e for e in applied if not e["all_off"]]
    assert len(drive) >= 90, r.describe()
    assert any(any(e["codes"]) for e in drive[:3])
    tail = [e for e in applied if e["t"] >= t_term]
    assert tail and tail[-1]["all_off"], r.describe()
    last_drive = drive[-1]["seq"]
    assert all(e["all_off"] for e in applied if e["seq"] > last_drive)
    stats = r.report["driver_stats"]
    assert stats["acks"] >= len(applied) - 2, stats


@pytest.mark.slow
def test_two_consecutive_runs_drive_one_twin(tmp_path: Path) -> None:
    port = _free_port()
    twin = subprocess.Popen(
        [sys.executable, "-m", "magman.cli", "twin", "serve", "natural_oscillation", "--port",
         str(port), "--duration", "120", "--json"], env=_env(), stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True)
    try:
        assert "serving" in twin.stderr.readline()
        url = f"twin://127.0.0.1:{port}"
        runs = [Run(url, url).wait(), Run(url, url).wait()]
    finally:
        twin.send_signal(signal.SIGTERM)
        out, _ = twin.communicate(timeout=20)
    rep = json.loads(out)
    for r in runs:
        assert r.rc == 0, r.describe()
        assert r.report["driver_ok_at_end"] and r.report["driver_stats"]["acks"] > 0, r.describe()
    # both sessions started on the twin and every command of both was applied (the ACK
    # counts are not asserted: once, at load 10, a run counted 262 ACKs of 273 commands)
    sent = sum(r.report["driver_stats"]["commands_sent"] for r in runs)
    assert rep["sessions"] == 2 and rep["commands_stale"] == 0, rep
    assert rep["commands_received"] == sent and rep["truth"]["mean_activation"] > 0, rep
