"""Recordings and outputs survive every way a run ends: real processes killed, read back
with the project's own commands.

Every test here starts real ``magman`` (or Python) processes and sends them real
signals; waits are bounded and poll what the process leaves on disk (a loaded
2-core machine may be slow, never wrong).
"""

from __future__ import annotations

import json
import mmap
import os
import signal
import struct
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from magman.outputs import OutputInUse, OutputLock, atomic_path, holder
from magman.recording import log_info, log_scenario

# reads the wall clock (deadlines of a real-time loop): make test runs it alone
pytestmark = pytest.mark.realtime

SRC = str(Path(__file__).resolve().parents[1] / "src")
ENV = dict(os.environ, PYTHONPATH=SRC + os.pathsep + os.environ.get("PYTHONPATH", ""))


def magman(*args: str, cwd: Path | None = None) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "magman.cli", *args], env=ENV, cwd=cwd,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def run(*args: str, cwd: Path | None = None, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "magman.cli", *args], env=ENV, cwd=cwd,
                          capture_output=True, text=True, timeout=timeout)


def wait_for(cond, timeout: float = 240.0, proc: subprocess.Popen | None = None) -> None:
    """Poll ``cond`` every 20 ms (bounded); fail early if ``proc`` ended."""
    t_end = time.monotonic() + timeout
    while not cond():
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"process ended first (rc {proc.returncode}): "
                                 f"{proc.stderr.read()}")
        if time.monotonic() > t_end:
            raise AssertionError("timed out")
        time.sleep(0.02)


def chunks_on_disk(log: Path) -> int:
    """Complete ticks a reader finds in the log now (0 if none yet)."""
    try:
        return log_info(log).ticks
    except ValueError:
        return 0


def demo(log: Path, out: Path, duration: float = 120.0, *extra: str) -> subprocess.Popen:
    return magman("demo", "--duration", str(duration), "--no-plots", "--out", str(out),
                  "--record", str(log), "--json", *extra)


# -- SIGKILL: the data that reached the disk is the user's ------------------------------------

_CHILD = textwrap.dedent("""
    import mmap, os, struct, sys
    from magman.recording import Recorder
    from magman.scenario import builtin_scenario
    from magman.simulation import simulate
    from magman.warmup import warm_up

    log, counter = sys.argv[1], sys.argv[2]
    s = builtin_scenario("natural_oscillation").replace(duration_s=600.0)
    warm_up(s)
    fd = os.open(counter, os.O_RDWR)
    mm = mmap.mmap(fd, 8)
    rec = Recorder(log, s)
    def tick(k, t, c, cmd, u):  # after rec.tick(k): ticks handed to the recorder so far
        struct.pack_into("<q", mm, 0, k + 1)
    simulate(s, recorder=rec, on_tick=tick, keep_history=False)
""")


def test_sigkill_after_8_s_of_recording_keeps_95_percent_of_the_ticks(tmp_path):
    """A process SIGKILLed 8 s into its recording: replay reads >= 95 % of the ticks it ran.

    The ticks run before the kill are what the process itself reported, tick by tick,
    through shared memory (no pipe latency); the kill lands with the count read just
    before, so the count is a lower bound of the ticks run and the check is strict.
    """
    log, counter = tmp_path / "k.mcap", tmp_path / "counter"
    counter.write_bytes(b"\0" * 8)
    child = subprocess.Popen([sys.executable, "-c", _CHILD, str(log), str(counter)], env=ENV,
                             stderr=subprocess.PIPE, text=True)
    fd = os.open(counter, os.O_RDONLY)
    mm = mmap.mmap(fd, 8, prot=mmap.PROT_READ)
    try:
        def ran() -> int:
            return struct.unpack_from("<q", mm, 0)[0]

        wait_for(lambda: ran() > 0, proc=child)
        t0 = time.monotonic()
        wait_for(lambda: time.monotonic() - t0 >= 8.0, proc=child)
        before = ran()
        child.kill()
        child.wait(timeout=30)
        after = ran()  # what it ran until the signal landed: the strict count
    finally:
        mm.close()
        os.close(fd)
        if child.poll() is None:
            child.kill()
    assert child.returncode == -signal.SIGKILL
    assert after >= before > 0
    p = run("replay", str(log), "--json")
    assert p.returncode == 0, p.stderr
    res = json.loads(p.stdout)
    assert res["commands_identical"] is True
    assert res["log"]["closed"] is False and "was not closed" in p.stderr
    assert "magman recover" in p.stderr  # what to do next
    print(json.dumps({"ticks_run_before_kill": after, "ticks_replayed": res["ticks"],
                      "fraction": res["ticks"] / after}))
    assert res["ticks"] >= 0.95 * after, (res["ticks"], after)
    assert res["ticks"] <= after


