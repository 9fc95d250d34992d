"""The batched closed loop: every member is its own ``simulate()`` run, bit for bit.

The kernel calls the same compiled plant, allocation and estimator steps as
``simulate()`` and does the Python parts with the same IEEE operations in the
same order, so the expected difference is exactly zero -- not a tolerance.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest

from magman.batch import simulate_batch, unsupported_reason
from magman.layouts import IP
from magman.params import ParameterError
from magman.scenario import builtin_scenario, scenario_from_dict
from magman.simulation import simulate
from magman.sweep import SCENARIO_DIR, _set_dotted, load_scenario_data

FIELDS = ("t", "positions", "velocities", "estimates", "measured", "force_desired",
          "force_model", "force_plant", "activations", "allocation_residual")


def _scenario(duration_s: float = 1.5, seed: int = 1, name: str = "natural_oscillation",
              **keys: object):
    data = copy.deepcopy(load_scenario_data(name, SCENARIO_DIR))
    for k, v in keys.items():
        _set_dotted(data, k.replace("__", "."), v)
    data["duration_s"], data["seed"] = duration_s, seed
    return scenario_from_dict(data)


def _assert_same(batched, alone) -> None:
    for name in FIELDS:
        a, b = getattr(alone, name), getattr(batched, name)
        assert a.shape == b.shape, name
        assert np.array_equal(a, b, equal_nan=True), f"{name}: max |diff| " \
            f"{np.nanmax(np.abs(a - b))}"
    assert (batched.event, batched.event_time_s, batched.collisions, batched.ticks) == \
        (alone.event, alone.event_time_s, alone.collisions, alone.ticks)
    assert (batched.reference is None) == (alone.reference is None)
    if alone.reference is not None:
        assert np.array_equal(batched.reference, alone.reference, equal_nan=True)
    assert batched.supervisor_counts == alone.supervisor_counts
    assert batched.metrics().to_dict() == alone.metrics().to_dict()


MEMBERS = [
    _scenario(),
    _scenario(seed=7, plant__friction_b=0.05, plant__coil_coefficient_factor=1.2),
    _scenario(seed=8, plant__tilt_deg=2.0, camera__delay_samples=0),
    _scenario(seed=9, camera__delay_samples=3, controller__pid_y__kp=0.02),
    _scenario(seed=10, camera__noise_std_m=0.0, initial__positions_m=[[-0.01, 0.03]]),
    _scenario(seed=11, controller__force_n=0.04, allocation__regularization=1e-6),
]


def test_members_equal_their_own_simulate_runs() -> None:
    """Different parameters and seeds in one kernel call; each equals its simulate()."""
    res = simulate_batch(MEMBERS)
    assert res.batched == list(range(len(MEMBERS))) and not res.fallback
    for member, r in zip(MEMBERS, res, strict=True):
        _assert_same(r, simulate(member, engine="objects"))
    # the members really differ (the test would be weak if they did not)
    assert len({float(r.positions[-1, 0, 0]) for r in res}) == len(MEMBERS)


HOLD = {"kind": "position_hold", "target_m": [[0.01, -0.01]]}
LAW_MEMBERS = {
    # each controller law of the kernel: members of different seeds and parameters
    "reference_tracking": [
        _scenario(2.0, 2, "reference_tracking"),
        _scenario(2.0, 3, "reference_tracking", controller__speed_m_s=0.2,
                  plant__friction_b=0.05, controller__phase_s=[0.3]),
        _scenario(2.0, 4, "reference_tracking", controller__pid_x__kp=0.1,
                  controller__pid_y__ki=0.0, camera__delay_samples=2)],
    "reference_tracking_two_balls": [
        _scenario(2.0, 5, "reference_tracking", initial__positions_m=[[0.02, 0.015],
                  [-0.03, -0.02]], controller__axis_deg=[0.0, 90.0],
                  controller__phase_s=[0.0, 0.4])],
    "trajectory_circle": [
        _scenario(3.0, 4, "trajectory_circle"),
        _scenario(3.0, 6, "trajectory_circle", controller__lead_in_s=0.5,
                  controller__size_m=0.025, plant__coil_coefficient_factor=1.0)],
    "trajectory_figure8": [
        _scenario(3.0, 5, "trajectory_figure8"),
        _scenario(3.0, 7, "trajectory_figure8", controller__lead_in_s=0.3,
                  controller__v_cap_m_s=0.2, controller__pid__kp=0.3)],
    "position_hold": [
        _scenario(1.5, 2, controller=HOLD),
        _scenario(1.5, 3, controller={**HOLD, "target_m": [[-0.02, 0.0]]},
                  plant__tilt_deg=1.0)],
}


EST_MEMBERS = {
    # each estimator of the kernel: members of different seeds and parameters
    "observer": [
        _scenario(2.0, 1, "thesis_observer"),
        _scenario(2.0, 2, "thesis_observer", estimator__poles=[0.85, 0.1],
                  camera__delay_samples=2),
        _scenario(2.0, 3, "thesis_observer", estimator__gain=[0.006, 0.1],
                  estimator__model_friction="on", plant__friction_b=0.05)],
    "none": [
        _scenario(1.5, 2, estimator={"kind": "none"}),
        _scenario(1.5, 3, estimator={"kind": "none"}, camera__rate_hz=90.0)],
    "reset": [
        _scenario(1.5, 4, estimator={"kind": "reset"}),
        _scenario(1.5, 5, estimator={"kind": "reset", "poles": [0.8, 0.02]},
                  estimator__model_slopes="on", plant__tilt_deg=1.0)],
}
LAW_MEMBERS.update({f"estimator_{k}": v for k, v in EST_MEMBERS.items()})


@pytest.mark.parametrize("law", list(LAW_MEMBERS))
def test_every_law_equals_its_own_simulate_runs(law: str) -> None:
    """Each controller law in the kernel: every member its own simulate(), bit for bit."""
    members = LAW_MEMBERS[law]
    res = simulate_batch(members)
    assert res.batched == list(range(len(members))) and not res.fallback, res.fallback
    for member, r in zip(members, res, strict=True):
        _assert_same(r, simulate(member, engine="objects"))
    assert len({float(r.positions[-1, 0, 0]) for r in res}) == len(members)


def test_members_of_different_laws_share_one_model() -> None:
    """One model (one kernel call) holds members of four laws and four estimators."""
    from magman.compiled import batch_structure, compile

    members = [MEMBERS[0], LAW_MEMBERS["reference_tracking"][0],
               LAW_MEMBERS["trajectory_circle"][1], LAW_MEMBERS["position_hold"][0],
               EST_MEMBERS["observer"][1], EST_MEMBERS["none"][0], EST_MEMBERS["reset"][1]]
    assert len({batch_structure(m) for m in members}) == 1
    model = compile(members)
    assert len(set(model.ip[:, IP.ctrl_kind].tolist())) == 4
    assert len(set(model.ip[:, IP.est_kind].tolist())) == 4
    res = simulate_batch(members)
    assert not res.fallback
    for member, r in zip(members, res, strict=True):
        _assert_same(r, simulate(member, engine="objects"))


def test_simulate_compiled_runs_every_law_as_the_objects_do() -> None:
    """simulate(engine="compiled") -- the kernel with one member -- for the new structures."""
    for member in (LAW_MEMBERS["reference_tracking"][1], LAW_MEMBERS["trajectory_figure8"][1],
                   EST_MEMBERS["observer"][0], EST_MEMBERS["reset"][0]):
        _assert_same(simulate(member, engine="compiled"), simulate(member, engine="objects"))


def test_parallel_and_serial_drivers_agree() -> None:
    a = simulate_batch(MEMBERS[:3], parallel=True)
    b = simulate_batch(MEMBERS[:3], parallel=False)
    for ra, rb in zip(a, b, strict=True):
        _assert_same(ra, rb)


def test_structures_are_grouped_two_balls_and_an_8x8_array() -> None:
    two = _scenario(seed=3, initial__positions_m=[[0.02, 0.015], [-0.02, -0.04]],
                    controller__axis_deg=[0.0, 90.0])
    big = _scenario(seed=4, coils__rows=8, coils__cols=8)
    res = simulate_batch([two, MEMBERS[0], big])
    assert not res.fallback
    for member, r in zip([two, MEMBERS[0], big], res, strict=True):
        _assert_same(r, simulate(member, engine="objects"))


def test_a_member_that_leaves_the_surface() -> None:
    """The plant's event ends the member where simulate() ends it."""
    wild = _scenario(duration_s=3.0, controller__force_n=0.5, controller__v_max_m_s=5.0,
                     controller__active_radius_m=0.2)
    res = simulate_batch([wild, MEMBERS[0]])
    alone = simulate(wild, engine="objects")
    assert alone.event == "left_surface"
    _assert_same(res[0], alone)


