"""Scenario files: strict keys, named errors, honest defaults."""

import math

import pytest

from magman.params import ParameterError
from magman.scenario import builtin_scenario, load_scenario, scenario_from_dict


def test_default_scenario_is_honest_about_the_platform():
    s = builtin_scenario("natural_oscillation")
    p = s.platform
    assert p.camera.noise_std_m == 0.0003 and p.camera.delay_samples == 1
    assert p.camera.rate_hz == 45 and p.rates.control_rate_hz == 270
    assert p.control_per_camera == 6
    assert p.plant.friction_b == 0.1 and p.plant.tilt_deg == 0.5
    assert math.isclose(abs(p.plant.coil_coefficient_factor - 1.0), 0.1)
    assert s.duration_s == 20.0


@pytest.mark.parametrize("data, match", [
    ({"bogus": 1}, "unknown key 'bogus'"),
    ({"plant": {"fricton_b": 0.1}}, "plant.fricton_b"),
    ({"controller": {"kind": "natural_oscillation", "forcee_n": 1}}, "controller.forcee_n"),
    ({"controller": {"kind": "magic"}}, "controller.kind"),
    ({"ball": {"mass_kg": -0.1}}, "ball.mass_kg"),
    ({"ball": {"preset": "huge"}}, "ball.preset"),
    ({"surface": {"side_radius_m": 0.03}}, "side_radius_m"),
    ({"surface": {"flat_radius_m": 0.2}}, "flat_radius_m"),
    ({"initial": {"positions_m": [[float("nan"), 0.0]]}}, "initial.positions_m"),
    ({"camera": {"rate_hz": 50.0}}, "integer multiple"),
    ({"model": "exact"}, "model"),
    ({"estimator": {"kind": "kalman"}}, "estimator.kind"),
    ({"duration_s": -1.0}, "duration_s"),
])
def test_bad_scenarios_name_the_value(data, match):
    with pytest.raises(ParameterError, match=match):
        scenario_from_dict(data)


def test_load_reports_file_and_key(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text('[plant]\ntilt = 3\n')
    with pytest.raises(ParameterError, match=r"s\.toml.*plant\.tilt"):
        load_scenario(f)
    with pytest.raises(FileNotFoundError):
        load_scenario(tmp_path / "missing.toml")


def test_round_trip_of_nested_tables():
    s = scenario_from_dict({"controller": {"kind": "reference_tracking", "speed_m_s": 0.2,
                                           "pid_y": {"kp": 0.05}}})
    assert s.controller.speed_m_s == 0.2 and s.controller.pid_y.kp == 0.05
    assert s.controller.pid_x.kp == 0.065  # Table 5.1 default kept
    assert s.to_dict()["controller"]["kind"] == "reference_tracking"
