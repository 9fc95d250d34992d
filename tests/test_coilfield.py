"""Coil force model (Sec 1.4, Eq. 1.3-1.5)."""

import math

import numpy as np
import pytest

from magman.coilfield import (
    activation_to_weight,
    coil_positions,
    f_squared,
    field_model,
    force,
    gain_matrix,
    potential,
    weight_to_activation,
)
from magman.params import BallParams, CoilArrayParams, ParameterError

COILS = CoilArrayParams()


def test_f_squared_monotone_and_values():
    i = np.linspace(0, COILS.i_max_a, 1001)
    f2 = f_squared(i, COILS)
    assert np.all(np.diff(f2) > 0)
    assert abs(f_squared(0.42, COILS) - 0.950) < 1e-3  # reference facts


def test_coil_k_sits_at_row_k_div_cols_and_column_k_mod_cols():
    """Row-major and centred (coil_positions' docstring), on a non-square array."""
    coils = CoilArrayParams(rows=2, cols=6)
    xy = coil_positions(coils)
    assert xy.shape == (12, 2) and xy.flags.c_contiguous
    for k in range(12):
        r, c = divmod(k, 6)
        assert xy[k, 0] == (c - 2.5) * coils.pitch_m and xy[k, 1] == (r - 0.5) * coils.pitch_m


def test_peak_single_coil_force():
    m = field_model(COILS, BallParams())
    d = 0.0145
    rho = np.linspace(0.0, 0.05, 200001)
    w = np.zeros(16)
    k = 5
    w[k] = 1.0
    cx, cy = coil_positions(COILS)[k]
    pts = np.column_stack([cx + rho, np.full_like(rho, cy)])
    fx = -force(m, pts, w)[:, 0]
    i = np.argmax(fx)
    # Analytic maximum of rho/(rho^2+d^2)^3 is at rho = d/sqrt(5); grid spacing 2.5e-7 m.
    assert abs(rho[i] - d / math.sqrt(5)) < 5e-7
    assert abs(fx[i] - 0.71) < 0.005 and math.isclose(fx[i], m.peak_force_n(), rel_tol=1e-9)
    f25 = -force(m, [[cx + 0.025, cy]], w)[0, 0]
    assert abs(f25 - 0.075) < 0.001


def test_force_is_minus_gradient_of_potential():
    m = field_model()
    rng = np.random.default_rng(0)
    w = rng.uniform(0, 1, 16)
    h = 1e-7  # central difference error ~ h^2 * |U'''| / 6; U''' ~ F / d^2 ~ 1e4 N/m^2
    for _ in range(10):
        p = np.array([*rng.uniform(-0.05, 0.05, 2), rng.uniform(0, 0.01)])
        f = force(m, p[None], w)[0]
        grad = np.array([(potential(m, (p + h * e)[None], w)[0]
                          - potential(m, (p - h * e)[None], w)[0]) / (2 * h)
                         for e in np.eye(3)])
        np.testing.assert_allclose(f, -grad, atol=1e-6)


def test_gain_matrix_is_linear_map_of_weights():
    m = field_model()
    rng = np.random.default_rng(1)
    pos = rng.uniform(-0.05, 0.05, (3, 2))
    w = rng.uniform(0, 1, 16)
    G = gain_matrix(m, pos)
    np.testing.assert_allclose((G @ w).reshape(3, 2), force(m, pos, w)[:, :2], rtol=1e-12,
                               atol=1e-15)


def test_planar_force_matches_eq_1_5_in_metres():
    # Eq. 1.5 literally, with lengths in metres and d = 14.5 mm.
    m = field_model()
    x, y = 0.011, -0.023
    i = np.full(16, 0.3)
    u = i / COILS.i_max_a
    fx = fy = 0.0
    for cx, cy in coil_positions(COILS):
        r2 = (x - cx) ** 2 + (y - cy) ** 2 + 0.0145**2
        f2 = 11.1 * 0.3**2 - 13.6 * 0.3**3
        fx += f2 * -1.85e-9 * (x - cx) / r2**3
        fy += f2 * -1.85e-9 * (y - cy) / r2**3
    got = force(m, [[x, y]], activation_to_weight(u, COILS))[0]
    np.testing.assert_allclose(got[:2], [fx, fy], rtol=1e-12)


def test_small_ball_force_scale():
    big = field_model(COILS, BallParams.large())
    small = field_model(COILS, BallParams.small())
    assert math.isclose(small.peak_force_n(), 0.75 * big.peak_force_n(), rel_tol=1e-12)


def test_activation_weight_inverse_and_safe():
    u = np.linspace(0, 1, 1001)
    np.testing.assert_allclose(weight_to_activation(activation_to_weight(u, COILS), COILS), u,
                               atol=1e-12)
    bad = weight_to_activation(np.array([np.nan, -5, 5, np.inf, -np.inf]), COILS)
    assert np.all((bad >= 0) & (bad <= 1)) and not np.any(np.isnan(bad))


def test_bad_positions_rejected():
    with pytest.raises(ParameterError, match="NaN"):
        force(field_model(), [[np.nan, 0.0]], np.zeros(16))


def test_activation_of_no_weight_is_zero_and_of_full_weight_is_one_exactly():
    # The ends of the map are exact: w = 0 is a coil off (activation 0, not a Newton
    # residue that would still drive a small current), w = 1 is i_max (activation 1).
    u = weight_to_activation(np.array([0.0, -0.0, 1.0]), COILS)
    assert u.tolist() == [0.0, 0.0, 1.0]


def test_the_force_over_the_coils_on_is_the_force_over_all_bit_for_bit() -> None:
    # The compiled plant sums over active_coils' list; it must add the terms that
    # force_kernel adds over every coil (a zero weight, +0.0 or -0.0, skipped; a NaN
    # weight kept), in the same order.
    from magman.coilfield import active_coils, force_kernel

    rng = np.random.default_rng(3)
    xy = coil_positions(CoilArrayParams(rows=8, cols=8))
    K = xy.shape[0]
    w_on, xy_on = np.empty(K), np.empty((K, 2))
    for trial in range(200):
        w = np.where(rng.random(K) < 0.7, 0.0, rng.random(K))
        w[rng.integers(K)] = -0.0
        if trial % 10 == 0:
            w[rng.integers(K)] = np.nan
        n = active_coils(w, xy, w_on, xy_on)
        assert n == np.count_nonzero(w != 0.0)
        x, y, h = rng.uniform(-0.05, 0.05, 3)
        whole = force_kernel(x, y, h, w, xy, 2e-9, 0.02)
        on = force_kernel(x, y, h, w_on[:n], np.ascontiguousarray(xy_on[:n]), 2e-9, 0.02)
        assert np.array_equal(np.array(whole), np.array(on), equal_nan=True), trial