def test_fallback_to_simulate_is_exact_and_says_why() -> None:
    other = _scenario(duration_s=1.0).replace(model="rolling")  # the exact plant: not batched
    assert "model" in unsupported_reason(other)
    res = simulate_batch([other, MEMBERS[0]])
    assert res.batched == [1]
    assert "model" in res.fallback[0]
    _assert_same(res.results[0], simulate(other, engine="objects"))


def test_lost_balls_all_off_and_reacquisition_run_batched() -> None:
    """The supervisor's reactions in the kernel: lost balls, all coils off, re-acquired.

    With a lost timeout shorter than the camera's delay every ball is lost before
    its frames arrive and re-acquired by them, again and again (the coils off in
    between, the controller restarted, the estimator reset); a tight gate turns
    noisy frames into outliers, and consistent ones re-lock the estimate.
    """
    members = [
        _scenario(supervisor__lost_timeout_s=0.01),
        _scenario(seed=5, supervisor__lost_timeout_s=0.03, supervisor__reacquire_frames=3),
        _scenario(seed=6, supervisor__gate_sigmas=0.5, camera__noise_std_m=0.002),
        _scenario(seed=2, supervisor__gate_sigmas=0.3, camera__noise_std_m=0.003,
                  supervisor__divergence_margin_m=1e-3),
    ]
    res = simulate_batch(members)
    assert res.batched == list(range(len(members))) and not res.fallback
    counts = []
    for member, r in zip(members, res, strict=True):
        alone = simulate(member, engine="objects")
        _assert_same(r, alone)
        counts.append(alone.supervisor_counts)
    # the runs really take these paths (else the test would prove nothing)
    assert counts[0].get("ball_lost") and counts[0].get("reacquired")
    assert counts[1].get("ball_lost") and counts[1].get("reacquired")
    assert counts[2].get("outlier") and counts[3].get("estimator_reset")
    assert any(np.all(r.activations == 0.0, axis=1).any() for r in res.results[:2])


