"""Compiled kernels ready before anything is timed, and built once for every later process.

The hot paths are numba kernels compiled with ``cache=True``: the first process
that calls one compiles it (about 30 s for the closed loop's kernels on a
2-core machine), every later process loads it from numba's cache in
milliseconds (where that cache lives: docs/architecture.md, Start-up).

* :func:`warm_up` runs a few control ticks of a scenario so that every kernel
  its loop calls is compiled or loaded; ``magman simulate``/``demo`` call it
  before the timed run, so that the reported real-time factor measures the
  loop alone;
* ``python -m magman.warmup`` (``make warmup``) builds the cache for every
  shipped scenario ahead of time, with the elapsed time of each; nothing needs
  it, since every kind of loop compiles on its first run.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import os
import sys
import time
from collections.abc import Callable, Sequence
from contextlib import AbstractContextManager
from typing import Any

from magman.loop_params import WARM_UP_TICKS as WARM_UP_TICKS


def warm_up(scenario: Any, ticks: int = WARM_UP_TICKS, engine: str = "auto") -> float:
    """Run ``ticks`` control ticks of ``scenario`` (results discarded); returns the wall time [s].

    ``engine`` as for :func:`magman.simulation.simulate`.  The simulation itself never
    reads the clock; only this function times it.
    """
    from magman.simulation import simulate

    dt = 1.0 / scenario.platform.rates.control_rate_hz
    t0 = time.perf_counter()
    simulate(scenario.replace(duration_s=ticks * dt), engine=engine)
    return time.perf_counter() - t0


def warm_up_all(names: Sequence[str] | None = None,
                item: Callable[[str], AbstractContextManager[Any]] | None = None
                ) -> dict[str, float]:
    """Warm every shipped scenario (or ``names``) on its own plant model, and the demo on both.

    Numba compiles per argument type, not per array size, so this covers every
    kernel the shipped scenarios call (simplified and rolling plants, the model
    and the rendered sensors, both detectors).  ``item(label)``, when given, is a
    context manager entered around each job (progress in time: a ticker).
    Returns the wall time per job [s].
    """
    from magman.runs import builtin_scenario_names
    from magman.scenario import builtin_scenario

    names = list(names) if names is not None else builtin_scenario_names()
    jobs: list[tuple[str, Callable[[], float]]] = []
    for n in names:
        sc = builtin_scenario(n)
        jobs.append((f"{n} ({sc.model})", lambda sc=sc: warm_up(sc)))
        if n == "natural_oscillation":
            other = "rolling" if sc.model == "simplified" else "simplified"
            jobs.append((f"{n} ({other})", lambda sc=sc, o=other: warm_up(sc.replace(model=o))))
    if "natural_oscillation" in names:  # the batched loop (sweeps, benchmarks): both drivers
        jobs.append(("batched loop (parallel)", lambda: warm_up_batch(parallel=True)))
        # the one-member kernel simulate() runs (and marks ready: magman.loop_cache)
        jobs.append(("compiled loop (one member)", warm_up_compiled))
        if importlib.util.find_spec("gymnasium") is not None:  # the batched vector env (rl)
            from magman.envs.vector import warm_up_vector_env
            jobs.append(("batched vector env", warm_up_vector_env))
    times = {}
    for label, job in jobs:
        with item(label) if item is not None else contextlib.nullcontext():
            times[label] = job()
    return times


def warm_up_compiled(ticks: int = WARM_UP_TICKS) -> float:
    """Run ``ticks`` ticks of the demo in the one-member kernel (compiled, cached, marked).

    Then the draws of the compiled fault injection (``FaultInjector.predraw``), which
    only a fault scenario's compiled model calls: the same kernel set.
    """
    from magman.scenario import builtin_scenario

    return (warm_up(builtin_scenario("natural_oscillation"), ticks, engine="compiled")
            + warm_up(builtin_scenario("faults_outliers"), ticks, engine="compiled"))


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
    """``python -m magman.warmup [NAME ...]``: build the kernel cache, with elapsed times."""
    from magman.progress import Ticker
    from magman.runs import builtin_scenario_names

    ap = argparse.ArgumentParser(prog="python -m magman.warmup",
                                 description="Compile and cache the numba kernels of the "
                                 "shipped scenarios (both plant models) ahead of time; "
                                 "otherwise each kind of loop compiles on its first run. "
                                 "Example: python -m magman.warmup natural_oscillation")
    ap.add_argument("names", nargs="*", help="scenario names (default: all shipped)")
    ap.add_argument("--compiled-loop", action="store_true",
                    help="only the one-member kernel simulate() runs, niced, quietly (what "
                    "magman.loop_cache starts in the background)")
    args = ap.parse_args(argv)
    if args.compiled_loop:
        os.nice(10)
        warm_up_compiled()
        return 0
    names = args.names or builtin_scenario_names()
    t0 = time.perf_counter()
    print(f"compiling the numba kernels of {len(names)} scenarios, once (most of the time "
          "goes to the first scenario and to the batched loop; later runs load them from "
          "the cache in a fraction of a second)", file=sys.stderr)

    warm_up_all(names, lambda label: Ticker(f"compiling: {label}", delay_s=0.0))
    print(f"kernels ready in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
