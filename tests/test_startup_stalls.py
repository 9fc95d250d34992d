"""No first-call work inside a real tick; a tick that outlasts the device's watchdog is an event.

The warm-up (:func:`magman.runtime.warm_up`) is checked against an independent
sequence of paths: the simulated plant through the fault injector (the
firmware's step cases: frame faults, a removed ball, a driver stall, NaN and
absurd positions), moved off the control grid and thinned by late ticks as a
wall clock does, and the stages' NaN outputs made by this test's own patches.
After the warm-up, that second pass must compile nothing (numba dispatchers'
signatures unchanged), import nothing (``sys.modules`` unchanged) and execute
no line of the step's modules that the warm-up did not.
"""

from __future__ import annotations

import dataclasses
import json
import signal
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import magman
from magman.firmware_vectors import recorded_inputs, step_case_scenario
from magman.protocol import WATCHDOG_S
from magman.runtime import Runtime, lock_memory, timing_figures, warm_up
from magman.scenario import builtin_scenario
from magman.step import ControlStep
from twin_helpers import TwinProcess, wait_json

# reads the wall clock (deadlines of a real-time loop): make test runs it alone
pytestmark = pytest.mark.realtime

PKG = Path(magman.__file__).resolve().parent
STEP_FILES = {str(PKG / f) for f in ("step.py", "supervisor.py", "estimation.py",
                                     "allocation.py")}
"""The modules whose branches are the step's paths (the controllers' own branches
depend on their state, not on the faults; first-call work there shows in numba's
signatures and in sys.modules)."""

CASES = {  # [faults] of the independent sequence (after the firmware's step cases)
    "frames": ({"outlier_rate": 0.2, "outlier_offset_m": 0.03, "duplicate_rate": 0.1,
                "out_of_order_rate": 0.1, "late_rate": 0.1, "frame_loss_rate": 0.1}, 1.5),
    "ball_lost": ({"ball_removed_s": 0.3, "ball_returned_s": 0.8}, 1.4),
    "driver_stall": ({"driver_stall_windows_s": [[0.3, 0.4]]}, 0.8),
}
BAD = (("capture", np.nan), ("capture", "future"), ("position", np.nan),
       ("position", np.inf), ("position", 1e30), ("position", -1e30))
"""What :func:`spoil` does to a frame: NaN or future capture time, NaN, infinite or
absurd (finite, off the bowl) position of ball 0."""


def spoil(meas, what, t):
    m = meas[0]
    if what[0] == "capture":
        c = t + 1e-3 if what[1] == "future" else what[1]
        return [dataclasses.replace(m, capture_s=c), *meas[1:]]
    pos = np.array(m.positions_m, dtype=float)
    pos[0, 0] = what[1]
    return [dataclasses.replace(m, positions_m=pos), *meas[1:]]


def dispatchers() -> dict[str, set]:
    """Every numba dispatcher of magman's modules -> its compiled signatures."""
    from numba.core.dispatcher import Dispatcher

    out = {}
    for name, mod in list(sys.modules.items()):
        if name.startswith("magman") and mod is not None:
            for k, v in list(vars(mod).items()):
                if isinstance(v, Dispatcher):
                    out[f"{name}.{k}"] = set(v.overloads)
    return out


