"""The exact rolling model: invariants, analytic cases, the thesis's numbers, peers.

Tolerances.  The integrator is an explicit 8th-order Runge-Kutta method with
fixed steps, and every step that crosses the dish's curvature jump is split at
the crossing.  ``test_order_eight_across_the_curvature_jump`` measures the
order (about 8) and the error at 16/8/4 ms; at the default steps (<= 4 ms) the
truncation error of a 60 s run is then below 1e-12 of the energy, and what
remains is round-off, ~ sqrt(steps) * 1e-16 ~ 1e-13.  The requirements
(1e-9 energy, 1e-8 Routh integrals) therefore hold with margin, and a test
that exceeds them signals a modelling error, not noise: dropping the crossing
split alone raises the energy error to ~1e-5 (docs/rolling_model.md, Sec. 8).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.spatial.transform import Rotation
from scipy.special import ellipk

from magman.coilfield import field_model, force
from magman.dynamics import PlantSpec, make_model
from magman.dynamics import rolling as rm
from magman.dynamics.rolling import RollingModel, error_step, simulate_ensemble
from magman.params import BallParams, CoilArrayParams, ParameterError, PlantParams, SurfaceParams
from magman.surface import Bowl, cone, plane, spherical_bowl

BALL = BallParams.large()
RB = BALL.radius_m
RC = CoilArrayParams().coil_radius_m
DISH = Bowl(SurfaceParams()).centre(RB)
R_FLAT, R_E = DISH.params
FOUR_CENTRE = np.isin(np.arange(16), [5, 6, 9, 10]).astype(float)


def _wxyz(rotation: Rotation) -> np.ndarray:
    """scipy's quaternion(s) scalar first (w, x, y, z), as the rolling model stores them
    (as_quat(scalar_first=) is scipy >= 1.14 only)."""
    return np.roll(rotation.as_quat(), 1, axis=-1)


def spec_on(surface, friction_b: float = 0.0, rolling_resistance: float = 0.0,
            physics_dt_s: float = 1.0 / 1080.0) -> PlantSpec:
    return PlantSpec(BALL, surface, field_model(),
                     PlantParams(friction_b=friction_b, rolling_resistance=rolling_resistance),
                     physics_dt_s)


def run(spec: PlantSpec, p0, v0, spin=0.0, t_end=20.0, w=None, dt=None, every_step=True):
    model = RollingModel(spec)
    x0 = model.initial_state(np.atleast_2d(p0), np.atleast_2d(v0), spin=np.atleast_1d(spin))
    h = error_step(spec, w) if dt is None else dt
    res = simulate_ensemble(spec, x0, t_end, dt=h, w=w, sample_dt=h if every_step else None)
    assert all(e is None for e in res.events), res.events
    return model, res


def max_rel_change(a: np.ndarray) -> float:
    return float(np.max(np.abs(a - a[0])) / abs(a[0]))


# -- energy and the integrator's error -------------------------------------------------------

def test_energy_conserved_on_dish_with_coils_on_for_60_s():
    spec = spec_on(DISH)
    w = np.zeros(16)
    w[[5, 6, 9]] = [0.3, 0.5, 0.2]
    w[14] = 1.0
    model = RollingModel(spec)
    # Released at rest high on the slope, with and without spin, so that E(0) is
    # dominated by gravity (> 0) and the balls cross the coils' wells and rho = R.
    ang = np.array([0.3, 1.9, 3.5, 5.0])
    rho = np.array([0.085, 0.080, 0.090, 0.075])
    x0 = model.initial_state(np.c_[rho * np.cos(ang), rho * np.sin(ang)],
                             np.c_[-0.05 * np.sin(ang), 0.05 * np.cos(ang)],
                             spin=[0.0, 5.0, -20.0, 40.0])
    res = simulate_ensemble(spec, x0, 60.0, w=w)
    assert all(e is None for e in res.events)
    assert np.all(res.energy0 > 3e-3)  # J; a meaningful denominator
    assert np.max(res.rel_energy_drift) < 1e-9
    # The same through the control-loop interface (advance at 270 Hz, physics_dt steps).
    x = x0[:1].copy()
    e0 = model.energy(x, w)[0]
    worst = 0.0
    for k in range(60 * 270):
        x, ev = model.advance(x, w, k / 270.0, 1.0 / 270.0)
        assert ev is None
        worst = max(worst, abs(model.energy(x, w)[0] - e0))
    assert worst / abs(e0) < 1e-9


def test_ensemble_energy_error_is_the_largest_departure_of_its_own_states():
    # The drift tests above bound max_energy_error from above only, which an output
    # left unwritten (zeros, or whatever np.empty held) also passes.  With friction
    # the energy falls by a known, large amount; sampled at every step, the kernel's
    # max |E(t) - E(0)| must be exactly the largest departure of the sampled states,
    # evaluated by RollingModel.energy (the same energy function on the same states).
    spec = spec_on(DISH, friction_b=2e-3, rolling_resistance=0.01)
    w = 0.5 * FOUR_CENTRE
    model = RollingModel(spec)
    x0 = model.initial_state([[0.08, 0.0], [-0.03, 0.06], [0.0, -0.07]],
                             [[0.0, 0.1], [0.05, 0.0], [0.0, 0.0]])
    h = error_step(spec, w)
    res = simulate_ensemble(spec, x0, 0.5, dt=h, w=w, sample_dt=h)
    assert all(e is None for e in res.events)
    np.testing.assert_array_equal(res.energy0, model.energy(x0, w))
    seen = np.array([np.abs(model.energy(res.states[s], w) - res.energy0)
                     for s in range(res.t.size)]).max(axis=0)
    np.testing.assert_array_equal(res.max_energy_error, seen)
    assert np.all(seen > 1e-6 * res.energy0)  # friction took a visible share


def test_order_eight_across_the_curvature_jump():
    # A trajectory that crosses rho = R many times, coils on; errors of the sampled
    # states against a 0.5 ms reference, relative to each column's range.  Order 8
    # means a factor 256 per halving; without the split at the jump the order
    # would be ~1 (a straddled discontinuity of the acceleration).
    spec = spec_on(DISH)
    w = 0.5 * FOUR_CENTRE
    model = RollingModel(spec)
    x0 = model.initial_state([[0.08, 0.01]], [[0.0, 0.05]], spin=[3.0])
    t_end, every = 4.992, 0.032  # both multiples of every step below

    def states(h):
        return simulate_ensemble(spec, x0, t_end, dt=h, w=w, sample_dt=every).states[:, 0, :5]

    ref = states(5e-4)
    scale = np.max(np.abs(ref), axis=0)

    def err(h):
        return float(np.max(np.abs(states(h) - ref) / scale))

    e = np.array([err(h) for h in (1.6e-2, 8e-3, 4e-3)])
    order = np.log2(e[:-1] / e[1:])
    assert np.all(order > 7.5), (e, order)
    # At the default step (2 ms here) the error of the final state is at round-off
    # level, 1e-4 of the 1e-8 asked of the invariants below.
    h0 = error_step(spec, w)
    assert h0 == pytest.approx(0.05 * math.sqrt(spec.field.depth_m / (
        5 / 7 * 2.0 * spec.field.peak_force_n() / BALL.mass_kg)))
    final = simulate_ensemble(spec, x0, t_end, dt=h0, w=w).states[-1, 0, :5]
    assert np.max(np.abs(final - ref[-1]) / scale) < 1e-12


def test_energy_error_at_default_step_with_all_coils_on():
    # Worst case of the step rule: all coils fully on, the shortest time scale
    # (tau = 14 ms, h = 0.7 ms).  Deep wells make the motion chaotic, so states
    # cannot be compared over 10 s, but the energy can: at h the error must already
    # be at the level of h/2 (8th order: 256x smaller), i.e. round-off.
    spec = spec_on(DISH)
    w = np.ones(16)
    model = RollingModel(spec)
    x0 = model.initial_state([[0.085, 0.0], [0.0, -0.08]], [[0.0, 0.1], [0.05, 0.0]])
    h = error_step(spec, w)
    a = simulate_ensemble(spec, x0, 10.0, dt=h, w=w)
    b = simulate_ensemble(spec, x0, 10.0, dt=h / 2, w=w)
    assert np.all(a.energy0 > 3e-3)
    assert np.max(a.rel_energy_drift) < 1e-12
    assert np.max(b.rel_energy_drift) < 1e-12


# -- Routh's integrals on surfaces of revolution (coils off) -------------------------------

def test_routh_plane_spin_and_axial_momentum():
    model, res = run(spec_on(plane()), (0.01, 0.02), (0.1, -0.03), spin=5.0)
    x = res.states[:, 0]
    assert max_rel_change(x[:, 4]) < 1e-8
    assert max_rel_change(model.axial_momentum(x)) < 1e-8


def test_routh_cone():
    # On a cone (kappa_meridian = 0): L and omega_n - L tan(alpha)/(r_b rho).
    alpha = 15.0
    model, res = run(spec_on(cone(alpha)), (0.08, 0.0), (0.0, 0.15), spin=8.0)
    x = res.states[:, 0]
    lz = model.axial_momentum(x)
    rho = np.hypot(x[:, 0], x[:, 1])
    inv = x[:, 4] - lz * math.tan(math.radians(alpha)) / (RB * rho)
    assert max_rel_change(lz) < 1e-8
    assert max_rel_change(inv) < 1e-8
    assert max_rel_change(x[:, 4]) > 0.1  # omega_n itself changes: the test has teeth


def test_routh_spherical_bowl():
    # Centre sphere of radius Rs centred at z_O = Rs: omega_n and L - (2/7) r_b omega_n (z_O - z).
    rs = 0.2
    spec = spec_on(spherical_bowl(rs))
    model, res = run(spec, (0.08, 0.0), (0.02, 0.15), spin=8.0)
    x = res.states[:, 0]
    lz = model.axial_momentum(x)
    z = spec.surface.height(x[:, 0], x[:, 1])
    assert max_rel_change(x[:, 4]) < 1e-8
    assert max_rel_change(lz - 2.0 / 7.0 * RB * x[:, 4] * (rs - z)) < 1e-8
    assert max_rel_change(lz) > 0.01


def _dish_transport():
    """Fundamental matrix Phi(alpha) of d(omega_n, L)/d alpha on the arc, by scipy DOP853."""
    amax = math.asin((DISH.rho_max - R_FLAT) / R_E)

    def f(a, y):
        rho = R_FLAT + R_E * math.sin(a)
        m = np.array([[0.0, R_FLAT / (RB * rho * rho)], [-2.0 / 7.0 * RB * rho, 0.0]])
        return (m @ y.reshape(2, 2)).ravel()

    sol = solve_ivp(f, (0.0, amax), np.eye(2).ravel(), method="DOP853", rtol=1e-13,
                    atol=1e-16, dense_output=True)
    return lambda a: sol.sol(a).reshape(2, 2)


@pytest.mark.parametrize("p0, v0, spin", [((0.0375, 0.0), (0.20, 0.05), 0.0),
                                          ((0.0375, 0.0), (0.20, 0.10), 10 * math.pi),
                                          ((0.07, 0.02), (-0.05, 0.12), -10 * math.pi)])
def test_routh_dish(p0, v0, spin):
    # On the arc: d omega_n/d alpha = R L/(r_b rho^2), dL/d alpha = -(2/7) r_b rho omega_n,
    # rho = R + r_e sin(alpha); the constants are Phi(alpha)^-1 (omega_n, L), which are
    # (omega_n, L) themselves on the flat part.
    phi = _dish_transport()
    model, res = run(spec_on(DISH), p0, v0, spin=spin)
    x = res.states[:, 0]
    lz = model.axial_momentum(x)
    rho = np.hypot(x[:, 0], x[:, 1])
    alpha = np.arcsin(np.clip((rho - R_FLAT) / R_E, 0.0, None))
    inv = np.array([np.linalg.solve(phi(a), [wn, lz_]) for a, wn, lz_ in
                    zip(alpha, x[:, 4], lz, strict=True)])
    # Relative to the scale each quantity reaches (omega_n may start at 0).
    s_w = max(np.max(np.abs(x[:, 4])), 1e-300)
    s_l = np.max(np.abs(lz))
    assert np.max(np.abs(inv[:, 0] - inv[0, 0])) / s_w < 1e-8
    assert np.max(np.abs(inv[:, 1] - inv[0, 1])) / s_l < 1e-8
    assert np.ptp(x[:, 4]) / s_w > 1e-3 and np.ptp(lz) / s_l > 1e-3  # both do change


# -- the exact model against Newton-Euler, the simplified model and scipy ----------------------

def test_reduced_equations_satisfy_newton_euler():
    # Along a trajectory (slope, spin, coils on), with v' and omega' from central
    # differences of the integrated motion: the reaction N = m v' - F must satisfy
    # Euler's equation J omega' = -r_b n x N.  Truncation error of the differences is
    # O(d^2): the residual must fall by 4 when d halves and be small.
    spec = spec_on(DISH)
    w = 0.4 * FOUR_CENTRE
    model = RollingModel(spec)
    x = model.initial_state([[0.075, 0.03]], [[-0.05, 0.1]], spin=[12.0])
    x, _ = model.advance(x, w, 0.0, 0.1)

    def residual(d):
        xs = [model.advance(x, w, 0.0, k * d)[0] for k in range(5)]
        vel = [model.velocities(s)[0] for s in xs]
        om = [model.angular_velocity(s)[0] for s in xs]
        # 4th-order central differences at the middle sample
        acc = (vel[0] - 8 * vel[1] + 8 * vel[3] - vel[4]) / (12 * d)
        dom = (om[0] - 8 * om[1] + 8 * om[3] - om[4]) / (12 * d)
        pos = model.positions(xs[2])
        f = force(spec.field, pos, w)[0] + BALL.mass_kg * spec.gravity
        reac = BALL.mass_kg * acc - f
        n = spec.surface.normal(pos[0, 0], pos[0, 1])
        euler = BALL.inertia_kg_m2 * dom + RB * np.cross(n, reac)
        return np.linalg.norm(euler) / (BALL.inertia_kg_m2 * np.linalg.norm(dom)), reac @ n

    r1, normal = residual(1e-3)
    r2, _ = residual(5e-4)
    assert normal > 0.5 * BALL.weight_n  # the ball is pressed onto the surface
    assert r2 < 1e-6
    assert r2 < r1 / 8.0  # 4th-order differences: 16x expected, allow for round-off


def test_flat_region_matches_simplified_model_with_coils_on():
    # On the flat part with omega_n = 0 both models are (7/5) m a = F_xy.  The
    # simplified one integrates with RK4; at 1e-4 s its global error (Richardson,
    # |x_h - x_h/2| * 16/15) is measured and must be far below the 1e-9 m asked.
    w = 0.6 * FOUR_CENTRE
    specs = {dt: spec_on(DISH, physics_dt_s=dt) for dt in (1e-4, 5e-5)}
    x_ro = RollingModel(specs[1e-4]).initial_state([[0.01, 0.005]], [[0.05, -0.02]])
    simple = {dt: make_model("simplified", s) for dt, s in specs.items()}
    x_si = {dt: m.initial_state([[0.01, 0.005]], [[0.05, -0.02]]) for dt, m in simple.items()}
    rolling = RollingModel(specs[1e-4])
    worst = 0.0
    rk4_err = 0.0
    for k in range(270):  # 1 s
        x_ro, ev = rolling.advance(x_ro, w, k / 270.0, 1.0 / 270.0)
        assert ev is None
        for dt, m in simple.items():
            x_si[dt], _ = m.advance(x_si[dt], w, k / 270.0, 1.0 / 270.0)
        assert np.hypot(*x_ro[0, :2]) < R_FLAT
        worst = max(worst, np.max(np.abs(x_ro[0, :2] - x_si[5e-5][0, :2])))
        rk4_err = max(rk4_err, np.max(np.abs(x_si[1e-4][0, :2] - x_si[5e-5][0, :2])) / 15.0)
    assert rk4_err < 1e-11
    assert worst < 1e-9
    assert np.max(np.abs(x_ro[0, 4])) == 0.0


def test_against_scipy_dop853_across_the_jump():
    # Independent integrator on the same right-hand side (scipy's adaptive DOP853,
    # which does not know about the curvature jump and shrinks its steps there).
    spec = spec_on(DISH)
    w = 0.3 * FOUR_CENTRE
    model = RollingModel(spec)
    x0 = model.initial_state([[0.0375, 0.0]], [[0.2, 0.05]], spin=[4.0])
    t_end = 2.0
    sol = solve_ivp(lambda t, y: model.rhs(t, y[None, :], w)[0], (0.0, t_end), x0[0],
                    method="DOP853", rtol=1e-12, atol=1e-14)
    ours = simulate_ensemble(spec, x0, t_end, w=w).states[-1, 0]
    # scipy's error near the jump is ~ its local tolerance times the steps there.
    assert np.max(np.abs(ours[:2] - sol.y[:2, -1])) < 1e-8
    assert abs(ours[4] - sol.y[4, -1]) < 1e-7


# -- orientation ---------------------------------------------------------------------------

def test_quaternion_turns_once_over_two_pi_r_b_on_a_plane():
    # Rolling a distance 2 pi r_b turns the ball by 2 pi about n x v: q -> -identity.
    # RK8 error of the linear quaternion ODE per step ~ (|omega| h / 2)^9 / 9! ~ 1e-20;
    # round-off over the steps ~ 1e-14.
    spec = spec_on(plane())
    model = RollingModel(spec)
    speed = 0.2
    x = model.initial_state([[0.0, 0.0]], [[speed * 0.6, speed * 0.8]])
    t_end = 2.0 * math.pi * RB / speed
    res = simulate_ensemble(spec, x, t_end)
    q = res.states[-1, 0, 5:9]
    assert np.linalg.norm(q - [-1.0, 0.0, 0.0, 0.0]) < 1e-12
    half = simulate_ensemble(spec, x, t_end / 2).states[-1, 0, 5:9]
    axis = np.cross([0.0, 0.0, 1.0], [0.6, 0.8, 0.0])
    assert np.allclose(half, [0.0, *axis], atol=1e-12)  # half-way: pi about n x v


def test_quaternion_matches_scipy_rotation_with_spin():
    # On a plane omega = omega_n e_z + (e_z x v)/r_b is constant: q(t) = exp(omega t) q0,
    # computed independently with scipy's Rotation.
    spec = spec_on(plane())
    model = RollingModel(spec)
    q0 = Rotation.from_euler("ZXZ", [0.3, 1.1, -0.4])
    v = np.array([0.15, -0.07])
    x = model.initial_state([[0.0, 0.0]], [v], spin=[7.0],
                            orientation=[_wxyz(q0)])
    t_end = 3.0
    q = simulate_ensemble(spec, x, t_end).states[-1, 0, 5:9]
    omega = np.array([0.0, 0.0, 7.0]) + np.cross([0.0, 0.0, 1.0], [*v, 0.0]) / RB
    exact = _wxyz(Rotation.from_rotvec(omega * t_end) * q0)
    assert min(np.linalg.norm(q - exact), np.linalg.norm(q + exact)) < 1e-11
    assert abs(np.linalg.norm(q) - 1.0) < 1e-12


def test_quaternion_unit_norm_on_dish_for_60_s():
    spec = spec_on(DISH)
    model, res = run(spec, (0.0375, 0.0), (0.2, 0.1), spin=10 * math.pi, t_end=60.0)
    q = res.states[:, 0, 5:9]
    assert np.max(np.abs(np.linalg.norm(q, axis=1) - 1.0)) < 1e-9


def test_no_singular_orientation_centre_trajectory_is_bitwise_identical():
    # ZXZ Euler angles break at theta = 0 and pi; the thesis's quaternion variant at
    # eta = 0 (a rotation by pi).  Here the orientation never feeds back: any initial
    # orientation gives the same centre trajectory, bit for bit.
    spec = spec_on(DISH)
    model = RollingModel(spec)
    rng = np.random.default_rng(7)
    singular = _wxyz(Rotation.from_euler("ZXZ", [[0.4, 0.0, 1.2], [0.4, math.pi, 1.2],
                                                 [0.0, 0.0, 0.0]]))
    eta_zero = np.array([[0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 0.6, 0.8]])
    random = rng.normal(size=(5, 4))  # normalised Gaussian 4-vectors: uniform rotations
    quats = np.vstack([singular, eta_zero, random / np.linalg.norm(random, axis=1)[:, None]])
    b = quats.shape[0]
    x = model.initial_state(np.tile([0.07, 0.02], (b, 1)), np.tile([-0.1, 0.15], (b, 1)),
                            spin=np.full(b, 6.0), orientation=quats)
    w = 0.3 * FOUR_CENTRE
    # One ball at a time: several balls in one state interact (attraction, contacts).
    finals = []
    for i in range(b):
        xi = x[i:i + 1]
        for k in range(270 * 3):
            xi, ev = model.advance(xi, w, k / 270.0, 1.0 / 270.0)
            assert ev is None
        finals.append(xi[0])
    x = np.array(finals)
    assert all(np.array_equal(x[0, :5], x[i, :5]) for i in range(1, b))
    assert np.allclose(np.linalg.norm(x[:, 5:], axis=1), 1.0, atol=1e-12)
    assert len({tuple(np.round(q, 6)) for q in x[:, 5:]}) == b  # orientations do differ
    res = simulate_ensemble(spec, x, 2.0, w=w)
    assert all(np.array_equal(res.states[-1, 0, :5], res.states[-1, i, :5]) for i in range(b))


# -- the thesis's simulations (Sec 3.6) ------------------------------------------------------

def radial_period_exact() -> float:
    """Period of the radial oscillation from 7 r_c at rest: flat crossings at the speed
    the drop gives plus four quarter-swings of a pendulum of length r_e in g' = 5/7 g."""
    g = 9.81
    a0 = math.asin((7 * RC - R_FLAT) / R_E)
    v0 = math.sqrt(10.0 / 7.0 * g * R_E * (1 - math.cos(a0)))
    quarter = math.sqrt(7.0 * R_E / (5.0 * g)) * ellipk(math.sin(a0 / 2) ** 2)
    return 4 * R_FLAT / v0 + 4 * quarter


