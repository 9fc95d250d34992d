"""Feedback linearisation (magman.allocation): optimality, physics and safety.

Notation: J(w) = ||G w - F||^2 + lam ||w||^2 on 0 <= w <= ub, gradient
g = 2 (G^T (G w - F) + lam w), strong-convexity modulus mu = 2 lam (the Hessian
2 (G^T G + lam I) >= 2 lam I).  v is the minimum-norm element of the
subdifferential of J + indicator(box): v_k = g_k on free coils, min(g_k, 0) at
0, max(g_k, 0) at ub_k, 0 if ub_k = 0.  KKT <=> v = 0, and for any feasible w

    0 <= J(w) - J* <= |v|^2 / (2 mu),     |w - w*| <= |v| / mu,

which turns measured KKT residuals into derived bounds on cost and weights.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np
import pytest
from scipy.optimize import lsq_linear

from magman.allocation import (
    DEFAULT_REGULARIZATION,
    AllocationParams,
    AllocationResult,
    Allocator,
    solve_box_ridge,
)
from magman.coilfield import activation_to_weight, field_model, force, gain_matrix
from magman.params import BallParams, CoilArrayParams, ParameterError

EPS = np.finfo(float).eps
COILS = CoilArrayParams()
MODEL = field_model(COILS)
LAM = DEFAULT_REGULARIZATION
K = COILS.n_coils
HALF_SPAN = 0.05  # the array covers |x|, |y| <= 2 pitches = 50 mm


def upper_bounds(positions: np.ndarray, radius: float) -> np.ndarray:
    """Independent numpy version of the exclusion rule (horizontal distance < radius)."""
    p = np.atleast_2d(positions)
    d = np.linalg.norm(MODEL.coil_xy[None, :, :] - p[:, None, :2], axis=-1)
    return np.where((d < radius).any(axis=0), 0.0, 1.0)


def cost(G: np.ndarray, F: np.ndarray, lam: float, w: np.ndarray) -> float:
    return float(np.sum((G @ w - F) ** 2) + lam * np.sum(w**2))


def cost_eval_error(G: np.ndarray, F: np.ndarray, lam: float, w: np.ndarray) -> float:
    """Float64 error bound of evaluating J(w) [N^2].

    e = G w - F cancels (|e| << |F| for reachable F), so each e_i carries an absolute
    error <= gamma (|G| w + |F|)_i, gamma = (K+2) eps; squaring adds 2 |e| times that,
    and the final sums a relative gamma' = (K+m+2) eps.
    """
    m, k = G.shape
    e = G @ w - F
    de = (k + 2) * EPS * (np.abs(G) @ w + np.abs(F))
    return float(2 * np.linalg.norm(e) * np.linalg.norm(de) + de @ de
                 + (k + m + 2) * EPS * cost(G, F, lam, w))


def kkt_residual(G: np.ndarray, F: np.ndarray, lam: float, ub: np.ndarray,
                 w: np.ndarray) -> np.ndarray:
    """v of the module docstring (assumes 0 <= w <= ub)."""
    g = 2.0 * (G.T @ (G @ w - F) + lam * w)
    v = g.copy()
    lo = w <= 0.0
    hi = w >= ub
    v[lo] = np.minimum(g[lo], 0.0)
    v[hi] = np.maximum(g[hi], 0.0)
    v[ub <= 0.0] = 0.0
    return v


def kkt_tolerance(G: np.ndarray, F: np.ndarray, lam: float, w: np.ndarray) -> np.ndarray:
    """Per-coil bound on |v_k| that rounding alone can produce [N^2].

    Two sources, each a first-order float64 error bound:
    * evaluating g here: dot products of length <= K + m, so
      |fl(g_k) - g_k| <= 2 gamma (|G|^T (|G| w + |F|) + lam w)_k, gamma = (K+m+2) eps;
    * the solver: free weights are G_k . y with y from an (m x m) Cholesky solve of
      M y = r, M = lam I + G_S G_S^T, backward error |dM| <= 8 (m+2) eps |M|, so the
      gradient it leaves is 2 |G_k| 8 (m+2) eps (|M|_F |y| + |r|); its sign tests
      accept exactly that much.  |y| = |G w - F| / lam, |M|_F <= lam sqrt(m) + |G|_F^2,
      |r| <= |F| + |G|_F |w|.
    The sum is doubled because both bounds are first order (products of errors dropped
    and the triangle inequalities used loosely the other way are covered).
    """
    m, k = G.shape
    e = G @ w - F
    aG = np.abs(G)
    eval_err = 2 * (k + m + 2) * EPS * (aG.T @ (aG @ w + np.abs(F)) + lam * w)
    gF = np.linalg.norm(G)
    mnorm = lam * math.sqrt(m) + gF**2
    scale = mnorm * np.linalg.norm(e) / lam + np.linalg.norm(F) + gF * np.linalg.norm(w)
    solve_err = 2 * np.linalg.norm(G, axis=0) * 8 * (m + 2) * EPS * scale
    return 2.0 * (eval_err + solve_err)


def lsq_reference(G: np.ndarray, F: np.ndarray, lam: float, ub: np.ndarray) -> np.ndarray:
    """scipy's BVLS on A = [G; sqrt(lam) I], b = [F; 0], excluded columns removed.

    tol is BVLS's absolute KKT tolerance on A^T (A w - b) [N^2]; the gradient scale
    here is lam w ~ 1e-7 N^2, so 1e-14 (not 1e-12) is needed for it to reach
    machine precision on the smallest forces.  The tests do not rely on it: they
    bound each solution's suboptimality by its own measured KKT residual.
    """
    keep = ub > 0
    w = np.zeros(G.shape[1])
    if not keep.any():
        return w
    n = int(keep.sum())
    A = np.vstack([G[:, keep], math.sqrt(lam) * np.eye(n)])
    b = np.concatenate([F, np.zeros(n)])
    res = lsq_linear(A, b, bounds=(np.zeros(n), ub[keep]), method="bvls", tol=1e-14,
                     max_iter=1000)  # its default cap (n) is hit on some 2-ball cases
    w[keep] = np.clip(res.x, 0.0, ub[keep])
    return w


def random_problem(rng: np.random.Generator, n_balls: int, radius: float,
                   reachable: bool = True):
    """Balls uniform over the array; F = G w* with a sparse random w* in the box.

    Sparse w* (each coil on with a random probability) spans forces from ~0 to the
    array's maximum; ``reachable=False`` multiplies F by 2-50, usually out of reach.
    """
    p = rng.uniform(-HALF_SPAN, HALF_SPAN, (n_balls, 2))
    G = gain_matrix(MODEL, p)
    ub = upper_bounds(p, radius)
    w_star = ub * rng.uniform(0, 1, K) * (rng.uniform(0, 1, K) < rng.uniform(0.1, 1.0))
    F = G @ w_star
    if not reachable:
        F = F * rng.uniform(2.0, 50.0)
    return p, G, F, ub, w_star


# -- the exact solver ---------------------------------------------------------------------

@pytest.mark.parametrize("n_balls,radius", [(1, COILS.coil_radius_m),
                                            (2, COILS.coil_radius_m / 5),
                                            (3, COILS.coil_radius_m / 5)])
def test_kkt_and_cost_match_lsq_linear(n_balls: int, radius: float) -> None:
    rng = np.random.default_rng(100 + n_balls)
    mu = 2 * LAM
    worst_ratio = 0.0
    for trial in range(150):
        p, G, F, ub, _ = random_problem(rng, n_balls, radius, reachable=trial % 3 != 0)
        w, J, it = solve_box_ridge(G, F, LAM, ub)
        assert np.all(w >= 0.0) and np.all(w <= ub)
        assert it < 100  # never needed the cold-restart fallback
        v = kkt_residual(G, F, LAM, ub, w)
        tol = kkt_tolerance(G, F, LAM, w)
        assert np.all(np.abs(v) <= tol), (trial, v, tol)
        worst_ratio = max(worst_ratio, float(np.max(np.abs(v) / np.maximum(tol, 1e-300))))
        assert J == pytest.approx(cost(G, F, LAM, w), rel=1e-12, abs=0)
        # Independent peer: both costs are within |v|^2/(2 mu) of J*, plus float64
        # evaluation of J (sums of K + m squares, relative gamma = (K+m+2) eps).
        w_ref = lsq_reference(G, F, LAM, ub)
        v_ref = kkt_residual(G, F, LAM, ub, w_ref)
        J_ref = cost(G, F, LAM, w_ref)
        bound = (v @ v + v_ref @ v_ref) / (2 * mu) + cost_eval_error(G, F, LAM, w) \
            + cost_eval_error(G, F, LAM, w_ref)
        assert abs(J - J_ref) <= bound, (trial, J, J_ref, bound)
        # |w - w*| <= |v| / mu for both, hence the weights agree too.
        assert np.linalg.norm(w - w_ref) <= (np.linalg.norm(v) + np.linalg.norm(v_ref)) / mu \
            + 1e-12
    # The tolerance is not vacuous: it is met with margin but is of the right order
    # (a random w in the box violates it by many orders of magnitude).
    w_bad = ub * 0.5
    assert np.any(np.abs(kkt_residual(G, F, LAM, ub, w_bad)) > 1e6 * kkt_tolerance(
        G, F, LAM, w_bad))
    assert worst_ratio < 1.0


def test_reachable_force_reproduced_within_ridge_bias() -> None:
    """For F = G w* (w* feasible): J(w) <= J(w*) gives ||G w - F||^2 <= lam (|w*|^2 - |w|^2)."""
    rng = np.random.default_rng(7)
    allocator = Allocator(MODEL, COILS)
    for _ in range(300):
        p, G, F, ub, w_star = random_problem(rng, 1, COILS.coil_radius_m)
        res = allocator.solve(p, F.reshape(1, 2), warm_start=False)
        e2 = float(np.sum((G @ res.weights - F) ** 2))
        # evaluation slack: J computed to ~ (K+4) eps relative
        bound = LAM * (w_star @ w_star - res.weights @ res.weights) + 4 * (K + 4) * EPS * (
            LAM * (w_star @ w_star) + F @ F)
        assert e2 <= bound
        assert res.residual_n[0] == pytest.approx(math.sqrt(e2), rel=1e-9, abs=1e-15)
        # Worst case over the box: ||e|| <= sqrt(lam K) = 1.26 mN.
        assert res.residual_n[0] <= math.sqrt(LAM * K)


def test_default_lambda_bias_small_for_controller_forces() -> None:
    """Controller-range forces (|F| <= 0.2 N, reachable) come out within 1 mN.

    Bound: ||e|| <= sqrt(lam) |w*| for any feasible w* with G w* = F; with w* scaled
    so |F| <= 0.2 N, |w*| <= 4, so the guaranteed bound is 1.26 mN; 1 mN is the
    brief's requirement and the measured worst case is ~0.1 mN.
    """
    rng = np.random.default_rng(11)
    allocator = Allocator(MODEL, COILS)
    errs = []
    for _ in range(500):
        p, G, F, ub, w_star = random_problem(rng, 1, COILS.coil_radius_m)
        n = np.linalg.norm(F)
        if n > 0.2:
            F = F * (0.2 / n)
        errs.append(allocator.solve(p, F.reshape(1, 2)).residual_n[0])
    assert max(errs) < 1e-3
    assert np.median(errs) < 1e-5


def test_unreachable_force_gives_closest_achievable() -> None:
    """5 N cannot be produced (one coil gives <= 0.71 N): the ridge answer is within
    lam |w|^2 <= lam K of the closest achievable force (independent lam = 0 BVLS)."""
    allocator = Allocator(MODEL, COILS)
    rng = np.random.default_rng(3)
    for _ in range(40):
        p = rng.uniform(-0.03, 0.03, (1, 2))
        ang = rng.uniform(0, 2 * np.pi)
        F = 5.0 * np.array([math.cos(ang), math.sin(ang)])
        res = allocator.solve(p, F[None, :])
        G = gain_matrix(MODEL, p)
        ub = upper_bounds(p, COILS.coil_radius_m)
        keep = ub > 0
        ref = lsq_linear(G[:, keep], F, bounds=(0.0, 1.0), method="bvls", tol=1e-12)
        e_min2 = float(np.sum((G[:, keep] @ ref.x - F) ** 2))
        e2 = res.residual_n[0] ** 2
        slack = 4 * (K + 4) * EPS * (F @ F)
        assert e_min2 - slack <= e2 <= e_min2 + LAM * K + slack
        assert res.residual_n[0] > 5.0 - 16 * MODEL.peak_force_n()
        assert res.residual_n[0] == pytest.approx(np.linalg.norm(F - res.force_n[0]), rel=1e-12)
        assert res.force_n[0] @ F > 0  # it pulls the right way
        assert res.converged and res.valid


def test_exclusion_radius_respected() -> None:
    """Coils closer than the radius to any ball stay off, the rest form the optimum of
    the reduced problem, and the exclusion binds (the free optimum would use them)."""
    rng = np.random.default_rng(5)
    binding = 0
    for radius in (COILS.coil_radius_m, COILS.coil_radius_m / 5, 0.03):
        allocator = Allocator(MODEL, COILS, AllocationParams(exclusion_radius_m=radius))
        for n_balls in (1, 2):
            for _ in range(30):
                p = rng.uniform(-HALF_SPAN, HALF_SPAN, (n_balls, 2))
                p[0] = MODEL.coil_xy[rng.integers(K)] + rng.uniform(-0.8, 0.8, 2) * radius \
                    / math.sqrt(2)  # always at least one coil inside the radius
                F = rng.uniform(-0.3, 0.3, (n_balls, 2))
                res = allocator.solve(p, F)
                ub = upper_bounds(p, radius)
                assert np.any(ub == 0)
                assert np.all(res.weights[ub == 0] == 0.0)
                assert np.all(res.activations[ub == 0] == 0.0)
                G = gain_matrix(MODEL, p)
                _, J_ref, _ = solve_box_ridge(G, F.ravel(), LAM, ub)
                assert res.cost == pytest.approx(J_ref, rel=1e-12)
                w_all, _, _ = solve_box_ridge(G, F.ravel(), LAM, np.ones(K))
                binding += bool(np.any(w_all[ub == 0] > 1e-6))
    assert binding > 60  # of 180 cases
    # radius 0 disables the exclusion: a ball right above a coil may use it.
    allocator = Allocator(MODEL, COILS, AllocationParams(exclusion_radius_m=0.0))
    k = 5
    res = allocator.solve(MODEL.coil_xy[k] + [0.004, 0.0], [[-0.3, 0.0]])
    assert res.weights[k] > 0


def test_two_balls_solved_jointly() -> None:
    """One weight vector serves both balls: it is the stacked problem's optimum and
    produces both reachable forces; adding the single-ball solutions does not."""
    rng = np.random.default_rng(9)
    radius = COILS.coil_radius_m / 5
    allocator = Allocator(MODEL, COILS, AllocationParams(exclusion_radius_m=radius))
    single = Allocator(MODEL, COILS, AllocationParams(exclusion_radius_m=radius))
    worse = 0
    for _ in range(50):
        p, G, F, ub, w_star = random_problem(rng, 2, radius)
        res = allocator.solve(p, F.reshape(2, 2), warm_start=False)
        w_ref, J_ref, _ = solve_box_ridge(G, F, LAM, ub)
        assert res.cost == pytest.approx(J_ref, rel=1e-12)
        bound = LAM * (w_star @ w_star) + 4 * (K + 6) * EPS * (F @ F)
        assert np.sum(res.residual_n**2) <= bound
        w_sum = np.clip(sum(single.solve(p[b], F[2 * b:2 * b + 2]).weights for b in range(2)),
                        0, ub)
        if np.sum((G @ w_sum - F) ** 2) > 100 * bound:
            worse += 1
    assert worse > 25  # the interaction between balls matters in most cases


def test_warm_start_equals_cold_start() -> None:
    """Along a slowly moving 270 Hz trajectory, warm and cold starts give the same
    unique minimiser: |w_warm - w_cold| <= (|v_warm| + |v_cold|)/mu + rounding."""
    warm = Allocator(MODEL, COILS)
    cold = Allocator(MODEL, COILS)
    t = np.arange(0, 3.0, 1 / 270)
    mu = 2 * LAM
    it_w, it_c = [], []
    for tk in t:
        # ball circling at 0.3 m/s radius 30 mm, force rotating; plus a y-oscillation
        p = np.array([[0.03 * math.cos(10 * tk), 0.03 * math.sin(10 * tk)]])
        F = np.array([[0.15 * math.cos(3 * tk + 1), 0.15 * math.sin(7 * tk)]])
        rw = warm.solve(p, F, warm_start=True)
        rc = cold.solve(p, F, warm_start=False)
        G = gain_matrix(MODEL, p)
        ub = upper_bounds(p, COILS.coil_radius_m)
        vw = kkt_residual(G, F.ravel(), LAM, ub, rw.weights)
        vc = kkt_residual(G, F.ravel(), LAM, ub, rc.weights)
        assert np.linalg.norm(rw.weights - rc.weights) <= (
            np.linalg.norm(vw) + np.linalg.norm(vc)) / mu + 1e-13
        assert rw.cost == pytest.approx(rc.cost, rel=1e-9)
        it_w.append(rw.iterations)
        it_c.append(rc.iterations)
    assert np.mean(it_w) < np.mean(it_c)
    assert np.median(it_w) == 1  # the previous active set is usually the new one


def test_solve_box_ridge_warm_start_argument() -> None:
    rng = np.random.default_rng(21)
    p, G, F, ub, _ = random_problem(rng, 1, COILS.coil_radius_m)
    w, J, _ = solve_box_ridge(G, F, LAM, ub)
    for w0 in (w, np.zeros(K), ub.copy(), rng.uniform(-1, 2, K)):
        w2, J2, _ = solve_box_ridge(G, F, LAM, ub, w0=w0)
        assert J2 == pytest.approx(J, rel=1e-12)
    _, _, it = solve_box_ridge(G, F, LAM, ub, w0=w)
    assert it == 1


def test_force_and_activations_consistent_with_coilfield() -> None:
    """force_n is the model's force of the returned weights (independent kernel), and
    the activations map back to the weights through f^2 (Eq. 1.3)."""
    rng = np.random.default_rng(4)
    allocator = Allocator(MODEL, COILS)
    for _ in range(50):
        p = rng.uniform(-HALF_SPAN, HALF_SPAN, (1, 2))
        res = allocator.solve(p, rng.uniform(-0.3, 0.3, (1, 2)))
        f3 = force(MODEL, p, res.weights)
        np.testing.assert_allclose(res.force_n, f3[:, :2], rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(activation_to_weight(res.activations, COILS), res.weights,
                                   rtol=1e-12, atol=1e-14)
        assert np.all((res.activations >= 0) & (res.activations <= 1))


def test_heights_enter_the_gain() -> None:
    """(B, 3) positions use h: the weights solve the problem with G at depth d + h."""
    allocator = Allocator(MODEL, COILS)
    p3 = np.array([[0.045, 0.01, 0.004]])
    F = np.array([0.05, -0.02])
    res = allocator.solve(p3, F[None, :])
    G = gain_matrix(MODEL, p3)
    w, J, _ = solve_box_ridge(G, F, LAM, upper_bounds(p3, COILS.coil_radius_m))
    assert res.cost == pytest.approx(J, rel=1e-12)
    assert not np.allclose(G, gain_matrix(MODEL, p3[:, :2]))


def test_small_ball_scaling_identity() -> None:
    """Small ball: G_s = 0.75 G, so J_s(w; F, lam) = 0.75^2 J(w; F/0.75, lam/0.75^2):
    same minimiser as the large ball asked for F/0.75 with lam/0.75^2."""
    s = BallParams.small().force_scale
    small = Allocator(field_model(COILS, BallParams.small()), COILS)
    large = Allocator(MODEL, COILS, AllocationParams(regularization=LAM / s**2))
    rng = np.random.default_rng(8)
    for _ in range(50):
        p = rng.uniform(-HALF_SPAN, HALF_SPAN, (1, 2))
        F = rng.uniform(-0.2, 0.2, (1, 2))
        rs = small.solve(p, F)
        rl = large.solve(p, F / s)
        assert rs.cost == pytest.approx(s**2 * rl.cost, rel=1e-9)
        np.testing.assert_allclose(rs.weights, rl.weights, atol=1e-7)
        np.testing.assert_allclose(rs.force_n, force(small.model, p, rs.weights)[:, :2],
                                   rtol=1e-12, atol=1e-15)
    # the small ball needs more current for the same force
    r_small = small.solve([0.02, 0.0], [0.1, 0.0])
    r_large = Allocator(MODEL, COILS).solve([0.02, 0.0], [0.1, 0.0])
    assert r_small.weights.sum() == pytest.approx(r_large.weights.sum() / s, rel=1e-3)


# -- safety -------------------------------------------------------------------------------

def _check_safe(res: AllocationResult) -> None:
    for a in (res.activations, res.weights, res.force_n, res.residual_n):
        assert not np.any(np.isnan(a))
    assert not math.isnan(res.cost)
    assert np.all((res.activations >= 0) & (res.activations <= 1))
    assert np.all((res.weights >= 0) & (res.weights <= 1))


@pytest.mark.parametrize("pos,F", [
    ([[np.nan, 0.0]], [[0.1, 0.0]]),
    ([[0.0, np.inf]], [[0.1, 0.0]]),
    ([[0.01, 0.0]], [[np.nan, 0.0]]),
    ([[0.01, 0.0]], [[0.0, -np.inf]]),
    ([[0.01, 0.0], [np.nan, np.nan]], [[0.1, 0.0], [0.0, 0.1]]),
    ([[0.01, 0.0, np.nan]], [[0.1, 0.0]]),
])
def test_non_finite_inputs_switch_coils_off(pos, F) -> None:
    allocator = Allocator(MODEL, COILS)
    allocator.solve(np.zeros((len(pos), 2)) + 0.01 * np.arange(len(pos))[:, None],
                    np.full((len(pos), 2), 0.1))
    res = allocator.solve(pos, F)
    _check_safe(res)
    assert not res.valid
    assert np.all(res.activations == 0.0)
    # and the next good call starts cold (warm start forgotten) and is valid
    good = allocator.solve(np.zeros((len(pos), 2)) + 0.01, np.full((len(pos), 2), 0.05))
    assert good.valid and good.converged


@pytest.mark.parametrize("pos,F", [
    ([[0.01, 0.0]], [[1e9, 0.0]]),
    ([[0.01, 0.0]], [[-1e9, 1e9]]),
    ([[0.01, 0.0]], [[1e300, -1e300]]),
    ([[1.0, -1.0]], [[0.1, 0.1]]),
    ([[1e6, 1e6]], [[0.1, 0.0]]),
    ([[1e300, -1e300]], [[0.1, 0.0]]),
    ([[0.0, 0.0, -0.0145]], [[0.1, 0.0]]),  # centre in the coil plane: 1/0 in the gain
    ([[0.0125, 0.0125]], [[0.0, 0.0]]),
])
def test_adversarial_inputs_stay_in_box(pos, F) -> None:
    res = Allocator(MODEL, COILS).solve(pos, F)
    _check_safe(res)


def test_huge_force_saturates_the_pulling_coils() -> None:
    """1e9 N to +x: the optimum is the closest achievable force, which pulls +x with
    every coil whose gain has a positive x-part fully on (the ridge is negligible)."""
    p = np.array([[0.0, 0.003]])
    res = Allocator(MODEL, COILS).solve(p, [[1e9, 0.0]])
    assert res.valid and res.converged
    G = gain_matrix(MODEL, p)
    ub = upper_bounds(p, COILS.coil_radius_m)
    w_ref = lsq_reference(G, np.array([1e9, 0.0]), LAM, ub)
    np.testing.assert_allclose(res.weights, w_ref, atol=1e-9)
    assert res.residual_n[0] == pytest.approx(1e9, rel=1e-6)


def test_random_adversarial_fuzz() -> None:
    rng = np.random.default_rng(13)
    allocator = Allocator(MODEL, COILS)
    specials = np.array([np.nan, np.inf, -np.inf, 0.0, 1e300, -1e300, 1e-300, 1e9])
    for _ in range(400):
        B = int(rng.integers(1, 4))
        pos = rng.normal(0, 10.0 ** rng.uniform(-3, 3), (B, 3 if rng.uniform() < 0.3 else 2))
        F = rng.normal(0, 10.0 ** rng.uniform(-3, 10), (B, 2))
        if rng.uniform() < 0.3:
            pos.flat[rng.integers(pos.size)] = rng.choice(specials)
        if rng.uniform() < 0.3:
            F.flat[rng.integers(F.size)] = rng.choice(specials)
        res = allocator.solve(pos, F, warm_start=bool(rng.integers(2)))
        _check_safe(res)
        above = pos.shape[1] == 2 or bool(np.all(pos[:, 2] > -MODEL.depth_m))
        assert res.valid == bool(np.all(np.isfinite(pos)) and np.all(np.isfinite(F))
                                 and above) or (not res.valid and np.max(np.abs(F)) > 1e150)


def test_iteration_cap_keeps_feasible_iterate() -> None:
    """max_iterations = 1 cannot finish a hard problem: the result is feasible, flagged
    not converged, and its cost is no better than the optimum."""
    p = np.array([[0.0, 0.0]])
    F = np.array([[3.0, 2.0]])  # far out of reach: many coils saturate
    exact = Allocator(MODEL, COILS).solve(p, F)
    capped = Allocator(MODEL, COILS, AllocationParams(max_iterations=1)).solve(p, F)
    _check_safe(capped)
    assert exact.converged and exact.iterations > 2
    assert not capped.converged and capped.valid
    assert capped.cost >= exact.cost * (1 - 1e-12)
    G = gain_matrix(MODEL, p)
    with pytest.raises(RuntimeError, match="max_iterations"):
        solve_box_ridge(G, F.ravel(), LAM, np.ones(K), max_iterations=1)


# -- bad parameters -----------------------------------------------------------------------

@pytest.mark.parametrize("kwargs,word", [
    ({"regularization": -1e-6}, "regularization"),
    ({"regularization": 0.0}, "regularization"),
    ({"regularization": float("nan")}, "regularization"),
    ({"regularization": 1e-300}, r"regularization must be in \[1e-12, 0.01\] N\^2, got 1e-300"),
    ({"regularization": 1.0}, "regularization .* got 1.0"),
    ({"exclusion_radius_m": -0.01}, "exclusion_radius_m"),
    ({"max_iterations": 0}, "max_iterations"),
    ({"max_iterations": 2.5}, "max_iterations"),
])
def test_bad_params_raise(kwargs, word) -> None:
    with pytest.raises(ParameterError, match=word):
        AllocationParams(**kwargs)


def test_bad_shapes_raise() -> None:
    allocator = Allocator(MODEL, COILS)
    with pytest.raises(ParameterError, match=r"\(B, 2\) or \(B, 3\)"):
        allocator.solve(np.zeros((1, 4)), np.zeros((1, 2)))
    with pytest.raises(ParameterError, match="forces must have shape"):
        allocator.solve(np.zeros((2, 2)), np.zeros((1, 2)))
    with pytest.raises(ParameterError, match="numeric"):
        allocator.solve([["a", "b"]], [[0.0, 0.0]])
    with pytest.raises(ParameterError, match="coils"):
        Allocator(MODEL, CoilArrayParams(rows=3))
    G = np.ones((2, K))
    with pytest.raises(ParameterError, match="lam"):
        solve_box_ridge(G, np.zeros(2), -1.0, np.ones(K))
    with pytest.raises(ParameterError, match="upper"):
        solve_box_ridge(G, np.zeros(2), LAM, np.ones(K - 1))
    with pytest.raises(ParameterError, match="upper must be >= 0"):
        solve_box_ridge(G, np.zeros(2), LAM, -np.ones(K))
    with pytest.raises(ParameterError, match="F must have shape"):
        solve_box_ridge(G, np.zeros(3), LAM, np.ones(K))
    with pytest.raises(ParameterError, match="NaN"):
        solve_box_ridge(G, np.array([np.nan, 0.0]), LAM, np.ones(K))


def test_to_dict_round_trip() -> None:
    res = Allocator(MODEL, COILS).solve([[0.01, 0.02], [-0.02, 0.0]], [[0.1, 0.0], [0, 0.1]])
    d = res.to_dict()
    assert set(d) == {"activations", "weights", "force_n", "residual_n", "cost",
                      "iterations", "valid", "converged"}
    np.testing.assert_array_equal(np.array(d["force_n"]), res.force_n)
    assert len(d["activations"]) == K and len(d["residual_n"]) == 2


# -- degenerate inputs ----------------------------------------------------------------------

def test_ball_at_a_coil_point_switches_all_coils_off() -> None:
    """A centre at (or below) a coil point, h = -d, is outside the model (the point
    dipole's force is singular there): all coils off, valid=False, no exception."""
    allocator = Allocator(MODEL, COILS)
    xy = MODEL.coil_xy[5]
    for h in (-MODEL.depth_m, -MODEL.depth_m - 1e-3):
        res = allocator.solve([[xy[0], xy[1], h]], [[0.1, 0.0]])
        assert not res.valid and not np.any(res.activations) and not np.any(res.weights)
    # just above it the problem is valid again (finite, if absurd)
    res = allocator.solve([[xy[0] + 1e-3, xy[1], -MODEL.depth_m + 1e-3]], [[0.1, 0.0]])
    assert res.valid and np.all((res.activations >= 0) & (res.activations <= 1))
    with pytest.raises(ParameterError, match="coil points"):
        gain_matrix(MODEL, [[xy[0], xy[1], -MODEL.depth_m]])


@pytest.mark.parametrize("k", [0, 5, 6, 10, 15])
def test_tiny_targets_converge_to_all_off(k) -> None:
    """|F| from 1e-16 N down to the smallest subnormal, at coil axes (symmetric
    positions): converged, all coils off, the residual the target itself."""
    allocator = Allocator(MODEL, COILS)
    p = MODEL.coil_xy[k][None, :]
    for e in (16, 100, 166, 200, 250, 300, 318):
        for d in ((1.0, 1.0), (1.0, -1.0), (1.0, 0.0)):
            F = np.array([d]) * 10.0**-e
            res = allocator.solve(p, F, warm_start=False)
            assert res.converged and res.valid
            assert not np.any(res.weights)
            assert res.residual_n[0] == pytest.approx(np.hypot(*F[0]), rel=1e-12, abs=1e-300)
    # above the threshold a target (towards the centre: coils there can pull) is solved
    res = allocator.solve(p, -1e-13 * np.sign(p), warm_start=False)
    assert res.converged and np.any(res.weights)


def test_centre_in_the_coil_points_plane_is_outside_the_model_anywhere() -> None:
    """h <= -d is outside the model (the centre at or below the coil points' plane),
    between the coils too, where the point-dipole force would be finite: all off."""
    allocator = Allocator(MODEL, COILS)
    between = 0.5 * (MODEL.coil_xy[5] + MODEL.coil_xy[6]) + [0.0, 3e-3]
    for h in (-MODEL.depth_m, -MODEL.depth_m - 1e-3):
        res = allocator.solve([[between[0], between[1], h]], [[0.1, 0.0]])
        assert not res.valid and not np.any(res.activations) and not np.any(res.weights)


def test_one_ball_dual_solve_is_the_general_one_bit_for_bit() -> None:
    # _dual_solve_2 writes the two-row case out for speed; it must do the general
    # path's operations in their order, so the loops' results do not move by an ulp.
    from magman.allocation_system import _dual_solve_2, dual_solve_rows

    rng = np.random.default_rng(21)
    K = 16
    for trial in range(400):
        G = rng.normal(size=(2, K)) * 10.0 ** rng.uniform(-4, 0)
        F = rng.normal(size=2) * 10.0 ** rng.uniform(-4, 0)
        ub = np.where(rng.random(K) < 0.2, 0.0, rng.uniform(0.1, 1.0, K))
        status = rng.integers(-1, 3, K).astype(np.int64)
        lam = 10.0 ** rng.uniform(-9, -5)
        r1, y1, r2, y2 = np.zeros(2), np.zeros(2), np.zeros(2), np.zeros(2)
        s1 = dual_solve_rows(G, F, lam, ub, status, np.zeros((2, 2)), r1, y1)
        s2 = _dual_solve_2(G, F, lam, ub, status, r2, y2)
        assert s1 == s2 and np.array_equal(r1, r2) and np.array_equal(y1, y2), trial


@pytest.mark.parametrize("m", [4, 6, 8])
def test_two_and_three_ball_dual_solves_are_the_general_one_bit_for_bit(m: int) -> None:
    # _gram_4 and _gram_6 keep M's sums in registers for speed; dual_solve must give
    # the bits of the general path's column-by-column sums (m = 8 runs the general
    # path itself, through the same dispatch).
    from magman.allocation_system import dual_solve, dual_solve_rows

    rng = np.random.default_rng(m)
    K = 64
    for trial in range(200):
        G = rng.normal(size=(m, K)) * 10.0 ** rng.uniform(-4, 0)
        F = rng.normal(size=m) * 10.0 ** rng.uniform(-4, 0)
        ub = np.where(rng.random(K) < 0.2, 0.0, rng.uniform(0.1, 1.0, K))
        status = rng.integers(-1, 3, K).astype(np.int64)
        lam = 10.0 ** rng.uniform(-9, -5)
        M1, r1, y1 = np.zeros((m, m)), np.zeros(m), np.zeros(m)
        M2, r2, y2 = np.zeros((m, m)), np.zeros(m), np.zeros(m)
        s1 = dual_solve_rows(G, F, lam, ub, status, M1, r1, y1)
        s2 = dual_solve(G, F, lam, ub, status, M2, r2, y2)
        assert s1 == s2, trial
        assert np.array_equal(r1, r2) and np.array_equal(y1, y2), trial
        assert np.array_equal(np.tril(M1), np.tril(M2)), trial


@pytest.mark.parametrize("m", [2, 4, 6, 8])
def test_all_columns_at_once_are_each_columns_sum_bit_for_bit(m: int) -> None:
    # Every solver takes the coils' G_k . y from columns_dot, row by row across the
    # coils; each must be the column's own sum from 0.0 in row order, to the bit (the
    # order the solvers summed in one column at a time before): signed zeros and
    # infinities included (their bits reach w).  A NaN must stay NaN, but its sign
    # bit may differ (x86 keeps the first operand's NaN and the vectoriser may swap an
    # addition's operands): a NaN in w sends every coil off.
    from magman.allocation_system import columns_dot

    @nb.njit
    def each(G, y, v):
        for k in range(G.shape[1]):
            s = 0.0
            for i in range(G.shape[0]):
                s += G[i, k] * y[i]
            v[k] = s

    @nb.njit
    def at_once(G, y, v):
        columns_dot(G, y, v)

    rng = np.random.default_rng(100 + m)
    K = 64
    for trial in range(200):
        G = rng.normal(size=(m, K)) * 10.0 ** rng.uniform(-4, 0, size=(m, K))
        y = rng.normal(size=m)
        G[:, rng.random(K) < 0.2] = -0.0  # columns of -0.0 * y: +0.0 summed from 0.0
        G[rng.random((m, K)) < 0.02] = np.inf
        G[rng.random((m, K)) < 0.02] = np.nan
        if trial % 10 == 0:
            y[rng.integers(m)] = 0.0
        v1, v2 = np.full(K, 7.0), np.full(K, 7.0)
        each(G, y, v1)
        at_once(G, y, v2)
        nan = np.isnan(v1)
        assert np.array_equal(nan, np.isnan(v2)), trial
        assert v1[~nan].tobytes() == v2[~nan].tobytes(), trial
