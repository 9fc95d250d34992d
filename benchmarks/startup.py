"""Start-up of the command line and of a second ``magman demo``, beside their floors.

Each command runs as a whole process ``--runs`` times after one warm-up run (which
also fills numba's kernel cache); the median wall time and CPU time (user + sys
of the process and its children) are printed with the ratio to a peer that does
the least the command must do:

* ``magman --help``, ``magman --version`` against ``python -c pass`` (the
  interpreter alone);
* ``magman demo --out DIR --json`` (20 s simulated, figures, saved series)
  against ``python -c "import numpy, numba, matplotlib.figure"`` (the libraries
  any run that computes and draws must load).

Then the phases of a second demo by wall time, in a fresh interpreter that does
what ``magman demo`` does (imports; the drawing processes forked; kernel load;
the closed loop, also per control tick; figures handed over; series written;
figures waited for), the median over ``--runs`` runs, and the phases by CPU
time without the drawing processes (imports, kernel load, the loop, figures
drawn in-process, files).  The machine's load average is printed: on a loaded
2-core machine the wall times are longer, never the CPU times much.
Usage: ``python benchmarks/startup.py [--runs N] [--json]``.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time

PY = sys.executable


def _magman(*args: str) -> list[str]:
    return [PY, "-m", "magman.cli", *args]


def measure(cmd: list[str], runs: int) -> dict[str, float]:
    """Median wall and CPU seconds of ``cmd`` over ``runs`` runs after one warm-up."""
    subprocess.run(cmd, capture_output=True, check=True)
    walls, cpus = [], []
    for _ in range(runs):
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        subprocess.run(cmd, capture_output=True, check=True)
        walls.append(time.perf_counter() - t0)
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpus.append(after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime)
    return {"wall_s": statistics.median(walls), "cpu_s": statistics.median(cpus),
            "wall_min_s": min(walls), "wall_max_s": max(walls)}


def phases() -> dict[str, float]:
    """CPU seconds of each phase of a demo, in a fresh interpreter."""
    code = r"""
import json, time
t = [time.process_time()]
def mark(): t.append(time.process_time())
import numpy, numba; mark()
import magman
sc = magman.builtin_scenario("natural_oscillation"); mark()
from magman.warmup import warm_up
warm_up(sc); mark()
r = magman.simulate(sc); mark()
import magman.plotting; mark()
import tempfile
d = tempfile.mkdtemp()
r.plot(d); mark()
magman.save_run(r, d); mark()
names = ["numpy_numba", "scenario", "kernel_load", "loop", "matplotlib", "figures_parent",
         "save_run"]
print(json.dumps({n: b - a for n, a, b in zip(names, t, t[1:])}))
"""
    out = subprocess.run([PY, "-c", code], capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


_DEMO_WALL = r"""
import json, time
t0 = time.perf_counter()
t = {}
import magman.cli, magman.commands.simulate  # what the command imports first
from magman.scenario import builtin_scenario
from magman.figure_workers import start_figure_workers
from magman.runs import save_run
from magman.simulation import simulate
from magman.warmup import warm_up
t["imports"] = time.perf_counter() - t0
sc = builtin_scenario("natural_oscillation")
a = time.perf_counter(); workers = start_figure_workers()
t["fork_workers"] = time.perf_counter() - a
a = time.perf_counter(); warm_up(sc); t["kernel_load"] = time.perf_counter() - a
a = time.perf_counter(); r = simulate(sc); t["loop"] = time.perf_counter() - a
us = r.wall_time_s / max(r.ticks - 12, 1) * 1e6
import sys, tempfile
d = tempfile.mkdtemp()
a = time.perf_counter(); workers.submit(r, d); t["submit"] = time.perf_counter() - a
a = time.perf_counter(); save_run(r, d); t["save_run"] = time.perf_counter() - a
a = time.perf_counter(); workers.wait(); t["figures_wait"] = time.perf_counter() - a
t["total_in_process"] = time.perf_counter() - t0
print(json.dumps({"wall_s": t, "loop_us_per_tick": us, "parent_cpu_s": time.process_time(),
                  "parent_imported_matplotlib": "matplotlib" in sys.modules}))
"""


def demo_wall_phases(runs: int) -> dict[str, object]:
    """Median wall time of each phase of a second demo, in fresh interpreters."""
    rows = []
    for _ in range(runs):
        out = subprocess.run([PY, "-c", _DEMO_WALL], capture_output=True, text=True,
                             check=True)
        rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
    names = list(rows[0]["wall_s"])
    return {"wall_s": {n: statistics.median(r["wall_s"][n] for r in rows) for n in names},
            "loop_us_per_tick": statistics.median(r["loop_us_per_tick"] for r in rows),
            "parent_cpu_s": statistics.median(r["parent_cpu_s"] for r in rows),
            "parent_imported_matplotlib": any(r["parent_imported_matplotlib"] for r in rows)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5, help="counted runs per command (default 5)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args()
    out_dir = tempfile.mkdtemp(prefix="magman-startup-")
    cases = {
        "help": (_magman("--help"), [PY, "-c", "pass"]),
        "version": (_magman("--version"), [PY, "-c", "pass"]),
        "demo": (_magman("demo", "--out", out_dir, "--json"),
                 [PY, "-c", "import numpy, numba, matplotlib.figure"]),
    }
    # the one-kernel loop a second demo runs, compiled now if it is not yet (what the
    # first demo starts in the background: magman.loop_cache)
    t0 = time.perf_counter()
    subprocess.run([PY, "-m", "magman.warmup", "--compiled-loop"], check=True)
    ready_s = time.perf_counter() - t0
    res: dict[str, dict] = {"cpus": os.cpu_count(), "load_1min": os.getloadavg()[0],
                            "compiled_loop_ready_s": ready_s}
    for name, (cmd, peer) in cases.items():
        ours, floor = measure(cmd, args.runs), measure(peer, args.runs)
        res[name] = {**ours, "peer": " ".join(peer[1:]), "peer_wall_s": floor["wall_s"],
                     "peer_cpu_s": floor["cpu_s"],
                     "wall_ratio_to_peer": ours["wall_s"] / floor["wall_s"]}
    res["second_demo_wall_median_s"] = res["demo"]["wall_s"]
    res["demo_phases_wall"] = demo_wall_phases(args.runs)
    res["demo_phases_cpu_s"] = phases()
    res["load_1min_after"] = os.getloadavg()[0]
    if args.json:
        print(json.dumps(res))
        return 0
    print(f"{res['cpus']} CPUs, load {res['load_1min']:.1f}; medians of {args.runs} runs")
    for name in cases:
        r = res[name]
        print(f"  {name:<8} wall {r['wall_s']:6.3f} s  cpu {r['cpu_s']:6.3f} s   "
              f"peer ({r['peer']}) wall {r['peer_wall_s']:6.3f} s  "
              f"ratio {r['wall_ratio_to_peer']:5.2f}")
    w = res["demo_phases_wall"]
    print(f"  second demo: median wall {res['second_demo_wall_median_s']:.2f} s; phases "
          "(wall s, median): " + ", ".join(f"{k} {v:.2f}" for k, v in w["wall_s"].items())
          + f"; loop {w['loop_us_per_tick']:.0f} us per tick; the parent's CPU time "
          f"{w['parent_cpu_s']:.2f} s")
    print("  demo phases (cpu s): " + ", ".join(f"{k} {v:.2f}"
                                                for k, v in res["demo_phases_cpu_s"].items()))
    print(f"  load {res['load_1min_after']:.1f} at the end")
    return 0


if __name__ == "__main__":
    sys.exit(main())
