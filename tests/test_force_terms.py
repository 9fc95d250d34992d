"""The plants' force terms called directly, against the laws they implement.

:func:`magman.dynamics.forces.applied_force` is the coil force (checked against
:func:`magman.coilfield.force`) plus gravity m g, viscous friction -b v and the
other balls' forces; :func:`magman.dynamics.forces.rolling_resistance` is
Coulomb-like rolling resistance mu_r N against the motion, N from Newton's law
along the normal, and the static contact of a ball at rest.  The expectations
are written from those laws, not from the kernels.
"""

import math

import numpy as np
import pytest

from magman.coilfield import field_model, force
from magman.dynamics.forces import applied_force, rolling_resistance
from magman.params import BallParams

BALL = BallParams()
M = BALL.mass_kg
FIELD = field_model()


def test_applied_force_is_coils_plus_weight_minus_viscous_plus_extra():
    w = np.zeros(16)
    w[[2, 5, 11]] = [1.0, 0.3, 0.6]
    x, y, h = 0.013, -0.021, 0.002
    v = np.array([0.3, -0.2, 0.05])
    g = np.array([0.4, -0.7, -9.78])
    b = 0.1
    extra = np.array([1e-3, -2e-3, 3e-3])
    fc = force(FIELD, np.array([[x, y, h]]), w)[0]
    got = applied_force((x, y, h), _t(v), w, FIELD.coil_xy, FIELD.strength, FIELD.depth_m, M,
                        _t(g), b, extra)
    expected = fc + M * g - b * v + extra
    # the same sum of a few terms of size ~1 N: round-off ~1e-15 N
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-13)


FLAT_N = (0.0, 0.0, 1.0)
ZERO = (0.0, 0.0, 0.0)


def _t(a) -> tuple[float, float, float]:
    # the kernels take 3-vectors as tuples of floats
    return tuple(float(c) for c in a)


def test_rolling_ball_is_braked_by_mu_times_weight_against_its_velocity():
    # On a horizontal plane (c_n = 0) N = m g; the resistance is mu N against v.
    mu, g = 0.01, 9.81
    v = np.array([0.3, -0.4, 0.0])
    f = (0.05, 0.02, -M * g)
    r = rolling_resistance(_t(f), _t(v), FLAT_N, 0.0, M, mu)
    np.testing.assert_allclose(r[:3], -mu * M * g * v / 0.5, rtol=1e-14, atol=1e-18)
    assert r[3] is False


def test_normal_reaction_includes_the_centripetal_term_and_a_pull_upwards():
    # N = m c_n - F.n: a ball on a concave surface moving fast is pressed harder;
    # one pulled away from the surface (F.n > m c_n) is not pressed: no resistance.
    mu, g = 0.02, 9.81
    v = np.array([0.5, 0.0, 0.0])
    c_n = 2.0  # m/s^2
    f = (0.0, 0.0, -M * g)
    r = rolling_resistance(_t(f), _t(v), FLAT_N, c_n, M, mu)
    np.testing.assert_allclose(r[0], -mu * M * (g + c_n), rtol=1e-14)
    lifted = rolling_resistance((0.0, 0.0, M * g), _t(v), FLAT_N, 0.0, M, mu)
    assert lifted == (0.0, 0.0, 0.0, False)
    assert rolling_resistance(_t(f), _t(v), FLAT_N, 0.0, M, 0.0) == (0.0, 0.0, 0.0, False)


def test_tilted_normal_uses_the_component_of_the_force_along_it():
    # Normal tilted by 30 deg in the xz-plane, weight straight down: N = m g cos 30.
    mu, g = 0.05, 9.81
    a = math.radians(30.0)
    n = (-math.sin(a), 0.0, math.cos(a))
    t = np.array([math.cos(a), 0.0, math.sin(a)])  # tangent, uphill
    v = 0.2 * t
    r = rolling_resistance((0.0, 0.0, -M * g), _t(v), _t(n), 0.0, M, mu)
    np.testing.assert_allclose(r[:3], -mu * M * g * math.cos(a) * t, rtol=1e-13, atol=1e-18)


