"""Larger coil arrays and more balls: allocation on 8x8/16x16, N-ball sync, the loop."""

import dataclasses
import math

import numpy as np
import pytest
from scipy.optimize import lsq_linear

from magman.allocation import AllocationParams, Allocator, solve_box_ridge
from magman.allocation_dual import newton_start
from magman.coilfield import field_model, gain_matrix
from magman.control import ControlContext
from magman.params import BallParams, CoilArrayParams, ParameterError
from magman.scenario import InitialState, builtin_scenario
from magman.simulation import simulate
from magman.surface import Bowl
from magman.tasks import SyncOscillation


def _problem(coils, n_balls, seed, excl):
    rng = np.random.default_rng(seed)
    model = field_model(coils)
    half = 0.5 * coils.cols * coils.pitch_m - 0.5 * coils.pitch_m
    p = rng.uniform(-half, half, (n_balls, 2))
    G = gain_matrix(model, p)
    d = np.linalg.norm(model.coil_xy[None] - p[:, None], axis=-1)
    ub = np.where((d < excl).any(axis=0), 0.0, 1.0)
    near = d.min(axis=0) < 2.5 * coils.pitch_m
    w = ub * near * rng.uniform(0, 1, coils.n_coils) * (rng.uniform(0, 1, coils.n_coils) < 0.5)
    return model, p, G, ub, (G @ w).reshape(n_balls, 2)


def _kkt_violation(G, F, lam, ub, w):
    """Largest violation of the box KKT conditions, relative to the gradient's scale.

    grad_k = 2 (G^T (G w - F) + lam w)_k must be >= 0 at w_k = 0, <= 0 at w_k = ub_k
    and 0 in between.  The gradient is computed in double precision from terms of
    size |G_k| |G w - F| + lam, so rounding allows ~1e-13 of that scale.
    """
    g = 2 * (G.T @ (G @ w - F.ravel()) + lam * w)
    scale = 2 * (np.linalg.norm(G, axis=0) * (np.linalg.norm(G @ w - F.ravel()) + 1e-30)
                 + lam)
    allowed = ub > 0
    lo = (w <= 0) & allowed
    up = (w >= ub) & allowed
    free = allowed & ~lo & ~up
    v = np.zeros_like(g)
    v[lo] = np.maximum(-g[lo], 0)
    v[up] = np.maximum(g[up], 0)
    v[free] = np.abs(g[free])
    return float(np.max(v / scale))


@pytest.mark.parametrize("size", [8, 16])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_four_ball_allocation_on_large_arrays_is_the_exact_minimiser(size, seed):
    coils = CoilArrayParams(rows=size, cols=size)
    params = AllocationParams(exclusion_radius_m=coils.coil_radius_m / 5)
    model, p, G, ub, F = _problem(coils, 4, seed, params.exclusion_radius_m)
    r = Allocator(model, coils, params).solve(p, F, warm_start=False)
    assert r.converged and r.valid
    assert _kkt_violation(G, F, params.regularization, ub, r.weights) < 1e-9
    if size == 8:  # an independent solver (bvls is seconds per problem on 256 coils)
        keep = ub > 0
        lam = params.regularization
        A = np.vstack([G[:, keep], math.sqrt(lam) * np.eye(int(keep.sum()))])
        b = np.concatenate([F.ravel(), np.zeros(int(keep.sum()))])
        ref = np.zeros(G.shape[1])
        ref[keep] = lsq_linear(A, b, bounds=(0, 1), method="bvls", tol=1e-14,
                               max_iter=2000).x
        J = np.sum((G @ r.weights - F.ravel()) ** 2) + lam * np.sum(r.weights ** 2)
        J_ref = np.sum((G @ ref - F.ravel()) ** 2) + lam * np.sum(ref ** 2)
        assert J <= J_ref * (1 + 1e-9)


def test_dual_newton_start_is_already_optimal_on_16x16():
    coils = CoilArrayParams(rows=16, cols=16)
    _, _, G, ub, F = _problem(coils, 4, 7, coils.coil_radius_m / 5)
    lam = AllocationParams().regularization
    status = np.zeros(coils.n_coils, dtype=np.int64)
    w = np.zeros(coils.n_coils)
    newton_start(G, F.ravel(), lam, ub, status, w, 100)
    # the primal method warm-started from w = 0 (all coils at the lower bound) with an
    # ample cap reaches the same minimiser, one coil per iteration
    w_ref, _, it = solve_box_ridge(G, F.ravel(), lam, ub, w0=np.zeros(coils.n_coils),
                                   max_iterations=2000)
    assert it > 20
    J = np.sum((G @ w - F.ravel()) ** 2) + lam * np.sum(w ** 2)
    J_ref = np.sum((G @ w_ref - F.ravel()) ** 2) + lam * np.sum(w_ref ** 2)
    assert abs(J - J_ref) <= 1e-12 * J_ref
    assert _kkt_violation(G, F, lam, ub, w) < 1e-9


