"""Benchmark: exact coil allocation (magman.allocation) vs scipy.optimize.lsq_linear.

Problems.  Ball centres uniform over the 4 x 4 array (|x|, |y| <= 50 mm, flat
part); coils within the coil radius r_c = 12.5 mm excluded; forces F = G w* with
a sparse random w* in the box (each allowed coil on with a per-problem random
probability, weight uniform in [0, 1]), so every force is reachable by
construction and spans ~0 to ~1 N.  Both solvers get the same problems in the
same process.

* ours: ``Allocator.solve(positions, forces, warm_start=False)`` as the control
  loop calls it -- from positions: gains, exclusion, exact solve, activations,
  achieved force and residual.  Independent problems, so no warm start.
* peer: ``lsq_linear`` on A = [G; sqrt(lam) I], b = [F; 0], 0 <= w <= 1 on the
  allowed coils (excluded columns removed); method 'bvls' (an exact active-set
  method, the like-for-like peer; its time excludes building G) with tol = 1e-14
  (see ``PEER_TOL``; the brief's 1e-12 is reported too) and the default 'trf'
  (interior, approximate) as a second figure.
* warm: a ball circling at 0.3 m/s with a rotating 0.15 N force, sampled at 270 Hz,
  solved with and without the warm start.
* bias: the same problems with F scaled into the controller's range |F| <= 0.2 N,
  the force error the ridge term leaves at the default lam.

* 16 x 16: four balls anywhere over a 16 x 16 array (256 coils), forces from the
  coils near each ball; ours on all problems, bvls (seconds per problem at this
  size) on the first ``--peer-16x16``.

Usage: ``python benchmarks/allocation.py [--json] [--problems N] [--seed S] [--sweep N]
[--problems-16x16 N] [--peer-16x16 N]``
(``--sweep N``: force error and ||w|| against lam on N controller-range problems).
JIT compilation happens before timing.
"""

from __future__ import annotations

import argparse
import json
import math
import time

import numpy as np
from scipy.optimize import lsq_linear

from magman.allocation import AllocationParams, Allocator, solve_box_ridge
from magman.coilfield import field_model, gain_matrix
from magman.params import CoilArrayParams


def make_problems(n: int, seed: int, n_balls: int, radius: float, coil_xy: np.ndarray,
                  model) -> list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
    """(positions (B,2), forces (B,2), G (2B,K), ub (K,)) with reachable forces."""
    rng = np.random.default_rng(seed)
    k = coil_xy.shape[0]
    out = []
    for _ in range(n):
        p = rng.uniform(-0.05, 0.05, (n_balls, 2))
        G = gain_matrix(model, p)
        d = np.linalg.norm(coil_xy[None, :, :] - p[:, None, :], axis=-1)
        ub = np.where((d < radius).any(axis=0), 0.0, 1.0)
        w_star = ub * rng.uniform(0, 1, k) * (rng.uniform(0, 1, k) < rng.uniform(0.1, 1.0))
        F = G @ w_star
        out.append((p, F.reshape(n_balls, 2), G, ub))
    return out


PEER_TOL = 1e-14
"""lsq_linear tol.  For 'bvls' it is an absolute KKT tolerance on A^T (A w - b) [N^2],
whose scale here is lam w ~ 1e-7 N^2: tol = 1e-12 lets BVLS stop up to
(2e-12)^2 / (4 lam) ~ 1e-17 N^2 above the optimum, which for the smallest forces
(J ~ 1e-12 N^2) is a relative 1e-5; 1e-14 brings it to machine precision at the same
speed (both figures are printed)."""


def peer(G: np.ndarray, F: np.ndarray, ub: np.ndarray, lam: float, method: str,
         tol: float = PEER_TOL) -> np.ndarray:
    keep = ub > 0
    n = int(keep.sum())
    A = np.vstack([G[:, keep], math.sqrt(lam) * np.eye(n)])
    b = np.concatenate([F, np.zeros(n)])
    res = lsq_linear(A, b, bounds=(np.zeros(n), ub[keep]), method=method, tol=tol,
                     max_iter=1000)  # BVLS's default cap (n) is hit on some 2-ball cases
    w = np.zeros(G.shape[1])
    w[keep] = np.clip(res.x, 0.0, ub[keep])
    return w


def cost(G: np.ndarray, F: np.ndarray, lam: float, w: np.ndarray) -> float:
    return float(np.sum((G @ w - F) ** 2) + lam * np.sum(w**2))


