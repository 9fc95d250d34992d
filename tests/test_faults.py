"""Injected faults in the closed loop and the injector itself (issue 9 item 6, issue 13 item 3)."""

import os
import subprocess
import sys

import numpy as np
import pytest

from magman.faults import FaultConfig, FaultInjector, SimulatedLink
from magman.measurement import Measurement
from magman.params import ParameterError
from magman.scenario import builtin_scenario, scenario_from_dict
from magman.simulation import simulate

DT = 1 / 270


def test_ball_lost_all_off_within_timeout_and_reacquired():
    r = simulate(builtin_scenario("faults_ball_lost").replace(duration_s=14.0))
    m = r.fault_metrics()
    # The last frame showing the ball was captured at or before the removal, so all-off
    # comes at most lost_timeout_s (0.2 s) plus one control tick after it.
    assert m["fault_to_all_off_s"] <= 0.2 + DT + 1e-9
    assert m["max_activation_after_all_off"] == 0.0
    back = r.t >= 11.0 + 2 / 45 + DT  # two frames after the return: re-acquired
    assert np.any(r.activations[back] > 0.05)
    assert r.supervisor_counts["reacquired"] == 1


def test_outliers_are_gated_and_the_oscillation_reaches_steady_state():
    r = simulate(builtin_scenario("faults_outliers"))
    m = r.metrics().to_dict()
    # Single-tick estimate change: the ball moves at most v_max / 270 Hz = 1.5 mm per
    # tick, plus the Kalman correction of noise (0.3 mm): far below the 3 cm outliers.
    assert r.fault_metrics()["max_estimate_jump_m"] <= 0.003
    assert m["time_to_steady_s"] is not None and m["time_to_steady_s"] < 10.0
    assert r.supervisor_counts["outlier"] + r.supervisor_counts["off_bowl"] > 40


@pytest.mark.parametrize("fault", ["dropout_windows_s", "stall_windows_s"])
def test_camera_dropout_or_stall_longer_than_the_timeout_switches_off_and_recovers(fault):
    # a stalled source keeps delivering its last frame: stale, refused, like no frame
    s = builtin_scenario("natural_oscillation").replace(
        duration_s=6.0, faults=FaultConfig(**{fault: ((3.0, 3.5),)}))
    r = simulate(s)
    off = np.all(r.activations == 0, axis=1)
    # the last frame accepted was captured before 3.0 s: off by 3.2 s + one tick
    k0 = int(3.2 / DT) + 2
    assert np.all(off[k0:int(3.5 / DT)])
    assert np.any(r.activations[r.t > 3.7] > 0.05)


def test_driver_stall_coils_off_by_device_watchdog_and_supervisor():
    s = builtin_scenario("natural_oscillation").replace(
        duration_s=5.0, faults=FaultConfig(driver_stall_windows_s=((2.0, 2.4),)))
    seen = []
    simulate(s, on_tick=lambda k, t, c, cmd, u: seen.append((t, cmd.all_off, u.max())))
    t, off, umax = (np.array(x) for x in zip(*seen, strict=True))
    stall = (t >= 2.0) & (t < 2.4)
    # the device's watchdog: the coils hold the last command for < 50 ms, then 0
    assert np.all(umax[stall & (t >= 2.0 + 0.05 + DT)] == 0.0)
    # the supervisor commands all-off once no acknowledgement came for > 50 ms
    assert np.all(off[stall & (t > 2.0 + 0.05 + DT)])
    assert not np.any(off[t < 2.0]) and np.any(umax[t > 2.5] > 0.05)


def test_injector_counts_and_keeps_camera_noise_draws():
    m = Measurement(1.0, 1.0 + 1 / 45, np.array([[0.01, 0.0]]), frame_id=45)
    inj = FaultInjector(FaultConfig(duplicate_rate=1.0), 0, 1 / 45)
    assert len(inj.apply(m)) == 2
    inj = FaultInjector(FaultConfig(frame_loss_rate=0.3), 0, 1 / 45)
    kept = sum(len(inj.apply(m)) for _ in range(2000))
    # binomial: 1400 expected, sd sqrt(2000 * 0.3 * 0.7) = 20.5; 5 sd either side
    assert abs(kept - 1400) < 5 * 20.5
    inj = FaultInjector(FaultConfig(late_rate=1.0, late_delay_s=0.15), 0, 1 / 45)
    assert abs(inj.apply(m)[0].delivery_s - m.delivery_s - 0.15) < 1e-12
    inj = FaultInjector(FaultConfig(out_of_order_rate=1.0), 0, 1 / 45)
    assert inj.apply(m)[0].delivery_s > m.delivery_s + 1 / 45
    inj = FaultInjector(FaultConfig(ball_removed_s=0.5), 0, 1 / 45)
    assert np.all(np.isnan(inj.apply(m)[0].positions_m))
    inj = FaultInjector(FaultConfig(stall_windows_s=((1.5, 2.0),)), 0, 1 / 45)
    inj.apply(m)
    later = Measurement(1.6, 1.6 + 1 / 45, np.array([[0.02, 0.0]]), frame_id=72)
    rep = inj.apply(later)[0]
    assert rep.frame_id == 45 and rep.capture_s == 1.0  # the stalled source repeats itself
    # without faults the loop draws exactly the camera noise it drew before: same run
    a = simulate(builtin_scenario("natural_oscillation").replace(duration_s=1.0))
    b = simulate(builtin_scenario("natural_oscillation").replace(
        duration_s=1.0, faults=FaultConfig(dropout_windows_s=((5.0, 6.0),))))
    assert np.array_equal(a.activations, b.activations)