def test_radial_oscillation_period_matches_elliptic_integral():
    _, res = run(spec_on(DISH), (7 * RC, 0.0), (0.0, 0.0), t_end=10.0)
    x = res.states[:, 0]
    assert np.max(np.abs(x[:, 1])) == 0.0 and np.max(np.abs(x[:, 4])) == 0.0
    # Upward zero crossings of x happen mid-flat, where x(t) is linear: linear
    # interpolation between samples is exact up to the integration error.
    i = np.nonzero((x[:-1, 0] < 0) & (x[1:, 0] >= 0))[0]
    tc = res.t[i] - x[i, 0] * (res.t[i + 1] - res.t[i]) / (x[i + 1, 0] - x[i, 0])
    periods = np.diff(tc)
    assert periods.size >= 4
    assert np.max(np.abs(periods - radial_period_exact())) < 1e-9


def test_inner_circle_radius_from_the_invariants():
    # Eq. 3.46: on the flat part L and |v| take the same values on every visit (the
    # Routh constants), each flat chord is straight, so rho >= |L|/|v| with equality
    # at every chord's midpoint.
    model, res = run(spec_on(DISH), (3 * RC, 0.0), (0.20, 0.05), t_end=30.0)
    x = res.states[:, 0]
    d = abs(3 * RC * 0.05) / math.hypot(0.20, 0.05)
    rho = np.hypot(x[:, 0], x[:, 1])
    assert rho.min() >= d - 1e-12
    # Samples every h along a chord at speed |v|: the closest one is within
    # (|v| h / 2)^2 / (2 d) of the circle.
    h = res.t[1] - res.t[0]
    assert rho.min() <= d + (math.hypot(0.2, 0.05) * h / 2) ** 2 / (2 * d) + 1e-12
    flat = rho < R_FLAT
    speed = np.hypot(x[flat, 2], x[flat, 3])
    assert np.ptp(speed) / speed[0] < 1e-9
    assert np.max(rho) > R_FLAT  # it does visit the slope