def test_sigkilled_cli_demo_replays_plots_and_recovers(tmp_path):
    log, out = tmp_path / "r.mcap", tmp_path / "o"
    proc = demo(log, out)
    try:
        wait_for(lambda: chunks_on_disk(log) > 270, proc=proc)  # a second of the run is in
        proc.kill()
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == -signal.SIGKILL
    assert log.stat().st_size > 0 and not log.with_suffix(".npz").exists()
    before = log_info(log)
    assert not before.closed and before.ticks > 270
    assert holder(log) is None  # a killed writer's lock does not hold
    p = run("replay", str(log), "--json")
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout)["ticks"] == before.ticks
    assert "was not closed" in p.stderr and f"{before.ticks} complete ticks" in p.stderr
    p = run("plot", str(log), "--out", str(tmp_path / "figs"))
    assert p.returncode == 0, p.stderr
    assert len(list((tmp_path / "figs").glob("*.png"))) >= 4
    assert not list((tmp_path / "figs").glob(".*"))  # no temporary left
    p = run("recover", str(log), "--json")
    assert p.returncode == 0, p.stderr
    rec = json.loads(p.stdout)
    assert rec["written"] is True and rec["after"]["intact"] is True
    after = log_info(log)
    assert after.closed and after.intact and after.ticks == before.ticks
    assert after.last_t_s == before.last_t_s
    # the recovered file is a complete MCAP for other readers too (indexed: summary, seek)
    from mcap.reader import make_reader

    with open(log, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        n_cmd = sum(1 for _, ch, _ in reader.iter_messages(topics=["/magman/command"]))
    assert summary.statistics.message_count > before.ticks and n_cmd == before.ticks
    a = np.load(log.with_suffix(".npz"))
    assert len(a["tick"]) == before.ticks
    # a killed writer's lock never blocks the next run
    p = run("demo", "--duration", "0.3", "--no-plots", "--out", str(out), "--record", str(log))
    assert p.returncode == 0, p.stderr


def test_a_run_killed_before_its_first_tick_still_holds_its_scenario(tmp_path):
    log = tmp_path / "early.mcap"
    proc = demo(log, tmp_path / "o")
    try:
        wait_for(lambda: log.exists() and log.stat().st_size > 0, proc=proc)
        proc.kill()  # as soon as anything is on disk
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    scenario, meta = log_scenario(log)  # header and scenario were written before any tick
    assert scenario.name == "natural_oscillation" and meta["origin"] == "simulate"
    p = run("replay", str(log))
    if log_info(log).ticks == 0:
        assert p.returncode == 2 and "holds no complete tick" in p.stderr
        assert p.stderr.count("\n") == 1
    else:
        assert p.returncode == 0, p.stderr
    p = run("recover", str(log))
    assert p.returncode == 0, p.stderr
    assert log_info(log).intact


# -- SIGTERM / SIGINT: a clean stop, what was done written ------------------------------------

@pytest.mark.parametrize("sig", [signal.SIGTERM,
                                 pytest.param(signal.SIGINT, marks=pytest.mark.slow)])
def test_signal_ends_demo_cleanly_and_writes_what_was_done(tmp_path, sig):
    log, out = tmp_path / "t.mcap", tmp_path / "o"
    proc = demo(log, out)
    try:
        wait_for(lambda: chunks_on_disk(log) > 100, proc=proc)
        proc.send_signal(sig)
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 128 + sig, stderr
    rec = json.loads(stdout)
    name = signal.Signals(sig).name
    assert rec["cut_short"] is True and rec["stopped_by"] == name and rec["event"] == "stopped"
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["cut_short"] is True and metrics["stopped_by"] == name
    with np.load(out / "series.npz") as z:
        n = len(z["t"])
    info = log_info(log)
    assert info.closed and info.intact and info.ticks == n
    assert abs(rec["duration_s"] - n / 270.0) < 1e-9
    assert rec["duration_s"] < 120.0
    a = np.load(log.with_suffix(".npz"))
    assert len(a["tick"]) == n
    p = run("replay", str(log), "--json")
    assert p.returncode == 0 and json.loads(p.stdout)["ticks"] == n, p.stderr
    assert p.stderr == ""  # a closed log: no note
    assert not [f for f in out.iterdir() if f.name.startswith(".")]  # no temporary, no lock


def test_sigterm_with_a_live_view_writes_what_was_done(tmp_path):
    # The view paces the run to wall time and has its own stop; a signal must end the
    # run as cleanly as without it: log closed, --out written, marked cut short.
    log, out = tmp_path / "v.mcap", tmp_path / "o"
    proc = demo(log, out, 120.0, "--view", "0")
    try:
        wait_for(lambda: chunks_on_disk(log) > 20, proc=proc)
        proc.send_signal(signal.SIGTERM)
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 143, stderr
    rec = json.loads(stdout)
    assert rec["cut_short"] is True and rec["stopped_by"] == "SIGTERM"
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["cut_short"] is True
    with np.load(out / "series.npz") as z:
        n = len(z["t"])
    info = log_info(log)
    assert info.closed and info.intact and info.ticks == n


def test_sigterm_during_start_up_writes_nothing_and_says_so(tmp_path):
    out = tmp_path / "o"
    proc = magman("demo", "--duration", "5", "--no-plots", "--out", str(out))
    try:
        wait_for(lambda: (out / ".magman.lock").exists(), proc=proc)  # before the loop
        proc.send_signal(signal.SIGTERM)
        _, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    if proc.returncode == 143 and "stopped by SIGTERM" in stderr:
        assert not out.exists() or list(out.iterdir()) == []  # the lock and its folder gone
    else:  # the machine was fast: the loop had begun, and what was done is written
        assert proc.returncode == 143 and json.loads((out / "metrics.json").read_text())[
            "cut_short"] is True


# -- one writer per output ----------------------------------------------------------------------

def test_a_second_writer_of_the_same_record_is_refused_at_once_naming_the_first(tmp_path):
    log, out = tmp_path / "a.mcap", tmp_path / "o"
    first = demo(log, out)
    try:
        wait_for(lambda: chunks_on_disk(log) > 0, proc=first)
        # a reader of the live log is told who writes it, and reads what is on disk
        p = run("replay", str(log), "--json")
        assert p.returncode == 0 and f"still being written by process {first.pid}" in p.stderr
        p = run("demo", "--duration", "60", "--no-plots", "--out", str(tmp_path / "o2"),
                "--record", str(log))
        assert first.poll() is None  # refused at once, while the first one still runs
        assert p.returncode == 2 and p.stdout == ""
        err = p.stderr
        assert err.count("\n") == 1 and "--record" in err and repr(str(log)) in err
        assert f"process {first.pid}" in err and f"kill -TERM {first.pid}" in err
        assert not (tmp_path / "o2").exists()
        first.send_signal(signal.SIGTERM)
        _, stderr = first.communicate(timeout=120)
    finally:
        if first.poll() is None:
            first.kill()
    assert first.returncode == 143, stderr
    assert log_info(log).intact  # the first one's log was never touched by the second


def test_a_second_writer_of_the_same_out_is_refused_at_once_naming_the_first(tmp_path,
                                                                            tmp_path_factory):
    out = tmp_path / "o"
    # recorded (elsewhere), so that it runs tick by tick, not in the one-kernel loop that
    # would end the 120 s in a fraction of a second: it is still running when asked
    first = demo(tmp_path_factory.mktemp("first") / "a.mcap", out)
    try:
        wait_for(lambda: holder(out, folder=True) is not None, proc=first)
        p = run("demo", "--duration", "60", "--no-plots", "--out", str(out), "--record",
                str(tmp_path / "b.mcap"))
        assert first.poll() is None
        assert p.returncode == 2 and p.stdout == ""
        err = p.stderr
        assert err.count("\n") == 1 and "--out" in err and repr(str(out)) in err
        assert f"process {first.pid}" in err
        assert not (tmp_path / "b.mcap").exists()
        assert sorted(f.name for f in tmp_path.iterdir()) == ["o"]  # nothing of the second
    finally:
        first.kill()
        first.communicate(timeout=60)


def test_lock_is_exclusive_between_processes_and_released_by_death(tmp_path):
    target = tmp_path / "x.mcap"
    code = ("import sys,time; from magman.outputs import OutputLock; "
            "l = OutputLock(sys.argv[1], '--record'); print('locked', flush=True); "
            "time.sleep(60)")
    child = subprocess.Popen([sys.executable, "-c", code, str(target)], env=ENV,
                             stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout.readline().strip() == "locked"
        with pytest.raises(OutputInUse, match=f"process {child.pid}"):
            OutputLock(target, "--record")
        assert holder(target) is not None
        child.kill()
        child.wait(timeout=30)
    finally:
        if child.poll() is None:
            child.kill()
    with OutputLock(target, "--record"):  # the kernel released the dead holder's lock
        assert f"process {os.getpid()}" in holder(target)
    assert not (tmp_path / ".x.mcap.lock").exists()


def test_atomic_path_leaves_the_old_file_whole_when_writing_fails(tmp_path):
    p = tmp_path / "metrics.json"
    p.write_text("old")
    with pytest.raises(RuntimeError), atomic_path(p) as tmp:
        tmp.write_text("half of the new")
        raise RuntimeError("killed while writing")
    assert p.read_text() == "old" and list(tmp_path.iterdir()) == [p]
    with atomic_path(p) as tmp:
        tmp.write_text("new")
    assert p.read_text() == "new" and list(tmp_path.iterdir()) == [p]


@pytest.mark.slow
def test_sigkilled_real_time_run_keeps_95_percent_of_its_ticks(tmp_path):
    """``magman run`` against the twin, SIGKILLed 8 s in: >= 95 % of the ticks released
    before the kill are in the log.

    The ticks released before the kill are counted on the wall clock both processes
    share: from the recorder's opening (``started_unix_s`` in the log, just before
    the first tick, so the count is an upper bound) to the kill, one per period;
    ticks the loop skipped under load (gaps in the recorded release times) were
    never run and are not counted.
    """
    from twin_helpers import TwinProcess

    log = tmp_path / "rt.mcap"
    twin = TwinProcess(duration=120)
    try:
        proc = magman("run", "--twin", f"127.0.0.1:{twin.port}", "--duration", "100",
                      "--record", str(log))
        try:
            assert "magman run:" in proc.stderr.readline()  # it ticks now
            wait_for(lambda: chunks_on_disk(log) > 0, proc=proc)
            started = float(log_scenario(log)[1]["started_unix_s"])
            wait_for(lambda: time.time() - started >= 8.0, proc=proc)
            t_kill = time.time()
            proc.kill()
            proc.wait(timeout=30)
        finally:
            if proc.poll() is None:
                proc.kill()
    finally:
        twin.kill()
    assert proc.returncode == -signal.SIGKILL
    from magman.recording import log_arrays

    a = log_arrays(log)
    period = 1.0 / 270.0
    release = a["stamp_release_s"]
    n = len(release)
    skipped = int(round((release[-1] - release[0]) / period)) + 1 - n
    released = int((t_kill - started) / period) + 1
    print(json.dumps({"released_before_kill": released, "skipped": skipped, "recorded": n,
                      "fraction": n / (released - skipped)}))
    assert n >= 0.95 * (released - skipped)
    p = run("replay", str(log), "--json")
    assert p.returncode == 0 and json.loads(p.stdout)["ticks"] == n, p.stderr


def test_header_and_scenario_reach_the_os_before_the_first_tick(tmp_path):
    """What a SIGKILL right after the recorder opened would leave: read by another file
    descriptor (the OS's view), the log already names its scenario."""
    from magman.recording import Recorder
    from magman.scenario import builtin_scenario

    s = builtin_scenario("two_ball_sync")
    rec = Recorder(tmp_path / "h.mcap", s)
    try:
        scenario, meta = log_scenario(tmp_path / "h.mcap")
        assert scenario == s and meta["seed"] == str(s.seed)
    finally:
        rec.close()


# -- the reader against every way a file can end -------------------------------------------------

@pytest.fixture(scope="module")
def small_log(tmp_path_factory):
    from magman.recording import Recorder
    from magman.scenario import builtin_scenario
    from magman.simulation import simulate

    s = builtin_scenario("faults_outliers").replace(duration_s=3.0)
    path = tmp_path_factory.mktemp("small") / "s.mcap"
    rec = Recorder(path, s, chunk_bytes=16 * 1024)  # many chunks: many places to cut
    simulate(s, recorder=rec)
    rec.close()
    return path


def test_every_cut_of_a_log_reads_a_prefix_of_its_ticks(small_log, tmp_path):
    """Cut anywhere, a log reads as a prefix of the whole one, longer the later the cut,
    and replays bit for bit; ``recover`` makes each a complete file of the same ticks."""
    from magman.recording import log_arrays, recover, replay

    full = log_arrays(small_log)
    data = small_log.read_bytes()
    last = 0
    for frac in np.linspace(0.05, 0.99, 12):
        cut = tmp_path / f"cut{frac:.2f}.mcap"
        cut.write_bytes(data[: int(frac * len(data))])
        info = log_info(cut)
        assert not info.closed and "did not finish" in info.problem
        assert info.ticks >= last
        last = info.ticks
        if info.ticks == 0:
            continue
        a = log_arrays(cut)
        k = len(a["tick"])
        assert k == info.ticks
        for key in ("tick", "activations", "estimate", "truth_positions_m"):
            assert np.array_equal(a[key], full[key][:k])
        assert replay(cut)["commands_identical"] is True
        recover(cut, npz=False)
        after = log_info(cut)
        assert after.intact and after.ticks == k
    assert last > 0.9 * len(full["tick"])


def test_damage_inside_a_chunk_stops_reading_there_and_recover_keeps_the_rest(small_log,
                                                                               tmp_path):
    from magman.recording import recover

    data = bytearray(small_log.read_bytes())
    data[len(data) // 2] ^= 0xFF  # one flipped bit pattern in a chunk's compressed data
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    whole = log_info(small_log).ticks
    info = log_info(bad)
    assert not info.intact and "damaged" in info.problem and 0 < info.ticks < whole
    res = recover(bad, tmp_path / "fixed.mcap", npz=False)
    assert res["written"] and log_info(tmp_path / "fixed.mcap").intact
    assert log_info(tmp_path / "fixed.mcap").ticks == info.ticks


def test_a_closed_log_with_a_damaged_index_is_flagged_and_rewritten(small_log, tmp_path):
    from magman.recording import recover

    data = bytearray(small_log.read_bytes())
    data[-200] ^= 0x01  # inside the summary section (the index), before the footer
    bad = tmp_path / "index.mcap"
    bad.write_bytes(bytes(data))
    info = log_info(bad)
    assert info.closed and not info.intact and "index" in info.problem
    assert info.ticks == log_info(small_log).ticks  # the data itself is whole
    assert recover(bad, npz=False)["written"] and log_info(bad).intact


def test_view_and_replay_json_say_how_much_of_an_unfinished_log_they_read(small_log,
                                                                           tmp_path, capsys):
    from magman.cli import main

    cut = tmp_path / "u.mcap"
    cut.write_bytes(small_log.read_bytes()[: small_log.stat().st_size * 2 // 3])
    n = log_info(cut).ticks
    assert main(["replay", str(cut), "--json"]) == 0
    out, err = capsys.readouterr()
    assert json.loads(out)["log"]["ticks"] == n and "was not closed" in err
    assert main(["view", str(cut), "--port", "0", "--duration", "0.2", "--json"]) == 0
    out, err = capsys.readouterr()
    assert json.loads(out)["log_info"]["closed"] is False and "magman recover" in err


# Every other command that writes an --out holds its lock too (magman.cli.locked_output).
_HOLDER = ("import sys, time; from magman.outputs import OutputLock; "
           "l = OutputLock(sys.argv[1], '--out', folder=sys.argv[2] == 'dir'); l.__enter__(); "
           "print('held', flush=True); time.sleep(60)")


@pytest.mark.parametrize("argv, kind", [
    (["surface", "export", "--out", "{p}"], "bowl.stl"),
    (["connector", "export", "--out", "{p}"], "c.3mf"),
    (["figures", "model", "--out", "{p}"], "dir"),
    (["vision", "render", "--n", "1", "--out", "{p}"], "dir"),
    (["vision", "calibrate", "--synthetic", "--out", "{p}"], "cal.json"),
])
def test_every_writer_refuses_an_out_in_use(tmp_path, capsys, argv, kind):
    from magman.cli import main

    path = tmp_path / ("o" if kind == "dir" else kind)
    holder = subprocess.Popen([sys.executable, "-c", _HOLDER, str(path), kind], env=ENV,
                              stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        before = sorted(p.name for p in tmp_path.rglob("*"))
        rc = main([a.replace("{p}", str(path)) for a in argv])
        err = capsys.readouterr().err
        assert rc == 2 and err.count("\n") == 1, err
        assert f"in use by process {holder.pid}" in err and "--out" in err, err
        assert sorted(p.name for p in tmp_path.rglob("*")) == before  # nothing written
    finally:
        holder.kill()
        holder.wait()
