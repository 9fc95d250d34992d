"""Real-time factor of the default closed loop, against a solve_ivp-per-tick peer.

Ours is ``simulate()`` of the demo run compiled (the batched kernel with one
member, ``engine="compiled"``); the same run tick by tick through the Python
control-step objects (``engine="objects"``, bit-identical) is printed beside it.
The peer is the obvious implementation of the same loop: identical estimator,
controller and allocation, but the plant integrated between control ticks by
``scipy.integrate.solve_ivp`` (RK45, rtol 1e-8) on the model's pure right-hand
side instead of the compiled fixed-step RK4.  Both run in this process on the
default scenario (``magman demo``) after a warm-up that compiles the kernels.
Also printed: the whole ``simulate()`` call's wall time (building the loop and
the records after it included) and its CPU time (user + sys) per 10 s simulated,
which a loaded machine disturbs less than the wall clock.

    python benchmarks/closed_loop.py [--json] [--duration S] [--peer-duration S]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import scipy.integrate

from magman.dynamics import PlantSpec
from magman.dynamics.simplified import SimplifiedModel
from magman.scenario import builtin_scenario
from magman.simulation import simulate


class SolveIvpModel(SimplifiedModel):
    """The simplified model integrated by scipy's adaptive RK45 (the peer)."""

    def advance(self, x, w, t, dt):
        shape = x.shape
        sol = scipy.integrate.solve_ivp(
            lambda tt, y: self.rhs(tt, y.reshape(shape), w).ravel(), (t, t + dt), x.ravel(),
            rtol=1e-8, atol=1e-12)
        xn = sol.y[:, -1].reshape(shape)
        if np.any(np.hypot(xn[:, 0], xn[:, 1]) >= self.spec.surface.rho_max):
            return x, "left_surface"
        return xn, None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--duration", type=float, default=20.0, help="simulated s for ours")
    ap.add_argument("--peer-duration", type=float, default=2.0, help="simulated s for the peer")
    ap.add_argument("--repeats", type=int, default=3, help="runs of ours (best is reported)")
    args = ap.parse_args()

    scen = builtin_scenario("natural_oscillation")

    def best_of(engine: str):
        simulate(scen.replace(duration_s=0.5), engine=engine)  # compile or load
        best, cpu_best, call_best = None, float("inf"), float("inf")
        for _ in range(args.repeats):
            c0, w0 = time.process_time(), time.perf_counter()
            r = simulate(scen.replace(duration_s=args.duration), engine=engine)
            cpu_best = min(cpu_best, time.process_time() - c0)  # user + sys: load-robust
            call_best = min(call_best, time.perf_counter() - w0)
            best = r if best is None or r.wall_time_s < best.wall_time_s else best
        return best, cpu_best, call_best

    best, cpu_best, call_best = best_of("compiled")
    objects, objects_cpu, _ = best_of("objects")
    ours = best.realtime_factor
    peer_scen = scen.replace(duration_s=args.peer_duration)
    # measured as ours is: after a warm-up call, the loop's own real-time factor (start-up
    # ticks excluded), best of --repeats; timed whole and cold once, the peer's figure
    # swung 30x between two runs (0.3x and 9.4x real time) with what its first call loaded
    spec = PlantSpec.from_platform(peer_scen.platform)
    simulate(scen.replace(duration_s=0.2), plant_model=SolveIvpModel(spec))
    rp, peer = None, 0.0
    for _ in range(args.repeats):
        r = simulate(peer_scen, plant_model=SolveIvpModel(spec))
        if r.realtime_factor > peer:
            rp, peer = r, r.realtime_factor
    # The two plants agree on the trajectory (same loop, same seed): a sanity check.
    short = simulate(peer_scen, engine="objects")
    dev = float(np.max(np.abs(short.positions - rp.positions)))
    same = bool(np.array_equal(best.positions, objects.positions))
    out = {"scenario": scen.name, "simulated_s": best.duration_s,
           "wall_s": best.wall_time_s, "realtime_factor": ours,
           "realtime_factor_measures": "simulated s per wall s of the loop after its "
                                       "start-up ticks (SimulationResult.realtime_factor); "
                                       "ours: simulate(engine='compiled'), the batched "
                                       "kernel with one member",
           "objects_realtime_factor": objects.realtime_factor,
           "objects_cpu_s_per_10_s_simulated": objects_cpu * 10.0 / objects.duration_s,
           "compiled_over_objects": ours / objects.realtime_factor,
           "compiled_equals_objects": same,
           "call_wall_s": call_best,
           "cpu_s_per_10_s_simulated": cpu_best * 10.0 / best.duration_s,
           "peer": "solve_ivp RK45 per control tick", "peer_realtime_factor": peer,
           "peer_realtime_factor_measures": "the same factor of simulate() with the solve_ivp "
                                            "plant, best of --repeats after a warm-up call",
           "speedup": ours / peer, "peer_max_position_deviation_m": dev,
           "control_rate_hz": scen.platform.rates.control_rate_hz}
    if args.json:
        print(json.dumps(out))
    else:
        for k, v in out.items():
            print(f"{k:32s} {v:.4g}" if isinstance(v, float) else f"{k:32s} {v}")


if __name__ == "__main__":
    main()