# -- dissipation (analytic on a plane) ---------------------------------------------------

def test_viscous_friction_decays_exponentially_on_a_plane():
    # (7/5) m v' = -b v: v(t) = v0 exp(-5 b t / (7 m)).
    b = 0.1
    spec = spec_on(plane(), friction_b=b)
    _, res = run(spec, (0.0, 0.0), (0.1, 0.05), t_end=2.0, every_step=False)
    v = res.states[-1, 0, 2:4]
    assert np.allclose(v, np.array([0.1, 0.05]) * math.exp(-5 * b * 2.0 / (7 * BALL.mass_kg)),
                       rtol=1e-12, atol=0)


def test_rolling_resistance_decelerates_uniformly_on_a_plane():
    # (7/5) m |v|' = -mu_r m g (N = m g on a horizontal plane).
    mu = 0.01
    spec = spec_on(plane(), rolling_resistance=mu)
    _, res = run(spec, (0.0, 0.0), (0.3, 0.4), t_end=1.0, every_step=False)
    speed = np.hypot(*res.states[-1, 0, 2:4])
    assert abs(speed - (0.5 - 5.0 / 7.0 * mu * 9.81 * 1.0)) < 1e-12


# -- interface -------------------------------------------------------------------------------

def test_leaving_the_surface_is_an_event_with_a_finite_state_on_the_surface():
    spec = spec_on(DISH)
    model = make_model("rolling", spec)
    assert isinstance(model, RollingModel) and model.state_dim == 9
    x = model.initial_state([[0.06, 0.0]], [[1.0, 0.1]])
    for k in range(270):
        x, ev = model.advance(x, np.zeros(16), k / 270.0, 1.0 / 270.0)
        if ev is not None:
            break
    assert ev == "left_surface"
    assert np.all(np.isfinite(x)) and np.hypot(*x[0, :2]) < DISH.rho_max
    res = simulate_ensemble(spec, np.vstack([x, model.initial_state([[0.0, 0.0]],
                                                                     [[0.01, 0.0]])]), 1.0)
    assert res.events == ("left_surface", None)
    assert np.all(np.isfinite(res.states))


