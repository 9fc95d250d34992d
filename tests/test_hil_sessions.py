"""Protocol version 2 end to end: ``magman twin serve`` and ``magman run`` as separate processes.

A twin stays "powered" between runs, as a module board does when the PC process
restarts: every run must be a new session that drives the coils from its first
ticks; a twin serving four modules is driven module by module; a board that is
power-cycled mid-run ends the run with all coils off and a message that says so.
"""

import json
import signal
import socket
import time

import pytest

from magman import protocol as P
from twin_helpers import TwinProcess, magman, wait_json

# reads the wall clock (deadlines of a real-time loop): make test runs it alone
pytestmark = pytest.mark.realtime


def run_json(*args: str) -> tuple[int, dict | None, str]:
    return wait_json(magman("run", *args, "--json"))


def test_two_consecutive_runs_against_one_twin_both_drive_from_their_first_ticks():
    twin = TwinProcess(duration=120)
    try:
        runs = [run_json("--twin", f"127.0.0.1:{twin.port}", "--duration", "1.5")
                for _ in range(2)]
        twin.proc.send_signal(signal.SIGTERM)
        rep = twin.report()
    finally:
        twin.kill()
    why = json.dumps({"runs": [r[1] and r[1]["driver_stats"] for r in runs], "twin": {
        k: v for k, v in rep.items() if k != "truth"}})
    for rc, r, err in runs:
        assert rc == 0, err
        d = r["driver_stats"]
        # Every command of the run, from its first tick, was applied and acknowledged in
        # this run's session (late or not: a loaded machine may delay the twin).
        assert d["acks"] == d["commands_sent"] == r["commands_sent"], why
        assert d["acks_rejected"] == 0 and d["fault"] is None, why
        assert d["rtt_p50_s"] is not None and 0 < d["rtt_p50_s"] <= d["rtt_max_s"], why
        assert r["ack_rtt_p50_s"] == d["rtt_p50_s"] and r["acks_late"] == d["acks_late"], why
    assert rep["sessions"] == 2 and rep["commands_stale"] == 0, why
    assert rep["commands_received"] == sum(r[1]["commands_sent"] for r in runs), why
    assert runs[0][1]["driver_stats"]["session"] != runs[1][1]["driver_stats"]["session"]


def test_a_twin_of_four_modules_is_driven_module_by_module_and_names_a_mismatch():
    twin = TwinProcess("--modules", "4", duration=120)
    try:
        # The wrong split is refused at once, by name, before a tick.
        rc, _, err = run_json("--source", f"twin://127.0.0.1:{twin.port}",
                              "--driver", f"twin://127.0.0.1:{twin.port}", "--duration", "1")
        assert rc == 2 and "module 0 has 4 coils, the driver sends it 16" in err, err
        # A version-1 frame is answered with the twin's versions, not with silence.
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.settimeout(2.0)
        s.sendto(P.encode_v1_command(1, 16, 0, all_off=True), ("127.0.0.1", twin.port))
        e = P.decode(s.recv(100))
        s.close()
        assert isinstance(e, P.ErrorMsg) and e.reason == P.ERR_BAD_VERSION
        assert (e.detail, e.version_min, e.version_max) == (1, 2, 2)
        time.sleep(P.SESSION_IDLE_S)
        rc, r, err = run_json("--source", f"twin://127.0.0.1:{twin.port}",
                              "--driver", f"twin://127.0.0.1:{twin.port}?modules=4",
                              "--duration", "1.5")
        twin.proc.send_signal(signal.SIGTERM)
        rep = twin.report()
    finally:
        twin.kill()
    assert rc == 0, err
    d = r["driver_stats"]
    assert [m["module"] for m in d["modules"]] == [0, 1, 2, 3]
    assert [m["coils"] for m in d["modules"]] == [list(range(4 * i, 4 * i + 4))
                                                  for i in range(4)]
    per = r["commands_sent"] // 4
    assert all(m["commands_sent"] == m["acks"] == per for m in d["modules"]), d
    assert rep["modules"] == 4 and rep["commands_stale"] == 0
    # The refused run's probe was ALL_OFF: each module applied it as its session.
    assert rep["errors_sent"] >= 2  # BAD_COIL_COUNT (the first run) and BAD_VERSION


@pytest.mark.slow
def test_a_twin_power_cycled_mid_run_ends_the_run_with_coils_off_and_says_so():
    twin = TwinProcess(duration=120)
    port = twin.port
    again = None
    try:
        run = magman("run", "--twin", f"127.0.0.1:{port}", "--duration", "40", "--json")
        assert "magman run:" in run.stderr.readline()
        time.sleep(2.0)
        twin.proc.kill()  # power off: no ALL_OFF, no report
        twin.proc.communicate()
        for _ in range(20):  # power on (a new boot id), once the old camera child is gone
            again = magman("twin", "serve", "natural_oscillation", "--port", str(port),
                           "--duration", "60", "--json")
            line = again.stderr.readline()
            if "serving" in line:
                break
            again.communicate()
            time.sleep(0.1)
        assert "serving" in line, line
        rc, rep, err = wait_json(run, timeout=60)
        again.send_signal(signal.SIGTERM)
        out, _ = again.communicate(timeout=60)
        after = json.loads(out)
    finally:
        twin.kill()
        if again is not None and again.poll() is None:
            again.kill()
            again.communicate()
    assert rc == 1 and "rebooted mid-run" in err, err
    assert rep["stopped_by"] == "driver fault" and not rep["driver_ok_at_end"]
    assert "module 0 of twin://" in rep["driver_stats"]["fault"]
    # The rebooted board applied at most the one command that revealed the reboot, then
    # ALL_OFFs; its coils are off at the end (no watchdog needed).
    assert after["commands_received"] >= 2 and after["watchdog_trips"] <= 1
    assert after["all_off_commands"] >= 1


def test_a_camera_of_another_version_is_named_in_the_report():
    from magman.sources.twin import TwinSource

    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    port = srv.getsockname()[1]
    src = TwinSource("127.0.0.1", port, lambda: None)
    try:
        src.configure()
        conn, _ = srv.accept()
        good = P.encode_positions(0, 1000, 2000, [[0.01, 0.0]])
        old = bytearray(good)
        old[1] = 1  # the version-1 layout is the same: only the version byte tells
        old[-4:] = P.crc32(bytes(old[:-4])).to_bytes(4, "little")
        conn.sendall(P.length_prefixed(good) + P.length_prefixed(bytes(old)))
        deadline = time.monotonic() + 5
        while src.error is None and time.monotonic() < deadline:
            time.sleep(0.01)
        got = src.poll(0.0)
        conn.close()
    finally:
        src.close()
        srv.close()
    assert [m.frame_id for m in got] == [0]
    assert "protocol version 1 (this end speaks 2)" in src.stats()["source_error"]