def time_ours(allocator: Allocator, problems, warm: bool = False) -> tuple[np.ndarray, list]:
    ts = np.empty(len(problems))
    results = []
    for i, (p, F, _, _) in enumerate(problems):
        t0 = time.perf_counter_ns()
        r = allocator.solve(p, F, warm_start=warm)
        ts[i] = (time.perf_counter_ns() - t0) * 1e-3
        results.append(r)
    return ts, results


def run(n_problems: int, seed: int) -> dict:
    coils = CoilArrayParams()
    model = field_model(coils)
    params = AllocationParams()
    lam = params.regularization
    allocator = Allocator(model, coils, params)
    problems = make_problems(n_problems, seed, 1, params.exclusion_radius_m, model.coil_xy,
                             model)

    # Warm up: JIT compile (or load the cache) and scipy's first-call costs.
    p0, F0, G0, ub0 = problems[0]
    for _ in range(3):
        allocator.solve(p0, F0, warm_start=False)
        allocator.solve(np.vstack([p0, -p0]), np.vstack([F0, F0]), warm_start=False)
        peer(G0, F0.ravel(), ub0, lam, "bvls")
        peer(G0, F0.ravel(), ub0, lam, "trf")

    t_ours, res_ours = time_ours(allocator, problems)
    t_bvls = np.empty(n_problems)
    t_trf = np.empty(n_problems)
    rel_bvls = np.empty(n_problems)
    rel_trf = np.empty(n_problems)
    rel_b12 = np.empty(n_problems)
    iters = np.array([r.iterations for r in res_ours])
    for i, (_, F, G, ub) in enumerate(problems):
        f = F.ravel()
        t0 = time.perf_counter_ns()
        w_b = peer(G, f, ub, lam, "bvls")
        t_bvls[i] = (time.perf_counter_ns() - t0) * 1e-3
        t0 = time.perf_counter_ns()
        w_t = peer(G, f, ub, lam, "trf")
        t_trf[i] = (time.perf_counter_ns() - t0) * 1e-3
        w_b12 = peer(G, f, ub, lam, "bvls", tol=1e-12)
        J = cost(G, f, lam, res_ours[i].weights)
        for w_ref, rel in ((w_b, rel_bvls), (w_t, rel_trf), (w_b12, rel_b12)):
            J_ref = cost(G, f, lam, w_ref)
            rel[i] = (J - J_ref) / J_ref if J_ref > 0 else J

    # Two balls (joint problem, exclusion r_c/5 as in Sec 5.7).
    two = make_problems(n_problems, seed + 1, 2, coils.coil_radius_m / 5, model.coil_xy,
                        model)
    alloc2 = Allocator(model, coils, AllocationParams(exclusion_radius_m=coils.coil_radius_m / 5))
    alloc2.solve(two[0][0], two[0][1])
    t_two, res_two = time_ours(alloc2, two)
    rel_two = np.empty(n_problems)
    t_two_bvls = np.empty(n_problems)
    for i, (_, F, G, ub) in enumerate(two):
        f = F.ravel()
        t0 = time.perf_counter_ns()
        w_b = peer(G, f, ub, alloc2.params.regularization, "bvls")
        t_two_bvls[i] = (time.perf_counter_ns() - t0) * 1e-3
        J_ref = cost(G, f, lam, w_b)
        rel_two[i] = (cost(G, f, lam, res_two[i].weights) - J_ref) / J_ref if J_ref > 0 else 0

    # Slowly moving sequence at 270 Hz: warm vs cold start.
    t = np.arange(n_problems) / 270.0
    seq = [(np.array([[0.03 * math.cos(10 * tk), 0.03 * math.sin(10 * tk)]]),
            np.array([[0.15 * math.cos(3 * tk + 1), 0.15 * math.sin(3 * tk + 1)]]), None, None)
           for tk in t]
    allocator.reset()
    t_warm, r_warm = time_ours(allocator, seq, warm=True)
    t_cold_seq, r_cold = time_ours(allocator, seq, warm=False)
    warm_cold_diff = max(float(np.max(np.abs(a.weights - b.weights)))
                         for a, b in zip(r_warm, r_cold, strict=True))

    # Ridge bias in the controller's range.
    bias = []
    allocator.reset()
    for p, F, _, _ in problems:
        n = np.linalg.norm(F)
        bias.append(allocator.solve(p, F * min(1.0, 0.2 / n) if n > 0 else F).residual_n[0])
    bias = np.array(bias) * 1e6

    ours_med = float(np.median(t_ours))
    bvls_med = float(np.median(t_bvls))
    return {
        "problems": n_problems,
        "seed": seed,
        "regularization": lam,
        "ours_median_us": ours_med,
        "ours_p99_us": float(np.percentile(t_ours, 99)),
        "ours_iterations_median": float(np.median(iters)),
        "ours_iterations_max": int(iters.max()),
        "lsq_linear_median_us": bvls_med,
        "lsq_linear_method": "bvls",
        "lsq_linear_tol": PEER_TOL,
        "speedup": bvls_med / ours_med,
        "max_rel_cost_diff": float(np.max(np.abs(rel_bvls))),
        "min_signed_rel_cost_diff": float(np.min(rel_bvls)),
        "max_rel_cost_diff_bvls_tol1e-12": float(np.max(np.abs(rel_b12))),
        "min_signed_rel_cost_diff_bvls_tol1e-12": float(np.min(rel_b12)),
        "lsq_linear_trf_median_us": float(np.median(t_trf)),
        "speedup_trf": float(np.median(t_trf)) / ours_med,
        "max_rel_cost_diff_trf": float(np.max(np.abs(rel_trf))),
        "ours_2ball_median_us": float(np.median(t_two)),
        "lsq_linear_2ball_median_us": float(np.median(t_two_bvls)),
        "max_rel_cost_diff_2ball": float(np.max(np.abs(rel_two))),
        "ours_warm_median_us": float(np.median(t_warm)),
        "ours_cold_sequence_median_us": float(np.median(t_cold_seq)),
        "warm_iterations_mean": float(np.mean([r.iterations for r in r_warm])),
        "cold_iterations_mean": float(np.mean([r.iterations for r in r_cold])),
        "warm_vs_cold_max_weight_diff": warm_cold_diff,
        "bias_0p2N_median_uN": float(np.median(bias)),
        "bias_0p2N_p999_uN": float(np.percentile(bias, 99.9)),
        "bias_0p2N_max_uN": float(np.max(bias)),
        "all_converged": bool(all(r.converged for r in res_ours + res_two + r_warm)),
    }


