"""The supervisor driven directly (no control step): timers and the physical gate.

Each expectation comes from the behaviour the safety layer promises (module
docstring of :mod:`magman.supervisor`) or from the physics of a ball rolling
without slip, never from the supervisor's own constants.
"""

import math

import numpy as np

from magman.measurement import Measurement
from magman.scenario import builtin_scenario
from magman.supervisor import MotionLimits, Supervisor, SupervisorConfig

SC = builtin_scenario("natural_oscillation")
CFG = SupervisorConfig()  # lost_timeout_s = 0.2 s
# A wide, slow gate so that only the timers decide (balls at rest here).
LIMITS = MotionLimits(speed_max_m_s=1.0, accel_max_m_s2=10.0, noise_std_m=1e-4,
                      bowl_radius_m=0.1)
FRAME = 1 / 45  # camera period [s]
TICK = 1 / 270  # control period [s]


def _run(sup, seen, t_end, p=((0.02, 0.01), (-0.03, 0.0))):
    """Tick at 270 Hz with a frame every 6 ticks; ``seen(t, b)`` hides ball b at t.

    Returns the tick times and the all-off verdicts.
    """
    p = np.asarray(p, dtype=float)
    ts, off = [], []
    n = int(round(t_end / TICK))
    for k in range(n + 1):
        t = k * TICK
        ms = []
        if k % 6 == 0:
            y = p.copy()
            for b in range(len(p)):
                if not seen(t, b):
                    y[b] = np.nan
            ms.append(Measurement(t, t, y, frame_id=k // 6))
        sup.gate(t, ms)
        ts.append(t)
        off.append(sup.verdict()[0])
    return np.array(ts), np.array(off)


def test_two_balls_one_hidden_switches_all_coils_off_after_the_timeout():
    # Ball 1 is last seen at t_hide - FRAME; ball 0 stays in view all along.  The
    # coils must go off once lost_timeout_s has passed since ball 1's last frame,
    # within one tick, and stay off while ball 1 is hidden (the still-visible
    # ball must not reset ball 1's timer).
    t_hide = 0.5
    sup = Supervisor(CFG, LIMITS, 2)
    sup.reset(0.0, np.array([[0.02, 0.01], [-0.03, 0.0]]))
    ts, off = _run(sup, lambda t, b: not (b == 1 and t >= t_hide - 1e-12), 1.5)
    last_seen = max(t for t in ts[::6] if t < t_hide - 1e-12)
    assert not off[ts <= last_seen + CFG.lost_timeout_s - 1e-12].any()
    assert off[ts > last_seen + CFG.lost_timeout_s + TICK].all()
    assert "ball_lost" in sup.verdict()[1]


def test_oldest_ball_decides_whichever_ball_is_hidden():
    # The same with the other ball hidden, and with both hidden at different
    # times: the first to be lost switches the coils off.
    for hidden in (0, 1):
        sup = Supervisor(CFG, LIMITS, 2)
        sup.reset(0.0, np.array([[0.02, 0.01], [-0.03, 0.0]]))
        ts, off = _run(sup, lambda t, b, h=hidden: not (b == h and t >= 0.3), 1.0)
        assert not off[ts < 0.3 + CFG.lost_timeout_s - FRAME].any()
        assert off[ts > 0.3 + CFG.lost_timeout_s + TICK].all()
    sup = Supervisor(CFG, LIMITS, 2)
    sup.reset(0.0, np.array([[0.02, 0.01], [-0.03, 0.0]]))
    ts, off = _run(sup, lambda t, b: t < (0.3 if b == 0 else 0.6), 1.2)
    assert not off[ts < 0.3 + CFG.lost_timeout_s - FRAME].any()
    assert off[ts > 0.3 + CFG.lost_timeout_s + TICK].all()


def _rim_height(platform) -> float:
    """Height of the ball's centre at the rim above its height on the flat [m].

    Arc profile: the contact point runs on a circle of radius R_s around
    (R, R_s); the centre on the concentric circle of radius R_s - r_b, at the
    angle where the contact point reaches r_build.
    """
    s, rb = platform.surface, platform.ball.radius_m
    assert s.profile == "arc"
    theta = math.asin((s.build_radius_m - s.flat_radius_m) / s.side_radius_m)
    return (s.side_radius_m - rb) * (1.0 - math.cos(theta))


def test_gate_speed_limit_is_the_rolling_balls_energy_bound():
    # All the rim's potential energy m g h turned into rolling kinetic energy
    # (1/2) m v^2 + (1/2) J (v/r)^2 = (7/10) m v^2:  v_max = sqrt(10 g h / 7).
    p = SC.platform
    g, h = p.plant.gravity_m_s2, _rim_height(p)
    v_max = math.sqrt(10.0 * g * h / 7.0)
    lim = MotionLimits.from_scenario(SC)
    # both are a handful of double operations on the same inputs: round-off only
    assert math.isclose(lim.speed_max_m_s, v_max, rel_tol=1e-12)
    # and the coils' acceleration bound uses the same rolling inertia: a = (5/7) F / m
    from magman.coilfield import field_model
    from magman.supervisor import coil_pull_bound_n
    f_max = coil_pull_bound_n(field_model(p.coils, p.ball), p.coils.pitch_m)
    assert math.isclose(lim.accel_max_m_s2, 5.0 / 7.0 * f_max / p.ball.mass_kg, rel_tol=1e-12)


# -- the gate, frame by frame -------------------------------------------------------------

P1 = np.array([[0.02, 0.01]])


def _one(limits=LIMITS, cfg=CFG):
    sup = Supervisor(cfg, limits, 1)
    sup.reset(0.0, P1)
    return sup


def test_gate_bound_is_speed_times_interval_plus_half_accel_interval_squared_plus_noise():
    lim = MotionLimits(speed_max_m_s=0.5, accel_max_m_s2=2.0, noise_std_m=1e-3,
                       bowl_radius_m=0.1)
    # 0.5 * 0.1 + 0.5 * 2 * 0.1^2 + 5 * sqrt(2) * 1e-3
    assert math.isclose(lim.gate_m(0.1, 5.0), 0.05 + 0.01 + 5e-3 * math.sqrt(2.0),
                        rel_tol=1e-14)
    assert math.isclose(lim.gate_m(-1.0, 5.0), 5e-3 * math.sqrt(2.0), rel_tol=1e-14)
    # the noise allowance never drops below that of 0.1 mm
    quiet = MotionLimits(0.5, 2.0, 0.0, 0.1)
    assert math.isclose(quiet.gate_m(0.0, 3.0), 3e-4 * math.sqrt(2.0), rel_tol=1e-14)


def _passed(out):
    return [bool(np.isfinite(m.positions_m).all()) for m in out]


def test_stale_duplicate_future_and_late_frames_are_dropped_by_name():
    sup = _one()
    out = sup.gate(0.05, [Measurement(0.04, 0.05, P1, frame_id=1)])
    assert _passed(out) == [True] and not sup.tick_faults
    # the same capture time again (a stalled source), and an older one
    assert sup.gate(0.06, [Measurement(0.04, 0.06, P1, frame_id=2)]) == []
    assert sup.tick_faults == {"stale_frame"}
    assert sup.gate(0.06, [Measurement(0.03, 0.06, P1, frame_id=3)]) == []
    # a newer capture time but the same frame counter: a duplicated frame
    assert sup.gate(0.07, [Measurement(0.045, 0.07, P1, frame_id=1)]) == []
    assert sup.tick_faults == {"stale_frame"}
    # counters start at 0: frame 0 repeated is a duplicate too
    sup0 = _one()
    assert _passed(sup0.gate(0.01, [Measurement(0.01, 0.01, P1, frame_id=0)])) == [True]
    assert sup0.gate(0.02, [Measurement(0.015, 0.02, P1, frame_id=0)]) == []
    assert sup0.tick_faults == {"stale_frame"}
    # captured in the future, or at no time at all
    assert sup.gate(0.08, [Measurement(0.09, 0.08, P1, frame_id=4)]) == []
    assert sup.tick_faults == {"bad_time"}
    assert sup.gate(0.08, [Measurement(math.nan, 0.08, P1, frame_id=5)]) == []
    assert sup.tick_faults == {"bad_time"}
    # older than max_frame_age_s (0.1 s) when it arrives
    assert sup.gate(0.20, [Measurement(0.09, 0.20, P1, frame_id=6)]) == []
    assert sup.tick_faults == {"late_frame"}
    # younger than that, or captured now (age 0), it is taken
    assert _passed(sup.gate(0.21, [Measurement(0.12, 0.21, P1, frame_id=7)])) == [True]
    assert _passed(sup.gate(0.22, [Measurement(0.22, 0.22, P1, frame_id=8)])) == [True]
    assert sup.counts == {"stale_frame": 3, "bad_time": 2, "late_frame": 1}


def test_a_frame_exactly_max_frame_age_old_is_not_late():
    # "older than max_frame_age_s" is late; times exact in binary (0.125 s)
    sup = _one(cfg=SupervisorConfig(max_frame_age_s=0.125))
    assert _passed(sup.gate(0.25, [Measurement(0.125, 0.25, P1, frame_id=1)])) == [True]
    assert sup.gate(0.3, [Measurement(0.17, 0.3, P1, frame_id=2)]) == []
    assert sup.tick_faults == {"late_frame"}


def test_frames_are_passed_on_oldest_first():
    sup = _one()
    ms = [Measurement(0.03, 0.04, P1, frame_id=2), Measurement(0.01, 0.04, P1, frame_id=1)]
    out = sup.gate(0.04, ms)
    assert [m.capture_s for m in out] == [0.01, 0.03]


def test_off_the_bowl_or_non_finite_is_not_seen_and_the_rim_is_on_the_bowl():
    sup = Supervisor(CFG, LIMITS, 1)
    sup.reset(0.0, np.array([[0.0995, 0.0]]))
    out = sup.gate(0.01, [Measurement(0.01, 0.01, np.array([[0.1, 0.0]]), frame_id=1)])
    # exactly at the bowl's radius: on the bowl (and within the wide gate)
    assert _passed(out) == [True] and "off_bowl" not in sup.tick_faults
    out = sup.gate(0.02, [Measurement(0.02, 0.02, np.array([[0.1001, 0.0]]), frame_id=2)])
    assert _passed(out) == [False] and sup.tick_faults == {"off_bowl"}
    out = sup.gate(0.03, [Measurement(0.03, 0.03, np.array([[np.nan, 0.0]]), frame_id=3)])
    assert _passed(out) == [False] and not sup.tick_faults


TIGHT = MotionLimits(speed_max_m_s=0.5, accel_max_m_s2=0.0, noise_std_m=1e-4,
                     bowl_radius_m=0.1)


def test_a_jump_beyond_the_gate_is_an_outlier_and_one_within_is_accepted():
    sup = _one(TIGHT)
    # 10 ms after the last accepted position: gate = 0.5 * 0.01 + 5 sqrt(2) 1e-4 = 5.71 mm
    gate = TIGHT.gate_m(0.01, CFG.gate_sigmas)
    near = P1 + [[0.98 * gate, 0.0]]
    out = sup.gate(0.01, [Measurement(0.01, 0.01, near, frame_id=1)])
    assert _passed(out) == [True] and not sup.tick_faults
    far = near + [[1.05 * TIGHT.gate_m(0.01, CFG.gate_sigmas), 0.0]]
    out = sup.gate(0.02, [Measurement(0.02, 0.02, far, frame_id=2)])
    assert _passed(out) == [False] and sup.tick_faults == {"outlier"}
    # the accepted position moved to `near`: a frame near it is accepted again
    out = sup.gate(0.03, [Measurement(0.03, 0.03, near, frame_id=3)])
    assert _passed(out) == [True]


def test_a_frame_far_from_the_estimate_is_rejected_and_consistent_ones_relock():
    # The estimate says the ball is 3 cm away from where the camera keeps seeing it.
    sup = _one(TIGHT)
    est = np.array([[0.05, 0.01, 0.0, 0.0]])
    res = []
    for k in range(1, 6):
        t = 0.01 * k
        out = sup.gate(t, [Measurement(t, t, P1, frame_id=k)], estimate=est, estimate_t_s=t)
        res.append((_passed(out)[0], tuple(sup.reacquired), set(sup.tick_faults)))
    # reacquire_frames + 1 = 3 consistent rejected frames: the estimate is reset there
    assert res[0] == (False, (), {"outlier"})
    assert res[1] == (False, (), {"outlier"})
    assert res[2] == (True, (0,), {"outlier", "estimator_reset"})
    # an estimate near the frames (or none, or a non-finite one) does not reject them
    sup = _one(TIGHT)
    near_est = np.array([[0.0205, 0.01, 0.0, 0.0]])
    out = sup.gate(0.01, [Measurement(0.01, 0.01, P1, frame_id=1)], estimate=near_est,
                   estimate_t_s=0.01)
    assert _passed(out) == [True]
    out = sup.gate(0.02, [Measurement(0.02, 0.02, P1, frame_id=2)],
                   estimate=np.full((1, 4), np.nan), estimate_t_s=0.02)
    assert _passed(out) == [True]
    out = sup.gate(0.03, [Measurement(0.03, 0.03, P1, frame_id=3)], estimate=est)
    assert _passed(out) == [True]  # an estimate without its time is not used
    for half in ([[np.nan, 0.01, 0, 0]], [[0.05, np.nan, 0, 0]]):  # one coordinate unknown
        out = sup.gate(sup.last_capture + 0.01,
                       [Measurement(sup.last_capture + 0.01, sup.last_capture + 0.01, P1,
                                    frame_id=sup.last_frame_id + 1)],
                       estimate=np.array(half), estimate_t_s=sup.last_capture + 0.01)
        assert _passed(out) == [True]


def test_timers_and_gates_depend_only_on_time_differences():
    # The loop's clock may start anywhere (a monotonic clock of the host): shifting
    # every time by the same offset changes no verdict and no gating decision.  (A
    # tick of 1/273 s keeps every event off the 0.2 s boundary, where round-off of the
    # offset times could decide.)
    def trace(t0):
        sup = Supervisor(CFG, TIGHT, 2)
        sup.reset(t0, np.array([[0.02, 0.01], [-0.03, 0.0]]))
        got = []
        for k in range(1, 126):
            t = t0 + k / 273
            ms = []
            if k % 6 == 0:
                y = np.array([[0.02 + 0.1 * (k / 273), 0.01], [-0.03, 0.0]])
                if k > 60:
                    y[1] = np.nan  # ball 1 hidden from 0.22 s on
                if k == 30:
                    y[0] += 0.03  # one outlier
                ms.append(Measurement(t, t, y, frame_id=k))
            est = np.array([[0.02 + 0.1 * (k / 273), 0.01, 0, 0], [-0.03, 0.0, 0, 0]])
            out = sup.gate(t, ms, estimate=est, estimate_t_s=t)
            got.append((sup.verdict(), [_passed([m]) for m in out]))
        return got

    ref = trace(0.0)
    assert ref[-1][0] == (True, ("ball_lost",))  # ball 1 lost at the end
    assert ref[29][0] == (False, ("outlier",))
    for t0 in (-50.0, 1000.0):
        assert trace(t0) == ref, t0


def test_lost_ball_is_reacquired_after_reacquire_frames_consistent_frames_only():
    sup = _one(TIGHT)
    sup.gate(0.3, [])  # 0.3 s without a frame: lost
    assert sup.verdict() == (True, ("ball_lost",))
    # one frame, then a far one (inconsistent), then two consistent ones
    seq = [(0.31, P1), (0.32, P1 + [[0.03, 0.0]]), (0.33, P1), (0.34, P1)]
    got = []
    for k, (t, p) in enumerate(seq):
        out = sup.gate(t, [Measurement(t, t, p, frame_id=k)])
        got.append((_passed(out)[0], tuple(sup.reacquired), sup.verdict()[0]))
    assert got == [(False, (), True), (False, (), True), (False, (), True), (True, (0,), False)]
    assert sup.counts["reacquired"] == 1


def test_no_frames_at_all_still_runs_the_lost_timer():
    sup = _one()
    sup.gate(0.2, [])
    assert sup.verdict()[0] is False  # exactly lost_timeout_s: not yet
    sup.gate(0.2 + 1e-6, [])
    assert sup.verdict() == (True, ("ball_lost",))


def test_driver_fault_or_silence_switches_off_until_healthy():
    from magman.drivers.base import DriverStatus
    sup = _one()
    sup.gate(0.0, [])
    sup.driver(0.0, DriverStatus(ok=True, last_ack_age_s=0.01))
    assert sup.verdict() == (False, ())
    sup.driver(0.0, DriverStatus(ok=False, last_ack_age_s=0.01))
    assert sup.verdict() == (True, ("driver",))
    sup.gate(0.0, [])
    sup.driver(0.0, DriverStatus(ok=True, last_ack_age_s=CFG.driver_timeout_s * 1.01))
    assert sup.verdict() == (True, ("driver",))
    sup.gate(0.0, [])
    sup.driver(0.0, DriverStatus(ok=True, last_ack_age_s=CFG.driver_timeout_s))
    assert sup.verdict() == (False, ())
    sup.driver(0.0, DriverStatus(ok=True))  # no acknowledgement yet (NaN age): healthy
    assert sup.verdict() == (False, ())


def test_operator_off_and_diverged_estimates():
    sup = _one()
    sup.gate(0.0, [])
    sup.operator_off = True
    assert sup.verdict() == (True, ("operator_off",))
    sup.operator_off = False
    assert sup.verdict() == (False, ())
    sup2 = Supervisor(CFG, LIMITS, 3)
    bad = sup2.diverged(np.array([[0.0, 0.0], [np.nan, 0.0], [0.0, np.inf]]))
    assert bad.tolist() == [False, True, True]
    assert sup2.tick_faults == {"estimator_reset"}
    sup3 = Supervisor(CFG, LIMITS, 1)
    assert sup3.diverged(np.zeros((1, 2))).tolist() == [False]
    assert not sup3.tick_faults


def test_reset_counts_only_balls_with_finite_positions_as_seen():
    sup = Supervisor(CFG, LIMITS, 2)
    sup.reset(0.0, np.array([[0.0, 0.0], [np.nan, np.nan]]))
    assert sup.verdict() == (True, ("ball_lost",))
    sup.reset(0.0, None)
    assert sup.verdict()[0] is True


def test_a_ball_seen_exactly_lost_timeout_ago_is_not_lost_while_another_is():
    # "beyond lost_timeout_s the ball is lost": ball 0 (last seen at 0) is beyond it,
    # ball 1 (last seen at 0.125 s) exactly at it (times exact in binary), so only
    # ball 0 has to be re-acquired: in the next frame ball 1 passes, ball 0 does not.
    cfg = SupervisorConfig(lost_timeout_s=0.25)
    p = np.array([[0.02, 0.01], [-0.03, 0.0]])
    sup = Supervisor(cfg, LIMITS, 2)
    sup.reset(0.0, p)
    sup.gate(0.125, [Measurement(0.125, 0.125, np.array([[np.nan, np.nan], p[1]]),
                                 frame_id=1)])
    sup.gate(0.375, [])
    assert sup.verdict() == (True, ("ball_lost",))
    out = sup.gate(0.376, [Measurement(0.376, 0.376, p, frame_id=2)])
    assert np.isnan(out[0].positions_m[0]).all() and np.isfinite(out[0].positions_m[1]).all()
