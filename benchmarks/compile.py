"""What the numba kernels cost to compile: how many, how long, against loading them cached.

Every hot path is a numba kernel compiled on first use and cached
(:mod:`magman.warmup`).  This benchmark builds the whole cache from nothing and
then loads it, side by side in one run:

* ours, compile: a fresh process with an empty ``NUMBA_CACHE_DIR`` runs
  ``magman.warmup.warm_up_all()`` (every shipped scenario on its plant model,
  the demo on both plant models, the batched loop, the one-member compiled
  loop, the batched vector env when gymnasium is installed), timed whole (wall
  and CPU of the process);
* peer, load: a second fresh process runs the same, now loading every kernel
  from that cache (what every later process pays).

``kernel_sets`` counts the numba dispatchers the cache holds (one index file
each: a kernel compiled separately, with its own copy of every function it
inlines), ``signatures`` their compiled type signatures (one object file
each).  The per-job wall times of the compiling run are printed as well, with
the signatures each job adds to the cache: a job that adds none runs entirely
on kernels an earlier job compiled.  ``jobs_compiling`` counts the jobs that add
any -- the sense of issue 19's "16 sets, for 13 scenarios", when every warm-up
job (13 scenarios, the demo on the other plant, the batched loop, the vector
env) compiled a set of its own.

    python benchmarks/compile.py [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

JOB = """
import contextlib, json, os, pathlib, sys
from magman.warmup import warm_up_all
cache = pathlib.Path(os.environ["NUMBA_CACHE_DIR"])
added = {}
@contextlib.contextmanager
def item(label):
    before = set(cache.rglob("*.nbc"))
    yield
    added[label] = len(set(cache.rglob("*.nbc")) - before)
times = warm_up_all(item=item)
json.dump({"jobs_s": times, "new_signatures": added}, sys.stdout)
"""
"""A fresh process's whole warm-up, with the signatures each job adds to the cache counted."""


def _run(cache: Path) -> dict:
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache), MAGMAN_BACKGROUND_COMPILE="0",
               XDG_CACHE_HOME=str(cache / "xdg"))
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", JOB], env=env, check=True,
                         capture_output=True, text=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    got = json.loads(out.stdout)
    return {"wall_s": round(wall, 2), "cpu_s": round(cpu, 2),
            "jobs_s": {k: round(v, 2) for k, v in got["jobs_s"].items()},
            "new_signatures": got["new_signatures"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="magman-numba-") as tmp:
        cache = Path(tmp)
        ours = _run(cache)
        sets = sorted({p.stem.rsplit("-", 1)[0] for p in cache.rglob("*.nbi")})
        n_sig = len(list(cache.rglob("*.nbc")))
        peer = _run(cache)
    compiling = [k for k, v in ours["new_signatures"].items() if v > 0]
    result = {"kernel_sets": len(sets), "signatures": n_sig, "compile": ours,
              "warm_up_jobs": len(ours["jobs_s"]), "jobs_compiling": len(compiling),
              "load_cached": peer,
              "ratio_compile_to_load": round(ours["wall_s"] / max(peer["wall_s"], 1e-9), 1),
              "kernels": sets,
              "what": "fresh process, empty NUMBA_CACHE_DIR, magman.warmup.warm_up_all() "
                      "(compile) vs the same process again with that cache (load)"}
    if args.json:
        print(json.dumps(result))
        return
    print(f"kernel sets (numba dispatchers cached): {len(sets)}, signatures: {n_sig}")
    print(f"warm-up jobs compiling kernels of their own: {len(compiling)} of "
          f"{len(ours['jobs_s'])}")
    print(f"compile everything: {ours['wall_s']:.1f} s wall, {ours['cpu_s']:.1f} s CPU")
    for k, v in ours["jobs_s"].items():
        print(f"  {k:40s} {v:7.1f} s  {ours['new_signatures'][k]:3d} new signatures")
    print(f"load it cached:     {peer['wall_s']:.1f} s wall, {peer['cpu_s']:.1f} s CPU "
          f"({result['ratio_compile_to_load']}x faster than compiling)")


if __name__ == "__main__":
    main()
