"""ControlStep and its supervisor: each fault of issue 9 item 6 and its reaction.

The step is driven directly with synthetic measurements of a ball at rest (or
moving slowly) on the flat region, a frame every 6 ticks delivered 6 ticks
after its capture, as the camera model does.
"""

import math

import numpy as np
import pytest

from magman.drivers.base import DriverStatus
from magman.measurement import Measurement
from magman.scenario import builtin_scenario
from magman.step import ControlStep

SC = builtin_scenario("natural_oscillation")
DT = 1 / 270
P0 = np.array([[0.02, 0.015]])


def frame(k_capture, pos=P0, delay=6, fid=None):
    return Measurement(k_capture * DT, (k_capture + delay) * DT, np.array(pos, dtype=float),
                       frame_id=k_capture // 6 if fid is None else fid)


def run(n, extra=None, drop=None, positions=None, status=None, step=None):
    """Drive a step for n ticks; extra(k) adds measurements, drop(k) removes the normal one."""
    step = step or ControlStep(SC)
    cmds = []
    for k in range(n):
        ms = []
        if k >= 6 and (k - 6) % 6 == 0 and not (drop and drop(k)):
            pos = P0 if positions is None else positions(k - 6)
            ms.append(frame(k - 6, pos))
        if extra:
            ms += extra(k)
        cmds.append(step.step(k * DT, ms, driver_status=status(k) if status else None))
    return cmds


def acts(cmds):
    return np.array([c.activations for c in cmds])


def ests(cmds):
    return np.array([c.estimate for c in cmds])


def test_interface_reset_repeats_the_run_bit_for_bit():
    step = ControlStep(SC)
    a = acts(run(120, step=step))
    step.reset()
    b = acts(run(120, step=step))
    assert a.shape == (120, 16) and np.array_equal(a, b)
    assert np.all((a >= 0) & (a <= 1)) and np.any(a > 0)


@pytest.mark.parametrize("bad", [np.nan, np.inf, 1e30, 1e300, 0.2])
def test_absurd_values_never_reach_the_coils_or_the_estimate(bad):
    # issue 9's probes: NaN, 1e30, 1e300, +0.2 m (off the bowl, rho_max = 96 mm)
    clean = run(240)
    cmds = run(240, positions=lambda k: [[bad, bad]] if k == 60 else P0)
    a = acts(cmds)
    assert np.all(np.isfinite(a)) and np.all((a >= 0) & (a <= 1))
    # the bad frame is dropped: the estimate stays within the predictor's own noise-free
    # drift of the clean run (both see the same frames otherwise)
    assert np.max(np.abs(ests(cmds) - ests(clean))[:, :, :2]) < 1e-3
    assert not any(c.all_off for c in cmds)


def test_finite_outlier_is_gated_by_how_far_the_ball_can_move():
    step = ControlStep(SC)
    gate = step.supervisor.limits.gate_m(6 * DT, step.supervisor.config.gate_sigmas)
    # The gate: v_max T_cam + a_max T_cam^2 / 2 + 5 sqrt(2) sigma, about 13 mm at 45 Hz.
    assert 0.005 < gate < 0.02
    off = P0 + [[2 * gate, 0.0]]
    cmds = run(240, positions=lambda k: off if k == 60 else P0, step=step)
    assert step.supervisor.counts.get("outlier") == 1
    jumps = np.linalg.norm(np.diff(ests(cmds)[:, 0, :2], axis=0), axis=1)
    assert jumps.max() < 1e-3


def test_ball_lost_coasts_then_all_off_then_reacquires():
    lost_from = 90  # no valid frame captured from tick 90 on, until tick 300
    cmds = run(420, positions=lambda k: [[np.nan, np.nan]] if lost_from <= k < 300 else P0)
    off = np.array([c.all_off for c in cmds])
    a = acts(cmds)
    t_off = np.flatnonzero(off)[0] * DT
    last_seen = (lost_from - 6) * DT  # capture time of the last valid frame
    # all off once 0.2 s have passed since the last valid capture, within one tick
    assert 0.2 <= t_off - last_seen <= 0.2 + DT + 1e-12
    assert not off[: int(round((last_seen + 0.2) / DT))].any()  # coasting before
    k_off = np.flatnonzero(off)[0]
    k_back = 300 + 6 + 6  # second valid frame delivered (re-acquisition needs two)
    assert np.all(off[k_off:k_back]) and np.all(a[k_off:k_back] == 0.0)
    assert not off[k_back + 1:].any()
    assert "ball_lost" in cmds[k_off].faults


def test_duplicated_stale_and_out_of_order_frames_change_nothing():
    clean = acts(run(240))
    dup = acts(run(240, extra=lambda k: [frame(k - 6)] if k >= 6 and (k - 6) % 6 == 0
                   else []))
    # an old frame (captured 4 frames earlier) arriving late and out of order
    ooo = acts(run(240, extra=lambda k: [frame(k - 30)] if k >= 30 and k % 6 == 3 else []))
    assert np.array_equal(clean, dup) and np.array_equal(clean, ooo)


def test_late_frames_are_dropped():
    # frames captured at ticks 90..126 never come, except the one of tick 90, which
    # arrives 42 ticks (0.156 s, more than max_frame_age_s = 0.1 s) after its capture
    # as the newest frame there is: it must be refused for its age alone
    gap = lambda k: 96 <= k <= 132  # noqa: E731
    clean = acts(run(240, drop=gap))
    late = acts(run(240, drop=gap, extra=lambda k: [frame(90, delay=42)] if k == 132 else []))
    assert np.array_equal(clean, late)


def test_driver_failure_and_silence_give_all_off_and_recovery():
    def status(k):
        if 60 <= k < 100:
            return DriverStatus(ok=False, message="no ack")
        if 150 <= k < 200:  # silent: acknowledgements stop at tick 150
            return DriverStatus(ok=True, last_ack_age_s=(k - 150) * DT)
        return DriverStatus(ok=True, last_ack_age_s=0.0)

    cmds = run(260, status=status)
    off = np.array([c.all_off for c in cmds])
    assert np.all(off[60:100]) and not off[100:150].any()
    # silence: all off once no acknowledgement came for more than driver_timeout_s = 50 ms
    k_silent = 150 + math.floor(0.05 / DT) + 1
    assert not off[150:k_silent].any() and np.all(off[k_silent:200])
    assert not off[200:].any()
    assert np.all(acts(cmds)[off] == 0.0)


def test_controller_nan_gives_all_off_for_that_tick_only():
    step = ControlStep(SC)
    orig = step.controller.compute
    calls = {"n": 0}

    def flaky(t, est):
        calls["n"] += 1
        f = orig(t, est)
        return np.full_like(f, np.nan) if calls["n"] == 50 else f

    step.controller.compute = flaky
    cmds = run(120, step=step)
    off = [c.all_off for c in cmds]
    assert off.count(True) == 1 and "controller_nan" in cmds[off.index(True)].faults
    assert np.all(np.isfinite(acts(cmds)))


def test_diverged_estimator_is_reset_to_consistent_frames():
    step = ControlStep(SC)
    run(60, step=step)
    # the estimator goes 2.7 km off (what an ungated 1e30 frame once did)
    step.estimator.pos[:, 0] += 2700.0
    step.estimator.z_pos[:, 0] += 2700.0
    cmds = []
    for k in range(60, 200):
        ms = [frame(k - 6)] if (k - 6) % 6 == 0 else []
        cmds.append(step.step(k * DT, ms))
    e = ests(cmds)[:, 0, :2]
    # three consistent frames that disagree with the estimate re-lock it: the third is
    # delivered at tick 78 (frames at 66, 72, 78), so from index 78 - 60 on the estimate
    # is back near the (static) frames -- within the gate, since the model believes the
    # pushes that the synthetic static ball ignores
    near = np.linalg.norm(e - P0[0], axis=1) < step.supervisor.limits.gate_m(
        6 * DT, step.supervisor.config.gate_sigmas)
    assert not near[:18].any() and near[18:].all()
    assert step.supervisor.counts.get("estimator_reset", 0) >= 1
    assert np.all(np.isfinite(acts(cmds)))


def test_nan_estimate_is_reset():
    step = ControlStep(SC)
    run(30, step=step)
    step.estimator.pos[:] = np.nan
    cmd = step.step(30 * DT, [])
    assert np.all(np.isfinite(cmd.estimate)) and np.all(np.isfinite(cmd.activations))
    assert "estimator_reset" in cmd.faults


def test_unknown_start_keeps_coils_off_until_acquired():
    step = ControlStep(SC)
    step.reset(0.0, np.full((1, 2), np.nan))
    cmds = run(60, step=step)
    off = [c.all_off for c in cmds]
    # frames at ticks 6 and 12 (captured at 0 and 6): acquired with the second
    assert all(off[:12]) and not any(off[12:])
