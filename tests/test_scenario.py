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


def test_history_estimate_bounds_what_a_run_records():
    """Scenario.history_bytes (the memory bound's estimate) against a real run's arrays."""
    import numpy as np

    from magman.simulation import simulate

    s = builtin_scenario("natural_oscillation").replace(duration_s=0.5)
    r = simulate(s)
    arrays = [r.t, r.positions, r.velocities, r.estimates, r.measured, r.force_desired,
              r.force_model, r.force_plant, r.activations, r.allocation_residual,
              r.spin, r.reference]
    recorded = sum(np.asarray(a).nbytes for a in arrays if a is not None)
    n_ticks = len(r.t)
    # The estimate counts spin (1) and reference (2) for every ball even when the
    # run records neither: at most 3 floats per ball and tick more than recorded.
    assert recorded <= s.history_bytes() <= recorded + 8 * n_ticks * 3 * s.initial.n_balls


def test_memory_bound_refuses_before_the_run():
    from magman.scenario import HISTORY_LIMIT_BYTES

    s = builtin_scenario("natural_oscillation")
    ok_s = HISTORY_LIMIT_BYTES / (s.history_bytes() / s.duration_s)
    s.replace(duration_s=0.99 * ok_s)  # accepted
    with pytest.raises(ParameterError, match=r"duration_s = .* GiB"):
        s.replace(duration_s=1.01 * ok_s)


def test_balls_must_start_on_the_surface_and_apart():
    from magman.params import Platform
    from magman.surface import Bowl

    p = Platform()
    rho_max = Bowl(p.surface).centre(p.ball.radius_m).rho_max
    scenario_from_dict({"initial": {"positions_m": [[0.999 * rho_max, 0.0]]}})
    with pytest.raises(ParameterError, match=r"initial\.positions_m\[0\].*off the surface"):
        scenario_from_dict({"initial": {"positions_m": [[1.001 * rho_max, 0.0]]}})
    d = 2 * p.ball.radius_m
    scenario_from_dict({"initial": {"positions_m": [[0.0, 0.0], [1.001 * d, 0.0]]}})
    with pytest.raises(ParameterError, match="balls 0 and 1 .* overlap"):
        scenario_from_dict({"initial": {"positions_m": [[0.0, 0.0], [0.999 * d, 0.0]]}})


def test_plausibility_is_for_files_not_for_the_python_api():
    from magman.params import CameraParams

    assert CameraParams(noise_std_m=0.3).noise_std_m == 0.3  # a deliberate study
    with pytest.raises(ParameterError, match=r"camera\.noise_std_m = 0\.3 m is not plausible"):
        scenario_from_dict({"camera": {"noise_std_m": 0.3}})
    with pytest.raises(ParameterError, match=r"camera\.noise_std_m = -0\.1 m: must be >= 0"):
        CameraParams(noise_std_m=-0.1)


@pytest.mark.parametrize("name", ["../../x", "natural_oscillation.toml", "/etc/passwd", ""])
def test_only_shipped_names_are_builtin(name):
    with pytest.raises(ParameterError, match="unknown scenario"):
        builtin_scenario(name)


def test_unknown_keys_all_named_and_a_missing_kind_said():
    with pytest.raises(ParameterError, match=r"'controller\.direction_deg', 'controller\.kinx'"
                       r".*no controller\.kind given"):
        scenario_from_dict({"controller": {"kinx": "exit_velocity", "direction_deg": 0.0}})
