"""The closed loop's hot work against hand-written C, and the ceiling it puts on throughput.

Issue 21 asks the batched loop for 5000 ball-s per wall s on the demo and 1500 on
every other structure, on 2 cores.  This measures how fast the same work runs in
C99 compiled at ``-O3 -march=native`` (the strongest peer at hand: the project's
own C, ``firmware/src``, which the tests tie to the Python to rounding), side by
side in one run, best of ``--repeats`` passes alternated.

For each shipped structure (the rendered ones excepted), one member is run
through the compiled loop tick by tick, and what each tick fed the plant and the
allocation is kept.  Then, on one thread:

* **plant**: the coil weights of every tick replayed through our plant
  (``member_steps.advance_one``) and through ``firmware/src/plant.c``, both in
  float64; ``plant_end_equal``: the two end states are equal bit for bit;
* **allocation**: the positions, desired forces and warm-start flags of every
  tick replayed through our ``allocate_kernel`` and through
  ``firmware/src/allocation.c`` compiled in float64 (``c_peer/alloc64.c``);
  ``alloc_max_weight_diff``: the largest difference of a coil weight, and
  ``alloc_ticks_differing`` the ticks where one differs by more than 1e-6 (the
  C's stopping test is FLT_EPSILON-based: on near-degenerate multi-ball ticks it
  stops at a cost up to ~1e-3 relative above ours, e.g. 19 of 10 800 ticks of
  two_ball_sync);
  ``alloc_loop_equal``: our replay's activations equal the loop's bit for bit
  (the replay is the loop's own work);
* **tick**: our whole tick (the one-member compiled loop, ``batch.run``, its
  history kept), from the same start;
* **floor**: the faster plant plus the faster allocation, per member tick, and
  ``ceiling_ball_s_per_s`` = cores x B / (floor x control rate): what a loop
  that did nothing but these two, perfectly parallel, could reach on this
  machine's cores.  ``goal`` is issue 21's figure for the structure.

For the scenarios whose estimator and controller the firmware has (the demo among
them), **c_loop**: a whole closed loop in C, the firmware's float32 step
(supervisor, estimator, controller, allocation) and the C plant, with a plain
camera (a frame every 1/rate, one frame late, the scenario's noise): less work
than ours (no fault injection, no camera queue, no history, float32), so its
figure bounds what a C loop could do from above.

    python benchmarks/c_peer.py [--only NAME ...] [--repeats 5] [--json]

Needs a C compiler (``$CC``, cc, gcc or clang); without one every figure is null
and ``skipped`` says why.
"""

from __future__ import annotations

import argparse
import ctypes
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numba as nb
import numpy as np

import magman
from magman.allocation import allocate_kernel
from magman.batch import run
from magman.firmware import host, sources
from magman.firmware.configuration import CONFIG_SIZE, config_array
from magman.firmware.plant import WORK_SLOTS, CPlantParams, plant_params_of_model
from magman.layouts import FP, IP, IS, RUNNING
from magman.member_steps import advance_one
from magman.params import ParameterError
from magman.scenario import SCENARIO_DIR
from magman.unmanaged import unmanaged

HERE = Path(__file__).resolve().parent
FLAGS = ("-std=c99", "-O3", "-march=native", "-fPIC", "-shared")
GOAL_DEMO, GOAL_OTHER = 5000.0, 1500.0
DEMO = "natural_oscillation"

_D = ctypes.POINTER(ctypes.c_double)


class _AllocParams64(ctypes.Structure):
    # mm_alloc_params_t of alloc64.c (float read as double)
    _fields_ = [("regularization", ctypes.c_double), ("exclusion_radius_m", ctypes.c_double),
                ("max_iterations", ctypes.c_int)]