def test_bad_input_raises_parameter_error():
    model = RollingModel(spec_on(DISH))
    x = model.initial_state([[0.0, 0.0]], [[0.0, 0.0]])
    with pytest.raises(ParameterError, match="non-finite"):
        model.advance(np.full((1, 9), np.nan), np.zeros(16), 0.0, 0.01)
    with pytest.raises(ParameterError, match="16 entries"):
        model.advance(x, np.zeros(3), 0.0, 0.01)
    with pytest.raises(ParameterError, match="shape"):
        model.rhs(0.0, np.zeros((1, 4)), np.zeros(16))
    with pytest.raises(ParameterError, match="non-zero"):
        model.initial_state([[0.0, 0.0]], [[0.0, 0.0]], orientation=[[0.0, 0.0, 0.0, 0.0]])
    with pytest.raises(ParameterError, match="t_end"):
        simulate_ensemble(model.spec, x, -1.0)


def test_rhs_is_pure_and_advance_respects_the_physics_step():
    spec = spec_on(DISH, physics_dt_s=1e-3)
    model = RollingModel(spec)
    x = model.initial_state([[0.07, 0.0]], [[0.0, 0.1]], spin=[2.0])
    before = x.copy()
    d1 = model.rhs(0.0, x, np.zeros(16))
    assert np.array_equal(x, before) and np.array_equal(d1, model.rhs(5.0, x, np.zeros(16)))
    assert model.step(np.zeros(16)) <= 1e-3
    assert model.step(np.ones(16)) == pytest.approx(rm.error_step(spec, np.ones(16)))
    # Energy bookkeeping: (7/10) m v^2 + (1/5) m r_b^2 omega_n^2 + m g h.
    v = model.velocities(x)[0]
    h = model.positions(x)[0, 2]
    e = 0.7 * BALL.mass_kg * v @ v + 0.2 * BALL.mass_kg * RB**2 * 4.0 + BALL.mass_kg * 9.81 * h
    assert model.energy(x, np.zeros(16))[0] == pytest.approx(e, rel=1e-14)


