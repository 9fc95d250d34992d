"""Several balls, planned trajectories and exit velocity (Sec 5.7, assignment task 4)."""

import dataclasses
import math

import numpy as np
import pytest

from magman.coilfield import field_model
from magman.control import NaturalOscillation
from magman.dynamics import PlantSpec, make_model
from magman.params import BallParams, PlantParams, SurfaceParams
from magman.planning import (
    circle_path,
    exit_speed_for_height,
    figure_eight_path,
    force_budget,
    time_parametrise,
)
from magman.scenario import builtin_scenario
from magman.simulation import simulate
from magman.surface import Bowl, plane
from magman.tasks import CollisionAvoidance

SMALL = BallParams.small()
FIELD = field_model()


@pytest.mark.parametrize("model_name", ["simplified", "rolling"])
def test_ball_ball_impact_in_both_models(model_name):
    e = 0.8
    spec = PlantSpec(SMALL, plane(), FIELD, PlantParams(friction_b=0.0, attraction_n=0.0,
                                                        restitution=e), 1e-4)
    m = make_model(model_name, spec)
    x = m.initial_state([[-0.03, 0.001], [0.03, -0.001]], [[0.2, 0.0], [-0.1, 0.0]])
    dmin = np.inf
    for _ in range(540):
        x, _ = m.advance(x, np.zeros(16), 0.0, 1 / 270)
        dmin = min(dmin, float(np.hypot(*(x[1, :2] - x[0, :2]))))
    p = x[0, 2:4] + x[1, 2:4]
    assert np.allclose(p, [0.1, 0.0], atol=1e-12)  # momentum (equal inertances)
    assert dmin >= 2 * SMALL.radius_m - 1e-12
    assert m.impacts[0] == 1


def test_attraction_is_the_same_in_both_models():
    spec = PlantSpec(SMALL, plane(), FIELD, PlantParams(friction_b=0.0), 1e-4)
    pos = [[0.0, 0.0], [0.025, 0.0]]
    acc = [make_model(n, spec).rhs(0.0, make_model(n, spec).initial_state(
        pos, [[0.0, 0.0], [0.0, 0.0]]), np.zeros(16))[0, 2] for n in ("simplified", "rolling")]
    assert math.isclose(acc[0], acc[1], rel_tol=1e-12) and acc[0] > 0


def test_force_budget_inside_and_outside_the_array():
    inside = force_budget(FIELD, [[0.0, 0.0], [0.02, 0.01]])
    outside = force_budget(FIELD, [[0.09, 0.0]])
    assert np.all(inside > 0.05) and outside[0] < 1e-3  # nothing pulls outward out there


@pytest.mark.parametrize("path", [circle_path(0.03), figure_eight_path(0.035)])
def test_time_law_stays_within_the_budget(path):
    ball = BallParams()
    margin = 0.35
    traj = time_parametrise(path, FIELD, ball, 0.1, margin=margin, v_cap_m_s=0.3)
    # Finite differences of the grid (720-1440 points) approximate the acceleration the
    # passes bounded exactly; allow 5 % of the margin for that discretisation.
    assert traj.to_dict()["max_force_fraction"] <= margin * 1.05
    assert traj.period_s > 0 and np.all(np.linalg.norm(traj.velocities, axis=1) <= 0.3 + 1e-12)


def test_exit_speed_matches_energy_without_friction():
    ball = BallParams()
    surf = Bowl(SurfaceParams()).centre(ball.radius_m)
    h = 0.006
    v = exit_speed_for_height(h, surf, ball, PlantParams(friction_b=0.0), FIELD, 0.0, 0.053)
    # 1/2 I v^2 = m g h; the peak is sampled every 2 ms where the height changes by
    # < (v_z^2/2g)-like amounts ~1e-9 m near the top: relative 1e-4 is ample.
    assert math.isclose(v, math.sqrt(2 * ball.mass_kg * 9.81 * h / ball.inertance_kg),
                        rel_tol=1e-4)


def test_collision_avoidance_repels_a_collision_course_only():
    ca = CollisionAvoidance(0.03, 0.4, 0.07)
    head_on = np.array([[-0.03, 0.0, 0.2, 0.0], [0.03, 0.0, -0.2, 0.0]])
    f = ca.filter(head_on, np.zeros((2, 2)))
    assert f[0, 0] < 0 < f[1, 0] and abs(f[0, 0] + f[1, 0]) < 1e-15
    parallel = np.array([[-0.03, 0.0, 0.2, 0.0], [-0.03, 0.05, 0.2, 0.0]])
    assert np.all(ca.filter(parallel, np.zeros((2, 2))) == 0)


@pytest.fixture(scope="module")
def sync_runs():
    base = builtin_scenario("two_ball_sync").replace(duration_s=20.0)
    ours = simulate(base)
    peer = simulate(base.replace(controller_kind="natural_oscillation",
                                 controller=NaturalOscillation.Config(axis_deg=(0.0, 90.0))))
    return ours, peer


def test_two_balls_synchronise_without_collisions(sync_runs):
    ours, _ = sync_runs
    m = ours.metrics().to_dict()
    assert m["collisions"] == 0 and not m["left_surface"]
    assert m["time_to_sync_s"] is not None and m["time_to_sync_s"] < 10
    assert m["phase_error_frac"] < 0.05


def test_thesis_style_independent_oscillators_collide(sync_runs):
    # The thesis's last attempt: two natural-oscillation controllers without phase
    # coupling.  From the same rest positions they meet -- what the cascade prevents.
    _, peer = sync_runs
    assert peer.metrics().to_dict()["collisions"] > 0


def test_small_ball_sync_works_with_the_rolling_model():
    s = builtin_scenario("two_ball_sync").replace(duration_s=15.0, model="rolling")
    m = simulate(s).metrics().to_dict()
    assert m["collisions"] == 0 and m["time_to_sync_s"] is not None


@pytest.mark.parametrize("name", ["trajectory_circle", "trajectory_figure8"])
def test_planned_trajectory_tracked_within_2_mm(name):
    r = simulate(builtin_scenario(name))
    m = r.metrics().to_dict()
    assert m["tracking_rms_m"] < 0.002 and not m["left_surface"]


def test_exit_velocity_reaches_requested_heights():
    r = simulate(builtin_scenario("exit_velocity"))
    m = r.metrics().to_dict()
    assert len(m["heights_reached_m"]) == len(m["heights_requested_m"])
    assert m["height_error_m"] < 0.003 and not m["left_surface"]


def test_exit_velocity_rejects_unreachable_height():
    from magman.params import ParameterError

    s = builtin_scenario("exit_velocity")
    bad = s.replace(controller=dataclasses.replace(s.controller, heights_m=(0.05,)))
    with pytest.raises(ParameterError, match="height_m"):
        simulate(bad)


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(6))
def test_sync_holds_for_a_minute_under_model_error(seed):
    # The benchmark's criterion on a few seeds: sync within 10 s, held 60 s, no collision,
    # with a +-20 % coil-model error (0.8 and 1.2 alternating) and random rest positions.
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    import two_balls

    out = two_balls.run_seed((seed, 70.0, False))
    assert out["success"], out


def test_sync_end_to_end_with_rendered_vision_and_the_rolling_model():
    r = simulate(builtin_scenario("two_ball_sync_rendered").replace(duration_s=12.0))
    m = r.metrics().to_dict()
    assert m["collisions"] == 0 and m["time_to_sync_s"] is not None
    assert m["time_to_sync_s"] < 10 and m["phase_error_frac"] < 0.05
