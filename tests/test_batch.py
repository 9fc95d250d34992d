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
from magman.params import ParameterError
from magman.scenario import scenario_from_dict
from magman.simulation import simulate
from magman.sweep import SCENARIO_DIR, _set_dotted, load_scenario_data

FIELDS = ("t", "positions", "velocities", "estimates", "measured", "force_desired",
          "force_model", "force_plant", "activations", "allocation_residual")


def _scenario(duration_s: float = 1.5, seed: int = 1, **keys: object):
    data = copy.deepcopy(load_scenario_data("natural_oscillation", SCENARIO_DIR))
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
    other = scenario_from_dict({**load_scenario_data("reference_tracking", SCENARIO_DIR),
                                "duration_s": 1.0})
    lost = _scenario(supervisor__lost_timeout_s=0.01)  # the first frame is 22 ms late
    assert "controller.kind" in unsupported_reason(other)
    assert unsupported_reason(lost) is None
    res = simulate_batch([other, lost, MEMBERS[0]])
    assert res.batched == [2]
    assert "controller.kind" in res.fallback[0]
    assert "nominal path" in res.fallback[1]
    for member, r in zip([other, lost], res.results[:2], strict=True):
        _assert_same(r, simulate(member, engine="objects"))
    assert simulate(lost, engine="objects").supervisor_counts.get("ball_lost")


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
    # the nominal path left (the first frame is late): run again tick by tick, exactly
    lost = _scenario(supervisor__lost_timeout_s=0.01)
    auto = simulate(lost)
    assert auto.supervisor_counts.get("ball_lost")
    _assert_same(auto, simulate(lost, engine="objects"))


def test_simulate_compiled_names_what_it_lacks() -> None:
    other = scenario_from_dict({**load_scenario_data("reference_tracking", SCENARIO_DIR),
                                "duration_s": 0.1})
    with pytest.raises(ParameterError, match="controller.kind"):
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