def _path_min_radius(xy: np.ndarray, k: int, dt: float) -> float:
    """Smallest radius of curvature [m] of a sampled top-view path, central differences
    over k samples of dt [s]."""
    h = k * dt
    v = (xy[2 * k:] - xy[:-2 * k]) / (2 * h)
    a = (xy[2 * k:] - 2 * xy[k:-k] + xy[:-2 * k]) / h**2
    kappa = np.abs(v[:, 0] * a[:, 1] - v[:, 1] * a[:, 0]) / np.hypot(v[:, 0], v[:, 1]) ** 3
    return float(1.0 / np.max(kappa))


def test_cli_figures_model_reproduces_the_thesis_runs(tmp_path, capsys):
    import json

    from magman.cli import main

    assert main(["figures", "model", "--out", str(tmp_path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    # Period: zero crossings on the flat part, exact up to the integration error.
    assert out["release"]["period_rel_difference"] < 1e-9
    assert out["release"]["period_s"] == pytest.approx(radial_period_exact(), rel=1e-9)
    s = out["star"]
    d = s["inner_radius_from_invariants_m"]
    assert d == pytest.approx(3 * RC * 0.05 / math.hypot(0.2, 0.05), rel=1e-15)
    assert abs(s["inner_radius_chords_min_m"] - d) < 1e-12
    assert abs(s["inner_radius_chords_max_m"] - d) < 1e-12
    assert d - 1e-12 <= s["inner_radius_min_sampled_m"] < d + 1e-5
    spins = list(out["spin"].values())
    # Without spin the exact and the simplified model stay within a millimetre over
    # 5 s; +-10 pi rad/s turns the star by several centimetres (Fig. 3.5).
    assert spins[0]["max_deviation_from_simplified_m"] < 1e-3
    assert min(c["max_deviation_from_simplified_m"] for c in spins[1:]) > 0.01
    # Spin along L (+) makes the tips on the slope more pointed, against L (-) more
    # smoothly curved (thesis, Fig. 3.5 d, f).
    tip = [c["tip_radius_of_curvature_m"] for c in spins]
    assert tip[1] < tip[0] < tip[2]
    # The values an independent Newton-Euler model gave (issue 13), to 2 %.
    for r, doc in zip(tip, (1.246e-3, 0.156e-3, 3.323e-3), strict=True):
        assert r == pytest.approx(doc, rel=0.02)
    # And computed another way: the curvature of the sampled path itself, from
    # central differences of the positions (the figure's 1 ms samples), instead
    # of the model's accelerations.  The differences' truncation error is O(h^2),
    # so Richardson's estimate (r(h) - r(2h)) / 3 is the error at h; allow twice
    # it (round-off, eps |x| / h^2 ~ 4e-12 m/s^2 against v^2 / r ~ 60 m/s^2, is
    # negligible).  Both take the smallest radius over the same samples.
    for c, r in zip(spins, tip, strict=True):
        _, res = run(spec_on(DISH), (3 * RC, 0.0), (0.20, 0.10), spin=c["omega_n0_rad_s"],
                     t_end=5.0, dt=1e-3)
        fd = [_path_min_radius(res.states[:, 0, :2], k, 1e-3) for k in (1, 2)]
        assert abs(r - fd[0]) <= 2.0 * abs(fd[0] - fd[1]) / 3.0 + 1e-12
    # The flat chords keep |L|/|v| whatever the spin (Routh constants).
    for c in spins:
        assert c["inner_radius_m"] == pytest.approx(3 * RC * 0.1 / math.hypot(0.2, 0.1),
                                                    rel=1e-12)
    for name in ("fig_3_2_release.png", "fig_3_3_star.png", "fig_3_5_spin.png",
                 "model_figures.json"):
        assert (tmp_path / name).stat().st_size > 1000
    bad = tmp_path / "model_figures.json"
    assert main(["figures", "model", "--out", str(bad)]) == 2


@pytest.mark.parametrize("azimuth_deg", [0.0, 30.0, -120.0])
def test_tilted_plane_accelerates_downhill_at_five_sevenths_g_sin_tilt(azimuth_deg):
    # A ball released at rest on a plane tilted by beta towards the azimuth alpha
    # (the direction in which the surface falls, PlantParams) rolls without slip
    # down the slope: (7/5) m a = m g sin(beta), so x(t) = (1/2) (5/7) g sin(beta)
    # t^2 (cos alpha, sin alpha), spin about n stays 0.  The simplified model
    # must agree in sign and size, and the ball's potential energy (world height)
    # must fall.
    tilt = 2.0
    plant = PlantParams(friction_b=0.0, tilt_deg=tilt, tilt_azimuth_deg=azimuth_deg)
    spec = PlantSpec(BALL, plane(), field_model(), plant, 1.0 / 1080.0)
    a = 5.0 / 7.0 * plant.gravity_m_s2 * math.sin(math.radians(tilt))
    u = np.array([math.cos(math.radians(azimuth_deg)), math.sin(math.radians(azimuth_deg))])
    t, w = 0.5, np.zeros(16)
    expected = 0.5 * a * t * t * u
    for name in ("rolling", "simplified"):
        model = make_model(name, spec)
        x, ev = model.advance(model.initial_state([[0.0, 0.0]], [[0.0, 0.0]]), w, 0.0, t)
        assert ev is None
        # constant acceleration: RK4 and RK8 are exact up to round-off (~1e-16 m)
        np.testing.assert_allclose(x[0, :2], expected, rtol=0, atol=1e-12, err_msg=name)
        np.testing.assert_allclose(x[0, 2:4], a * t * u, rtol=0, atol=1e-12, err_msg=name)
        # downhill: the world height -g.r/|g| of the centre decreases
        gvec = np.array(plant.gravity_vector())
        assert -gvec[:2] @ x[0, :2] < 0.0
