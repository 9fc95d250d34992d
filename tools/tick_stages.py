"""Where one member's control tick spends its time, stage by stage (a profile, not a benchmark).

``python tools/tick_stages.py [SCENARIO] [--json]`` compiles one member of a
shipped scenario (default: the demo), runs its first 300 ticks so that the ball
moves and the allocation is warm, and then times, on copies of that state,
2700 ticks of:

* the whole tick (``batch.sense_tick``, ``act_tick``, ``_record``, ``advance_one``);
* ``sense_tick`` + ``act_tick`` (camera, supervisor, estimator, law, allocation);
* the plant alone (``member_steps.advance_one``, the coil weights held);
* the history record alone;
* ``_control`` (law and allocation at a fixed estimate), the law alone and the
  allocation alone (``allocation.allocate_kernel`` warm, the same inputs every call).

Each figure is the best of 7 passes, in microseconds of wall time per tick on one
thread.  The stages timed alone see a state that does not move (the law, the
allocation), so they are lower bounds of their share of the whole tick.  The
kernels are the library's own, with the arrays made unmanaged at the entry as
the batched loop makes them (``magman.unmanaged``).
"""

from __future__ import annotations

import argparse
import copy
import json
import time
from collections.abc import Callable

import numba as nb

import magman
from magman.allocation import allocate_kernel
from magman.batch import _control, _law, _record, act_tick, run, sense_tick
from magman.layouts import FP, IP
from magman.member_steps import advance_one
from magman.unmanaged import unmanaged

K0 = 300
"""Ticks run before the timing (the ball moving, the allocation warm)."""
N = 2700
"""Ticks per timed pass."""


@nb.njit
def _full(n, kind, model, state, hist):  # noqa: ANN001, ANN202 - compiled harness
    model, state, hist = unmanaged((model, state, hist))
    for k in range(K0, K0 + n):
        act_tick(0, k, sense_tick(0, k, model, state), kind, model, state)
        _record(0, k, kind, model, state, hist)
        advance_one(0, kind, model, state[2], state[0])


@nb.njit
def _sense_act(n, kind, model, state, hist):  # noqa: ANN001, ANN202
    model, state = unmanaged((model, state))
    for k in range(K0, K0 + n):
        act_tick(0, k, sense_tick(0, k, model, state), kind, model, state)


@nb.njit
def _plant(n, kind, model, state, hist):  # noqa: ANN001, ANN202
    model, state = unmanaged((model, state))
    for _ in range(n):
        advance_one(0, kind, model, state[2], state[0])


@nb.njit
def _recording(n, kind, model, state, hist):  # noqa: ANN001, ANN202
    model, state, hist = unmanaged((model, state, hist))
    for k in range(K0, K0 + n):
        _record(0, k, kind, model, state, hist)


@nb.njit
def _control_only(n, kind, model, state, hist):  # noqa: ANN001, ANN202
    model, state = unmanaged((model, state))
    for i in range(n):
        _control(0, 1.0 + i * 1e-6, kind, model, state[0][0], state[7], state[5], state[4][10])


@nb.njit
def _law_only(n, kind, model, state, hist):  # noqa: ANN001, ANN202
    model, state = unmanaged((model, state))
    fp, ip = model[0], model[1]
    est, cs = state[7][0], state[7][3]
    pid, fdes = state[7][2], state[5][1]
    for i in range(n):
        _law(ip[0, IP.ctrl_kind], 1.0 + i * 1e-6, est[0], fp[0][len(FP):], cs[0], pid[0], True,
             fdes[0])


@nb.njit
def _allocation_only(n, kind, model, state, hist):  # noqa: ANN001, ANN202
    model, state = unmanaged((model, state))
    fp, ip, coils = model[0], model[1], model[3]
    a = state[5]
    f = fp[0]
    for _ in range(n):
        allocate_kernel(a[0][0], a[1][0], (coils[0, 1], f[FP.alloc_strength], f[FP.alloc_depth]),
                        (f[FP.alloc_lambda], f[FP.alloc_exclusion], ip[0, IP.max_iterations],
                         f[FP.alloc_q], f[FP.alloc_c3], f[FP.alloc_tiny]), True,
                        (a[2][0], a[3][0], a[4][0], a[5][0], a[6][0], a[7][0], a[8][0],
                         a[9][0], a[10][0], a[11][0], a[12][0], a[13][0]))


STAGES: tuple[tuple[str, Callable], ...] = (
    ("tick", _full), ("sense_act", _sense_act), ("plant", _plant), ("record", _recording),
    ("control", _control_only), ("law", _law_only), ("allocation", _allocation_only))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenario", nargs="?", default="natural_oscillation",
                    help="a shipped scenario (default: the demo)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args()
    base = magman.builtin_scenario(args.scenario)
    dt = 1.0 / base.platform.rates.control_rate_hz
    model = magman.compile(base.replace(duration_s=(K0 + N + 1) * dt))
    start, hist = model.initial_state(), model.new_history()
    run(model, start, 0, K0, hist, parallel=False)
    us = {}
    for name, stage in STAGES:
        best = float("inf")
        for rep in range(8):  # the first pass compiles
            state = copy.deepcopy(start)
            t0 = time.perf_counter()
            stage(N, model.kind, model.arrays, state.arrays, hist.arrays)
            if rep:
                best = min(best, time.perf_counter() - t0)
        us[name] = best / N * 1e6
    if args.json:
        print(json.dumps({"scenario": args.scenario, "us_per_tick": us}))
        return
    print(f"{args.scenario}: microseconds per member tick, one thread")
    for name, v in us.items():
        print(f"  {name:12s} {v:7.3f}")


if __name__ == "__main__":
    main()
