"""The simplified ball model on the bowl (Sec 3.9 extended to the slopes)."""

import math

import numpy as np
import pytest

from magman.coilfield import coil_positions, field_model, force
from magman.control import ideal_oscillation
from magman.dynamics import PlantSpec, make_model
from magman.params import (
    BallParams,
    CoilArrayParams,
    ParameterError,
    PlantParams,
    SurfaceParams,
)
from magman.surface import Bowl, plane, spherical_bowl

BALL = BallParams()
FIELD = field_model()


FRICTIONLESS = PlantParams(friction_b=0.0)


def _model(surface, plant=FRICTIONLESS, dt=1e-3, field=FIELD):
    return make_model("simplified", PlantSpec(BALL, surface, field, plant, dt))


def _run(model, x, w, t_end, dt=1 / 270):
    n = int(round(t_end / dt))
    xs = [x]
    for _ in range(n):
        x, ev = model.advance(x, w, 0.0, dt)
        assert ev is None
        xs.append(x)
    return np.array(xs)


def test_flat_acceleration_is_five_sevenths_force_over_mass():
    m = _model(plane())
    w = np.zeros(16)
    w[[3, 6, 9]] = [1.0, 0.4, 0.7]
    x = m.initial_state([[0.011, -0.007]], [[0.1, 0.02]])
    f = force(FIELD, x[:, :2], w)[0, :2]
    np.testing.assert_allclose(m.rhs(0, x, w)[0, 2:], 5 / 7 * f / BALL.mass_kg, rtol=1e-12)


def test_free_motion_on_plane_is_straight_and_uniform():
    m = _model(plane())
    x0 = m.initial_state([[0.0, 0.0]], [[0.2, -0.1]])
    xs = _run(m, x0, np.zeros(16), 1.0)
    np.testing.assert_allclose(xs[-1, 0], [0.2, -0.1, 0.2, -0.1], atol=1e-14)


def test_tilted_plane_terminal_speed():
    # (7/5) m v' = m g sin(b) - b v  =>  v(t) = v_inf (1 - exp(-b t / I)).
    b, tilt = 0.1, 0.5
    m = _model(plane(), PlantParams(friction_b=b, tilt_deg=tilt))
    v_inf = BALL.mass_kg * 9.81 * math.sin(math.radians(tilt)) / b
    xs = _run(m, m.initial_state([[0.0, 0.0]], [[0.0, 0.0]]), np.zeros(16), 2.0)
    t = 2.0
    expected = v_inf * (1 - math.exp(-b * t / BALL.inertance_kg))
    # RK4 on a linear ODE with step 0.93 ms: relative error ~ (b dt / I)^4 / 120, negligible.
    assert abs(xs[-1, 0, 2] - expected) < 1e-12


def test_energy_conservation_converges_at_fourth_order_on_smooth_bowl():
    # On a C-infinity surface RK4's global error is O(dt^4): halving dt divides the
    # energy error by ~16.  The order estimate log2(e1/e2) must be at least 3.5.
    w = np.zeros(16)
    w[5] = 1.0
    errs = []
    for dt in (4e-3, 2e-3):
        m = _model(spherical_bowl(0.09), dt=dt)
        x0 = m.initial_state([[0.06, 0.0]], [[0.0, 0.15]])
        e0 = m.energy(x0, w)[0]
        xs = _run(m, x0, w, 2.0, dt=0.02)
        errs.append(np.max(np.abs([m.energy(x, w)[0] - e0 for x in xs[::5]])))
    order = math.log2(errs[0] / errs[1])
    assert order > 3.5, order  # pre-asymptotic values run slightly above 4


