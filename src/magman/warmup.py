"""Compiled kernels ready before anything is timed, and built once for every later process.

The hot paths are numba kernels compiled with ``cache=True``: the first process
that calls one compiles it (about 30 s for the closed loop's kernels on a
2-core machine) and writes the machine code to numba's cache, which every later
process loads in milliseconds.  The cache is the ``__pycache__`` folder beside
the sources when that is writable (an editable install, or a virtual
environment the user owns) and otherwise numba's per-user folder
(``~/.cache/numba``, or ``NUMBA_CACHE_DIR`` when set); either way later
processes find it.

* :func:`warm_up` runs a few control ticks of a scenario so that every kernel
  its loop calls is compiled or loaded; ``magman simulate``/``demo`` call it
  before the timed run, so that the reported real-time factor measures the
  loop alone;
* ``python -m magman.warmup`` builds the cache for every shipped scenario with
  a progress bar (the Makefile's install step runs it).
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
import time
from collections.abc import Sequence
from typing import Any

WARM_UP_TICKS = 12
"""Control ticks of a warm-up run: two camera frames at 270/45 Hz, so that the
estimator sees a delivered measurement and every kernel of the loop is called."""


def warm_up(scenario: Any, ticks: int = WARM_UP_TICKS) -> float:
    """Run ``ticks`` control ticks of ``scenario`` (results discarded); returns the wall time [s].

    The simulation itself never reads the clock; only this function times it.
    """
    from magman.simulation import simulate

    dt = 1.0 / scenario.platform.rates.control_rate_hz
    t0 = time.perf_counter()
    simulate(scenario.replace(duration_s=ticks * dt))
    return time.perf_counter() - t0


def warm_up_all(names: Sequence[str] | None = None, progress: Any = None) -> dict[str, float]:
    """Warm every shipped scenario (or ``names``) on its own plant model, and the demo on both.

    Numba compiles per argument type, not per array size, so this covers every
    kernel the shipped scenarios call (simplified and rolling plants, the model
    and the rendered sensors, both detectors).  Returns the wall time per run [s].
    """
    from magman.runs import builtin_scenario_names
    from magman.scenario import builtin_scenario

    names = list(names) if names is not None else builtin_scenario_names()
    jobs = []
    for n in names:
        sc = builtin_scenario(n)
        jobs.append((f"{n} ({sc.model})", sc))
        if n == "natural_oscillation":
            other = "rolling" if sc.model == "simplified" else "simplified"
            jobs.append((f"{n} ({other})", sc.replace(model=other)))
    batch = "natural_oscillation" in names
    if progress is not None:
        progress.total = len(jobs) + (2 if batch else 0)
    times = {}
    for label, sc in jobs:
        times[label] = warm_up(sc)
        if progress is not None:
            progress.step(label)
    if batch:  # the batched loop (sweeps, benchmarks/batched.py): both of its drivers
        for parallel in (True, False):
            label = f"batched loop ({'parallel' if parallel else 'serial'})"
            times[label] = warm_up_batch(parallel=parallel)
            if progress is not None:
                progress.step(label)
        if importlib.util.find_spec("gymnasium") is not None:  # the batched vector env (rl)
            from magman.envs.vector import warm_up_vector_env
            times["batched vector env"] = warm_up_vector_env()
    return times


def warm_up_batch(parallel: bool = True, ticks: int = WARM_UP_TICKS) -> float:
    """Run ``ticks`` control ticks of the batched loop (:mod:`magman.batch`); wall time [s]."""
    from magman.batch import simulate_batch
    from magman.scenario import builtin_scenario

    sc = builtin_scenario("natural_oscillation")
    dt = 1.0 / sc.platform.rates.control_rate_hz
    t0 = time.perf_counter()
    simulate_batch([sc.replace(duration_s=ticks * dt)], parallel=parallel)
    return time.perf_counter() - t0


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m magman.warmup [NAME ...]``: build the kernel cache, with progress."""
    from magman.progress import Progress
    from magman.runs import builtin_scenario_names

    ap = argparse.ArgumentParser(prog="python -m magman.warmup",
                                 description="Compile and cache the numba kernels of the "
                                 "shipped scenarios (both plant models), so that later runs "
                                 "start in seconds. Example: python -m magman.warmup")
    ap.add_argument("names", nargs="*", help="scenario names (default: all shipped)")
    args = ap.parse_args(argv)
    names = args.names or builtin_scenario_names()
    t0 = time.perf_counter()
    bar = Progress("compiling kernels (once per install)", delay_s=0.0)
    print(f"compiling the numba kernels of {len(names)} scenarios (a few minutes, once; "
          "later runs load them in a fraction of a second)", file=sys.stderr)
    warm_up_all(names, bar)
    print(f"kernels ready in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
