"""Estimators (Sec 5.4) and the camera model (Sec 4.4)."""

import numpy as np
import pytest

from magman.camera import CameraModel, ModelSensor
from magman.estimation import (
    DelayCompensatingPredictor,
    EstimatorModel,
    LinearObserver,
    ResetEstimator,
    observer_eigenvalues,
    observer_gain,
)
from magman.measurement import Measurement
from magman.params import CameraParams, ParameterError

DT = 1 / 270
PITCH = 0.025
INERT = 1.4 * 0.110


def test_pole_placement_gives_thesis_eigenvalues():
    L = observer_gain((0.9 + 0.05j, 0.9 - 0.05j), DT, PITCH)
    ev = observer_eigenvalues(L, DT, PITCH)
    np.testing.assert_allclose(ev, [0.9 - 0.05j, 0.9 + 0.05j], atol=1e-12)
    # l1 = 0.2 d_c follows from the trace alone and matches Eq. 5.7 exactly.
    assert abs(L[0] - 0.005) < 1e-15
    # l2 = 0.0125 d_c / T: 0.0844 at 270 Hz.  The thesis prints 0.07, which is what the
    # same placement gives at T = 1/225 s; at 270 Hz its L has eigenvalues 0.9 +- 0.019i.
    assert abs(L[1] - 0.0125 * PITCH * 270) < 1e-12
    L225 = observer_gain((0.9 + 0.05j, 0.9 - 0.05j), 1 / 225, PITCH)
    assert abs(L225[1] - 0.07) < 0.001
    ev_thesis = observer_eigenvalues(np.array([0.005, 0.07]), DT, PITCH)
    assert abs(abs(ev_thesis[0].imag) - 0.0192) < 1e-3 and abs(ev_thesis[0].real - 0.9) < 1e-12


def test_bad_poles_rejected():
    with pytest.raises(ParameterError, match="unit circle"):
        observer_gain((1.2, 0.5), DT, PITCH)


def test_camera_zero_order_hold_delay_and_units():
    cam = CameraModel(CameraParams(delay_samples=1), ModelSensor(0.0, None))
    pending, got = [], {}
    for k in range(30):
        t = k * DT
        pos = np.array([[0.001 * k, -0.002 * k, 0.0]])
        if cam.frame_due(t):
            pending.append(cam.capture(t, pos, np.zeros((1, 3)), None))
        while pending and pending[0].delivery_s <= t + 1e-12:
            got[k] = pending.pop(0)
    assert sorted(got) == [6, 12, 18, 24]  # one camera period (6 ticks) late
    for k, m in got.items():
        assert m.capture_s == (k - 6) * DT and m.frame_id == (k - 6) // 6
        assert abs(m.age_s(k * DT) - 1 / 45) < 1e-12
        np.testing.assert_allclose(m.positions_m, [[0.001 * (k - 6), -0.002 * (k - 6)]])


def _meas(capture_tick, deliver_tick, positions_m):
    return Measurement(capture_tick * DT, deliver_tick * DT, np.asarray(positions_m, float))


def _double_integrator_run(est, force_fn, n=540, noise=0.0, seed=0, delay=6):
    """Exact plant x'' = F/I sampled by a 45 Hz camera with a one-frame delay."""
    rng = np.random.default_rng(seed)
    pos = np.array([[0.01, -0.02]])
    vel = np.array([[0.1, 0.05]])
    pending, out, applied = [], [], np.zeros((1, 2))
    est.reset(np.array([[0.0, 0.0]]))
    for k in range(n):
        if k % 6 == 0:
            pending.append(_meas(k, k + delay, pos + rng.normal(0, noise, pos.shape)))
        meas = []
        while pending and pending[0].delivery_s <= k * DT + 1e-12:
            meas = [pending.pop(0)]
        xh = est.update(k * DT, meas, applied)
        out.append((xh.copy(), np.hstack([pos, vel])))
        f = force_fn(k)
        applied = f
        pos = pos + DT * vel + 0.5 * DT**2 * f / INERT
        vel = vel + DT * f / INERT
    return out