def test_radial_oscillation_period_matches_quadrature():
    # Release from 7 r_c at rest on the dish (Sec 3.6): the period from the
    # simulation's zero crossings equals the energy-integral prediction.
    centre = Bowl(SurfaceParams()).centre(BALL.radius_m)
    m = _model(centre, dt=2e-4)
    rho0 = 7 * 0.0125
    xs = _run(m, m.initial_state([[rho0, 0.0]], [[0.0, 0.0]]), np.zeros(16), 3.2, dt=1e-3)
    t = np.arange(len(xs)) * 1e-3
    x = xs[:, 0, 0]
    i = np.nonzero(np.sign(x[:-1]) * np.sign(x[1:]) < 0)[0]
    tc = t[i] - x[i] * (t[i + 1] - t[i]) / (x[i + 1] - x[i])  # exact on the flat part
    period_sim = 2 * np.mean(np.diff(tc))
    h0 = float(centre.height_rho(rho0))
    v0 = math.sqrt(2 * BALL.mass_kg * 9.81 * h0 / BALL.inertance_kg)
    _, period_quad = ideal_oscillation(v0, centre, BALL.mass_kg, BALL.inertance_kg)
    # The curvature jump at rho = R limits RK4 to O(dt) per crossing of R (~1e-4 s * dt/...);
    # with dt = 0.2 ms the period error is < 1e-5 s (checked by halving dt).
    assert abs(period_sim - period_quad) < 2e-5, (period_sim, period_quad)


def test_leaving_the_surface_is_an_event_not_nan():
    centre = Bowl(SurfaceParams()).centre(BALL.radius_m)
    m = _model(centre)
    x = m.initial_state([[0.0, 0.0]], [[0.8, 0.0]])  # far above v_max = 0.42 m/s
    for _ in range(1000):
        x, ev = m.advance(x, np.zeros(16), 0.0, 1 / 270)
        assert np.all(np.isfinite(x))
        if ev:
            break
    assert ev == "left_surface"
    assert math.hypot(x[0, 0], x[0, 1]) < centre.rho_max


def test_nan_state_is_rejected_by_name():
    m = _model(plane())
    with pytest.raises(ParameterError, match="non-finite"):
        m.rhs(0.0, np.array([[np.nan, 0, 0, 0]]), np.zeros(16))
    with pytest.raises(ParameterError, match="non-finite"):
        m.initial_state([[0.0, np.inf]], [[0.0, 0.0]])


def test_negative_mass_rejected():
    with pytest.raises(ParameterError, match="ball.mass_kg"):
        BallParams(mass_kg=-0.1)


def one_transition_speed() -> tuple[float, float]:
    """(simulated, work-energy) speed after one pass over an optimally activated row.

    Only coils that pull the ball forward are on at every moment.  Work-energy
    gives this model's answer independently: each coil ahead of the ball does
    work U_k(start) - U_k(above it), so 1/2 I v^2 is their sum, I = 7/5 m.
    """
    coils = coil_positions(CoilArrayParams())
    row_y = coils[0, 1]  # the first row, y = -37.5 mm
    x_start = coils[0, 0]  # at rest above its first coil
    m = _model(plane(), dt=2e-5)
    x = m.initial_state([[x_start + 1e-4, row_y]], [[0.0, 0.0]])
    dt = 1e-4
    for _ in range(20000):
        gx = FIELD.strength * (coils[:, 0] - x[0, 0])  # sign of each coil's x pull
        w = (gx > 0).astype(float)
        x, _ = m.advance(x, w, 0.0, dt)
        if x[0, 0] > coils[-1, 0] + 0.06:
            break
    v_sim = math.hypot(x[0, 2], x[0, 3])
    # Work-energy: coils ahead pull from the start until the ball passes above them.
    work = 0.0
    d = FIELD.depth_m
    for cx, cy in coils:
        if cx > x_start + 1e-4:
            r0 = math.hypot(x_start + 1e-4 - cx, row_y - cy)
            r1 = abs(row_y - cy)
            work += FIELD.strength / 4 * (1 / (r1**2 + d**2) ** 2 - 1 / (r0**2 + d**2) ** 2)
    v_energy = math.sqrt(2 * work / BALL.inertance_kg)
    return v_sim, v_energy


