"""Geometry of the bowl and its ball-centre surfaces (Ch. 2, Sec 3.2)."""

import math

import numpy as np
import pytest

from magman.params import ParameterError, SurfaceParams
from magman.surface import (
    Bowl,
    design_surface,
    h_max_from_v,
    side_radius_from_alpha,
    side_radius_from_vmax,
    spherical_bowl,
    vmax_from_side_radius,
)

RB = 0.015


def _distance_to_profile(surf, rho_c, z_c, rho_grid):
    """Smallest distance from (rho_c, z_c) to the physical profile, sampled densely."""
    z = surf.height_rho(rho_grid)
    return np.min(np.hypot(rho_grid - rho_c, z - z_c))


@pytest.mark.parametrize("params", [SurfaceParams(), SurfaceParams(profile="parabola",
                                                                   parabola_a=8.0)])
def test_centre_surface_is_offset_by_ball_radius(params):
    # The centre surface is the offset of the top face by r_b along its normal: every
    # centre point is exactly r_b from the top face.  Dense sampling of the profile at
    # spacing s bounds the distance error by s^2 / (8 * radius of curvature) + float
    # error; with s = 2e-6 m and radius >= 0.0625 m that is < 1e-11 m, so 1e-9 m is safe.
    bowl = Bowl(params)
    phys, centre = bowl.physical, bowl.centre(RB)
    grid = np.linspace(0.0, params.build_radius_m + 0.02, 70001)
    for rho in np.linspace(0.0, centre.rho_max, 25):
        zc = float(centre.height_rho(rho)) + RB  # centre heights are measured from r_b
        # restrict to the neighbourhood of the foot point for resolution
        local = grid[(grid > rho - 0.02) & (grid < rho + 0.02)]
        local = np.linspace(local[0], local[-1], 40001)
        assert abs(_distance_to_profile(phys, rho, zc, local) - RB) < 1e-9


def test_arc_centre_surface_is_analytic_arc():
    p = SurfaceParams()
    c = Bowl(p).centre(RB)
    re = p.side_radius_m - RB
    rho = np.linspace(p.flat_radius_m, c.rho_max, 50)
    expected = re - np.sqrt(re**2 - (rho - p.flat_radius_m) ** 2)  # Eq. 3.8
    np.testing.assert_allclose(c.height_rho(rho), expected, atol=1e-15)


def test_parabola_offset_derivatives_match_finite_differences():
    c = Bowl(SurfaceParams(profile="parabola", parabola_a=8.0)).centre(RB)
    rho = np.linspace(0.06, c.rho_max - 1e-3, 20)
    h = 1e-6  # central differences: error h^2 |h'''| / 6 ~ 1e-12 * O(1e3) -> 1e-9
    pr = c.profile(rho)
    d1 = (c.height_rho(rho + h) - c.height_rho(rho - h)) / (2 * h)
    d2 = (c.profile(rho + h)[:, 1] - c.profile(rho - h)[:, 1]) / (2 * h)
    np.testing.assert_allclose(pr[:, 1], d1, atol=1e-8)
    np.testing.assert_allclose(pr[:, 2], d2, rtol=1e-6)


def test_parabola_cusp_is_detected():
    # Smallest radius of curvature of a (rho-R)^2 is 1/(2a) at rho = R.
    with pytest.raises(ParameterError, match="cusp"):
        Bowl(SurfaceParams(profile="parabola", parabola_a=40.0)).centre(RB)  # 1/(2a)=12.5 mm


def test_surface_is_c1_at_flat_edge():
    for params in (SurfaceParams(), SurfaceParams(profile="parabola")):
        s = Bowl(params).physical
        R = params.flat_radius_m
        pr = s.profile(np.array([R - 1e-9, R + 1e-9]))
        assert abs(pr[0, 0] - pr[1, 0]) < 1e-12 and abs(pr[0, 1] - pr[1, 1]) < 1e-7


def test_gradient_hessian_normal_consistent():
    s = Bowl(SurfaceParams()).centre(RB)
    x, y = 0.05, 0.04  # on the slope (rho = 64 mm)
    e = 1e-6
    g = s.gradient(x, y)
    gx = (s.height(x + e, y) - s.height(x - e, y)) / (2 * e)
    gy = (s.height(x, y + e) - s.height(x, y - e)) / (2 * e)
    np.testing.assert_allclose(g, [gx, gy], atol=1e-9)
    hxx = (s.gradient(x + e, y)[0] - s.gradient(x - e, y)[0]) / (2 * e)
    hxy = (s.gradient(x, y + e)[0] - s.gradient(x, y - e)[0]) / (2 * e)
    H = s.hessian(x, y)
    np.testing.assert_allclose([H[0, 0], H[0, 1]], [hxx, hxy], rtol=1e-5)
    n = s.normal(x, y)
    assert abs(np.linalg.norm(n) - 1) < 1e-15 and abs(n[:2] @ [1, 1] + g @ [1, 1] * n[2]) < 1e-12


def test_sphere_curvatures():
    s = spherical_bowl(0.2)
    k1, k2 = s.curvatures(np.array([0.01, 0.1]))
    np.testing.assert_allclose(k1, 1 / 0.2, rtol=1e-12)
    np.testing.assert_allclose(k2, 1 / 0.2, rtol=1e-12)


def test_table_2_1():
    d = design_surface(28.5, 0.053, 0.103)
    assert abs(d.params.side_radius_m - 0.1045) < 0.0005
    assert abs(d.v_max_m_s - 0.422) < 0.005
    # Eq. 2.10 with the thesis's rounded r_s = 104.5 mm: 42.25 cm/s, printed as 42.2.
    assert abs(vmax_from_side_radius(0.1045, 0.053, 0.103) - 0.422) < 0.001


def test_eq_2_5_height_from_speed():
    assert round(h_max_from_v(0.75) * 1e3, 1) == 40.1  # thesis: 40.0 mm (g rounding)


def test_design_equations_are_mutually_inverse():
    for rs in (0.06, 0.1045, 0.3):
        v = vmax_from_side_radius(rs, 0.053, 0.103)
        assert math.isclose(side_radius_from_vmax(v, 0.053, 0.103), rs, rel_tol=1e-12)
    rs = side_radius_from_alpha(28.5, 0.053, 0.103)
    s = Bowl(SurfaceParams(side_radius_m=rs)).physical
    assert math.isclose(float(s.slope_deg(0.103)), 28.5, rel_tol=1e-12)


@pytest.mark.parametrize("kwargs, match", [
    (dict(alpha_max_deg=90.0), "alpha_max_deg"),
    (dict(alpha_max_deg=float("nan")), "alpha_max_deg"),
    (dict(flat_radius=0.103), "flat_radius"),
])
def test_bad_design_input_named(kwargs, match):
    with pytest.raises(ParameterError, match=match):
        design_surface(**kwargs)


def test_side_radius_too_small_for_span():
    with pytest.raises(ParameterError, match="side_radius_m"):
        SurfaceParams(side_radius_m=0.04)