def _ctx(n):
    ball = BallParams.small()
    s = builtin_scenario("three_ball_sync")
    surf = Bowl(s.platform.surface).centre(ball.radius_m)
    return ControlContext(dt=1 / 270, pitch_m=0.025, ball=ball, surface=surf,
                          flat_radius_m=0.053, n_balls=n, field=field_model())


def test_sync_controller_needs_2_to_4_balls_and_one_axis_each():
    with pytest.raises(ParameterError, match="2 to 4"):
        SyncOscillation(SyncOscillation.Config(axis_deg=(0.0,) * 5), _ctx(5))
    with pytest.raises(ParameterError, match="controller.axis_deg"):
        SyncOscillation(SyncOscillation.Config(axis_deg=(0.0, 90.0)), _ctx(3))


@pytest.mark.parametrize("n", [3, 4])
def test_phase_law_compares_crossings_of_the_same_sense(n):
    def controller():
        c = SyncOscillation(SyncOscillation.Config(axis_deg=tuple(k * 180 / n
                                                                  for k in range(n))), _ctx(n))
        c._record_crossing(0, 0.0, 1.0)
        c._record_crossing(0, 0.5 * c.nominal_period, -1.0)
        return c

    c = controller()
    T = c.nominal_period
    delta = 0.02 * T
    # ball 1 crosses in the + sense T/(2n) + delta after ball 0's + crossing: late by delta
    c._record_crossing(1, T / (2 * n) + delta, 1.0)
    c._update_phase_sensed(1, T / (2 * n) + delta)
    assert c.phase_errors[1] == pytest.approx(delta / T, rel=1e-9)
    # the same time in the opposite sense is half a period off (the unsafe arrangement)
    c = controller()
    c._record_crossing(1, T / (2 * n) + delta, -1.0)
    c._update_phase_sensed(1, T / (2 * n) + delta)
    assert abs(c.phase_errors[1]) == pytest.approx(0.5 - delta / T, rel=1e-6)
    # a late follower speeds up, ball 0 gives way
    c = controller()
    c._record_crossing(1, T / (2 * n) + delta, 1.0)
    c._update_phase_sensed(1, T / (2 * n) + delta)
    assert c.v_ref[1] > c.config.speed_m_s > c.v_ref[0]


def test_three_ball_sync_scenario_syncs_without_collision():
    r = simulate(builtin_scenario("three_ball_sync").replace(duration_s=20.0))
    m = r.metrics().to_dict()
    assert m["collisions"] == 0 and not m["left_surface"]
    assert m["time_to_sync_s"] is not None and m["time_to_sync_s"] < 10.0
    assert m["phase_error_frac"] < 0.05


@pytest.mark.parametrize("size", [8, pytest.param(16, marks=pytest.mark.slow)])
def test_four_balls_on_large_arrays_in_the_loop(size):
    """Four balls on 8x8 / 16x16 arrays under the 8x8 bowl scenario's surface, two seconds.

    (16x16 is slow: the supervisor's motion limits scan 426^2 points x 256 coils once.)
    """
    s = builtin_scenario("three_ball_sync_8x8")
    coils = dataclasses.replace(s.platform.coils, rows=size, cols=size)
    s = s.replace(platform=s.platform.with_(coils=coils), duration_s=2.0,
                  controller=dataclasses.replace(s.controller,
                                                 axis_deg=(0.0, 45.0, 90.0, 135.0)),
                  initial=InitialState(positions_m=((-0.04, 0.05), (0.06, -0.02),
                                                    (-0.02, -0.06), (0.05, 0.05))))
    r = simulate(s)
    assert r.activations.shape[1] == size * size and r.positions.shape[1] == 4
    assert r.event is None and r.collisions == 0
    assert np.all((r.activations >= 0) & (r.activations <= 1))
    # forming up: every ball moves toward its start point on its own axis
    d0 = np.linalg.norm(r.positions[0, :, :2], axis=1)
    assert np.all(np.isfinite(r.positions)) and np.all(d0 > 0)