def test_simulated_link_watchdog():
    link = SimulatedLink(FaultConfig(driver_stall_windows_s=((1.0, 2.0),)), 2)
    assert np.array_equal(link.transmit(0.99, np.array([0.5, 0.2])), [0.5, 0.2])
    assert np.array_equal(link.transmit(1.03, np.array([0.9, 0.9])), [0.5, 0.2])  # held
    assert np.array_equal(link.transmit(1.05, np.array([0.9, 0.9])), [0.0, 0.0])  # watchdog
    assert link.status(1.5).last_ack_age_s == pytest.approx(0.51)


@pytest.mark.parametrize("table, key", [
    ({"frame_loss_rate": 1.5}, "frame_loss_rate"),
    ({"dropout_windows_s": [[2.0, 1.0]]}, "dropout_windows_s"),
    ({"dropout_windows_s": 3}, "dropout_windows_s"),
    ({"ball_removed_s": 5.0, "ball_returned_s": 4.0}, "ball_returned_s"),
    ({"outlier_rate": "x"}, "outlier_rate"),
])
def test_bad_fault_tables_name_the_key(table, key):
    with pytest.raises(ParameterError, match=key):
        scenario_from_dict({"faults": table})


_LOAD = "import time\nt = time.time()\nwhile time.time() - t < 120:\n    pass\n"


def test_rendered_run_identical_under_load():
    """Issue 13 item 3: same seed, same run, while two processes load both cores."""
    s = builtin_scenario("natural_oscillation_rendered").replace(duration_s=2.0)
    a = simulate(s)
    loads = [subprocess.Popen([sys.executable, "-c", _LOAD]) for _ in range(os.cpu_count() or 2)]
    try:
        b = simulate(s)
    finally:
        for p in loads:
            p.kill()
            p.wait()
    assert np.array_equal(a.activations, b.activations)
    assert np.array_equal(a.measured, b.measured, equal_nan=True)
    assert a.metrics().to_dict() == b.metrics().to_dict()


def test_fault_scenarios_report_their_reactions_in_json(tmp_path, capsys):
    import json

    from magman.cli import main

    rc = main(["demo", "faults_ball_lost", "--json", "--no-plots", "--out", str(tmp_path / "a")])
    d = json.loads(capsys.readouterr().out)
    assert rc == 0 and d["fault_to_all_off_s"] <= 0.25
    assert d["max_activation_after_all_off"] == 0
    rc = main(["demo", "faults_outliers", "--json", "--no-plots", "--out", str(tmp_path / "b")])
    d = json.loads(capsys.readouterr().out)
    assert rc == 0 and d["max_estimate_jump_m"] <= 0.01 and d["time_to_steady_s"] < 10
    assert json.loads((tmp_path / "b" / "metrics.json").read_text())["max_estimate_jump_m"] \
        == d["max_estimate_jump_m"]


def test_predraw_is_what_apply_draws_frame_by_frame():
    # The compiled draws (FaultInjector.predraw, numba's Generator) against numpy's own
    # generator drawing a frame at a time as the module docstring of apply() orders it
    # (u (6,), the angles, ball, kind): the same outliers (code, ball, offset), the same
    # lost frames, and the generator left where numpy leaves it.
    cfg = FaultConfig(outlier_rate=0.3, frame_loss_rate=0.2, outlier_offset_m=0.05)
    for seed, balls in ((0, 1), (3, 2), (11, 3), (29, 4)):
        fast = FaultInjector(cfg, seed, 1 / 45)
        ref = FaultInjector(cfg, seed, 1 / 45)
        got = fast.predraw(400, balls)
        want = np.zeros((400, 3, 2))
        for i in range(400):
            u, angle = ref.rng.random(6), ref.rng.uniform(0, 2 * np.pi, size=balls)
            ball, kind = int(ref.rng.integers(0, balls)), int(ref.rng.integers(0, 3))
            if u[0] < cfg.outlier_rate:
                want[i, 0] = kind + 1, ball
                want[i, 1] = ref._offset(angle[ball])
            want[i, 2, 0] = float(u[1] < cfg.frame_loss_rate)
        assert np.array_equal(got, want)
        assert 0 < np.count_nonzero(got[:, 0, 0]) < 400 and 0 < np.count_nonzero(got[:, 2, 0])
        assert np.array_equal(fast.rng.random(4), ref.rng.random(4))
