"""The multirate closed loop end to end (Sec 5.3-5.6)."""

import math

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.optimize import brentq

from magman.allocation import Allocator
from magman.coilfield import field_model, force
from magman.control import ideal_oscillation
from magman.scenario import builtin_scenario
from magman.simulation import simulate
from magman.surface import Bowl


@pytest.fixture(scope="module")
def demo():
    return simulate(builtin_scenario("natural_oscillation"))


THESIS_FM_N = 0.025
"""F_m of the natural oscillation for the 110 g ball (Sec 5.5.3)."""


def limit_cycle(scenario, fm: float = THESIS_FM_N) -> tuple[float, float]:
    """(flat crossing speed [m/s], period [s]) of the natural oscillation, from physics.

    Energy balance over one cycle, to first order in the friction b.  The ball
    crosses the flat part (radius R) four times per cycle, twice inward and twice
    outward, pushed along its motion by the controller's F_m.  The work of the
    push is computed here from the plant's side: the allocator's weights for
    (+-F_m, 0) along y = 0, applied to the *plant's* field (10 % weaker than the
    controller's model), integrated over x in [0, R] -- this includes where the
    coils cannot deliver F_m (pulling outward beyond the last coil row, 37.5 mm).
    Viscous friction takes b v per unit path: b v 4R on the flat parts and
    b * int v ds on the two slope excursions, each up and down, with the
    frictionless speed v(rho) = sqrt(v^2 - 2 m g h / I) on the slope.  The
    crossing speed v solves  W_push = b (4 R v + 4 int_R^rho_t v(rho) ds).
    (Without the slopes and with the push everywhere this is v = 0.9 F_m / b.)
    The period is the frictionless one at that speed (:func:`ideal_oscillation`).
    """
    p = scenario.platform
    ball, plant = p.ball, p.plant
    surf = Bowl(p.surface).centre(ball.radius_m)
    big_r = surf.flat_radius
    alloc = Allocator(field_model(p.coils, ball), p.coils, scenario.allocation)
    true = field_model(p.coils, ball, plant.coil_coefficient_factor)
    n = 1000
    xs = (np.arange(n) + 0.5) * big_r / n  # midpoint rule
    work = 0.0
    for sign in (-1.0, 1.0):  # inward, outward (x > 0; x < 0 by symmetry)
        for x in xs:
            w = alloc.solve([[x, 0.0]], [[sign * fm, 0.0]], warm_start=False).weights
            work += 2.0 * sign * force(true, [[x, 0.0]], w)[0, 0] * big_r / n
    m, inert, g, b = ball.mass_kg, ball.inertance_kg, plant.gravity_m_s2, plant.friction_b

    def slope_path(v: float) -> float:
        turn = 0.5 * inert * v * v / (m * g)
        rho_t = brentq(lambda r: float(surf.height_rho(r)) - turn, big_r, surf.rho_max)

        def speed_ds(r: float) -> float:
            h, d1, _ = surf.profile(r)
            return math.sqrt(max(v * v - 2 * m * g * h / inert, 0.0)) * math.sqrt(1 + d1 * d1)

        return quad(speed_ds, big_r, rho_t, limit=200)[0]

    v = brentq(lambda v: work - b * (4 * big_r * v + 4 * slope_path(v)), 0.02, 0.3)
    return v, ideal_oscillation(v, surf, m, inert, g)[1]


# Tolerances of the limit cycle.  The balance above is first order; what it leaves
# out is second order, each term estimated for the demo (v = 0.153 m/s, KE 1.8 mJ):
# * the speed along the flat part is not constant: F - b v ~ 7 mN accelerates the
#   ball by ~ +-10 % over a pass, which changes int v ds by ~ (10 %)^2 = 1 %;
# * friction on the slope: an excursion loses 23 % of its kinetic energy, so the
#   frictionless speed profile overstates the slope's loss by ~ 23 %/4 = 6 % of it,
#   i.e. ~ 1.2 % of all the dissipation (the slopes take 20 %): v ~ +1.2 %;
# * the 0.5 deg tilt: its potential changes the kinetic energy by +-24 % at
#   x = +-R (first order cancels over the symmetric path), second order
#   ~ 24 %^2 / 8 ~ 0.7 % on the flat and the slopes;
# * camera noise and the estimator's 0.5 mm error move where the push starts and
#   stops at random (zero mean), and the across-axis PID does ~no work (y ~ 0.4 mm).
# Sum ~ 3-4 %: the crossing speed is to be within 4 % of the balance.  The period
# follows the speed (dln T / dln v = -0.63 here, so 4 % -> 2.5 %) plus the
# flat-time asymmetry of the tilt (~0.5 %): within 3 % of ideal_oscillation(v).
SPEED_TOL = 0.04
PERIOD_TOL = 0.03


def test_demo_reaches_steady_oscillation_within_6_s(demo):
    m = demo.metrics()
    assert demo.event is None and not m.left_surface
    assert m.time_to_steady_s is not None and m.time_to_steady_s < 6.0
    assert m.y_rms_m < 0.002
    # The limit cycle the physics predicts: a controller pushing harder (F_m + 40 %
    # gives 0.20 m/s) or acting on the delayed, unpredicted camera (no estimator:
    # its push region lags by v x 1.5 frames, +9 % speed) misses it.
    v, period = limit_cycle(builtin_scenario("natural_oscillation"))
    assert m.flat_speed_m_s == pytest.approx(v, rel=SPEED_TOL)
    assert m.period_s == pytest.approx(period, rel=PERIOD_TOL)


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