def build(out: Path) -> tuple[ctypes.CDLL, ctypes.CDLL]:
    """The peer's two libraries (peer.c with the firmware; alloc64.c) built into ``out``."""
    cc = host.compiler()
    if cc is None:
        raise ParameterError("no C compiler (set CC or install cc)")
    src, inc = sources.FIRMWARE_DIR / "src", sources.FIRMWARE_DIR / "include"
    fw = [str(src / s) for s in host.C_SOURCES + host.PLANT_SOURCES]
    libs = []
    for name, files in (("peer", [str(HERE / "c_peer" / "peer.c"), *fw]),
                        ("alloc64", [str(HERE / "c_peer" / "alloc64.c")])):
        so = out / f"{name}.so"
        subprocess.run([cc, *FLAGS, f"-I{inc}", f"-I{src}", "-o", str(so), *files, "-lm"],
                       check=True, capture_output=True, text=True)
        libs.append(ctypes.CDLL(str(so)))
    peer, a64 = libs
    peer.peer_plant.argtypes = [ctypes.POINTER(CPlantParams), _D, _D, ctypes.c_int,
                                ctypes.c_double, _D, ctypes.c_int]
    peer.peer_loop.argtypes = [ctypes.c_void_p, ctypes.POINTER(CPlantParams), _D, ctypes.c_int,
                               ctypes.c_double, _D, ctypes.c_int, ctypes.c_int, _D,
                               ctypes.c_double, ctypes.c_double]
    peer.mm_sizeof_step.restype = ctypes.c_uint
    a64.peer_alloc64.restype = ctypes.c_long
    a64.peer_alloc64.argtypes = [ctypes.POINTER(_AllocParams64), _D, ctypes.c_int,
                                 ctypes.c_double, ctypes.c_double, ctypes.c_double,
                                 ctypes.c_double, _D, _D, ctypes.POINTER(ctypes.c_int),
                                 ctypes.c_int, ctypes.c_int, _D]
    a64.peer_alloc64_params_size.restype = ctypes.c_uint
    if a64.peer_alloc64_params_size() != ctypes.sizeof(_AllocParams64):
        raise RuntimeError("alloc64.c's mm_alloc_params_t differs from _AllocParams64")
    return peer, a64


# -- our side: the library's kernels, driven as the loop drives them -----------------

@nb.njit
def _our_plant(kind, model, state, W):  # noqa: ANN001, ANN202 - compiled harness
    model, state = unmanaged((model, state))
    plant, ist = state[2], state[0]
    wpl = plant[3]
    for i in range(W.shape[0]):
        for k in range(W.shape[1]):
            wpl[0, k] = W[i, k]
        advance_one(0, kind, model, plant, ist)


@nb.njit
def _our_alloc(model, state, P, F, warm, w_out, u_out):  # noqa: ANN001, ANN202
    model, state = unmanaged((model, state))
    fp, ip, coils = model[0], model[1], model[3]
    a = state[5]
    f = fp[0]
    cxy = coils[0, 1]
    K = cxy.shape[0]
    it = 0
    for i in range(P.shape[0]):
        _, n, _ = allocate_kernel(
            P[i], F[i], (cxy, f[FP.alloc_strength], f[FP.alloc_depth]),
            (f[FP.alloc_lambda], f[FP.alloc_exclusion], ip[0, IP.max_iterations],
             f[FP.alloc_q], f[FP.alloc_c3], f[FP.alloc_tiny]), warm[i] != 0,
            (a[2][0], a[3][0], a[4][0], a[5][0], a[6][0], a[7][0], a[8][0], a[9][0],
             a[10][0], a[11][0], a[12][0], a[13][0]))
        it += n
        out = a[13][0]
        for k in range(K):
            u_out[i, k] = min(max(out[k], 0.0), 1.0)  # as batch._control clips them
            w_out[i, k] = out[K + k]
    return it


def capture(name: str) -> dict:
    """Run one member of ``name`` tick by tick; what each tick fed the plant and the allocation."""
    sc = magman.builtin_scenario(name)
    model = magman.compile(sc)
    state, hist = model.initial_state(), model.new_history()
    start = model.initial_state()
    n = int(model.n_ticks[0])
    B, K = model.n_balls, model.n_coils
    W, P, F = np.empty((n, K)), np.empty((n, B, 3)), np.empty((n, B, 2))
    warm = np.empty(n, np.int32)
    done = 0
    for k in range(n):
        warm[k] = state.ist[0, IS.has_solution]
        run(model, state, k, k + 1, hist, parallel=False)
        if state.ist[0, IS.n_done] != k + 1 or state.ist[0, IS.status] != RUNNING:
            break
        W[k], P[k], F[k] = state.wpl[0], state.apos[0], state.fdes[0]
        done = k + 1
    return dict(scenario=sc, model=model, start=start, n=done, W=W[:done],
                P=np.ascontiguousarray(P[:done]), F=np.ascontiguousarray(F[:done]),
                warm=warm[:done], u_loop=hist.u[0, :done].copy(), B=B, K=K,
                dt=float(model.dt[0]))


def _best(fn, repeats: int) -> float:
    t = []
    for _ in range(repeats + 1):  # the first pass compiles or warms the caches
        t0 = time.perf_counter()
        fn()
        t.append(time.perf_counter() - t0)
    return min(t[1:])


