"""Several balls, planned trajectories and exit velocity (Sec 5.7, assignment task 4)."""

import dataclasses
import math

import numpy as np
import pytest

from magman.coilfield import field_model
from magman.control import NaturalOscillation, ideal_oscillation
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


@pytest.mark.parametrize("model_name", ["simplified", "rolling"])
def test_attraction_matches_the_induced_dipole_law(model_name):
    # Independent of the kernels: PlantParams.attraction_n is defined as the pull
    # between two small balls (r_b = 10 mm) 25 mm apart, falling as d^-4.  On a
    # level plane, coils off, no friction, each ball then accelerates towards the
    # other at 5/7 F / m (the rolling inertance, Eq. 3.44), equal and opposite.
    plant = PlantParams(friction_b=0.0)
    assert SMALL.radius_m == 0.010
    spec = PlantSpec(SMALL, plane(), FIELD, plant, 1e-4)
    m = make_model(model_name, spec)
    for d, angle in ((0.025, 0.0), (0.05, 0.7), (0.0301, 2.0)):
        e = np.array([math.cos(angle), math.sin(angle)])
        x = m.initial_state([[0.01, -0.005], [0.01, -0.005] + d * e], np.zeros((2, 2)))
        acc = m.rhs(0.0, x, np.zeros(16))[:, 2:4]
        expected = 5.0 / 7.0 * plant.attraction_n * (0.025 / d) ** 4 / SMALL.mass_kg
        np.testing.assert_allclose(acc[0], expected * e, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(acc[1], -expected * e, rtol=1e-12, atol=1e-15)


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


# Bounds of the synchronised oscillation (small balls, v0 = 0.18 m/s).
# Time to sync: the metric judges ball 2's crossings only once ball 1 has crossed
# three times, i.e. at least one whole period T (ideal_oscillation at v0) after
# ball 1's launch; at most 10 s, the benchmark's criterion (benchmarks/two_balls.py).
# Phase error (in periods) once in sync, an estimate of its sources:
# * the controller times crossings on the estimate (0.5 mm rms at 0.18 m/s: 2.8 ms,
#   0.14 % of T), which enters the speed command and, with dln T/dln v = -0.63,
#   the period: ~0.1 % per crossing, ~0.5 % at 3 sigma over a run;
# * the proportional phase law leaves a steady error where the two axes' natural
#   periods differ: the 0.5 deg tilt at 30 deg changes the period to second order
#   (~0.7 % along x, its share cos^2 30 vs sin^2 30 -> ~0.35 % difference), and the
#   loop removes 0.63 of an error per period: ~0.6 %;
# * the transient left at the first judged crossing: ball 2 is released at ball 1's
#   first centre crossing from the same start radius with the same speed loop, so
#   the two launches cancel to ~1 %.
# Sum ~2 %: the largest phase error after sync is to stay below 2.5 % (the metric's
# own 5 % is the definition of "in sync", so it would bound nothing).
SYNC_MAX_S = 10.0
SYNC_PHASE_TOL = 0.025


def _check_sync(m: dict, scenario) -> None:
    p = scenario.platform
    period = ideal_oscillation(scenario.controller.speed_m_s,
                               Bowl(p.surface).centre(p.ball.radius_m), p.ball.mass_kg,
                               p.ball.inertance_kg)[1]
    assert m["collisions"] == 0 and not m["left_surface"]
    assert m["time_to_sync_s"] is not None
    assert period <= m["time_to_sync_s"] < SYNC_MAX_S
    assert m["phase_error_frac"] < SYNC_PHASE_TOL


def test_two_balls_synchronise_without_collisions(sync_runs):
    ours, _ = sync_runs
    _check_sync(ours.metrics().to_dict(), ours.scenario)


def test_thesis_style_independent_oscillators_collide(sync_runs):
    # The thesis's last attempt: two natural-oscillation controllers without phase
    # coupling.  From the same rest positions they meet -- what the cascade prevents.
    _, peer = sync_runs
    assert peer.metrics().to_dict()["collisions"] > 0


def test_small_ball_sync_works_with_the_rolling_model():
    s = builtin_scenario("two_ball_sync").replace(duration_s=15.0, model="rolling")
    _check_sync(simulate(s).metrics().to_dict(), s)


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


def test_the_laws_pid_is_the_controllers_pid_bit_for_bit():
    """control.pid_step (the PID inside the compiled task laws' state vectors) against
    control.PID.update,
    on saturating gains and errors with non-finite channels, the first call included."""
    from magman.control import PID, PIDP, pid_params, pid_step
    from magman.params import PIDGains

    rng = np.random.default_rng(4)
    for trial in range(6):
        gains = PIDGains(kp=rng.uniform(0, 2), ki=rng.uniform(0, 3), kd=rng.uniform(0, 0.5),
                         n=rng.uniform(5, 80), force_limit_n=rng.uniform(0.01, 0.3))
        scale = rng.uniform(0.3, 1.5)
        ref = PID(gains, 1 / 270, 0.025, 3, scale)
        p = pid_params(gains, 1 / 270, 0.025, scale)
        assert len(p) == len(PIDP)
        s = np.zeros(1 + 3 * 3)
        out = np.empty(3)
        for k in range(300):
            e = rng.normal(0, 0.03, 3)
            if (k + trial) % 7 == 0:
                e[rng.integers(3)] = [np.nan, np.inf, -np.inf][k % 3]
            want = ref.update(e)
            pid_step(p, 0, s, 0, 3, e, out)
            assert np.array_equal(out, want), (trial, k)
            assert np.array_equal(s[1:4], ref.integral) and np.array_equal(s[4:7], ref.deriv)
            assert np.array_equal(s[7:10], ref.prev_error)


@pytest.mark.parametrize("n", [3, 4])
def test_formation_keeps_the_straight_paths_farthest_apart(n):
    """The start sides the sync law picks (N >= 3), against its spec written out here:
    of the 2^N choices of side, the largest smallest distance between any two balls on
    straight paths travelled in step (21 points), rounded to 0.1 mm; ties: the shortest
    total path."""
    import itertools

    from magman.control import ControlContext
    from magman.tasks import SyncOscillation

    s = builtin_scenario("three_ball_sync")
    surf = Bowl(s.platform.surface).centre(SMALL.radius_m)
    ctx = ControlContext(dt=1 / 270, pitch_m=0.025, ball=SMALL, surface=surf,
                         flat_radius_m=0.053, n_balls=n, field=FIELD)
    rng = np.random.default_rng(n)
    for _ in range(12):
        c = SyncOscillation(SyncOscillation.Config(
            axis_deg=tuple(k * 180 / n for k in range(n))), ctx)
        pos = rng.uniform(-0.04, 0.04, (n, 2))
        c.compute(0.0, np.hstack([pos, np.zeros((n, 2))]))
        r = c.config.start_radius_m
        best, best_key = None, None
        for sides in itertools.product((1.0, -1.0), repeat=n):
            start = np.array(sides)[:, None] * r * c.axis
            gap = min(np.hypot(*(a - b)) for tau in np.linspace(0.0, 1.0, 21)
                      for i, j in itertools.combinations(range(n), 2)
                      for a, b in [(pos[i] + tau * (start[i] - pos[i]),
                                    pos[j] + tau * (start[j] - pos[j]))])
            key = (round(gap, 4), -np.linalg.norm(start - pos, axis=1).sum())
            if best_key is None or key > best_key:
                best, best_key = start, key
        assert np.array_equal(np.sign(c.start), np.sign(best))
        assert np.allclose(c.start, best, rtol=0, atol=1e-15)


def test_collision_avoidance_push_is_its_formula_on_analytic_courses():
    """F = F_lim (d_safe - d_min)/d_safe (1 - tau/horizon) along the closest approach."""
    ca = CollisionAvoidance(0.03, 0.4, 0.07)
    # head on, 60 mm apart closing at 0.4 m/s: they would meet (d_min = 0) at tau = 0.15 s;
    # the push is along the line of centres
    f = ca.filter(np.array([[-0.03, 0.0, 0.2, 0.0], [0.03, 0.0, -0.2, 0.0]]), np.zeros((2, 2)))
    push = 0.07 * (1 - 0.15 / 0.4)
    assert f[1, 0] == pytest.approx(push, rel=1e-12) and f[0, 0] == pytest.approx(-push)
    assert f[0, 1] == 0 and f[1, 1] == 0
    # offset by 20 mm across: closest approach d_min = 20 mm at tau = 0.15 s, pushed apart
    # across the motion (the direction of closest approach), on top of the given forces
    given = np.array([[0.01, 0.0], [0.0, -0.02]])
    f = ca.filter(np.array([[-0.03, 0.0, 0.2, 0.0], [0.03, 0.02, -0.2, 0.0]]), given)
    push = 0.07 * (0.03 - 0.02) / 0.03 * (1 - 0.15 / 0.4)
    # (the law's 1e-12 m^2/s^2 in tau's denominator shifts tau by tau 1e-12/|v_r|^2 and the
    # closest approach along the motion by |v_r| that: 4e-13 m, 3e-13 N of push along x)
    assert np.allclose(f - given, [[0.0, -push], [0.0, push]], rtol=1e-12, atol=1e-12)
    # a third ball far away is left alone, and the count says two corrections
    three = np.array([[-0.03, 0.0, 0.2, 0.0], [0.03, 0.02, -0.2, 0.0], [0.0, -0.045, 0.0, 0.0]])
    f3 = ca.filter(three, np.zeros((3, 2)))
    assert np.all(f3[2] == 0) and ca.active == 3
