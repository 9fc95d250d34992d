"""The firmware's test vectors: inputs, the Python reference's outputs, tolerances, as C.

:func:`write_vectors_c` runs the Python reference on the kernels' inputs
(:func:`kernel_vectors`) and on recorded simulations of the :data:`STEP_CASES`
(:func:`step_vectors`) and writes a C file the vector runner
(``firmware/tests/runner.c``) is compiled with, for the host and the target.
The tolerances are :mod:`magman.firmware.tolerances`'.

The inputs come from closed-loop runs (:func:`magman.simulation.simulate`), so
this module sits above the loops, outside the :mod:`magman.firmware` package
that the control step's backends (below the loops) import; the old paths
``magman.firmware.write_vectors_c`` etc. keep working for one release and warn.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from magman.allocation import Allocator
from magman.coilfield import activation_to_weight, weight_to_activation
from magman.firmware.configuration import config_array
from magman.firmware.host import MAX_MEAS
from magman.firmware.layout import MAX_BALLS
from magman.firmware.tolerances import (
    U32,
    activation_tolerance,
    allocation_tolerance,
    gain_tolerance,
    step_error_bounds,
)
from magman.scenario import SCENARIO_DIR, builtin_scenario, scenario_from_dict
from magman.simulation import simulate
from magman.step import ControlStep, controller_field
from magman.surface import Bowl


def _ill_posed_natural(est: np.ndarray, ctrl: Any, dx: float, dv: float) -> bool:
    """A natural-oscillation branch (direction, speed limit, active radius) within reach."""
    pos, vel = est[:, :2], est[:, 2:4]
    along_v = np.abs(vel @ np.asarray(ctrl.axis).T).diagonal() if est.shape[0] > 1 else \
        np.abs(vel[:, 0] * ctrl.axis[:, 0] + vel[:, 1] * ctrl.axis[:, 1])
    speed = np.hypot(vel[:, 0], vel[:, 1])
    rho = np.hypot(pos[:, 0], pos[:, 1])
    return bool(np.any(np.abs(along_v - 5e-3) <= dv) or
                np.any(np.abs(speed - ctrl.config.v_max_m_s) <= dv) or
                np.any(np.abs(rho - ctrl.radius) <= dx))


def _allocation_activation_tol(allocator: Allocator, coils: Any, pos: np.ndarray,
                                force: np.ndarray, u: np.ndarray, lam: float, df: float,
                                dx: float = 0.0) -> np.ndarray:
    """Tolerance (K,) on the activations ``u`` allocated for ``force`` (B, 2) at ``pos`` (B, 3).

    Gains known to :func:`gain_tolerance` plus, for an estimate known to ``dx`` [m],
    their motion |dG/dx| <= 7 |G| / d per metre (G ~ 1/|Delta|^5); forces to ``df`` [N].
    """
    G = allocator.gain_matrix(pos)
    ub = allocator.upper_bounds(pos)
    w = activation_to_weight(u, coils)
    fm = allocator.model
    dG = np.vstack([gain_tolerance(fm.coil_xy, q, fm.strength, fm.depth_m) for q in pos])
    if dx:
        dG = dG + 7.0 * np.abs(G) * dx / fm.depth_m
    dw = allocation_tolerance(G, force.ravel(), w, ub, lam, dG, df)
    return np.where(ub > 0, activation_tolerance(w, dw, coils), 4 * U32)


def step_vectors(scenario: Any, inputs: list[tuple[float, list, Any]]) -> dict[str, Any]:
    """Run the Python ControlStep on recorded inputs; the expected outputs and tolerances.

    ``inputs``: per tick (t_s, delivered measurements, driver status or None).
    Returns arrays: ``t`` (N,), ``expected`` (N, K) activations, ``tol`` (N, K),
    ``estimate`` (N, B, 4), ``all_off`` (N,), ``ill_posed`` (N,) (a branch of the
    control law within the error bounds: tolerance 1, see
    :func:`step_error_bounds`), and the inputs.
    """
    ref = ControlStep(scenario)
    p = scenario.platform
    lam = scenario.allocation.regularization
    rho_max = float(ref.supervisor.limits.bowl_radius_m)
    dx, dv, df = step_error_bounds(scenario, ref.estimator, rho_max,
                                   ref.supervisor.limits.speed_max_m_s)
    natural = scenario.controller_kind == "natural_oscillation"
    n, k = len(inputs), ref.n_coils
    expected = np.zeros((n, k))
    tol = np.zeros((n, k))
    estimate = np.zeros((n, scenario.initial.n_balls, 4))
    all_off = np.zeros(n, dtype=bool)
    ill = np.zeros(n, dtype=bool)
    ambiguous = False
    for i, (t, meas, status) in enumerate(inputs):
        cmd = ref.step(t, meas, driver_status=status)
        expected[i] = cmd.activations
        estimate[i] = cmd.estimate
        all_off[i] = cmd.all_off
        if cmd.all_off:
            continue
        est = cmd.estimate
        if natural:
            if _ill_posed_natural(est, ref.controller, dx, dv):
                ambiguous = True
            elif np.all(np.abs(est[:, 2] * ref.controller.axis[:, 0] + est[:, 3] *
                               ref.controller.axis[:, 1]) > 5e-3 + dv):
                ambiguous = False  # both steps take the direction of motion again
            if ambiguous:
                ill[i] = True
                tol[i] = 1.0
                continue
        pos = np.column_stack([est[:, :2], ref.surface.height(est[:, 0], est[:, 1])])
        tol[i] = _allocation_activation_tol(ref.allocator, p.coils, pos, cmd.force_desired,
                                            cmd.activations, lam, df, dx)
    return {"t": np.array([x[0] for x in inputs]), "expected": expected, "tol": tol,
            "estimate": estimate, "all_off": all_off, "ill_posed": ill, "inputs": inputs,
            "bounds": {"dx_m": dx, "dv_m_s": dv, "df_n": df}}


def recorded_inputs(scenario: Any) -> list[tuple[float, list, Any]]:
    """Per-tick (t_s, delivered measurements, driver status) of a Python simulation."""
    ticks: list[tuple[float, list, Any]] = []
    simulate(scenario, recorder=SimpleNamespace(
        tick=lambda k, t, delivered, status, *rest: ticks.append((t, list(delivered), status))))
    return ticks


def kernel_vectors(scenario: Any, seed: int = 11, loop_s: float = 1.2,
                   n_cold: int = 30) -> dict[str, Any]:
    """Inputs, Python outputs and tolerances of the kernels: gain, f^-1, allocation.

    Positions cover the array and its surroundings (heights up to 1 cm); the
    allocation problems are a 270 Hz sequence (warm starts as in the loop) of a
    simulated run's estimates and desired forces, then cold single-ball and
    two-ball problems with forces up to 0.3 N (partly out of reach).  The
    tolerances come from float32 input rounding alone (the C code gets the
    float32-rounded inputs): :func:`gain_tolerance`, :func:`activation_tolerance`
    with dw = u32 w, :func:`allocation_tolerance` with dG from
    :func:`gain_tolerance` and dF = u32 |F|.
    """
    rng = np.random.default_rng(seed)
    p = scenario.platform
    fm = controller_field(scenario)
    xy = fm.coil_xy
    ext = float(np.max(np.abs(xy))) + p.coils.pitch_m
    f32 = lambda a: np.asarray(a, np.float32).astype(float)  # noqa: E731
    gpos = f32(np.column_stack([rng.uniform(-ext, ext, (64, 2)), rng.uniform(0, 0.01, 64)]))
    gexp = np.stack([np.vstack([fm.strength * (xy[:, 0] - q[0]), fm.strength *
                                (xy[:, 1] - q[1])]) /
                     (((xy[:, 0] - q[0])**2 + (xy[:, 1] - q[1])**2 + (fm.depth_m + q[2])**2)
                      ** 3)[None, :] for q in gpos])
    gtol = np.stack([gain_tolerance(xy, q, fm.strength, fm.depth_m) for q in gpos])
    w_in = np.concatenate([[0.0, -0.1, 1.0, 1.5, np.nan, 1e-12, 1e-6, 0.999999],
                           rng.uniform(0, 1, 56)])
    w_in = f32(w_in)
    u_exp = weight_to_activation(np.nan_to_num(w_in, nan=0.0), p.coils)
    u_tol = activation_tolerance(np.clip(np.nan_to_num(w_in, nan=0.0), 0, 1),
                                 U32 * np.abs(np.nan_to_num(w_in, nan=0.0)), p.coils)
    # allocation: a loop's sequence, then cold problems
    res = simulate(scenario.replace(duration_s=loop_s))
    surf = Bowl(p.surface).centre(p.ball.radius_m)
    n = res.t.size
    problems = [(True, np.column_stack([e[:, :2], surf.height(e[:, 0], e[:, 1])]), fd)
                for e, fd in zip(res.estimates[:n], res.force_desired[:n], strict=True)]
    for b in (1, 1, 2):
        for _ in range(n_cold):
            pos = np.column_stack([rng.uniform(-0.05, 0.05, (b, 2)), np.zeros(b)])
            problems.append((False, pos, rng.uniform(-0.3, 0.3, (b, 2))))
    alloc = scenario.allocation
    allocators = {}
    rows = []
    for warm, pos, f in problems:
        pos, f = f32(pos), f32(f)
        b = pos.shape[0]
        a = allocators.setdefault(b, Allocator(fm, p.coils, alloc))
        r = a.solve(pos, f, warm_start=warm)
        tol = _allocation_activation_tol(a, p.coils, pos, f, r.activations,
                                         alloc.regularization, U32 * float(np.max(np.abs(f))))
        rows.append((warm, pos, f, r.activations, tol))
    return {"coil_xy": xy, "strength": fm.strength, "depth": fm.depth_m,
            "q": p.coils.f_quad * p.coils.i_max_a**2, "c3": p.coils.f_cubic * p.coils.i_max_a**3,
            "gain_pos": gpos, "gain_expected": gexp, "gain_tol": gtol,
            "w_in": w_in, "u_expected": u_exp, "u_tol": u_tol,
            "alloc": rows, "alloc_params": (alloc.regularization, alloc.exclusion_radius_m,
                                            alloc.max_iterations)}


def _f(v: float, double: bool = False) -> str:
    """A C float (``double``: double) literal; NAN/INFINITY for the non-finite."""
    v = float(v)
    if not math.isfinite(v):
        cast = "(double)" if double else ""
        return ("-" if v < 0 else "") + cast + ("NAN" if math.isnan(v) else "INFINITY")
    if double:
        return repr(v)
    s = f"{np.float32(v):.9g}"
    return s + ("f" if "e" in s or "." in s else ".0f")


def _d(v: float) -> str:
    return _f(v, double=True)


def _pad(a: Any, width: int, fill: float = 0.0) -> np.ndarray:
    """The rows of ``a`` (B, width) followed by ``fill`` up to MAX_BALLS rows."""
    out = np.full((MAX_BALLS, width), fill)
    out[:len(a)] = a
    return out


def _arr(vals: Any, fmt: Any = _f, per_line: int = 8) -> str:
    vals = [fmt(v) for v in np.ravel(np.asarray(vals, dtype=float))]
    lines = [", ".join(vals[i:i + per_line]) for i in range(0, len(vals), per_line)]
    return "{\n    " + ",\n    ".join(lines) + "}" if vals else "{0}"


STEP_CASES: tuple[tuple[str, str, dict, float], ...] = (
    ("natural_oscillation", "natural_oscillation", {}, 1.2),
    ("reference_tracking", "reference_tracking", {}, 1.2),
    ("thesis_observer", "thesis_observer", {}, 1.2),
    ("reset_estimator", "natural_oscillation", {"estimator": {"kind": "reset"}}, 1.0),
    ("faults_frames", "natural_oscillation",
     {"faults": {"outlier_rate": 0.2, "duplicate_rate": 0.1, "out_of_order_rate": 0.1,
                 "late_rate": 0.1, "frame_loss_rate": 0.1}}, 2.0),
    ("faults_ball_lost", "natural_oscillation",
     {"faults": {"ball_removed_s": 0.6, "ball_returned_s": 1.2}}, 2.0),
    ("faults_driver_stall", "natural_oscillation",
     {"faults": {"driver_stall_windows_s": [[0.4, 0.5]]}}, 1.0),
    ("faults_nan", "natural_oscillation", {}, 1.2),
)
"""Whole-step vector cases: (name, base scenario, table overrides, duration [s])."""


def step_case_scenario(base: str, overrides: dict, duration_s: float) -> Any:
    """The scenario of a step case (a shipped scenario with tables overridden)."""
    d = tomllib.loads((SCENARIO_DIR / f"{base}.toml").read_text())
    for key, table in overrides.items():
        d[key] = {**d.get(key, {}), **table}
    d["duration_s"] = duration_s
    return scenario_from_dict(d)


def _inject_nan(inputs: list[tuple[float, list, Any]]) -> list[tuple[float, list, Any]]:
    """NaN, inf and absurd positions and a NaN capture time at a few ticks (case faults_nan)."""
    out = list(inputs)
    bad = [np.nan, np.inf, 1e30, -1e30]
    j = 0
    for i, (t, ms, st) in enumerate(out):
        if ms and i > 30 and i % 37 == 0:
            m = ms[0]
            if j % 5 == 4:
                ms = [replace(m, capture_s=float("nan"))]
            else:
                pos = np.array(m.positions_m, dtype=float)
                pos[0, j % 2] = bad[j % 4]
                ms = [replace(m, positions_m=pos)]
            out[i] = (t, ms, st)
            j += 1
    return out


QUICK_CASES: tuple[tuple[str, str, dict, float], ...] = (
    ("natural_oscillation", "natural_oscillation", {}, 0.6),
    ("faults_ball_lost", "natural_oscillation",
     {"faults": {"ball_removed_s": 0.25, "ball_returned_s": 0.5}}, 0.9),
    ("faults_nan", "natural_oscillation", {}, 0.6),
)
"""A short subset of :data:`STEP_CASES` for the default test suite."""


def write_vectors_c(path: str | Path, cases: tuple = STEP_CASES, loop_s: float = 1.2,
                    n_cold: int = 30) -> dict[str, int]:
    """Generate the C test vectors (kernels and whole steps) into ``path`` (a .c file).

    Returns the vector counts per group.  The file includes ``vectors.h``
    (``firmware/tests``) and is compiled with the runner for the host and
    the target.
    """
    base = builtin_scenario("natural_oscillation")
    kv = kernel_vectors(base, loop_s=loop_s, n_cold=n_cold)
    k = kv["coil_xy"].shape[0]
    o = ['/* Generated by magman.firmware_vectors.write_vectors_c from the Python reference. */',
         '#pragma GCC diagnostic ignored "-Wmissing-braces" /* flat initialisers */',
         '#include <math.h>', '#include "vectors.h"', '']
    o.append(f"const float vk_coil_xy[{k}][2] = {_arr(kv['coil_xy'])};")
    o.append(f"const float vk_strength = {_f(kv['strength'])}, vk_depth = {_f(kv['depth'])}, "
             f"vk_q = {_f(kv['q'])}, vk_c3 = {_f(kv['c3'])};")
    o.append(f"const int vk_n_coils = {k};")
    ng = len(kv["gain_pos"])
    o.append(f"const int vk_n_gain = {ng};")
    o.append(f"const float vk_gain_pos[{ng}][3] = {_arr(kv['gain_pos'])};")
    o.append(f"const float vk_gain_exp[{ng}][2][{k}] = {_arr(kv['gain_expected'])};")
    o.append(f"const float vk_gain_tol[{ng}][2][{k}] = {_arr(kv['gain_tol'])};")
    nw = len(kv["w_in"])
    o.append(f"const int vk_n_w = {nw};")
    o.append(f"const float vk_w_in[{nw}] = {_arr(kv['w_in'])};")
    o.append(f"const float vk_u_exp[{nw}] = {_arr(kv['u_expected'])};")
    o.append(f"const float vk_u_tol[{nw}] = {_arr(kv['u_tol'])};")
    rows = kv["alloc"]
    na = len(rows)
    lam, rex, mit = kv["alloc_params"]
    o.append(f"const float vk_alloc_lam = {_f(lam)}, vk_alloc_rexcl = {_f(rex)};")
    o.append(f"const int vk_alloc_maxit = {mit}, vk_n_alloc = {na};")
    recs = []
    for warm, pos, f, u, tol in rows:
        recs.append(f"{{{pos.shape[0]}, {int(warm)}, {_arr(_pad(pos, 3))}, {_arr(_pad(f, 2))}, "
                    f"{_arr(u)}, {_arr(tol)}}}")
    o.append(f"const vec_alloc_t vk_alloc[{na}] = {{\n" + ",\n".join(recs) + "};")
    counts = {"gain": ng, "inverse": nw, "allocation": na}
    names = []
    for name, scen, over, dur in cases:
        sc = step_case_scenario(scen, over, dur)
        inputs = recorded_inputs(sc)
        if name == "faults_nan":
            inputs = _inject_nan(inputs)
        v = step_vectors(sc, inputs)
        cfg = config_array(sc)
        b = sc.initial.n_balls
        init = _pad(sc.initial.arrays()[0], 2)
        meas, ticks = [], []
        est_exp = [_pad(e, 4) for e in v["estimate"]]
        for (t, ms, st), off, ill in zip(inputs, v["all_off"], v["ill_posed"], strict=True):
            first = len(meas)
            for m in ms[:MAX_MEAS]:
                pos = _pad(np.asarray(m.positions_m, dtype=float).reshape(b, 2), 2, np.nan)
                meas.append(f"{{{_d(m.capture_s)}, {int(m.frame_id)}, {_arr(pos)}, 0}}")
            ok, age = (-1, 0.0) if st is None else (int(bool(st.ok)),
                                                     float(st.last_ack_age_s))
            ticks.append(f"{{{_d(t)}, {_d(age)}, {first}, {min(len(ms), MAX_MEAS)}, {ok}, "
                         f"{int(off)}, {int(ill)}}}")
        n = len(ticks)
        o.append(f"static const double c_{name}_cfg[{cfg.size}] = {_arr(cfg, _d, 4)};")
        o.append(f"static const float c_{name}_init[{MAX_BALLS}][2] = {_arr(init)};")
        o.append(f"static const vec_tick_t c_{name}_ticks[{n}] = {{\n" + ",\n".join(ticks) +
                 "};")
        o.append(f"static const mm_measurement_t c_{name}_meas[{max(len(meas), 1)}] = {{\n" +
                 (",\n".join(meas) if meas else "{0}") + "};")
        o.append(f"static const float c_{name}_exp[{n}][{k}] = {_arr(v['expected'])};")
        o.append(f"static const float c_{name}_tol[{n}][{k}] = {_arr(v['tol'])};")
        o.append(f"static const float c_{name}_est[{n}][{MAX_BALLS}][4] = "
                 f"{_arr(np.array(est_exp))};")
        bd = v["bounds"]
        names.append(f'{{"{name}", c_{name}_cfg, {cfg.size}, c_{name}_init, {n}, '
                     f'c_{name}_ticks, c_{name}_meas, &c_{name}_exp[0][0], &c_{name}_tol[0][0], '
                     f'&c_{name}_est[0][0][0], {_f(bd["dx_m"])}, {_f(bd["dv_m_s"])}}}')
        counts[name] = n
    o.append(f"const int v_n_cases = {len(names)};")
    o.append(f"const vec_case_t v_cases[{len(names)}] = {{\n" + ",\n".join(names) + "};")
    Path(path).write_text("\n".join(o) + "\n")
    return counts
