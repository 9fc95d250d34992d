"""The runtime's side of the driver: an all-off verdict goes out as a flagged ALL_OFF (never
as zero codes), a driver fault that ends the run stops the loop, the operator's all-off too.

Stand-in step, source and driver; no sockets.
"""

import time
from types import SimpleNamespace

import numpy as np
import pytest

from magman.drivers.base import Driver, DriverStatus
from magman.measurement import Command
from magman.runtime import Runtime, _OperatorGate
from magman.sources.base import Source

# reads the wall clock (deadlines of a real-time loop): make test runs it alone
pytestmark = pytest.mark.realtime

RATE = 270.0


class NoFrames(Source):
    def poll(self, now_s):
        return []


class OffEvery3rd:
    """u = 0.5 on every coil, except that every third tick the supervisor says all-off."""

    def __init__(self):
        self.n = 0

    def reset(self, t_s=0.0):
        pass

    def step(self, t_s, measurements, driver_status=None):
        self.n += 1
        off = self.n % 3 == 0
        z = np.zeros((1, 2))
        return Command(t_s, np.zeros(4) if off else np.full(4, 0.5), np.zeros((1, 4)), z, z,
                       all_off=off)


class Recorder(Driver):
    """Keeps every call; its status turns fatal after ``fatal_after`` sends."""

    def __init__(self, fatal_after=None):
        self.calls = []
        self.fatal_after = fatal_after

    def send(self, activations):
        self.calls.append(("send", np.array(activations)))

    def all_off(self):
        self.calls.append(("all_off", None))

    def status(self):
        n = len(self.calls)
        fatal = self.fatal_after is not None and n >= self.fatal_after
        return DriverStatus(ok=not fatal, fatal=fatal, message="module 0 rebooted" if fatal
                            else "ok", last_ack_age_s=0.0)


def test_an_all_off_verdict_is_a_flagged_all_off_never_zero_codes():
    drv = Recorder()
    out = Runtime(OffEvery3rd(), NoFrames(), drv, RATE, 1, 4, realtime=False).run(0.1)
    ticks = drv.calls[:out.ticks]
    kinds = [k for k, _ in ticks]
    assert kinds.count("all_off") == out.ticks // 3
    assert all(k == ("all_off" if (i + 1) % 3 == 0 else "send") for i, k in enumerate(kinds))
    assert all(np.all(u == 0.5) for k, u in ticks if k == "send")
    assert [k for k, _ in drv.calls[out.ticks:]] == ["all_off", "all_off"]  # the stop, twice


def test_a_fatal_driver_fault_stops_the_run_with_coils_off():
    drv = Recorder(fatal_after=20)
    t0 = time.monotonic()
    out = Runtime(OffEvery3rd(), NoFrames(), drv, RATE, 1, 4, realtime=False).run(30.0)
    assert time.monotonic() - t0 < 10  # not the 30 s asked for
    assert out.stopped_by == "driver fault" and out.ticks == 21
    assert drv.calls[-1][0] == "all_off"


def test_the_operators_all_off_is_a_flagged_all_off():
    drv = Recorder()
    controls = SimpleNamespace(all_off=True)
    gate = _OperatorGate(drv, controls)
    gate.send(np.full(4, 0.5))
    controls.all_off = False
    gate.send(np.full(4, 0.5))
    assert [k for k, _ in drv.calls] == ["all_off", "send"]
