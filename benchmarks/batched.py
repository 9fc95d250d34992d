"""Throughput of the batched closed loop against the same members run through simulate().

Members: the demo scenario (``natural_oscillation``, one 110 g ball, 20 s), each
with its own noise seed and its own friction b ~ U(0.05, 0.2), coil-model
error factor ~ U(0.8, 1.2) and tilt ~ U(0, 1) deg.  Both sides keep every
member's full histories (what a sweep needs for its metrics).

* ours: one ``magman.batch.simulate_batch(members)`` call, timed whole
  (building the members' arrays, the compiled loop on all cores, the result
  objects), ``--repeats`` times;
* sequential peer: the first ``--sequential`` members (default 20; ``all``)
  through ``simulate()`` one after another, each call timed whole, the pass
  ``--repeats`` times;
* processes peer: the same members through ``simulate()`` in a pool of one
  worker process per core (what ``magman sweep --scheduler processes`` did
  before the batched loop), timed from submitting to the last result,
  ``--repeats`` times.

Each side's headline is its best pass (the least disturbed by other load on
the machine, as ``timeit`` reports); the medians are printed beside them.

``max_member_deviation_m`` is the largest |position| difference of any
checked member at any tick between the batch and its own ``simulate()`` run
(the batch is meant to be bit-identical: 0); ``identical_members`` counts the
members whose every history is equal.  Kernels are compiled (or loaded)
before anything is timed.

    python benchmarks/batched.py [--batch-size 1000] [--duration 20] [--sequential 20]
                                 [--repeats 3] [--json]
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import sys
import time

import numpy as np


def members(n: int, duration_s: float, seed: int) -> list:
    """The benchmark's members (see the module docstring)."""
    import copy

    from magman.scenario import scenario_from_dict
    from magman.sweep import SCENARIO_DIR, load_scenario_data

    base = load_scenario_data("natural_oscillation", SCENARIO_DIR)
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        d = copy.deepcopy(base)
        d["seed"], d["duration_s"] = seed + i, duration_s
        d["plant"].update(friction_b=float(rng.uniform(0.05, 0.2)),
                          coil_coefficient_factor=float(rng.uniform(0.8, 1.2)),
                          tilt_deg=float(rng.uniform(0.0, 1.0)))
        out.append(scenario_from_dict(d))
    return out


