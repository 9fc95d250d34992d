"""Batched throughput of every shipped scenario structure, against simulate() in processes.

For each shipped scenario (the rendered ones excepted: they run one by one,
every frame rendered and measured), ``--members`` members that differ in their
seed (camera noise, and whatever the scenario draws), each the scenario's own
duration:

* ours: one ``magman.batch.simulate_batch(members)`` call, timed whole (the
  members' arrays, the compiled loop on all cores, the result objects), best
  of ``--repeats``;
* peer: the same members through ``simulate()`` in a pool of one worker
  process per core (the strongest way to run them without the batched loop on
  this machine: each ``simulate()`` runs the one-member compiled loop, made
  ready before anything is timed; ``peer_engine`` says so), timed from
  submitting to the last result, best of ``--repeats``.

Both sides keep every member's histories.  ``fallback`` counts the members
``simulate_batch`` ran tick by tick instead (another structure, or the nominal
path left); ``identical`` counts the members whose positions equal their own
``simulate()``'s bit for bit (the first ``--check`` members).  Kernels are
compiled (or loaded) before anything is timed.

    python benchmarks/structures.py [--members 20] [--repeats 5] [--check 3]
                                    [--only NAME ...] [--json]
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import sys
import time

import numpy as np

from batched import _run_one as _positions  # the pool worker: positions travel back

GOAL = 1500.0
"""Issue 21's floor for every structure but the demo [ball-seconds per wall second, 2 cores]."""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--members", type=int, default=20, help="members per structure")
    ap.add_argument("--repeats", type=int, default=5,
                    help="passes per side (best reported; a structure takes about 0.2 s, so "
                         "a one-off stall of the VM would otherwise decide its figure)")
    ap.add_argument("--check", type=int, default=3, help="members compared bit for bit")
    ap.add_argument("--only", nargs="*", help="scenario names (default: all shipped)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args()
    if args.members < 1 or args.repeats < 1 or args.check < 0:
        print("error: --members and --repeats must be >= 1, --check >= 0", file=sys.stderr)
        sys.exit(2)

    from magman import loop_cache
    from magman.batch import simulate_batch
    from magman.runs import builtin_scenario_names
    from magman.scenario import builtin_scenario
    from magman.simulation import simulate
    from magman.warmup import warm_up_compiled

    # the peer at its strongest: simulate() runs the one-member compiled loop (the same
    # kernel for every structure), not tick by tick
    warm_up_compiled()
    peer_engine = "compiled" if loop_cache.ready() else "objects (the compiled loop not ready)"
    names = args.only or [n for n in builtin_scenario_names() if not n.endswith("_rendered")]
    n_proc = os.cpu_count() or 1
    ctx = multiprocessing.get_context("fork" if os.name == "posix" else "spawn")
    rows = []
    with ctx.Pool(n_proc) as pool:
        for name in names:
            base = builtin_scenario(name)
            ms = [base.replace(seed=base.seed + i) for i in range(args.members)]
            simulate_batch([m.replace(duration_s=0.1) for m in ms[:2]])  # kernels ready
            pool.map(_positions, [ms[0].replace(duration_s=0.1)] * n_proc)
            walls, res = [], None
            for _ in range(args.repeats):
                res = None
                t0 = time.perf_counter()
                res = simulate_batch(ms)
                walls.append(time.perf_counter() - t0)
            ball_s = sum(r.duration_s * r.positions.shape[1] for r in res)
            peer = []
            for _ in range(args.repeats):
                t1 = time.perf_counter()
                pool.map(_positions, ms, chunksize=1)
                peer.append(time.perf_counter() - t1)
            identical = sum(np.array_equal(simulate(m).positions, r.positions, equal_nan=True)
                            for m, r in zip(ms[:args.check], res.results, strict=False))
            rate, peer_rate = ball_s / min(walls), ball_s / min(peer)
            rows.append({"scenario": name, "members": len(ms), "balls": base.initial.n_balls,
                         "coils": base.platform.coils.n_coils, "ball_seconds": ball_s,
                         "ball_seconds_per_wall_second": rate,
                         "processes_ball_seconds_per_wall_second": peer_rate,
                         "speedup_vs_processes": rate / peer_rate,
                         "fallback": len(res.fallback),
                         "fallback_reasons": sorted(set(res.fallback.values()))[:3],
                         "identical": identical, "checked": min(args.check, len(ms)),
                         "meets_goal": rate >= GOAL})
            if not args.json:
                r = rows[-1]
                print(f"{name:28s} {rate:8.0f} ball-s/s  processes {peer_rate:7.0f}  "
                      f"x{r['speedup_vs_processes']:.1f}  fallback {r['fallback']}/{len(ms)}  "
                      f"identical {identical}/{r['checked']}"
                      f"{'' if r['meets_goal'] else f'  (below {GOAL:.0f})'}", flush=True)
    slow = min(rows, key=lambda r: r["ball_seconds_per_wall_second"])
    out = {"goal_ball_seconds_per_wall_second": GOAL, "cpus": n_proc, "structures": rows,
           "peer_engine": peer_engine,
           "n_structures": len(rows), "n_meeting_goal": sum(r["meets_goal"] for r in rows),
           "min_scenario": slow["scenario"],
           "min_ball_seconds_per_wall_second": slow["ball_seconds_per_wall_second"],
           "min_speedup_vs_processes": slow["speedup_vs_processes"],
           "fallback_total": sum(r["fallback"] for r in rows),
           "identical_total": sum(r["identical"] for r in rows),
           "checked_total": sum(r["checked"] for r in rows),
           "measures": "ball-seconds simulated per wall second of the whole simulate_batch call "
                       "vs simulate() of the same members in one process per core; best of "
                       "--repeats"}
    if args.json:
        print(json.dumps(out))


if __name__ == "__main__":
    main()
