"""Stalls at start-up: ``magman run`` against the twin, many times in a row.

Each run is a whole ``magman run SCENARIO --twin HOST:PORT --duration 2 --json``
process (interpreter, imports, numba's cache, warm-up, devices, 540 ticks), as
an operator starts it.  Its report gives the largest step latency (woken to
command sent) over the first 300 ticks, ``first_300_ticks_max_step_latency_s``;
the script prints the distribution over the runs (min, median, p90, max), how
many are under 5 ms, and side by side:

* the same runs' largest step latency *after* the first 300 ticks (the loop
  once warm: a start-up without stalls is no worse than that);
* with ``--peer-src DIR``, the same runs with another source tree's code (e.g.
  ``git archive <commit> src | tar -x -C /tmp/base`` for the code before a
  change), alternated run by run with this tree's so that both see the same
  machine.  An older tree's report may lack the figure, so peer runs add
  ``--record`` and the figure is computed from the recording's stamps (the
  recorder works after the command is sent, outside the step latency).

By default every run gets a fresh twin (``magman twin serve``); ``--one-twin``
serves all runs from one twin (a device that stays powered between runs).
Before the timed runs each tree does one untimed run, which fills numba's
cache.  Watchdog overruns (exit code 1) and failed runs are counted, not fatal.

    python benchmarks/startup_stalls.py [--runs 30] [--json] [--one-twin] [--peer-src DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

SRC = str(Path(__file__).resolve().parents[1] / "src")
FIRST = 300
LIMIT_S = 5e-3


def magman(src: str, *args: str) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=src + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.Popen([sys.executable, "-m", "magman.cli", *args], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Twin:
    """``magman twin serve`` in its own process (this tree's code)."""

    def __init__(self, scenario: str, duration_s: float) -> None:
        self.port = free_port()
        self.proc = magman(SRC, "twin", "serve", scenario, "--port", str(self.port),
                           "--duration", str(duration_s), "--json")
        line = self.proc.stderr.readline()
        if "serving" not in line:
            self.proc.kill()
            raise RuntimeError(f"twin did not start: {line}{self.proc.stderr.read()}")

    def stop(self) -> dict:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        out, err = self.proc.communicate(timeout=60)
        return json.loads(out) if out.strip() else {"error": err.strip()[-300:]}


def one_run(src: str, scenario: str, port: int, duration: float, record: str | None) -> dict:
    """One ``magman run``; its figures (from the report, or from the recording)."""
    extra = ("--record", record) if record else ()
    t0 = time.perf_counter()
    p = magman(src, "run", scenario, "--twin", f"127.0.0.1:{port}", "--duration", str(duration),
               "--json", *extra)
    out, err = p.communicate(timeout=300)
    wall = time.perf_counter() - t0
    if p.returncode not in (0, 1) or not out.strip():
        raise RuntimeError(f"magman run exit {p.returncode}: {err.strip()[-500:]}")
    rep = json.loads(out)
    r = {"exit": p.returncode, "wall_s": wall,
         "first": rep.get(f"first_{FIRST}_ticks_max_step_latency_s"),
         "after": rep.get(f"after_first_{FIRST}_ticks_max_step_latency_s"),
         "overruns": rep.get("watchdog_overruns"), "ticks": rep.get("ticks"),
         "sched_fifo_granted": rep.get("sched_fifo_granted", "scheduler?"),
         "memory_locked": rep.get("memory_locked"), "scheduler": rep.get("scheduler")}
    if record:
        d = np.load(Path(record).with_suffix(".npz"))
        lat = d["stamp_sent_s"] - d["stamp_woken_s"]
        r["first"] = float(lat[:FIRST].max())
        r["after"] = float(lat[FIRST:].max()) if lat.size > FIRST else None
        r["argmax_first"] = int(np.argmax(lat[:FIRST]))
    return r


def distribution(values: list[float]) -> dict:
    a = np.asarray([v for v in values if v is not None], dtype=float)
    if not a.size:
        return {}
    return {"n": int(a.size), "min_s": float(a.min()), "median_s": float(np.median(a)),
            "p90_s": float(np.percentile(a, 90)), "max_s": float(a.max()),
            "under_5ms": int(np.sum(a < LIMIT_S))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=30, help="timed runs per tree (30)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--scenario", default="natural_oscillation")
    ap.add_argument("--duration", type=float, default=2.0, help="run time of each run [s]")
    ap.add_argument("--one-twin", action="store_true", help="one twin serves every run")
    ap.add_argument("--peer-src", metavar="DIR", help="another tree's src/ to run alternately")
    args = ap.parse_args()

    trees = {"this": SRC}
    if args.peer_src:
        trees["peer"] = str(Path(args.peer_src).resolve())
    runs: dict[str, list[dict]] = {k: [] for k in trees}
    tmp = tempfile.TemporaryDirectory()
    res: dict = {"scenario": args.scenario, "duration_s": args.duration, "runs": args.runs,
                 "one_twin": args.one_twin, "cpus": os.cpu_count(),
                 "loadavg_start": os.getloadavg(), "trees": trees}
    shared = Twin(args.scenario, 10 * 3600) if args.one_twin else None
    t0 = time.perf_counter()

    def run(tree: str, i: int) -> dict:
        rec = str(Path(tmp.name) / f"{tree}{i}.mcap") if tree == "peer" else None
        twin = shared or Twin(args.scenario, args.duration + 60)
        try:
            return one_run(trees[tree], args.scenario, twin.port, args.duration, rec)
        except RuntimeError as exc:  # counted: e.g. a second run against one powered twin
            return {"error": str(exc), "exit": None, "first": None, "after": None,
                    "overruns": None, "wall_s": 0.0, "sched_fifo_granted": None,
                    "memory_locked": None}
        finally:
            if shared is None:
                twin.stop()

    try:
        for tree in trees:  # untimed: numba's cache
            run(tree, -1)
        for i in range(args.runs):
            for tree in trees:
                r = run(tree, i)
                runs[tree].append(r)
                if "error" in r:  # progress on stderr (the JSON goes to stdout)
                    print(f"{tree:>4} run {i + 1:>2}: {r['error']}", file=sys.stderr, flush=True)
                else:
                    print(f"{tree:>4} run {i + 1:>2}: first {FIRST} ticks max "
                          f"{1e3 * r['first']:7.3f} ms, after {1e3 * (r['after'] or 0):6.3f} ms,"
                          f" overruns {r['overruns']}, exit {r['exit']}", file=sys.stderr,
                          flush=True)
    finally:
        if shared is not None:
            res["twin"] = {k: v for k, v in shared.stop().items() if k != "truth"}
        tmp.cleanup()
    res["wall_s"] = time.perf_counter() - t0
    res["loadavg_end"] = os.getloadavg()
    for tree, rs in runs.items():
        res[tree] = {
            f"first_{FIRST}_ticks_max_step_latency": distribution([r["first"] for r in rs]),
            f"after_first_{FIRST}_ticks_max_step_latency": distribution([r["after"] for r in rs]),
            "watchdog_overruns": sum(r["overruns"] or 0 for r in rs),
            "failed_runs": sum("error" in r for r in rs),
            "errors": sorted({r["error"] for r in rs if "error" in r})[:3],
            "exit_codes": sorted({r["exit"] for r in rs if r["exit"] is not None}),
            "sched_fifo_granted": sorted({str(r["sched_fifo_granted"]) for r in rs}),
            "memory_locked": sorted({str(r["memory_locked"]) for r in rs}),
            "run_wall_s_median": statistics.median(r["wall_s"] for r in rs),
            "per_run_first_s": [r["first"] for r in rs]}
    ok = res["this"][f"first_{FIRST}_ticks_max_step_latency"]
    res["check"] = {f"all {args.runs} runs under 5 ms": ok.get("under_5ms") == args.runs}
    if args.json:
        print(json.dumps(res))
        return
    print(f"\n{args.runs} runs of magman run {args.scenario} --duration {args.duration:g} "
          f"({'one twin' if args.one_twin else 'a fresh twin each'}), "
          f"{os.cpu_count()} CPUs, load {res['loadavg_start'][0]:.2f} -> "
          f"{res['loadavg_end'][0]:.2f}")
    print(f"{'largest step latency [ms]':<40} {'min':>7} {'median':>7} {'p90':>7} {'max':>7} "
          f"{'<5 ms':>6}")
    for tree in trees:
        for part in ("first", "after_first"):
            d = res[tree][f"{part}_{FIRST}_ticks_max_step_latency"]
            if not d:
                continue
            label = f"{tree}: {'first' if part == 'first' else 'after the first'} {FIRST} ticks"
            print(f"{label:<40} {1e3 * d['min_s']:7.3f} {1e3 * d['median_s']:7.3f} "
                  f"{1e3 * d['p90_s']:7.3f} {1e3 * d['max_s']:7.3f} "
                  f"{d['under_5ms']:>3}/{d['n']}")
        if res[tree]["failed_runs"]:
            print(f"{tree}: {res[tree]['failed_runs']} runs failed: {res[tree]['errors']}")
        print(f"{tree}: watchdog overruns {res[tree]['watchdog_overruns']}, exit codes "
              f"{res[tree]['exit_codes']}, SCHED_FIFO {res[tree]['sched_fifo_granted']}, "
              f"memory locked {res[tree]['memory_locked']}")
    for k, v in res["check"].items():
        print(f"{k}: {'yes' if v else 'NO'}")


if __name__ == "__main__":
    main()