def test_one_transition_over_optimally_activated_row():
    """Speed from rest after one pass over a row with only helpful coils on (Sec 2.3).

    The thesis quotes 0.75 m/s for the 110 g ball.  Ours is lower because the
    ball rolls: its inertance is 7/5 m.  With the translational mass m alone the
    same work gives sqrt(7/5) times more, close to the thesis's figure, which
    suggests the earlier estimate ignored the rotation.
    """
    v_sim, v_energy = one_transition_speed()
    # y drifts slightly (off-row coils pull sideways), so the path is not exactly the
    # straight line of the energy estimate: agreement within 1%.
    assert abs(v_sim - v_energy) / v_energy < 0.01, (v_sim, v_energy)
    assert abs(v_sim - 0.75) / 0.75 < 0.20, v_sim


SMALL = BallParams.small()


def _two_ball_model(plant):
    return make_model("simplified", PlantSpec(SMALL, plane(), FIELD, plant, 1e-4))


def test_head_on_impact_restitution_and_momentum():
    e = 0.8
    m = _two_ball_model(PlantParams(friction_b=0.0, attraction_n=0.0, restitution=e))
    x = m.initial_state([[-0.03, 0.0], [0.03, 0.0]], [[0.2, 0.0], [-0.1, 0.0]])
    dmin = np.inf
    for _ in range(540):
        x, ev = m.advance(x, np.zeros(16), 0.0, 1 / 270)
        dmin = min(dmin, np.hypot(*(x[1, :2] - x[0, :2])))
    # Equal inertances: momentum conserved, relative normal speed reversed times e.
    assert abs((x[0, 2] + x[1, 2]) - 0.1) < 1e-12
    assert abs((x[1, 2] - x[0, 2]) - e * 0.3) < 1e-12
    assert dmin >= 2 * SMALL.radius_m - 1e-12  # no interpenetration after any step
    assert m.impacts[0] == 1


def test_mutual_attraction_default_and_power_law():
    plant = PlantParams(friction_b=0.0)
    m = _two_ball_model(plant)
    for d in (0.025, 0.05):
        x = m.initial_state([[0.0, 0.0], [d, 0.0]], [[0.0, 0.0], [0.0, 0.0]])
        a = m.rhs(0.0, x, np.zeros(16))[0, 2]  # ball 0 pulled toward +x
        f = a * SMALL.inertance_kg
        expected = 0.025 * 0.039 / 0.110 * (0.025 / d) ** 4
        assert math.isclose(f, expected, rel_tol=1e-12)


def test_rolling_resistance_decelerates_uniformly_on_a_plane():
    # N = m g on a level plane, so (7/5) m v' = -mu_r m g: v falls linearly at 5/7 mu_r g.
    mu = 0.002
    m = _model(plane(), PlantParams(friction_b=0.0, rolling_resistance=mu))
    x = m.initial_state([[0.0, 0.0]], [[0.1, 0.0]])
    for _ in range(270):
        x, _ = m.advance(x, np.zeros(16), 0.0, 1 / 270)
    # constant deceleration: RK4 is exact up to rounding
    assert abs(x[0, 2] - (0.1 - 5 / 7 * mu * 9.81 * 1.0)) < 1e-12


# -- rolling resistance: static contact -----------------------------------------------------
#
# Tolerance.  With rolling resistance the true energy can only fall
# (dE/dt = -b |v|^2 - mu_r N |v| <= 0), so any rise over a step is the
# integrator's error.  That error is measured, not guessed: the same release
# without any friction, where the exact energy is constant, gives the largest
# change per control tick, |dE|_0 (RK4 at 1/1080 s, the simplified model: about
# 1.5e-9 J, dominated by the steps over the curvature jump at rho = R; RK8 with
# the split at R, the rolling model: about 2e-17 J).  The damped run is slower
# everywhere (it starts from the same height and only loses energy) and the
# error grows with the speed, so a rise above |dE|_0 is not integration error.

LARGE = BallParams.large()
DISH_L = Bowl(SurfaceParams()).centre(LARGE.radius_m)
TICK = 1.0 / 270.0


