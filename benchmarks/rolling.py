"""Benchmark: the exact rolling model's integrator vs scipy's DOP853, and its ensemble speed.

Problem.  The default dish (centre surface of the flat + arc bowl), the large
ball (110 g, r_b = 15 mm), no friction, coils off -- the conservative case in
which the energy must stay constant, so its drift measures the accuracy.

* single: one ball from Eq. 3.46 (3 r_c, 0), v = (20, 5) cm/s, omega_n = 2 rad/s,
  for ``--t-end`` simulated seconds.
  - ours (kernel): ``simulate_ensemble`` with one ball at the default error step;
  - ours (control loop): ``RollingModel.advance`` called at 270 Hz with steps
    <= physics_dt_s (1/1080 s), as the closed loop uses it (Python overhead included);
  - peer: ``scipy.integrate.solve_ivp(method="DOP853", rtol=1e-10, atol=1e-12)``
    on the same right-hand side (the compiled ``rolling_rhs_kernel``, called
    through a thin Python wrapper), which does not know about the curvature jump
    at rho = R and has to shrink its steps there.
  Each reports simulated seconds per wall second and max |E(t)/E(0) - 1|.
* ensemble: ``--balls`` random balls (positions over the dish, speeds below what
  reaches 90 % of the rim height, random spin), ``simulate_ensemble`` over all
  threads numba has (``numba.get_num_threads()``).

Usage: ``python benchmarks/rolling.py [--json] [--t-end S] [--balls N] [--seed S]``.
JIT compilation happens before timing.
"""

from __future__ import annotations

import argparse
import json
import math
import time

import numba
import numpy as np
from scipy.integrate import solve_ivp

from magman.dynamics.rolling import (
    RollingModel,
    error_step,
    rolling_rhs_kernel,
    simulate_ensemble,
)
from magman.model_figures import thesis_spec

PEER_RTOL = 1e-10
PEER_ATOL = 1e-12


def random_balls(model: RollingModel, n: int, seed: int) -> np.ndarray:
    """States (n, 9) on the dish whose energy stays below 90 % of the rim height."""
    spec = model.spec
    rng = np.random.default_rng(seed)
    g = 9.81
    h_lim = 0.9 * float(spec.surface.height_rho(spec.surface.rho_max))
    rho = spec.surface.rho_max * np.sqrt(rng.uniform(0.0, 0.8, n))
    ang = rng.uniform(0.0, 2 * math.pi, n)
    h = spec.surface.height_rho(rho)
    vmax = np.sqrt(10.0 / 7.0 * g * np.maximum(h_lim - h, 0.0))
    speed = vmax * rng.uniform(0.2, 0.9, n)
    head = rng.uniform(0.0, 2 * math.pi, n)
    # Horizontal velocity whose 3D length is `speed` along the heading on the surface.
    grad = spec.surface.gradient(rho * np.cos(ang), rho * np.sin(ang))
    d = np.c_[np.cos(head), np.sin(head)]
    norm3 = np.sqrt(1.0 + np.sum(grad * d, axis=1) ** 2)
    v = d * (speed / norm3)[:, None]
    spin = rng.normal(0.0, 5.0, n)
    # Remove the spin's share of the energy budget (1/5 m r_b^2 w^2 vs 7/10 m v^2).
    rb = spec.ball.radius_m
    spin = np.clip(spin, -0.5 * vmax / rb, 0.5 * vmax / rb)
    return model.initial_state(np.c_[rho * np.cos(ang), rho * np.sin(ang)], v, spin=spin)