def test_bad_members_are_refused() -> None:
    with pytest.raises(ParameterError, match=r"scenarios\[1\]"):
        simulate_batch([MEMBERS[0], "natural_oscillation"])


def test_simulate_runs_compiled_bit_for_bit_and_falls_back_where_it_must() -> None:
    """simulate()'s default engine is the kernel with one member: the same run exactly."""
    from magman.interrupts import StopOnSignal

    member = MEMBERS[1]
    objects = simulate(member, engine="objects")
    _assert_same(simulate(member), objects)
    _assert_same(simulate(member, engine="compiled", controls=StopOnSignal()), objects)
    # lost balls (the first frame comes after the lost timeout): compiled too, exactly
    lost = _scenario(supervisor__lost_timeout_s=0.01)
    auto = simulate(lost)
    assert simulate(lost, engine="objects").supervisor_counts.get("ball_lost")
    _assert_same(auto, simulate(lost, engine="objects"))


def test_simulate_compiled_names_what_it_lacks() -> None:
    other = _scenario(duration_s=0.1).replace(model="rolling")
    with pytest.raises(ParameterError, match="model = 'rolling'"):
        simulate(other, engine="compiled")
    with pytest.raises(ParameterError, match="on_tick"):
        simulate(MEMBERS[0], engine="compiled", on_tick=lambda *a: None)
    with pytest.raises(ParameterError, match="engine = 'fast'"):
        simulate(MEMBERS[0], engine="fast")