@pytest.mark.parametrize("pull", [0.004, 0.006])
def test_ball_at_rest_is_held_exactly_while_the_pull_is_below_mu_n(pull):
    # mu N = 0.5 * 0.01 * ... : with N = m g and mu chosen so that mu N = 0.005 N,
    # a tangential pull of 4 mN is held (reaction = -pull), 6 mN rolls it with
    # the kinetic value mu N against the pull.
    g = 9.81
    mu = 0.005 / (M * g)
    f = (pull * 0.6, pull * 0.8, -M * g)
    rx, ry, rz, held = rolling_resistance(_t(f), ZERO, FLAT_N, 0.0, M, mu)
    if pull < 0.005:
        assert held is True
        np.testing.assert_allclose([rx, ry, rz], [-f[0], -f[1], 0.0], rtol=1e-14, atol=1e-18)
    else:
        assert held is False
        np.testing.assert_allclose([rx, ry, rz], [-0.005 * 0.6, -0.005 * 0.8, 0.0],
                                   rtol=1e-12, atol=1e-18)


def test_ball_at_rest_on_a_slope_is_held_by_the_reaction_opposite_the_downhill_pull():
    # On a 3 deg slope the weight's tangential part m g sin(a) (along the slope, with
    # a z component) is held while mu_r m g cos(a) exceeds it: the reaction is exactly
    # minus that tangential part, so the centre's net tangential force is zero.
    g = 9.81
    a = math.radians(3.0)
    n = (-math.sin(a), 0.0, math.cos(a))
    f = np.array([0.0, 0.0, -M * g])
    ft = f - (f @ n) * np.array(n)
    mu = 1.5 * math.tan(a)
    rx, ry, rz, held = rolling_resistance(_t(f), ZERO, _t(n), 0.0, M, mu)
    assert held is True
    assert abs(ft[2]) > 1e-3  # the tangential pull has a vertical part
    np.testing.assert_allclose([rx, ry, rz], -ft, rtol=1e-14, atol=1e-18)


def test_normal_reaction_on_a_general_slope_from_the_force_along_the_normal():
    # A normal tilted 20 deg towards azimuth 30 deg, an applied force with every
    # component: N = -F.n (c_n = 0), resistance mu N against v (v tangent).
    mu = 0.03
    a, b = math.radians(20.0), math.radians(30.0)
    n = np.array([-math.sin(a) * math.cos(b), -math.sin(a) * math.sin(b), math.cos(a)])
    f = np.array([0.2, -0.35, -M * 9.81])
    v = np.cross(n, [0.3, 0.7, 0.1])  # tangent to the surface
    r = rolling_resistance(_t(f), _t(v), _t(n), 0.0, M, mu)
    normal = -float(f @ n)
    np.testing.assert_allclose(r[:3], -mu * normal * v / np.linalg.norm(v), rtol=1e-13,
                               atol=1e-18)


@pytest.mark.parametrize("ratio", [0.98, 1.02])
def test_ball_at_rest_on_a_general_slope_rolls_off_or_is_held_by_mu_n(ratio):
    # Normal tilted 20 deg towards azimuth 30 deg, weight plus a sideways pull: the
    # tangential part F_t (all three components non-zero) against mu_r N with
    # mu_r N = ratio |F_t|.  Below (ratio < 1) the ball starts to roll with the
    # kinetic reaction -mu_r N F_t/|F_t|; above it is held by -F_t.
    a, b = math.radians(20.0), math.radians(30.0)
    n = np.array([-math.sin(a) * math.cos(b), -math.sin(a) * math.sin(b), math.cos(a)])
    f = np.array([0.05, -0.08, -M * 9.81])
    ft = f - (f @ n) * n
    normal = -float(f @ n)
    assert np.all(np.abs(ft) > 1e-3)
    mu = ratio * np.linalg.norm(ft) / normal
    rx, ry, rz, held = rolling_resistance(_t(f), ZERO, _t(n), 0.0, M, mu)
    if ratio < 1.0:
        assert held is False
        np.testing.assert_allclose([rx, ry, rz], -ratio * ft, rtol=1e-12, atol=1e-18)
    else:
        assert held is True
        np.testing.assert_allclose([rx, ry, rz], -ft, rtol=1e-12, atol=1e-18)
