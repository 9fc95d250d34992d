"""Synchronised two-ball oscillations over many seeds, against the thesis's approach.

Each seed draws arbitrary rest positions of two small balls in the flat region,
a tilt azimuth, and a +-20 % error of the controller's coil model against the
plant's (alternating 0.8 and 1.2); camera noise 0.3 mm, the one-frame delay and
friction are on.  A seed succeeds when the balls are in sync (phase error below
5 % of the period, both within 5 mm of their axes) within 10 s and stay so for
60 s with zero collisions.

Two peers, run on the same seeds:

* ``independent`` -- the thesis's last attempt (Sec 5.7): two independent
  natural-oscillation controllers, ball 1 along x and ball 2 along y, no phase
  coupling (the thesis released ball 2 by hand; here both start from the same
  rest positions).  It cannot succeed by construction: nothing sets the phase.
* ``phase_shifted_reference`` -- the strongest alternative the package has
  besides the cascade: :class:`magman.control.ReferenceTracking` with each
  ball's PID following the piecewise-linear reference at the cascade's speed,
  ball 2's shifted by a quarter of the reference period, ``phase_s = (0, T/4)``
  (T from :func:`magman.control.ideal_oscillation`).  The phase is then set
  open-loop by the references, with no safety layer.

    python benchmarks/two_balls.py [--seeds N] [--json] [--duration S] [--jobs J]
"""

from __future__ import annotations

import argparse
import json
from multiprocessing import Pool

import numpy as np

from _sync import HOLD_S, SYNC_WITHIN_S, judge, print_table, seed_variant, worst
from magman.control import NaturalOscillation, ReferenceTracking, ideal_oscillation
from magman.scenario import builtin_scenario
from magman.simulation import simulate
from magman.surface import Bowl

PEERS = {
    "independent": "two independent natural-oscillation controllers (Sec 5.7)",
    "phase_shifted_reference": "ReferenceTracking at the cascade's speed, "
                               "phase_s = (0, T/4) (T the reference period)",
}


def seed_scenario(seed: int, duration: float, peer: str | None = None):
    """The benchmark's scenario for one seed; ``peer`` one of :data:`PEERS` or None (ours)."""
    base = builtin_scenario("two_ball_sync")
    s = seed_variant(base, 2, seed, duration)
    if peer == "independent":
        s = s.replace(controller_kind="natural_oscillation",
                      controller=NaturalOscillation.Config(axis_deg=(0.0, 90.0),
                                                           force_n=0.025))
    elif peer == "phase_shifted_reference":
        ball = s.platform.ball
        speed = base.controller.speed_m_s
        period = ideal_oscillation(speed, Bowl(s.platform.surface).centre(ball.radius_m),
                                   ball.mass_kg, ball.inertance_kg,
                                   s.platform.plant.gravity_m_s2)[1]
        s = s.replace(controller_kind="reference_tracking",
                      controller=ReferenceTracking.Config(speed_m_s=speed, axis_deg=(0.0, 90.0),
                                                          phase_s=(0.0, 0.25 * period)))
    elif peer is not None:
        raise ValueError(f"peer must be one of {sorted(PEERS)} or None, got {peer!r}")
    return s


def run_seed(args: tuple[int, float, str | None]) -> dict:
    """Run one seed and judge it; args = (seed, duration [s], peer or None/False for ours)."""
    seed, duration, peer = args
    peer = peer or None
    r = simulate(seed_scenario(seed, duration, peer))
    m, ok = judge(r, peer)
    t_sync = m.get("time_to_sync_s")
    return {"seed": seed, "success": ok, "time_to_sync_s": t_sync,
            "phase_error_frac": m.get("phase_error_frac"), "collisions": m["collisions"],
            "left_surface": m["left_surface"], "mean_activation": m["mean_activation"],
            "coil_factor": r.scenario.platform.plant.coil_coefficient_factor,
            "realtime_factor": r.realtime_factor}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--duration", type=float, default=SYNC_WITHIN_S + HOLD_S)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--no-peer", action="store_true", help="skip both peers")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    peers = [] if args.no_peer else list(PEERS)
    work = [(s, args.duration, p) for p in [None, *peers] for s in range(args.seeds)]
    with Pool(args.jobs) as pool:
        done = pool.map(run_seed, work)
    runs = done[:args.seeds]
    peer_runs = {p: done[(i + 1) * args.seeds:(i + 2) * args.seeds]
                 for i, p in enumerate(peers)}

    out = {"seeds": args.seeds, "duration_s": args.duration,
           "successes": sum(r["success"] for r in runs),
           "total_collisions": sum(r["collisions"] for r in runs),
           "max_phase_error_frac": worst("phase_error_frac", runs),
           "max_time_to_sync_s": worst("time_to_sync_s", runs),
           "mean_activation": float(np.mean([r["mean_activation"] for r in runs]))}
    def median_sync(rs):
        ts = [r["time_to_sync_s"] for r in rs if r["time_to_sync_s"] is not None]
        return float(np.median(ts)) if ts else None

    ours_median = median_sync(runs)
    out["median_time_to_sync_s"] = ours_median
    out["peers"] = {
        p: {"description": PEERS[p],
            "median_time_to_sync_s": median_sync(rs),
            "median_time_to_sync_ratio_ours_over_peer":
                ours_median / median_sync(rs) if ours_median and median_sync(rs) else None,
            "successes": sum(r["success"] for r in rs),
            "total_collisions": sum(r["collisions"] for r in rs),
            "seeds_with_collision": sum(r["collisions"] > 0 for r in rs),
            "seeds_in_sync": sum(r["time_to_sync_s"] is not None for r in rs),
            "time_to_sync_s": [r["time_to_sync_s"] for r in rs],
            "runs": rs}
        for p, rs in peer_runs.items()}
    out["runs"] = runs
    if args.json:
        print(json.dumps(out))
        return
    print_table(runs, out, skip=("runs", "peers"))
    for p, d in out["peers"].items():
        ts = ", ".join("-" if t is None else f"{t:.1f}" for t in d["time_to_sync_s"])
        print(f"peer {p}: {d['description']}\n  successes {d['successes']}/{args.seeds}, "
              f"in sync {d['seeds_in_sync']}, seeds with a collision "
              f"{d['seeds_with_collision']}, time to sync [s]: {ts}")
        if d["median_time_to_sync_ratio_ours_over_peer"] is not None:
            print(f"  median time to sync, ours / peer: "
                  f"{d['median_time_to_sync_ratio_ours_over_peer']:.2f}")


if __name__ == "__main__":
    main()
