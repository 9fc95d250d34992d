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
