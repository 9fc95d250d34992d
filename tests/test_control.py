"""Controllers (Sec 5.5) and the units at their boundary."""

import math

import numpy as np

from magman.control import (
    PID,
    ControlContext,
    NaturalOscillation,
    OscillationReference,
    ideal_oscillation,
)
from magman.params import BallParams, PIDGains, SurfaceParams
from magman.surface import Bowl, plane

DT = 1 / 270
PITCH = 0.025


def test_pid_proportional_acts_on_coil_diameters():
    pid = PID(PIDGains(kp=0.065, ki=0.0, kd=0.0), DT, PITCH)
    # 1 coil diameter of error -> K_P newtons (Table 5.1 units).
    assert math.isclose(pid.update(np.array([PITCH]))[0], 0.065, rel_tol=1e-12)


def test_pid_derivative_filter_step_response():
    # D(s) = K_D N s/(s+N): backward Euler gives d_k = (1/(1+N dt))^k * K_D N e0/(1+N dt)
    g = PIDGains(kp=0.0, ki=0.0, kd=0.015, n=30.0, force_limit_n=100.0)
    pid = PID(g, DT, PITCH)
    pid.update(np.array([0.0]))
    outs = [pid.update(np.array([PITCH]))[0] for _ in range(5)]
    a = 1 / (1 + g.n * DT)
    expected = [g.kd * g.n * a * a**k for k in range(5)]
    np.testing.assert_allclose(outs, expected, rtol=1e-12)


def test_pid_clamping_stops_integration_in_saturation():
    g = PIDGains(kp=1.0, ki=1.0, kd=0.0, force_limit_n=0.2)
    pid = PID(g, DT, PITCH)
    for _ in range(1000):
        out = pid.update(np.array([10 * PITCH]))  # 10 d_c -> 10 N requested
    assert out[0] == 0.2 and pid.integral[0] == 0.0
    # back inside the band the integral may grow again
    pid.update(np.array([0.01 * PITCH]))
    assert pid.integral[0] > 0


def test_natural_oscillation_speed_is_force_over_friction():
    """On a plane with ideal actuation the limit speed is F_m / b (Sec 5.5.3).

    (7/5) m v' = F_m sign(v) - b v, integrated exactly over each control tick.
    """
    ball = BallParams()
    b = 0.1
    ctx = ControlContext(DT, PITCH, ball, plane(), flat_radius_m=math.inf)
    ctrl = NaturalOscillation(NaturalOscillation.Config(force_n=0.025, v_max_m_s=1.0), ctx)
    x, v = 0.0, 0.0
    inert = ball.inertance_kg
    for k in range(270 * 15):
        f = ctrl.compute(k * DT, np.array([[x, 0.0, v, 0.0]]))[0, 0]
        v_inf = f / b
        v = v_inf + (v - v_inf) * math.exp(-b * DT / inert)
        x += v * DT
    assert abs(v - 0.025 / b) < 1e-4  # exp(-15 b/I) ~ 6e-5 of the final speed


def test_ideal_oscillation_turning_point_is_energy_height():
    ball = BallParams()
    s = Bowl(SurfaceParams()).centre(ball.radius_m)
    rho_t, period = ideal_oscillation(0.24, s, ball.mass_kg, ball.inertance_kg)
    assert math.isclose(float(s.height_rho(rho_t)), 0.7 * 0.24**2 / 9.81, rel_tol=1e-9)
    assert period > 4 * 0.053 / 0.24  # slower than crossing the flat part twice


def test_reference_has_speed_slope_and_period():
    ref = OscillationReference(0.24, 0.08, 1.6)
    t = np.linspace(0, 3.2, 20001)
    x = np.array([ref(ti)[0] for ti in t])
    assert abs(ref(0.0)[0]) < 1e-15 and ref(0.0)[1] == 0.24
    assert abs(x.max() - 0.08) < 1e-12 and abs(x.min() + 0.08) < 1e-12
    np.testing.assert_allclose([ref(ti)[0] for ti in (0.1, 0.7, 1.3)],
                               [ref(ti + 1.6)[0] for ti in (0.1, 0.7, 1.3)], atol=1e-12)
    slopes = np.abs(np.diff(x) / np.diff(t))
    assert slopes.max() < 0.24 + 1e-9


def test_pid_never_latches_a_nan():
    """Issue 9: one NaN error once made every PID output NaN forever."""
    a = PID(PIDGains(), 1 / 270, PITCH)
    b = PID(PIDGains(), 1 / 270, PITCH)
    errs = [0.001, 0.002, np.nan, np.inf, 0.003, 0.001]
    out_a = [a.update(np.array([e]))[0] for e in errs]
    out_b = [b.update(np.array([e]))[0] for e in errs if np.isfinite(e)]
    assert out_a[2] == 0.0 and out_a[3] == 0.0
    # the bad samples are skipped: the PID continues as if they had not come
    np.testing.assert_array_equal([out_a[i] for i in (0, 1, 4, 5)], out_b)


def test_pid_non_finite_channel_is_skipped_and_the_others_run_as_alone():
    """A NaN error gives 0 N on its channel and leaves its state; the others are unaffected.

    Spec (PID.update): the other channel equals a one-channel PID fed only its
    own errors, bit for bit; the skipped channel, when finite again, continues
    as a PID that never saw the NaN ticks (a channel never started takes 0 as
    its previous error, as a one-channel PID whose first error was 0).
    """
    g = PIDGains(kp=0.3, ki=0.5, kd=0.02, n=30.0, force_limit_n=0.05)
    rng = np.random.default_rng(3)
    e = rng.normal(0.0, 0.5 * PITCH, size=(60, 2))
    nan_ticks = {0, 7, 8, 30}
    both = PID(g, DT, PITCH, 2, output_scale=0.8)
    first = PID(g, DT, PITCH, 1, output_scale=0.8)
    second = PID(g, DT, PITCH, 1, output_scale=0.8)
    second.update(np.array([0.0]))  # channel 1 starts with a NaN: previous error 0
    for k in range(e.shape[0]):
        err = e[k].copy()
        if k in nan_ticks:
            err[1] = np.nan
        out = both.update(err)
        assert out[0] == first.update(e[k, :1])[0]
        if k in nan_ticks:
            assert out[1] == 0.0
        else:
            assert out[1] == second.update(e[k, 1:])[0]
    assert np.isfinite(both.state).all()
