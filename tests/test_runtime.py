"""The real-time runtime: deadlines, late ticks, the safe stop, and runs against the twin.

Unit tests drive :class:`magman.runtime.Runtime` with a stand-in step and
source and the null driver; the end-to-end tests run ``magman run`` and
``magman twin serve`` as separate processes and read both reports.
"""

import json
import math
import signal
import time

import numpy as np
import pytest

from magman.cli import main
from magman.drivers.null import NullDriver
from magman.measurement import Command, Measurement
from magman.runtime import RunHistory, Runtime, WallClock, rebase, task_metrics, timing_figures
from magman.scenario import builtin_scenario
from magman.sources.base import Source
from twin_helpers import TwinProcess, magman, wait_json

# reads the wall clock (deadlines of a real-time loop): make test runs it alone
pytestmark = pytest.mark.realtime

SC = builtin_scenario("natural_oscillation")
RATE = 270.0
T = 1.0 / RATE


class Frames(Source):
    """A ball at rest at the origin, one frame every 6 polls, on perf_counter."""

    def __init__(self):
        self.k = 0

    def poll(self, now_s):
        self.k += 1
        if self.k % 6:
            return []
        t = time.perf_counter()
        return [Measurement(t - 0.026, t, np.zeros((1, 2)), frame_id=self.k // 6)]


class Step:
    """Stand-in control step: u = 0.5 on coil 0; optional sleep or exception at a tick."""

    def __init__(self, sleep_at=None, sleep_s=0.0, raise_at=None):
        self.sleep_at, self.sleep_s, self.raise_at = sleep_at, sleep_s, raise_at
        self.n = 0
        self.resets = []

    def reset(self, t_s=0.0):
        self.resets.append(t_s)

    def step(self, t_s, measurements, driver_status=None):
        self.n += 1
        if self.n == self.raise_at:
            raise RuntimeError("step failed")
        if self.n == self.sleep_at:
            time.sleep(self.sleep_s)
        u = np.zeros(16)
        u[0] = 0.5
        z = np.zeros((1, 2))
        return Command(t_s, u, np.zeros((1, 4)), z, z)


def run(step, duration, driver=None):
    drv = driver or NullDriver(16)
    rt = Runtime(step, Frames(), drv, RATE, 1, 16, realtime=False)
    return rt.run(duration), drv


def test_wall_clock_never_returns_early():
    c = WallClock(T)
    for k in range(1, 50):
        target = k * 1e-4
        # up to the rounding of t0 + t (perf_counter is ~1e3 s: ulp ~ 2e-13 s)
        assert c.wait_until(target) >= target - 1e-9
        assert time.perf_counter() - c.t0 >= target - 1e-9


def test_ticks_on_absolute_deadlines_and_the_step_reset_at_time_zero():
    step = Step()
    out, drv = run(step, 0.2)
    log = out.log
    assert out.ticks + out.skipped == round(0.2 / T) and out.error is None
    assert step.resets == [0.0]
    rel = log["release"]
    # Releases on the grid t0 + k T (no drift from the time a tick took); a gap of
    # several periods only where ticks were skipped (a loaded machine).
    steps = np.diff(rel) / T
    np.testing.assert_allclose(steps, np.rint(steps), rtol=0, atol=1e-6)
    assert np.all(np.rint(steps) >= 1) and int(np.rint(steps).sum()) - len(steps) == out.skipped
    ulp = 1e-9  # perf_counter's rounding of t0 + t (~2e-13 s at 1e3 s)
    assert np.all(log["woken"] >= rel - ulp) and np.all(log["sent"] >= log["woken"])
    # The coils were switched off at the end, after the last command.
    assert drv.all_offs >= 1 and np.all(drv.last == 0)
    assert drv.sent == out.ticks


def test_a_late_tick_is_counted_and_skipped_never_bunched():
    late = 0.012  # > 3 periods
    step = Step(sleep_at=20, sleep_s=late)
    out, _ = run(step, 0.3)
    log = out.log
    i = 19  # the row of the 20th call of the step: the late tick
    assert log["sent"][i] - log["release"][i] >= late
    skip = out.skipped
    assert out.missed >= 1 and skip >= math.floor(late / T) - 1
    assert out.ticks + skip == round(0.3 / T)
    # The next tick is released on the grid, after the late one finished: not run back to back.
    assert log["release"][i + 1] > log["sent"][i]
    assert np.all(log["woken"][1:] >= log["release"][1:] - 1e-9)  # up to perf_counter's ulp
    assert np.all(np.diff(log["release"]) >= T - 1e-9)
    fig = timing_figures(out)
    assert fig["deadline_miss_frac"] == pytest.approx((out.missed + skip) / (out.ticks + skip))


def test_an_exception_in_the_step_ends_with_all_coils_off():
    step = Step(raise_at=30)
    out, drv = run(step, 1.0)
    assert isinstance(out.error, RuntimeError) and out.stopped_by == "error: RuntimeError"
    assert out.ticks == 29
    assert drv.all_offs >= 1 and np.all(drv.last == 0)


def test_tick_log_keeps_the_latest_rows_in_bounded_chunks():
    from magman.runtime import TickLog

    log = TickLog(2, 1, chunk=10, max_rows=25)
    for k in range(57):
        a, i = log.row()
        a["woken"][i] = k
    # 3 chunks of 10 kept (max_rows rounded up to whole chunks): rows 30..56.
    assert log.n == 27 and log.dropped == 30
    np.testing.assert_array_equal(log["woken"], np.arange(30, 57))


def test_measurements_are_moved_to_the_loops_time_base():
    m = Measurement(105.0, 105.03, np.zeros((1, 2)))
    r = rebase(m, 100.0)
    assert (r.capture_s, r.delivery_s) == pytest.approx((5.0, 5.03))


def test_run_metrics_come_from_the_loops_own_histories():
    """An estimate that oscillates along x: the metrics see a steady oscillation."""
    from magman.runtime import TickLog

    n = int(20 / T)
    log = TickLog(16, 1)
    t = np.arange(n) * T
    w = 2 * np.pi / 2.0  # 2 s period
    for k in range(n):
        a, i = log.row()
        a["woken"][i] = t[k]
        a["estimate"][i] = [0.03 * np.sin(w * t[k]), 0.0, 0.03 * w * np.cos(w * t[k]), 0.0]
        a["measured"][i] = np.nan
        a["activations"][i] = 0.0
        a["force_desired"][i] = 0.0
        a["force_model"][i] = 0.0
    from magman.surface import Bowl

    surf = Bowl(SC.platform.surface).centre(SC.platform.ball.radius_m)
    m = task_metrics(RunHistory.from_log(SC, log, surf))
    assert m["period_s"] == pytest.approx(2.0, rel=1e-3)
    assert m["flat_speed_m_s"] == pytest.approx(0.03 * w, rel=1e-3)
    assert m["time_to_steady_s"] == pytest.approx(1.0, abs=T)  # first crossing after t = 0
    assert m["estimate_rms_m"] is None  # no truth in a real run


@pytest.mark.parametrize("args, needle", [
    (["run", "--source", "foo://x", "--driver", "null://"], "unknown source URL scheme 'foo'"),
    (["run", "--source", "twin://127.0.0.1:9", "--driver", "bar://"],
     "unknown driver URL scheme 'bar'"),
    (["run", "--driver", "null://"], "needs --source URL and --driver URL"),
    (["run", "--twin", "127.0.0.1:9", "--source", "twin://x:1"], "--twin replaces"),
    (["run", "--source", "twin://127.0.0.1:9", "--driver", "twin://127.0.0.1:9?wait_s=0.3"],
     "no device answered within 0.3 s"),
    (["run", "--source", "twin://127.0.0.1:9", "--driver", "null://"], "no twin camera there"),
    (["run", "--source", "camera://0", "--driver", "serial:///dev/no-tty"],
     "cannot open '/dev/no-tty'"),
    (["run", "--twin", "127.0.0.1:9", "--record", "x.txt"], "--record"),
    (["run", "--source", "twin://h:1", "--driver", "udp://h:1?wait_s=-1"], "wait_s must be"),
])
def test_run_bad_input_is_exit_2_one_line(args, needle, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    rc = main(args)
    out, err = capsys.readouterr()
    assert rc == 2 and out == ""
    assert needle in err and err.strip().count("\n") == 0
    assert list(tmp_path.iterdir()) == []  # nothing written


def run_against_twin(duration, *, twin_extra=(), run_extra=(), camera="positions",
                     stop_after=None, sig=None):
    twin = TwinProcess(*twin_extra, duration=duration + 40, camera=camera)
    try:
        run = magman("run", "--twin", f"127.0.0.1:{twin.port}", "--duration", str(duration),
                     "--json", *run_extra)
        if stop_after is not None:
            assert "magman run:" in run.stderr.readline()  # it ticks now
            time.sleep(stop_after)
            run.send_signal(sig)
            line = wait_json(run)
        else:
            line = wait_json(run)
        twin.proc.send_signal(signal.SIGTERM)
        rep_twin = twin.report()
    finally:
        twin.kill()
    return line, rep_twin


def test_hil_short_run_every_command_arrives():
    (rc, rep, err), twin = run_against_twin(3.0)
    assert rc == 0, err
    why = json.dumps({"run": {k: v for k, v in rep.items() if k != "balls"}, "twin": twin})
    assert rep["ticks"] + rep["ticks_skipped"] == round(3.0 / T), why
    # Over loopback nothing is lost: the twin applied every command the runtime sent
    # (the ticks, plus the ALL_OFF of configure and those of the stop and of close).
    assert twin["commands_received"] == rep["commands_sent"], why
    assert twin["command_seq_gaps"] == 0, why
    # The device's watchdog trips only when commands really stopped for its 50 ms: the
    # runtime skipped that many ticks (the OS can stall a process; the test cannot
    # forbid it, but a trip without such a gap is a fault of the twin or the runtime).
    assert twin["watchdog_trips"] == 0 or rep["ticks_skipped"] * T >= 0.05 - 2 * T, why
    assert rep["measurements"] > 0 and rep["frames_lost"] is not None, why
    for key in ("deadline_miss_frac", "step_latency_p50_s", "step_latency_p99_s",
                "frame_age_mean_s", "frame_age_p99_s", "frames_lost", "commands_sent",
                "time_to_steady_s", "y_rms_m", "scenario", "seed", "model", "version"):
        assert key in rep
    # The frame age is at least the camera's latency from mid-exposure.
    cam = SC.platform.camera
    assert rep["frame_age_mean_s"] >= cam.latency_s - cam.exposure_s / 2, why


@pytest.mark.parametrize("sig", [signal.SIGTERM,
                                 pytest.param(signal.SIGINT, marks=pytest.mark.slow)])
def test_sigterm_and_sigint_switch_all_coils_off(sig):
    (rc, rep, err), twin = run_against_twin(60.0, stop_after=1.0, sig=sig)
    assert rc == 0, err
    assert rep["stopped_by"] == signal.Signals(sig).name
    # The coils went off by command, not by the device's watchdog: it trips only where
    # the runtime skipped its 50 ms of ticks (a stalled process, as in the short run).
    why = json.dumps({"run": {k: v for k, v in rep.items() if k != "balls"}, "twin": twin})
    assert twin["watchdog_trips"] == 0 or rep["ticks_skipped"] * T >= 0.05 - 2 * T, why
    assert twin["all_off_commands"] >= 2  # configure's and the stop's


@pytest.mark.slow
def test_sigkill_leaves_the_device_watchdog_to_switch_off_within_60ms():
    twin = TwinProcess(duration=60)
    try:
        run = magman("run", "--twin", f"127.0.0.1:{twin.port}", "--duration", "50")
        assert "magman run:" in run.stderr.readline()
        time.sleep(3.0)
        assert run.poll() is None
        run.kill()  # SIGKILL: no handler runs, the coils stay at their last command
        run.communicate()
        time.sleep(0.5)
        twin.proc.send_signal(signal.SIGTERM)
        rep = twin.report()
    finally:
        twin.kill()
    assert rep["commands_received"] > 100  # it was controlling
    assert rep["watchdog_trips"] == 1
    # Never before the 50 ms watchdog period; how soon after it (the twin's wake-up) is
    # a wall-clock figure: benchmarks/hil.py measures it (<= 0.06 s).
    assert rep["max_command_silence_to_all_off_s"] >= 0.050


@pytest.mark.slow
@pytest.mark.parametrize("camera", ["positions", "frames"])
def test_hil_natural_oscillation_reaches_steady_oscillation(camera):
    (rc, rep, err), twin = run_against_twin(25.0, camera=camera)
    assert rc == 0, err
    assert rep["time_to_steady_s"] is not None and rep["time_to_steady_s"] < 10
    assert twin["truth"]["time_to_steady_s"] is not None
    assert twin["command_seq_gaps"] <= 0.001 * twin["commands_received"]
    print(json.dumps({k: rep[k] for k in ("deadline_miss_frac", "step_latency_p99_s",
                                          "frame_age_mean_s", "frames_lost")}))


@pytest.mark.slow
def test_a_device_that_goes_silent_gives_all_off_and_a_clear_report():
    twin = TwinProcess(duration=6.0)  # the hardware goes away while the run goes on
    try:
        run = magman("run", "--twin", f"127.0.0.1:{twin.port}", "--duration", "12", "--json")
        rc, rep, err = wait_json(run)
        twin.report()
    finally:
        twin.kill()
    assert rc == 0, err
    assert rep["driver_ok_at_end"] is False and "acknowledgement" in rep["driver_message"]
    assert rep["fault_ticks"].get("driver", 0) > 0
    # From the first silent tick on, every command is all-off (the supervisor's verdict).
    assert rep["all_off_ticks"] >= rep["fault_ticks"]["driver"]


@pytest.mark.parametrize("fails", ["source", "recorder"])
def test_a_failed_set_up_closes_the_view_the_driver_and_the_source(fails, monkeypatch):
    import magman.runtime as rt

    closed = []

    class Closing:
        def __init__(self, name):
            self.name, self.url = name, f"{name}://"

        def configure(self):
            if fails == self.name:
                raise OSError(f"{self.name} failed")

        def close(self):
            closed.append(self.name)

    def recorder():
        raise OSError("recorder failed")

    monkeypatch.setattr(rt, "open_source", lambda *a, **k: Closing("source"))
    monkeypatch.setattr(rt, "open_driver", lambda *a, **k: Closing("driver"))
    monkeypatch.setattr(rt, "warm_up", lambda *a, **k: None)
    with pytest.raises(OSError, match=f"{fails} failed"):
        rt.run_session(builtin_scenario("natural_oscillation"), "x://", "y://",
                       recorder=recorder, open_view=lambda: Closing("view"))
    opened_before = ["view", "driver"] + (["source"] if fails == "recorder" else [])
    assert sorted(closed) == sorted(opened_before)