def test_a_stop_between_chunks_ends_the_compiled_run_as_simulate_does() -> None:
    """controls.stop, read between chunks, ends the run before a tick: that tick's time."""

    class StopAfter:
        stop_only, all_off = True, False

        def __init__(self, reads: int) -> None:
            self.reads = reads

        @property
        def stop(self) -> bool:
            self.reads -= 1
            return self.reads < 0

    r = simulate(MEMBERS[0], controls=StopAfter(3), engine="compiled")
    assert r.event == "stopped" and 0 < r.ticks < 405
    assert r.event_time_s == pytest.approx(r.ticks / 270.0, abs=1e-12)
    head = simulate(MEMBERS[0].replace(duration_s=r.ticks / 270.0), engine="objects")
    assert np.array_equal(r.positions, head.positions)


# -- the task laws (magman.tasks): exit velocity, synchronised oscillation -------------------

def _named(name: str, duration_s: float, seed: int, **keys: object):
    data = copy.deepcopy(load_scenario_data(name, SCENARIO_DIR))
    for k, v in keys.items():
        _set_dotted(data, k.replace("__", "."), v)
    data["duration_s"], data["seed"] = duration_s, seed
    return scenario_from_dict(data)


def _all_equal(members) -> None:
    res = simulate_batch(members)
    assert res.batched == list(range(len(members))) and not res.fallback, res.fallback
    for member, r in zip(members, res, strict=True):
        _assert_same(r, simulate(member, engine="objects"))
    return res


def test_exit_velocity_members_equal_their_own_simulate_runs() -> None:
    """Launch speeds found by shooting are the law's parameters: members with one, two
    and three heights (law vectors of different lengths, padded) in one model."""
    members = [
        _named("exit_velocity", 9.0, 6),
        _named("exit_velocity", 9.0, 2, controller__heights_m=[0.005],
               controller__hold_s=1.0),
        _named("exit_velocity", 9.0, 3, controller__heights_m=[0.003, 0.005, 0.004],
               controller__direction_deg=30.0, controller__hold_s=0.8,
               plant__coil_coefficient_factor=1.1),
    ]
    res = _all_equal(members)
    # simulate()'s default engine runs the kernel for this structure: the same run
    _assert_same(simulate(members[1]), res[1])
    # every member launched at least once (pushed past the centre), differently
    assert all(float(r.positions[:, 0, :2].max()) > 0.03 for r in res)
    assert len({float(r.positions[-1, 0, 0]) for r in res}) == len(members)


def test_sync_members_of_two_and_three_balls_equal_their_own_simulate_runs() -> None:
    """Formation, launch, release in turn and the phase law, several seeds and gains."""
    members = [
        _named("two_ball_sync", 8.0, 3),
        _named("two_ball_sync", 8.0, 5, controller__phase_gain=2.0,
               controller__phase_integral_gain=0.2, initial__positions_m=[[0.01, 0.03],
                                                                          [-0.03, 0.0]]),
        _named("three_ball_sync", 8.0, 3),
        _named("three_ball_sync", 8.0, 4, controller__speed_m_s=0.18,
               plant__coil_coefficient_factor=1.2, controller__safety_margin_m=0.02),
    ]
    res = _all_equal(members)
    _assert_same(simulate(members[2]), res[2])
    for r in res:  # launched and crossing: every ball has moved through the centre region
        assert float(np.linalg.norm(r.positions[:, :, :2], axis=2).min(axis=0).max()) < 0.01


def test_sync_and_natural_oscillation_members_share_one_model() -> None:
    """The kernel dispatches on each member's law: one structure, two controllers."""
    from magman.compiled import compile as compile_model

    nat = _scenario(seed=3, initial__positions_m=[[0.02, 0.015], [-0.02, -0.04]],
                    controller__axis_deg=[0.0, 90.0], ball__preset="small")
    sync = _named("two_ball_sync", 4.0, 2)
    assert compile_model([nat, sync]).n_members == 2
    _all_equal([nat, sync])