def _run_one(scenario):  # a pool worker: the positions only travel back
    from magman.simulation import simulate

    return simulate(scenario).positions


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch-size", type=int, default=1000, help="members (default 1000)")
    ap.add_argument("--duration", type=float, default=20.0, help="simulated s per member")
    ap.add_argument("--sequential", default="20",
                    help="members also run through simulate(): a number or 'all'")
    ap.add_argument("--seed", type=int, default=1, help="first member's seed")
    ap.add_argument("--repeats", type=int, default=3, help="passes of each side (best reported)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args()
    if args.batch_size < 1 or not args.duration > 0 or args.repeats < 1:
        print("error: --batch-size and --repeats must be >= 1 and --duration > 0",
              file=sys.stderr)
        sys.exit(2)
    n_seq = args.batch_size if args.sequential == "all" else int(args.sequential)
    n_seq = max(1, min(n_seq, args.batch_size))

    import numba

    from magman.batch import simulate_batch
    from magman.simulation import simulate
    from magman.warmup import warm_up, warm_up_batch

    ms = members(args.batch_size, args.duration, args.seed)
    warm_up(ms[0])
    warm_up_batch(parallel=True)

    walls, kernels = [], []
    res = None
    for _ in range(args.repeats):
        res = None  # one pass's histories (1.5 GB for the default) in memory at a time
        t0 = time.perf_counter()
        res = simulate_batch(ms)
        walls.append(time.perf_counter() - t0)
        kernels.append(res.kernel_wall_time_s)
    wall = min(walls)
    ball_s = sum(r.duration_s * r.positions.shape[1] for r in res)

    dev, identical, seq_walls, seq_ball_s = 0.0, 0, [], 0.0
    fields = ("positions", "velocities", "estimates", "measured", "force_desired",
              "force_model", "force_plant", "activations")
    for rep in range(args.repeats):
        seq_wall = 0.0
        for m, r in zip(ms[:n_seq], res.results[:n_seq], strict=True):
            t1 = time.perf_counter()
            q = simulate(m)
            seq_wall += time.perf_counter() - t1
            if rep:
                continue
            seq_ball_s += q.duration_s * q.positions.shape[1]
            if q.positions.shape == r.positions.shape:
                dev = max(dev, float(np.max(np.abs(q.positions - r.positions), initial=0.0)))
            else:
                dev = float("inf")
            identical += all(np.array_equal(getattr(q, f), getattr(r, f), equal_nan=True)
                             for f in fields)
        seq_walls.append(seq_wall)
    seq_rate = seq_ball_s / min(seq_walls)

    n_proc = os.cpu_count() or 1
    ctx = multiprocessing.get_context("fork" if os.name == "posix" else "spawn")
    proc_walls = []
    with ctx.Pool(n_proc) as pool:
        pool.map(_run_one, [ms[0].replace(duration_s=0.1)] * n_proc)  # kernels loaded
        for _ in range(args.repeats):
            t2 = time.perf_counter()
            pos = pool.map(_run_one, ms[:n_seq], chunksize=1)
            proc_walls.append(time.perf_counter() - t2)
    proc_ball_s = sum(p.shape[0] * p.shape[1] for p in pos) / \
        ms[0].platform.rates.control_rate_hz
    proc_rate = proc_ball_s / min(proc_walls)

    rate = ball_s / wall
    out = {
        "scenario": "natural_oscillation", "seed": args.seed, "model": ms[0].model,
        "batch_size": args.batch_size, "duration_s": args.duration,
        "ball_seconds": ball_s, "wall_s": wall,
        "ball_seconds_per_wall_second": rate,
        "ball_seconds_per_wall_second_median": ball_s / float(np.median(walls)),
        "kernel_ball_seconds_per_wall_second": ball_s / min(kernels),
        "repeats": args.repeats,
        "batched_members": len(res.batched), "fallback_members": len(res.fallback),
        "threads": numba.get_num_threads(), "cpus": n_proc,
        "sequential_members": n_seq, "sequential_wall_s": min(seq_walls),
        "sequential_ball_seconds_per_wall_second": seq_rate,
        "sequential_ball_seconds_per_wall_second_median":
            seq_ball_s / float(np.median(seq_walls)),
        "speedup_vs_sequential": rate / seq_rate,
        "processes_ball_seconds_per_wall_second": proc_rate,
        "processes_ball_seconds_per_wall_second_median":
            proc_ball_s / float(np.median(proc_walls)),
        "speedup_vs_processes": rate / proc_rate,
        "max_member_deviation_m": dev, "identical_members": identical,
        "measures": "ball-seconds simulated per wall second of the whole call "
                    "(simulate_batch: build + compiled loop + results; simulate(): each call); "
                    "best of --repeats passes per side, medians beside",
    }
    if args.json:
        print(json.dumps(out))
        return
    print(f"batched loop, {args.batch_size} members x {args.duration:g} s of "
          f"natural_oscillation ({out['threads']} threads)")
    print(f"  ours        {rate:8.0f} ball-s per wall s  (best of {args.repeats}: {wall:.1f} s; "
          f"median {out['ball_seconds_per_wall_second_median']:.0f}; compiled loop alone "
          f"{out['kernel_ball_seconds_per_wall_second']:.0f}; fallbacks {len(res.fallback)})")
    print(f"  sequential  {seq_rate:8.1f} ball-s per wall s  (simulate(), {n_seq} members)"
          f"  -> x{rate / seq_rate:.1f}")
    print(f"  processes   {proc_rate:8.1f} ball-s per wall s  (simulate() in {n_proc} "
          f"processes)  -> x{rate / proc_rate:.1f}")
    print(f"  max member deviation {dev:.3g} m; {identical}/{n_seq} members identical")


if __name__ == "__main__":
    main()