def measure(name: str, peer: ctypes.CDLL, a64: ctypes.CDLL, repeats: int, cores: int) -> dict:
    """One structure's figures (see the module docstring), microseconds per member tick."""
    c = capture(name)
    model, start, n, B, K, dt = c["model"], c["start"], c["n"], c["B"], c["K"], c["dt"]
    fp, ip = model.fp[0], model.ip[0]
    W = np.ascontiguousarray(c["W"])
    x0 = np.ascontiguousarray(start.xs[0])
    pp = plant_params_of_model(model, 0)
    work = np.zeros((WORK_SLOTS, B, 4))
    ours_state = {}

    def our_plant() -> None:
        s = model.initial_state()
        _our_plant(model.kind, model.arrays, s.arrays, W)
        ours_state["xs"] = s.xs[0].copy()

    def c_plant() -> None:
        xs = x0.copy()
        code = peer.peer_plant(ctypes.byref(pp), xs.ctypes.data_as(_D), W.ctypes.data_as(_D),
                               B, dt, work.ctypes.data_as(_D), n)
        ours_state["c_xs"], ours_state["c_code"] = xs, code

    w_ours, u_ours, w_c = np.empty((n, K)), np.empty((n, K)), np.empty((n, K))
    cxy = np.ascontiguousarray(model.coils[0, 1])
    prm = _AllocParams64(float(fp[FP.alloc_lambda]), float(fp[FP.alloc_exclusion]),
                         int(ip[IP.max_iterations]))
    warm = np.ascontiguousarray(c["warm"])
    iters = {}

    def our_alloc() -> None:
        s = model.initial_state()
        iters["ours"] = int(_our_alloc(model.arrays, s.arrays, c["P"], c["F"], warm, w_ours,
                                       u_ours))

    def c_alloc() -> None:
        iters["c"] = int(a64.peer_alloc64(
            ctypes.byref(prm), cxy.ctypes.data_as(_D), K, float(fp[FP.alloc_strength]),
            float(fp[FP.alloc_depth]), float(fp[FP.alloc_q]), float(fp[FP.alloc_c3]),
            c["P"].ctypes.data_as(_D), c["F"].ctypes.data_as(_D),
            warm.ctypes.data_as(ctypes.POINTER(ctypes.c_int)), B, n, w_c.ctypes.data_as(_D)))

    def our_tick() -> None:
        s, h = model.initial_state(), model.new_history()
        run(model, s, 0, n, h, parallel=False)

    t = {k: [] for k in ("our_plant", "c_plant", "our_alloc", "c_alloc", "our_tick")}
    fns = {"our_plant": our_plant, "c_plant": c_plant, "our_alloc": our_alloc,
           "c_alloc": c_alloc, "our_tick": our_tick}
    for _ in range(repeats):  # alternated: a disturbance reaches both sides alike
        for k, fn in fns.items():
            t[k].append(_best(fn, 1) / n * 1e6)
    us = {k: float(min(v)) for k, v in t.items()}
    floor = min(us["our_plant"], us["c_plant"]) + min(us["our_alloc"], us["c_alloc"])
    rate = 1.0 / dt
    goal = GOAL_DEMO if name == DEMO else GOAL_OTHER
    row = {
        "scenario": name, "balls": B, "coils": K, "ticks": n,
        "us_per_member_tick": us,
        "plant_end_equal": bool(np.array_equal(ours_state["xs"], ours_state["c_xs"])),
        "alloc_loop_equal": bool(np.array_equal(u_ours, c["u_loop"])),
        "alloc_max_weight_diff": float(np.max(np.abs(w_ours - w_c))),
        "alloc_ticks_differing": int(np.sum(np.max(np.abs(w_ours - w_c), axis=1) > 1e-6)),
        "alloc_iterations": iters,
        "plant_ours_over_c": us["our_plant"] / us["c_plant"],
        "alloc_ours_over_c": us["our_alloc"] / us["c_alloc"],
        "floor_us": floor,
        "budget_us": cores * B / (goal * rate) * 1e6,
        "goal": goal,
        "ceiling_ball_s_per_s": cores * B / (floor * 1e-6 * rate),
        "tick_ball_s_per_s": cores * B / (us["our_tick"] * 1e-6 * rate),
    }
    row["c_loop"] = c_loop(c, peer, repeats, cores)
    return row