def make_problems_16x16(n: int, seed: int, coils: CoilArrayParams, model, radius: float,
                        n_balls: int = 4) -> list:
    """Four balls anywhere over a 16 x 16 array, forces from the coils near each ball.

    w* is random (as in :func:`make_problems`) on the coils within 2.5 pitches of a
    ball -- the forces a controller asks for; every coil of the array stays a
    variable of both solvers.
    """
    rng = np.random.default_rng(seed)
    half = 0.5 * coils.cols * coils.pitch_m - 0.5 * coils.pitch_m
    k = coils.n_coils
    out = []
    for _ in range(n):
        p = rng.uniform(-half, half, (n_balls, 2))
        G = gain_matrix(model, p)
        d = np.linalg.norm(model.coil_xy[None, :, :] - p[:, None, :], axis=-1)
        ub = np.where((d < radius).any(axis=0), 0.0, 1.0)
        near = d.min(axis=0) < 2.5 * coils.pitch_m
        w_star = ub * near * rng.uniform(0, 1, k) * (rng.uniform(0, 1, k)
                                                     < rng.uniform(0.1, 1.0))
        out.append((p, (G @ w_star).reshape(n_balls, 2), G, ub))
    return out


def run_16x16(n_problems: int, n_peer: int, seed: int) -> dict:
    """Four balls on a 16 x 16 array (256 coils, exclusion r_c/5), ours against bvls.

    The peer (bvls on 256 columns) takes 0.4-30 s per problem here, so it runs on
    the first ``n_peer`` problems; ours on all of them.
    """
    coils = CoilArrayParams(rows=16, cols=16)
    model = field_model(coils)
    params = AllocationParams(exclusion_radius_m=coils.coil_radius_m / 5)
    lam = params.regularization
    allocator = Allocator(model, coils, params)
    problems = make_problems_16x16(n_problems, seed + 3, coils, model, params.exclusion_radius_m)
    for _ in range(3):
        allocator.solve(problems[0][0], problems[0][1], warm_start=False)
    t_ours, res = time_ours(allocator, problems)
    t_peer = np.empty(min(n_peer, n_problems))
    rel = np.empty(t_peer.size)
    for i in range(t_peer.size):
        _, F, G, ub = problems[i]
        f = F.ravel()
        t0 = time.perf_counter_ns()
        w_b = peer(G, f, ub, lam, "bvls")
        t_peer[i] = (time.perf_counter_ns() - t0) * 1e-3
        J_ref = cost(G, f, lam, w_b)
        rel[i] = (cost(G, f, lam, res[i].weights) - J_ref) / J_ref if J_ref > 0 else 0.0
    iters = np.array([r.iterations for r in res])
    return {"problems_16x16_4ball": n_problems, "peer_problems_16x16_4ball": int(t_peer.size),
            "ours_16x16_4ball_median_us": float(np.median(t_ours)),
            "ours_16x16_4ball_p99_us": float(np.percentile(t_ours, 99)),
            "ours_16x16_4ball_iterations_max": int(iters.max()),
            "lsq_linear_16x16_4ball_median_us": float(np.median(t_peer)),
            "speedup_16x16_4ball": float(np.median(t_peer) / np.median(t_ours)),
            "max_rel_cost_diff_16x16_4ball": float(np.max(np.abs(rel))),
            "min_signed_rel_cost_diff_16x16_4ball": float(np.min(rel)),
            "all_converged_16x16_4ball": bool(all(r.converged for r in res))}


