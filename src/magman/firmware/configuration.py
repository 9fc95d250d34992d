"""The firmware's configuration of a scenario: the flat array :func:`config_array` fills.

The array's layout is the field table (:mod:`magman.firmware.layout`); the values
are read off the Python objects the simulation builds for the same scenario, so
the C step and the Python step share every number.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from magman.firmware.layout import CONFIG_FIELDS, CONFIG_SIZE, MAX_BALLS, MAX_COILS, OFFSET
from magman.params import ParameterError

ESTIMATOR_KINDS = {"predictor": 0, "observer": 1, "reset": 2}
"""``estimator.kind`` -> ``MM_EST_*`` (the field ``est_kind``)."""
CONTROLLER_KINDS = {"natural_oscillation": 0, "reference_tracking": 1, "position_hold": 2}
"""``controller.kind`` -> ``MM_CTRL_*`` (the field ``ctrl_kind``)."""
WIDTH = dict(CONFIG_FIELDS)
"""Each field's width (elements), by name."""


def config_array(scenario: Any) -> np.ndarray:
    """The firmware's flat configuration (float64, CONFIG_SIZE) for a scenario.

    Read off a Python :class:`magman.step.ControlStep` of the same scenario.

    Raises
    ------
    ParameterError
        A part of the scenario the firmware does not implement (named).
    """
    from magman.estimation import DelayCompensatingPredictor, LinearObserver
    from magman.step import ControlStep, controller_field
    from magman.surface import FLAT_ARC, PLANE

    p = scenario.platform
    b = scenario.initial.n_balls
    k = p.coils.n_coils
    if not 1 <= b <= MAX_BALLS:
        raise ParameterError(f"initial.positions_m: the firmware takes 1..{MAX_BALLS} balls, "
                             f"got {b}")
    if k > MAX_COILS:
        raise ParameterError(f"coils: the firmware takes up to {MAX_COILS} coils, got {k}")
    est_kind, ctrl_kind = scenario.estimator.kind, scenario.controller_kind
    for key, kind, kinds in (("estimator", est_kind, ESTIMATOR_KINDS),
                             ("controller", ctrl_kind, CONTROLLER_KINDS)):
        if kind not in kinds:
            raise ParameterError(f"{key}.kind = {kind!r} is not in the firmware "
                                 f"(it has {sorted(kinds)})")
    ref = ControlStep(scenario)
    surface_c = ref.surface
    if surface_c.kind not in (PLANE, FLAT_ARC):
        raise ParameterError(f"surface.profile = {p.surface.profile!r}: the firmware has "
                             f"the arc profile only")
    field = controller_field(scenario)
    alloc = scenario.allocation
    c = np.zeros(CONFIG_SIZE)

    def put(name: str, value: Any) -> None:
        v = np.ravel(np.asarray(value, dtype=float))
        if v.size > WIDTH[name]:  # would spill into the next field
            raise ValueError(f"config field {name!r} holds {WIDTH[name]} values, got {v.size}")
        c[OFFSET[name]:OFFSET[name] + v.size] = v

    put("n_balls", b)
    put("n_coils", k)
    put("dt", ref.dt)
    put("strength", field.strength)
    put("depth", field.depth_m)
    put("q", p.coils.f_quad * p.coils.i_max_a**2)
    put("c3", p.coils.f_cubic * p.coils.i_max_a**3)
    put("lam", alloc.regularization)
    put("r_excl", alloc.exclusion_radius_m)
    put("max_iter", alloc.max_iterations)
    put("surf_kind", 1 if surface_c.kind == FLAT_ARC else 0)
    if surface_c.kind == FLAT_ARC:
        put("surf_r", surface_c.params[0])
        put("surf_re", surface_c.params[1])
    est = ref.estimator
    m = est.model
    put("est_kind", ESTIMATOR_KINDS[est_kind])
    put("pitch", m.pitch_m)
    put("inertance", m.inertance_kg)
    put("friction", m.friction_b)
    put("use_slopes", 1 if m.surface is not None else 0)
    put("k_grav", m.mass_kg * m.gravity_m_s2 / m.inertance_kg)
    if isinstance(est, DelayCompensatingPredictor):
        put("r_var", est.r)
        put("force_var", est.force_var)
        put("rel_var", est.rel_var)
    else:
        obs = est if isinstance(est, LinearObserver) else est.observer
        put("gain0", obs.gain[0])
        put("gain1", obs.gain[1])
    ctrl = ref.controller
    cfg = scenario.controller
    put("ctrl_kind", CONTROLLER_KINDS[ctrl_kind])
    put("mass_scale", ctrl.ctx.mass_scale)

    def gains(g: Any) -> list[float]:
        return [g.kp, g.ki, g.kd, g.n, g.force_limit_n]

    if ctrl_kind == "position_hold":
        put("pid_y", gains(cfg.pid))
        put("target", ctrl.target)
    else:
        put("axis", ctrl.axis)
        put("pid_y", gains(cfg.pid_y))
        if ctrl_kind == "natural_oscillation":
            put("force_n", cfg.force_n)
            put("v_max", cfg.v_max_m_s)
            put("radius", ctrl.radius)
        else:
            put("pid_x", gains(cfg.pid_x))
            put("ref_speed", ctrl.reference.speed_m_s)
            put("ref_amp", ctrl.reference.amplitude_m)
            put("ref_period", ctrl.reference.period_s)
            put("phase", ctrl.phase)
    sv, lim = ref.supervisor.config, ref.supervisor.limits
    put("lost_timeout", sv.lost_timeout_s)
    put("max_frame_age", sv.max_frame_age_s)
    put("gate_sigmas", sv.gate_sigmas)
    put("reacquire", sv.reacquire_frames)
    put("div_margin", sv.divergence_margin_m)
    put("driver_timeout", sv.driver_timeout_s)
    put("speed_limit", lim.speed_max_m_s)
    put("accel_limit", lim.accel_max_m_s2)
    put("noise_std", lim.noise_std_m)
    put("bowl_radius", lim.bowl_radius_m)
    put("coil_xy", field.coil_xy)
    return c