def c_loop(c: dict, peer: ctypes.CDLL, repeats: int, cores: int) -> dict | None:
    """The whole closed loop in C (firmware step + C plant), or None with the reason."""
    sc = c["scenario"]
    try:
        cfg = np.ascontiguousarray(config_array(sc), dtype=np.float64)
    except ParameterError as e:
        return {"skipped": str(e)}
    model, n, B, dt = c["model"], c["n"], c["B"], c["dt"]
    every = round(sc.platform.rates.control_rate_hz / sc.platform.camera.rate_hz)
    noise = np.random.default_rng(sc.seed).normal(0.0, sc.platform.camera.noise_std_m,
                                                  (n // every + 2, B, 2))
    pp = plant_params_of_model(model, 0)
    q, c3 = float(model.fp[0, FP.act_q]), float(model.fp[0, FP.act_c3])
    pos0 = np.asarray(sc.initial.arrays()[0], float).reshape(B, 2)
    mem = ctypes.create_string_buffer(peer.mm_sizeof_step())
    out = {}

    def loop() -> None:
        if peer.mm_configure(mem, cfg.ctypes.data_as(_D), CONFIG_SIZE) != 0:
            raise RuntimeError("the firmware rejected the configuration")
        p32 = np.zeros((8, 2), np.float32)
        p32[:B] = pos0
        peer.mm_step_reset(mem, ctypes.c_double(0.0),
                           p32.ctypes.data_as(ctypes.POINTER(ctypes.c_float)))
        xs = np.zeros((B, 4))
        xs[:, :2] = pos0
        work = np.zeros((WORK_SLOTS, B, 4))
        out["ran"] = peer.peer_loop(mem, ctypes.byref(pp), xs.ctypes.data_as(_D), B, dt,
                                    work.ctypes.data_as(_D), n, every,
                                    noise.ctypes.data_as(_D), q, c3)

    us = _best(loop, repeats) / n * 1e6
    return {"us_per_tick": us, "ticks_run": int(out["ran"]), "ticks": n,
            "ball_s_per_s_one_core": B / (us * 1e-6 / dt),
            "ceiling_ball_s_per_s": cores * B / (us * 1e-6 / dt)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="*", help="scenario names (default: all shipped but the "
                    "rendered)")
    ap.add_argument("--repeats", type=int, default=5, help="alternated passes (best kept)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args()
    names = args.only or sorted(p.stem for p in SCENARIO_DIR.glob("*.toml")
                                if not p.stem.endswith("_rendered"))
    cores = os.cpu_count() or 1
    with tempfile.TemporaryDirectory() as d:
        try:
            peer, a64 = build(Path(d))
        except (ParameterError, subprocess.CalledProcessError) as e:
            msg = getattr(e, "stderr", None) or str(e)
            print(json.dumps({"skipped": msg.strip().splitlines()[-1], "rows": []}))
            return
        rows = []
        for i, name in enumerate(names):
            print(f"[{i + 1}/{len(names)}] {name}", file=sys.stderr, flush=True)
            rows.append(measure(name, peer, a64, args.repeats, cores))
    demo = next((r for r in rows if r["scenario"] == DEMO), None)
    res = {
        "cores": cores, "flags": " ".join(FLAGS), "repeats": args.repeats, "rows": rows,
        "demo": demo,
        "n_structures": len(rows),
        "n_ceiling_meets_goal": sum(r["ceiling_ball_s_per_s"] >= r["goal"] for r in rows),
        "plant_ours_over_c_max": max(r["plant_ours_over_c"] for r in rows),
        "alloc_ours_over_c_max": max(r["alloc_ours_over_c"] for r in rows),
        "all_plants_equal": all(r["plant_end_equal"] for r in rows),
        "all_allocs_loop_equal": all(r["alloc_loop_equal"] for r in rows),
    }
    if args.json:
        print(json.dumps(res))
        return
    print(f"{cores} cores, C at {res['flags']}; microseconds per member tick, one thread")
    print(f"{'scenario':24s} B  K  plant ours/C   alloc ours/C   tick   floor budget  "
          f"ceiling goal  C loop")
    for r in rows:
        u = r["us_per_member_tick"]
        cl = r["c_loop"] or {}
        cls = f"{cl['us_per_tick']:.2f} µs" if "us_per_tick" in cl else "—"
        print(f"{r['scenario']:24s} {r['balls']}  {r['coils']:<2d} {u['our_plant']:5.2f}/"
              f"{u['c_plant']:<5.2f}   {u['our_alloc']:5.2f}/{u['c_alloc']:<5.2f}   "
              f"{u['our_tick']:5.2f}  {r['floor_us']:5.2f} {r['budget_us']:5.2f}  "
              f"{r['ceiling_ball_s_per_s']:6.0f} {r['goal']:4.0f}  {cls}")


if __name__ == "__main__":
    main()