def wall_clock_inputs(scenario, seed: int = 3) -> list:
    """The simulated fault cases' inputs one after the other on a wall clock: ticks off
    the grid, late ticks (a skipped tick's measurements arrive at the next one), the
    frames a source buffered before each case's first tick (late), and now and then a
    spoiled frame (:data:`BAD`)."""
    rng = np.random.default_rng(seed)
    dt = 1.0 / scenario.platform.rates.control_rate_hz
    seq, shift = [], 0.0
    for faults, duration in CASES.values():
        ins = recorded_inputs(step_case_scenario(scenario.name, {"faults": faults}, duration))
        first = next(m for _, ms, _ in ins for m in ms)
        carry = [dataclasses.replace(first, capture_s=first.capture_s - a, frame_id=-1)
                 for a in (0.3, 0.2, 0.12)]
        n_bad = 0
        for t, meas, status in ins:
            if rng.random() < 0.03:  # a late tick: this one is skipped
                carry += meas
                continue
            ms = carry + meas
            if ms and rng.random() < 0.05:
                ms = spoil(ms, BAD[n_bad % len(BAD)], t)
                n_bad += 1
            ms = [dataclasses.replace(m, capture_s=m.capture_s + shift,
                                      delivery_s=m.delivery_s + shift) for m in ms]
            seq.append((t + shift + rng.uniform(0.0, 0.7) * dt, ms, status))
            carry = []
        shift = seq[-1][0] + 0.5  # a gap between cases: the ball is lost, then re-acquired
    return seq


class LineTrace:
    """Lines of :data:`STEP_FILES` executed while active (sys.settrace)."""

    def __init__(self) -> None:
        self.lines: set[tuple[str, int]] = set()

    def _local(self, frame, event, arg):
        if event == "line":
            self.lines.add((frame.f_code.co_filename, frame.f_lineno))
        return self._local

    def _global(self, frame, event, arg):
        return self._local if frame.f_code.co_filename in STEP_FILES else None

    def __enter__(self) -> LineTrace:
        sys.settrace(self._global)
        return self

    def __exit__(self, *exc) -> None:
        sys.settrace(None)


def nan_output(monkeypatch, obj, name):
    """For one call: ``obj.name`` returns its real result with the numbers NaN."""
    method = getattr(obj, name)

    def once(*a, **k):
        monkeypatch.undo()
        r = method(*a, **k)
        if hasattr(r, "activations"):
            return dataclasses.replace(r, activations=r.activations * np.nan)
        return np.asarray(r) * np.nan

    monkeypatch.setattr(obj, name, once)


@pytest.mark.parametrize("name", ["natural_oscillation",
                                  pytest.param("thesis_observer", marks=pytest.mark.slow),
                                  pytest.param("two_ball_sync", marks=pytest.mark.slow)])