def test_sync_on_an_8x8_array_with_three_and_four_balls() -> None:
    """K = 64 coils with B = 3 and B = 4 (the n-ball runs of benchmarks/n_balls.py)."""
    three = _named("three_ball_sync_8x8", 4.0, 3)
    four = _named("three_ball_sync_8x8", 4.0, 5,
                  controller__axis_deg=[0.0, 45.0, 90.0, 135.0],
                  initial__positions_m=[[-0.04, 0.05], [0.06, -0.02], [-0.02, -0.06],
                                        [0.05, 0.05]])
    four_4x4 = _named("three_ball_sync", 4.0, 1, controller__axis_deg=[0.0, 45.0, 90.0, 135.0],
                      initial__positions_m=[[-0.02, 0.025], [0.03, -0.01], [-0.01, -0.03],
                                            [0.025, 0.03]])
    for members in ([three], [four], [four_4x4]):
        res = _all_equal(members)
        assert res[0].activations.shape[1] == members[0].platform.coils.n_coils


def test_injected_faults_run_batched_each_member_its_own_simulate() -> None:
    """Outlier and lost frames, the ball removed and put back: in the compiled camera.

    The faults' random draws come from each member's own injector generator (its
    seed), pre-drawn in the order simulate() draws them; the supervisor's counts,
    the all-off ticks and the re-acquisition follow from them, bit for bit.
    """
    members = [_named("faults_outliers", 4.0, seed) for seed in (1, 2, 3)] + [
        _named("faults_outliers", 3.0, 4, faults__outlier_rate=0.3,
                 faults__frame_loss_rate=0.2, faults__outlier_offset_m=0.01),
        _named("faults_ball_lost", 2.5, 1, faults__ball_removed_s=1.0,
                 faults__ball_returned_s=1.6),
        _named("faults_ball_lost", 2.5, 7, faults__ball_removed_s=0.7,
                 faults__ball_returned_s=1.2, faults__outlier_rate=0.05),
    ]
    assert all(unsupported_reason(m) is None for m in members)
    res = simulate_batch(members)
    assert res.batched == list(range(len(members))) and not res.fallback
    counts = []
    for member, r in zip(members, res, strict=True):
        alone = simulate(member, engine="objects")
        _assert_same(r, alone)
        assert r.fault_metrics() == alone.fault_metrics()
        counts.append(alone.supervisor_counts)
    # the paths are really taken: outliers of every kind, lost and re-acquired balls
    assert all(c.get("outlier") and c.get("off_bowl") for c in counts[:4])
    assert len({tuple(sorted(c.items())) for c in counts[:3]}) == 3  # the seeds differ
    for c, r in zip(counts[4:], res.results[4:], strict=True):
        assert c.get("ball_lost") == 1 and c.get("reacquired") == 1
        assert r.fault_metrics()["fault_to_all_off_s"] is not None


def test_faults_the_kernel_cannot_inject_fall_back_by_name() -> None:
    late = _named("faults_outliers", 0.5, 1, faults__late_rate=0.1)
    assert "faults.late_rate" in unsupported_reason(late)
    stall = _named("faults_outliers", 0.5, 1, faults__stall_windows_s=[[0.1, 0.2]])
    assert "faults.stall_windows_s" in unsupported_reason(stall)


def test_ball_seconds_without_a_history_are_the_same():
    s = builtin_scenario("two_ball_sync").replace(duration_s=0.5)
    runs = [s, s.replace(seed=2)]
    kept, bare = simulate_batch(runs), simulate_batch(runs, keep_history=False)
    assert bare[0].positions.shape[0] == 0
    assert bare.ball_seconds == kept.ball_seconds == 2 * 2 * 135 / 270
    assert [r.duration_s for r in bare] == [r.duration_s for r in kept]
