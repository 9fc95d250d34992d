"""The multirate closed loop end to end (Sec 5.3-5.6)."""

import numpy as np
import pytest

from magman.scenario import builtin_scenario
from magman.simulation import simulate


@pytest.fixture(scope="module")
def demo():
    return simulate(builtin_scenario("natural_oscillation"))


def test_demo_reaches_steady_oscillation_within_6_s(demo):
    m = demo.metrics()
    assert demo.event is None and not m.left_surface
    assert m.time_to_steady_s is not None and m.time_to_steady_s < 6.0
    assert m.y_rms_m < 0.002


def test_activations_always_in_unit_interval(demo):
    u = demo.activations
    assert np.all(np.isfinite(u)) and u.min() >= 0.0 and u.max() <= 1.0


def test_multirate_timing(demo):
    # 270 Hz control, a new camera value every 6 ticks, one frame (22.2 ms) late.
    t = demo.t
    assert np.allclose(np.diff(t), 1 / 270)
    m = demo.measured[:, 0, 0]
    changes = np.nonzero(np.diff(np.nan_to_num(m)) != 0)[0] + 1
    assert np.all(np.diff(changes) == 6)
    assert changes[0] == 6


def test_predictor_beats_the_camera(demo):
    # The delay-compensating estimate must be closer to the truth than the delayed camera.
    est = np.linalg.norm(demo.estimates[270:, 0, :2] - demo.positions[270:, 0, :2], axis=1)
    cam = np.linalg.norm(demo.measured[270:, 0, :2] - demo.positions[270:, 0, :2], axis=1)
    assert np.sqrt(np.mean(est**2)) < 0.5 * np.sqrt(np.mean(cam**2))


def test_reference_tracking_holds_its_oscillation():
    r = simulate(builtin_scenario("reference_tracking"))
    m = r.metrics()
    assert r.event is None and m.time_to_steady_s is not None and m.time_to_steady_s < 10
    assert m.y_rms_m < 0.002


def test_deterministic_with_seed():
    s = builtin_scenario("natural_oscillation").replace(duration_s=2.0)
    a, b = simulate(s), simulate(s)
    np.testing.assert_array_equal(a.positions, b.positions)
    c = simulate(s.replace(seed=99))
    assert not np.array_equal(a.positions, c.positions)


def test_natural_oscillation_holds_with_vision_in_the_loop():
    # Every frame rendered and measured by the thesis detector + correction.
    s = builtin_scenario("natural_oscillation_rendered").replace(duration_s=12.0)
    r = simulate(s)
    m = r.metrics()
    assert r.event is None and m.time_to_steady_s is not None and m.time_to_steady_s < 6.0
    assert m.y_rms_m < 0.002
    # the detector found the ball in every frame: NaN only before the first delivery,
    # one frame (6 ticks) plus the processing time rounded up to whole ticks
    missing = np.isnan(r.measured[:, 0, 0])
    first = int(np.argmin(missing))
    assert 6 <= first <= 8 and not np.any(missing[first:])


def test_position_hold_parks_the_ball_at_the_set_point():
    from magman.control import PositionHold

    s = builtin_scenario("natural_oscillation").replace(
        controller_kind="position_hold", duration_s=6.0,
        controller=PositionHold.Config(target_m=((-0.02, 0.01),)))
    r = simulate(s)
    last = r.positions[-270:, 0, :2]  # the last second
    # camera noise 0.3 mm and the tilt's force, held by the PID's integral action
    assert np.max(np.linalg.norm(last - [-0.02, 0.01], axis=1)) < 0.001
