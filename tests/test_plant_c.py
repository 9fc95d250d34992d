"""The twin's plant in C (firmware/src/plant.c, magman.firmware.plant) equals the Python plant.

plant.c performs the IEEE operations of the compiled simplified plant
(magman.dynamics.simplified.simplified_advance_into) in the same order, so the
two agree to rounding: each test advances both tick by tick over 10 s (2700
ticks at 270 Hz) from the same state under the same coil weights -- the
activations of a closed-loop simulate() run, coils on -- and requires the
largest position difference below 1e-9 m (issue 23; measured: 0, the same bits).
The C plant's constants come from the compiled model's row
(magman.compile(scenario, agent="activation")), the Python plant's from
PlantSpec.from_platform: the test also checks that the two agree.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np
import pytest

import magman
from magman import firmware as fw
from magman import surface
from magman.coilfield import activation_to_weight
from magman.dynamics import make_model
from magman.dynamics.base import PlantSpec
from magman.dynamics.simplified import simplified_advance_kernel
from magman.firmware import plant as cplant
from magman.layouts import FP
from magman.params import ParameterError, SurfaceParams

pytestmark = pytest.mark.skipif(fw.compiler() is None, reason="no C compiler (cc) found")

TOL_M = 1e-9
"""Issue 23: the C plant within 1e-9 m of the compiled Python plant over 10 s."""
TICKS = 2700  # 10 s at 270 Hz


def _scenario(name: str) -> magman.Scenario:
    return magman.builtin_scenario(name).replace(duration_s=TICKS / 270.0)


@functools.cache
def _weights(name: str) -> np.ndarray:
    """The coil weights (TICKS, K) of a simulate() run of the shipped scenario ``name``."""
    sc = _scenario(name)
    u = magman.simulate(sc, keep_history=True).activations
    assert u.shape[0] >= TICKS and np.max(u) > 0.1  # the coils are on
    return activation_to_weight(u[:TICKS], sc.platform.coils)


def _with_plant(sc: magman.Scenario, **changes) -> magman.Scenario:
    p = sc.platform
    return sc.replace(platform=dataclasses.replace(p, plant=dataclasses.replace(p.plant,
                                                                                **changes)))


def _run_both(sc: magman.Scenario, w: np.ndarray, x0: np.ndarray | None = None
              ) -> tuple[float, np.ndarray, np.ndarray, object, object]:
    """Largest position difference [m], final states, the two plants (C, Python).

    Both run the ticks of ``w`` in full: an event (a ball lost) fails the test.
    """
    model = magman.compile(sc, agent="activation")
    c = cplant.CPlant(cplant.plant_params_of_model(model), model.n_balls)
    py = make_model("simplified", PlantSpec.from_platform(sc.platform))
    dt = float(model.dt[0])
    x = np.array(model.x0[0] if x0 is None else x0, dtype=float)
    xc = x.copy()
    worst = 0.0
    for k in range(w.shape[0]):
        x, ev = py.advance(x, w[k], 0.0, dt)
        xc, evc = c.advance(xc, w[k], dt)
        assert evc == ev, f"tick {k}: C event {evc}, Python {ev}"
        assert ev is None, f"tick {k}: {ev}"
        worst = max(worst, float(np.max(np.abs(xc[:, :2] - x[:, :2]))))
    return worst, xc, x, c, py


def test_the_binding_is_the_compiled_structure():
    cplant.check_layout()


@pytest.mark.parametrize("name", ["natural_oscillation", "two_ball_sync", "three_ball_sync"])
def test_c_plant_equals_the_python_plant_over_10_s_with_the_coils_on(name):
    # one ball (arc, friction, tilt); two and three small balls (their attraction)
    sc = _scenario(name)
    worst, xc, x, c, py = _run_both(sc, _weights(name))
    print(f"{name}: largest position difference over 10 s {worst:.3g} m")
    assert worst < TOL_M
    assert np.max(np.abs(xc[:, 2:] - x[:, 2:])) < 1e3 * TOL_M  # velocities [m/s] too
    assert c.impacts.value == py.impacts[0]


def test_rolling_resistance_stops_and_holds_the_ball_as_the_python_plant_does():
    # mu_r = 0.02 > tan(0.5 deg): with the coils off after 7 s the ball stops within a
    # step (the bisection of _stop_within_step) and static contact holds it on the tilt
    sc = _with_plant(_scenario("natural_oscillation"), rolling_resistance=0.02)
    w = _weights("natural_oscillation").copy()
    w[7 * 270:] = 0.0
    worst, xc, x, _, _ = _run_both(sc, w)
    print(f"rolling resistance: largest position difference {worst:.3g} m")
    assert worst < TOL_M
    assert np.all(x[:, 2:] == 0.0) and np.all(xc[:, 2:] == 0.0)  # both held at rest


def test_parabola_profile_offset_by_the_ball_radius():
    sc = _scenario("natural_oscillation")
    sc = sc.replace(platform=dataclasses.replace(
        sc.platform, surface=SurfaceParams(profile="parabola", parabola_a=5.43)))
    assert magman.compile(sc, agent="activation").kind == surface.FLAT_PARABOLA_OFFSET
    worst, *_ = _run_both(sc, _weights("natural_oscillation"))
    print(f"offset parabola: largest position difference {worst:.3g} m")
    assert worst < TOL_M


def test_two_balls_in_contact_collide_and_rest_against_each_other_alike():
    # two small balls 0.5 mm apart, approaching: impacts, then resting contacts held by
    # the attraction (resolve_contacts after every substep)
    sc = _scenario("two_ball_sync")
    rb = sc.platform.ball.radius_m
    x0 = np.array([[-rb - 0.00025, 0.0, 0.05, 0.0], [rb + 0.00025, 0.0, -0.05, 0.0]])
    worst, _, _, c, py = _run_both(sc, _weights("two_ball_sync"), x0)
    print(f"contacts: largest position difference {worst:.3g} m, impacts {c.impacts.value}")
    assert worst < TOL_M
    assert c.impacts.value == py.impacts[0] >= 1


# Kinds no shipped bowl makes (plane, parabola without offset, cone, sphere): the row of
# natural_oscillation with another surface, against the Python kernel itself.  On the
# plane the ball leaves (rho_max) after about 140 ticks, the same tick with the same
# event in both; the others run the 10 s, with rolling resistance through stops and holds.
@pytest.mark.parametrize("kind, sp", [(surface.PLANE, []), (surface.FLAT_PARABOLA, [0.03, 5.0]),
                                      (surface.CONE, [math.tan(math.radians(2.0))]),
                                      (surface.SPHERE, [0.3]), (surface.FLAT_ARC, [0.02, 0.1])])
@pytest.mark.parametrize("mu_r", [0.0, 0.01])
def test_every_surface_kind_equals_the_kernel(kind, sp, mu_r):
    model = magman.compile(_scenario("natural_oscillation"), agent="activation")
    f = model.fp[0].copy()
    f[FP.rolling_resistance] = mu_r
    sp = np.asarray(sp, dtype=float)
    cxy = np.ascontiguousarray(model.coils[0, 0])
    c = cplant.CPlant(cplant.plant_params(f, sp, cxy, kind), 1)
    bc = (cxy, f[FP.strength], f[FP.depth], f[FP.mass], f[FP.inertance],
          np.array(f[FP.gx:FP.gx + 3]), f[FP.friction_b], f[FP.rolling_resistance])
    contact = (f[FP.attraction], f[FP.ball_radius], f[FP.restitution])
    steps = (f[FP.dt], f[FP.physics_dt], f[FP.rho_max])
    x = np.array([[0.04, -0.01, 0.1, 0.15]])
    xc = x.copy()
    w = _weights("natural_oscillation")
    worst = 0.0
    impacts = np.zeros(1, dtype=np.int64)
    for k in range(TICKS):
        code = simplified_advance_kernel(x, w[k], steps, kind, sp, bc, contact, impacts)
        xc, evc = c.advance(xc, w[k], f[FP.dt])
        assert evc == cplant.EVENT_CODES[code], k
        worst = max(worst, float(np.max(np.abs(xc[:, :2] - x[:, :2]))))
        if code:
            break
    assert worst < TOL_M
    for q in ((0.0, 0.0), (0.05, 0.02), (0.07, -0.06)):  # the geometry alone
        ref = surface.surface_local(kind, sp, *q)
        assert np.array_equal(c.surface_local(*q), ref)


def test_bad_input_is_refused_and_leaves_the_state():
    model = magman.compile(_scenario("natural_oscillation"), agent="activation")
    p = cplant.plant_params_of_model(model)
    p.physics_dt = 0.0
    c = cplant.CPlant(p, 1)
    x = model.x0[0]
    xc, ev = c.advance(x, np.zeros(p.n_coils), 1 / 270)
    assert ev == "bad_input" and np.array_equal(xc, x)
    with pytest.raises(ParameterError, match="coil_xy"):
        cplant.plant_params(model.fp[0], model.sp[0], np.zeros((65, 2)), model.kind)
    with pytest.raises(ParameterError, match="state"):
        cplant.CPlant(cplant.plant_params_of_model(model), 2).advance(x, np.zeros(16), 0.01)