def _release(name, mu, b, rho0=0.06, t_end=30.0):
    spec = PlantSpec(LARGE, DISH_L, FIELD, PlantParams(friction_b=b, rolling_resistance=mu),
                     1.0 / 1080.0)
    m = make_model(name, spec)
    x = m.initial_state([[rho0, 0.0]], [[0.0, 0.0]])
    w = np.zeros(16)
    xs, es = [x[0]], [m.energy(x, w)[0]]
    for k in range(int(round(t_end / TICK))):
        x, ev = m.advance(x, w, k * TICK, TICK)
        assert ev is None
        xs.append(x[0])
        es.append(m.energy(x, w)[0])
    return np.array(xs), np.array(es)


def _tan_slope(rho):
    big_r, r_e = DISH_L.params
    s = (rho - big_r) / r_e  # sin(alpha) on the arc, 0 on the flat part
    return 0.0 if s <= 0 else s / math.sqrt(1 - s * s)


@pytest.mark.parametrize("name", ["simplified", "rolling"])
@pytest.mark.parametrize("mu,b", [(0.05, 0.0), (0.01, 0.1)])
def test_rolling_resistance_release_comes_to_rest_and_energy_never_rises(name, mu, b):
    _, e0 = _release(name, 0.0, 0.0)
    tol = float(np.max(np.abs(np.diff(e0))))
    xs, es = _release(name, mu, b)
    assert np.max(np.diff(es)) <= tol
    # It comes to rest and stays: v exactly 0 and not a bit of motion over the
    # last 5 s (no jitter), and energy lost, not just not gained.
    last = xs[-int(5 / TICK):]
    assert np.all(last[:, 2:4] == 0.0)
    assert np.all(last[:, :2] == last[0, :2])
    assert es[-1] < 0.5 * es[0]
    # Where it rests, static contact can hold it: |F_t| / N = tan(alpha) <= mu_r
    # (coils off, gravity only); mu_r = 0.05 holds on the slope's foot (tan <= 0.05
    # for rho < R + 4.5 mm), so that run must rest there, not only on the flat part.
    rho = math.hypot(*last[-1, :2])
    assert _tan_slope(rho) <= mu
    if mu == 0.05:
        assert rho > DISH_L.params[0]


@pytest.mark.parametrize("name", ["simplified", "rolling"])
def test_ball_at_rest_stays_where_static_contact_holds_and_rolls_where_not(name):
    big_r, r_e = DISH_L.params
    mu = 0.05
    spec = PlantSpec(LARGE, DISH_L, FIELD, PlantParams(friction_b=0.0, rolling_resistance=mu),
                     1.0 / 1080.0)
    m = make_model(name, spec)
    w = np.zeros(16)
    # tan(alpha) = 0.04 (held) and 0.06 (not held) on the arc
    held, free = (big_r + r_e * math.sin(math.atan(t)) for t in (0.04, 0.06))
    x = m.initial_state([[held, 0.0], [0.0, free]], np.zeros((2, 2)))
    x1, ev = m.advance(x, w, 0.0, 1.0)
    assert ev is None
    assert np.array_equal(x1[0], x[0])
    # not held: rolls down (towards the centre)
    assert x1[1, 1] < free - 1e-3


@pytest.mark.parametrize(("tilt", "azimuth"), [(0.0, 0.0), (2.0, 0.0), (5.0, 30.0),
                                               (-3.0, 200.0)])
def test_tilted_platform_gravity_has_magnitude_g_tilt_from_down_and_falls_at_azimuth(
        tilt, azimuth):
    # Gravity in the platform frame: |g| unchanged, at angle |tilt| from -z, its
    # horizontal part pointing where the surface falls (the azimuth) for tilt > 0.
    p = PlantParams(tilt_deg=tilt, tilt_azimuth_deg=azimuth)
    g = np.array(p.gravity_vector())
    assert math.isclose(np.linalg.norm(g), p.gravity_m_s2, rel_tol=1e-15)
    assert math.isclose(math.degrees(math.acos(-g[2] / p.gravity_m_s2)), abs(tilt),
                        abs_tol=1e-6)
    if tilt != 0.0:
        a = math.radians(azimuth)
        horiz = g[:2] / np.linalg.norm(g[:2])
        np.testing.assert_allclose(horiz, math.copysign(1.0, tilt) *
                                   np.array([math.cos(a), math.sin(a)]), atol=1e-12)