def test_predictor_compensates_the_delay_exactly_without_noise():
    model = EstimatorModel(DT, PITCH, INERT)
    est = DelayCompensatingPredictor(model, measurement_std_m=1e-4, force_std_n=1e-3)
    out = _double_integrator_run(est, lambda k: np.array([[0.02 * np.sin(k / 40), -0.01]]))
    err = np.array([np.abs(a[0, :] - b[0, :]) for a, b in out[-60:]])
    # The model is exact and noise-free: after convergence the estimate of the *current*
    # state is exact up to the Kalman transient, which decays geometrically.
    assert err[:, :2].max() < 1e-6 and err[:, 2:].max() < 1e-5


def test_thesis_observer_lags_but_converges():
    model = EstimatorModel(DT, PITCH, INERT)
    obs = LinearObserver(model)
    out = _double_integrator_run(obs, lambda k: np.zeros((1, 2)), n=1620)
    # Constant velocity: the observer tracks the delayed, held measurement, so its
    # position error settles near v * delay (~ 0.1 m/s * 22 ms) -- the lag the thesis kept.
    err = out[-1][0][0, 0] - out[-1][1][0, 0]
    assert -0.1 * 6 * 2 * DT < err < 0  # behind, by less than two delays


def test_reset_estimator_resets_to_measurement_on_frames():
    model = EstimatorModel(DT, PITCH, INERT)
    est = ResetEstimator(model)
    est.reset(np.zeros((1, 2)))
    m = _meas(0, 6, [[0.4 * PITCH, -0.8 * PITCH]])
    for k in range(6):
        est.update(k * DT, [], np.zeros((1, 2)))
    xh = est.update(6 * DT, [m], np.zeros((1, 2)))
    np.testing.assert_allclose(xh[0, :2], [0.4 * PITCH, -0.8 * PITCH])


def test_not_found_measurement_does_not_corrupt_estimate():
    model = EstimatorModel(DT, PITCH, INERT)
    for est in (LinearObserver(model), ResetEstimator(model),
                DelayCompensatingPredictor(model)):
        est.reset(np.array([[0.01, 0.0]]))
        for k in range(20):
            m = [_meas(k - 6, k, [[np.nan, np.nan]])] if k % 6 == 0 else []
            xh = est.update(k * DT, m, np.zeros((1, 2)))
        assert np.all(np.isfinite(xh)), est.name


def test_predictor_compensates_each_frames_measured_age():
    """Frames arrive 4..10 ticks after capture (not one frame): the estimate stays exact."""
    model = EstimatorModel(DT, PITCH, INERT)
    rng = np.random.default_rng(3)
    est = DelayCompensatingPredictor(model, measurement_std_m=1e-4, force_std_n=1e-3)
    est.reset(np.zeros((1, 2)))
    pos, vel = np.array([[0.01, -0.02]]), np.array([[0.1, 0.05]])
    pending, applied, errs = [], np.zeros((1, 2)), []
    for k in range(540):
        if k % 6 == 0:
            pending.append(_meas(k, k + int(rng.integers(4, 11)), pos))
        due = [m for m in pending if m.delivery_s <= k * DT + 1e-12]
        pending = [m for m in pending if m not in due]
        xh = est.update(k * DT, sorted(due, key=lambda m: m.capture_s), applied)
        errs.append(np.abs(xh[0] - np.hstack([pos, vel])[0]))
        f = np.array([[0.02 * np.sin(k / 40), -0.01]])
        applied = f
        pos = pos + DT * vel + 0.5 * DT**2 * f / INERT
        vel = vel + DT * f / INERT
    err = np.array(errs[-60:])
    # Exact model, no noise: whatever each frame's age, predicting over it is exact
    # once the Kalman transient has decayed (same bound as the fixed-delay test).
    assert err[:, :2].max() < 1e-6 and err[:, 2:].max() < 1e-5


def test_predictor_steps_fractional_intervals():
    """A tick of 1.5 control periods (a late runtime tick) is one exact held-force step."""
    model = EstimatorModel(DT, PITCH, INERT)
    p, v = model.step(np.array([[0.0, 0.0]]), np.array([[0.1, 0.0]]), np.array([[0.01, 0.0]]),
                      1.5 * DT)
    tau = 1.5 * DT
    assert abs(p[0, 0] - (0.1 * tau + 0.5 * 0.01 / INERT * tau**2)) < 1e-15
    assert abs(v[0, 0] - (0.1 + 0.01 / INERT * tau)) < 1e-15