def test_after_the_warm_up_no_path_of_the_step_compiles_imports_or_runs_new_code(
        name, monkeypatch):
    sc = builtin_scenario(name)
    inputs = wall_clock_inputs(sc)  # simulated first: its imports and kernels are not the step's
    step = ControlStep(sc)
    with LineTrace() as warm:
        warm_up(step, sc)
    sigs, mods = dispatchers(), set(sys.modules)
    faults, on, off = set(), 0, 0
    stage = {len(inputs) // 5: ("estimator", "update"), len(inputs) // 3: ("controller", "compute"),
             len(inputs) // 2: ("allocator", "solve")}
    with LineTrace() as second:
        for i, (t, meas, status) in enumerate(inputs):
            if i in stage:
                nan_output(monkeypatch, getattr(step, stage[i][0]), stage[i][1])
            if i == len(inputs) // 4:
                step.supervisor.operator_off = True
            if i == len(inputs) // 4 + 3:
                step.supervisor.operator_off = False
            cmd = step.step(t, meas, driver_status=status)
            faults |= set(cmd.faults)
            on += bool(cmd.activations.any())
            off += cmd.all_off
    # the independent sequence went everywhere the issue names
    assert on > 100 and off > 10
    assert {"outlier", "stale_frame", "late_frame", "bad_time", "off_bowl", "ball_lost",
            "reacquired", "estimator_reset", "driver", "controller_nan", "allocation_nan",
            "operator_off"} <= faults, faults
    new_sigs = {k: v - sigs.get(k, set()) for k, v in dispatchers().items()
                if v - sigs.get(k, set())}
    assert not new_sigs, f"compiled after the warm-up: {new_sigs}"
    assert set(sys.modules) == mods, f"imported after the warm-up: {set(sys.modules) - mods}"
    missed = sorted((Path(f).name, n) for f, n in second.lines - warm.lines)
    assert not missed, f"lines the warm-up never ran: {missed}"


def test_a_warmed_up_step_computes_what_a_new_step_computes():
    sc = builtin_scenario("natural_oscillation")
    inputs = wall_clock_inputs(sc)[:600]
    warmed, fresh = ControlStep(sc), ControlStep(sc)
    warm_up(warmed, sc)
    for t, meas, status in inputs:
        a = warmed.step(t, meas, driver_status=status)
        b = fresh.step(t, meas, driver_status=status)
        np.testing.assert_array_equal(a.activations, b.activations)
        np.testing.assert_array_equal(a.estimate, b.estimate)
        assert a.faults == b.faults
    assert warmed.supervisor.counts == fresh.supervisor.counts


# -- the overrun rule ------------------------------------------------------------------------

class Frames:
    """No measurements (the stand-in step does not need them)."""

    def poll(self, now_s):
        return []


class SlowOnce:
    """Stand-in step: coils on (u = 0.5 on coil 0) or off; one call sleeps ``sleep_s``."""

    def __init__(self, sleep_at, sleep_s, coils_on=True):
        self.sleep_at, self.sleep_s, self.coils_on = sleep_at, sleep_s, coils_on
        self.n = 0

    def reset(self, t_s=0.0):
        pass

    def step(self, t_s, measurements, driver_status=None):
        from magman.measurement import Command

        self.n += 1
        if self.n == self.sleep_at:
            time.sleep(self.sleep_s)
        u = np.zeros(16)
        u[0] = 0.5 if self.coils_on else 0.0
        z = np.zeros((1, 2))
        return Command(t_s, u, np.zeros((1, 4)), z, z, all_off=not self.coils_on)


def run_stand_in(step, duration=0.4):
    from magman.drivers.null import NullDriver

    rt = Runtime(step, Frames(), NullDriver(16), 270.0, 1, 16, realtime=False)
    return rt.run(duration)


def overruns_in_log(out):
    """Ticks the log shows over the watchdog while the previous command had a coil on."""
    log = out.log
    lat = log["sent"] - log["woken"]
    held_on = np.concatenate([[False], np.any(log["activations"][:-1] > 0, axis=1)])
    return np.flatnonzero((lat > out.watchdog_s) & held_on)


@pytest.mark.parametrize("coils_on", [True, False])
def test_a_step_longer_than_the_device_watchdog_with_coils_on_is_counted(coils_on):
    assert WATCHDOG_S == pytest.approx(0.05)  # the device's, docs/protocol.md
    out = run_stand_in(SlowOnce(sleep_at=20, sleep_s=WATCHDOG_S + 0.01, coils_on=coils_on))
    fig = timing_figures(out)
    ticks = overruns_in_log(out)
    assert fig["watchdog_overruns"] == out.watchdog_overruns == len(ticks)
    if coils_on:
        assert 19 in ticks  # the slow call's row (whatever else the OS did meanwhile)
        assert fig["event"] == "watchdog_overrun"
        assert fig["watchdog_overrun_first_s"] <= out.log["woken"][19]
        assert fig["max_command_gap_coils_on_s"] > WATCHDOG_S
    else:  # the device's outputs were off: its watchdog has nothing to trip
        assert out.watchdog_overruns == 0 and "event" not in fig


def test_a_slow_step_shorter_than_the_watchdog_is_a_late_tick_not_an_overrun():
    out = run_stand_in(SlowOnce(sleep_at=20, sleep_s=0.012))
    assert out.missed >= 1 and 19 not in overruns_in_log(out)
    assert timing_figures(out)["first_300_ticks_max_step_latency_s"] >= 0.012


def test_magman_run_exits_1_when_a_tick_outlasts_the_watchdog_with_coils_on(monkeypatch,
                                                                            capsys):
    """End to end against the twin: one slow step while the coils are on; the twin's own
    watchdog trips (an independent check that the overrun was real)."""
    from magman.cli import main

    state = {"armed": False, "slept": False, "held_on": False}
    run, step = Runtime.run, ControlStep.step

    def armed_run(self, *a, **k):
        state["armed"] = True  # after the warm-up: only real ticks sleep
        return run(self, *a, **k)

    def slow_step(self, t_s, measurements, driver_status=None):
        cmd = step(self, t_s, measurements, driver_status=driver_status)
        if state["armed"] and state["held_on"] and not state["slept"] and t_s > 0.3:
            time.sleep(2 * WATCHDOG_S)
            state["slept"] = True
        state["held_on"] = bool(cmd.activations.any())
        return cmd

    monkeypatch.setattr(Runtime, "run", armed_run)
    monkeypatch.setattr(ControlStep, "step", slow_step)
    twin = TwinProcess(duration=40)
    try:
        rc = main(["run", "--twin", f"127.0.0.1:{twin.port}", "--duration", "1.5", "--json",
                   "--no-realtime"])
        twin.proc.send_signal(signal.SIGTERM)
        rep_twin = twin.report()
    finally:
        twin.kill()
    out, err = capsys.readouterr()
    rep = json.loads(out)
    assert state["slept"]
    assert rc == 1, err
    assert rep["watchdog_overruns"] >= 1 and rep["event"] == "watchdog_overrun"
    assert rep["watchdog_overrun_max_latency_s"] >= 2 * WATCHDOG_S
    assert "watchdog" in err
    assert rep_twin["watchdog_trips"] >= 1


def test_the_report_says_whether_sched_fifo_and_memory_locking_were_granted():
    """What the report claims is what the kernel shows inside the run."""
    import os

    seen = {}

    def hook(i, t, meas, status, cmd, stamps):
        if i == 5:
            seen["fifo"] = os.sched_getscheduler(0) == os.SCHED_FIFO
            seen["locked_kb"] = vm_locked_kb()

    from magman.drivers.null import NullDriver

    rt = Runtime(SlowOnce(None, 0.0), Frames(), NullDriver(16), 270.0, 1, 16, realtime=True)
    out = rt.run(0.1, on_tick=hook)
    fig = timing_figures(out)
    assert fig["sched_fifo_granted"] == seen["fifo"]
    assert fig["memory_locked"] == (seen["locked_kb"] > 0), fig["memory_lock"]
    assert vm_locked_kb() == 0  # unlocked after the run
    assert os.sched_getscheduler(0) != os.SCHED_FIFO
    if not fig["memory_locked"]:
        assert fig["memory_lock"]  # says why


def vm_locked_kb() -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmLck:"):
                return int(line.split()[1])
    return 0


def test_lock_memory_says_why_not_under_a_finite_limit_without_the_capability(monkeypatch):
    import resource

    import magman.realtime as rt

    monkeypatch.setattr(rt, "_has_capability", lambda bit: False)
    monkeypatch.setattr(resource, "getrlimit", lambda what: (8 << 20, 8 << 20))
    ok, why = lock_memory()
    assert not ok and "RLIMIT_MEMLOCK" in why


@pytest.mark.slow
def test_magman_run_reports_the_start_up_figures():
    twin = TwinProcess(duration=40)
    try:
        from twin_helpers import magman as magman_proc

        rc, rep, err = wait_json(magman_proc("run", "--twin", f"127.0.0.1:{twin.port}",
                                             "--duration", "1.5", "--json"))
    finally:
        twin.kill()
    assert rc in (0, 1), err  # 1 only if this machine stalled the loop for 50 ms
    for k in ("first_300_ticks_max_step_latency_s", "watchdog_overruns", "watchdog_s",
              "sched_fifo_granted", "memory_locked", "memory_lock"):
        assert k in rep, k
    assert (rc == 1) == (rep["watchdog_overruns"] > 0)
    assert rep["first_300_ticks_max_step_latency_s"] <= rep["step_latency_max_s"]