def bench_single(model: RollingModel, x0: np.ndarray, t_end: float) -> dict:
    spec = model.spec
    w = np.zeros(spec.field.n_coils)
    simulate_ensemble(spec, x0, 0.1)  # compile
    t0 = time.perf_counter()
    res = simulate_ensemble(spec, x0, t_end)
    wall = time.perf_counter() - t0
    kernel = {"realtime_factor": t_end / wall, "wall_s": wall, "step_s": res.step_s,
              "max_rel_energy_drift": float(res.rel_energy_drift[0])}

    x = x0.copy()
    e0 = model.energy(x, w)[0]
    worst = 0.0
    n = int(round(t_end * 270))
    model.advance(x, w, 0.0, 1.0 / 270.0)
    t0 = time.perf_counter()
    for k in range(n):
        x, _ = model.advance(x, w, k / 270.0, 1.0 / 270.0)
        if k % 27 == 0:  # energy at 10 Hz, outside the timed work as far as possible
            worst = max(worst, abs(model.energy(x, w)[0] - e0))
    wall_loop = time.perf_counter() - t0
    worst = max(worst, abs(model.energy(x, w)[0] - e0))
    loop = {"realtime_factor": t_end / wall_loop, "wall_s": wall_loop,
            "step_s": model.step(w), "max_rel_energy_drift": worst / abs(e0)}

    kind, p, cxy, par = model._packed
    buf = np.empty((1, 9))

    def f(_t, y):
        buf[0] = y
        return rolling_rhs_kernel(buf, w, kind, p, cxy, par)[0]

    f(0.0, x0[0])
    t0 = time.perf_counter()
    sol = solve_ivp(f, (0.0, t_end), x0[0], method="DOP853", rtol=PEER_RTOL, atol=PEER_ATOL,
                    dense_output=False)
    wall_peer = time.perf_counter() - t0
    e = model.energy(np.ascontiguousarray(sol.y.T), w)
    peer = {"realtime_factor": t_end / wall_peer, "wall_s": wall_peer, "n_rhs": int(sol.nfev),
            "n_steps": int(sol.t.size - 1),
            "max_rel_energy_drift": float(np.max(np.abs(e - e[0])) / abs(e[0])),
            "rtol": PEER_RTOL, "atol": PEER_ATOL}
    return {"kernel": kernel, "control_loop": loop, "scipy_dop853": peer}


def bench_ensemble(model: RollingModel, n: int, t_end: float, seed: int) -> dict:
    spec = model.spec
    x0 = random_balls(model, n, seed)
    simulate_ensemble(spec, x0[:4], 0.1)  # compile
    t0 = time.perf_counter()
    res = simulate_ensemble(spec, x0, t_end)
    wall = time.perf_counter() - t0
    ok = np.array([e is None for e in res.events])
    return {"ensemble_size": n, "t_end_s": t_end, "wall_s": wall, "step_s": res.step_s,
            "threads": numba.get_num_threads(),
            "ensemble_ball_seconds_per_wall_second": n * t_end / wall,
            "max_rel_energy_drift": float(np.max(res.rel_energy_drift[ok])),
            "n_left_surface": int(np.sum(~ok))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--t-end", type=float, default=60.0, help="simulated seconds (default 60)")
    ap.add_argument("--balls", type=int, default=1000, help="ensemble size (default 1000)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    spec = thesis_spec()
    model = RollingModel(spec)
    x0 = model.initial_state([[0.0375, 0.0]], [[0.20, 0.05]], spin=[2.0])
    single = bench_single(model, x0, args.t_end)
    ens = bench_ensemble(model, args.balls, args.t_end, args.seed)
    k, peer = single["kernel"], single["scipy_dop853"]
    out = {"single_realtime_factor": k["realtime_factor"],
           "control_loop_realtime_factor": single["control_loop"]["realtime_factor"],
           "peer_scipy_dop853_realtime_factor": peer["realtime_factor"],
           "speedup_vs_scipy_dop853": k["realtime_factor"] / peer["realtime_factor"],
           "ensemble_size": ens["ensemble_size"],
           "ensemble_ball_seconds_per_wall_second": ens["ensemble_ball_seconds_per_wall_second"],
           "max_rel_energy_drift": max(k["max_rel_energy_drift"], ens["max_rel_energy_drift"]),
           "default_error_step_s": error_step(spec),
           "single": single, "ensemble": ens}
    if args.json:
        print(json.dumps(out))
        return
    print(f"one ball, {args.t_end:g} s on the dish, coils off, no friction")
    for name, r in (("ours, kernel", k), ("ours, advance at 270 Hz", single["control_loop"]),
                    ("scipy DOP853 rtol=1e-10", peer)):
        print(f"  {name:<26} {r['realtime_factor']:10.1f} x real time   "
              f"max |dE/E0| = {r['max_rel_energy_drift']:.2e}")
    print(f"  ours / scipy: {out['speedup_vs_scipy_dop853']:.1f} x faster")
    print(f"ensemble of {ens['ensemble_size']} balls, {ens['threads']} threads: "
          f"{ens['ensemble_ball_seconds_per_wall_second']:.0f} ball-s per wall s, "
          f"max |dE/E0| = {ens['max_rel_energy_drift']:.2e}, "
          f"{ens['n_left_surface']} left the surface")


if __name__ == "__main__":
    main()