SWEEP_LAMBDAS = (1e-10, 1e-8, 1e-7, 1e-6, 1e-5, 1e-4)


def lam_sweep(n_problems: int, seed: int) -> dict:
    """Force error and ||w|| vs lam for reachable forces scaled into |F| <= 0.2 N."""
    coils = CoilArrayParams()
    model = field_model(coils)
    problems = make_problems(n_problems, seed + 2, 1, coils.coil_radius_m, model.coil_xy,
                             model)
    out = {}
    for lam in SWEEP_LAMBDAS:
        err = np.empty(n_problems)
        wn = np.empty(n_problems)
        for i, (_, F, G, ub) in enumerate(problems):
            f = F.ravel()
            n = np.linalg.norm(f)
            if n > 0.2:
                f = f * (0.2 / n)
            w, _, _ = solve_box_ridge(G, f, lam, ub)
            err[i] = np.linalg.norm(G @ w - f)
            wn[i] = np.linalg.norm(w)
        out[f"{lam:.0e}"] = {"bias_median_uN": float(np.median(err) * 1e6),
                             "bias_p999_uN": float(np.percentile(err, 99.9) * 1e6),
                             "bias_max_uN": float(err.max() * 1e6),
                             "weight_norm_mean": float(wn.mean())}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--problems", type=int, default=1000, help="number of random problems")
    ap.add_argument("--seed", type=int, default=0, help="random seed")
    ap.add_argument("--sweep", type=int, default=0, metavar="N",
                    help="also sweep lam over N controller-range problems (0: off)")
    ap.add_argument("--problems-16x16", type=int, default=300, metavar="N",
                    help="4-ball problems on a 16 x 16 array (0: skip)")
    ap.add_argument("--peer-16x16", type=int, default=20, metavar="N",
                    help="of which the first N also through bvls (slow: seconds each)")
    args = ap.parse_args()
    if args.problems < 1:
        ap.error(f"--problems must be >= 1, got {args.problems}")
    out = run(args.problems, args.seed)
    if args.problems_16x16 > 0:
        out.update(run_16x16(args.problems_16x16, max(1, args.peer_16x16), args.seed))
    if args.sweep > 0:
        out["lam_sweep"] = lam_sweep(args.sweep, args.seed)
    if args.json:
        print(json.dumps(out))
        return
    width = max(len(k) for k in out)
    for k, v in out.items():
        if isinstance(v, dict):
            print(k)
            for lam, row in v.items():
                print(f"  lam {lam}: " + ", ".join(f"{a} {b:.4g}" for a, b in row.items()))
        else:
            print(f"{k:<{width}}  {v:.4g}" if isinstance(v, float) else f"{k:<{width}}  {v}")
    ok = out["max_rel_cost_diff"] < 1e-6 and out["speedup"] >= 10
    print(f"requirement (max_rel_cost_diff < 1e-6, speedup >= 10): {'met' if ok else 'NOT met'}")


if __name__ == "__main__":
    main()
