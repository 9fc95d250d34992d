"""Synchronised oscillations of N balls over many seeds, against phase-shifted reference tracking.

Each seed draws arbitrary rest positions of N small balls in the flat region
(at least 5 mm between surfaces), a tilt azimuth, and a +-20 % error of the
controller's coil model against the plant's (alternating 0.8 and 1.2); camera
noise 0.3 mm, the one-frame delay and friction are on.  The scenario is
``two_ball_sync`` (N = 2) or ``three_ball_sync`` with N axes k 180/N deg apart.
A seed succeeds when the balls are in sync (every phase error below 5 % of the
period, all within 5 mm of their axes) within 10 s and stay so for 60 s with
zero collisions.

The peer, on the same seeds: the strongest non-cascade alternative the package
has -- PID tracking of the piecewise-linear oscillation reference
(``reference_tracking``, Sec 5.5.2) on the same axes and speed, each ball's
reference shifted by k T/(2N); no formation, no phase loop, no safety layer.

    python benchmarks/n_balls.py --balls N [--seeds S] [--json] [--duration S] [--jobs J]
                                 [--bowl 4x4|8x8] [--speed V]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from multiprocessing import Pool

import numpy as np

from _sync import HOLD_S, SYNC_WITHIN_S, judge, print_table, seed_variant
from magman.control import ReferenceTracking, ideal_oscillation
from magman.scenario import builtin_scenario
from magman.simulation import simulate
from magman.surface import Bowl

SPEED = None
"""--speed: override of the controller's nominal speed [m/s] (None: the scenario's)."""


def base_scenario(n_balls: int, bowl: str = "4x4"):
    """The shipped scenario for N balls on the bowl, axes evenly spread."""
    if bowl == "8x8":
        base = builtin_scenario("three_ball_sync_8x8")
    else:
        base = builtin_scenario("two_ball_sync" if n_balls == 2 else "three_ball_sync")
    axes = tuple(k * 180.0 / n_balls for k in range(n_balls))
    extra = {} if SPEED is None else {"speed_m_s": SPEED}
    return base.replace(controller=dataclasses.replace(base.controller, axis_deg=axes, **extra))


def seed_scenario(n_balls: int, seed: int, duration: float, peer: bool = False,
                  bowl: str = "4x4"):
    """The benchmark's scenario for one seed."""
    base = base_scenario(n_balls, bowl)
    s = seed_variant(base, n_balls, seed, duration)
    if peer:
        c = base.controller
        ball = s.platform.ball
        surf = Bowl(s.platform.surface).centre(ball.radius_m)
        _, period = ideal_oscillation(c.speed_m_s, surf, ball.mass_kg, ball.inertance_kg,
                                      s.platform.plant.gravity_m_s2)
        s = s.replace(controller_kind="reference_tracking", controller=ReferenceTracking.Config(
            speed_m_s=c.speed_m_s, axis_deg=c.axis_deg,
            phase_s=tuple(k * period / (2 * n_balls) for k in range(n_balls))))
    return s


def run_seed(args: tuple[int, int, float, bool, str]) -> dict:
    """Run one seed and judge it."""
    n_balls, seed, duration, peer, bowl = args
    r = simulate(seed_scenario(n_balls, seed, duration, peer, bowl))
    m, ok = judge(r, peer)
    t_sync = m.get("time_to_sync_s")
    pos = r.positions[:, :, :2]
    dmin = min(float(np.min(np.linalg.norm(pos[:, i] - pos[:, j], axis=1)))
               for i in range(n_balls) for j in range(i + 1, n_balls))
    return {"seed": seed, "success": ok, "time_to_sync_s": t_sync,
            "phase_error_frac": m.get("phase_error_frac"), "collisions": m["collisions"],
            "left_surface": m["left_surface"], "min_distance_m": dmin,
            "mean_activation": m["mean_activation"],
            "coil_factor": r.scenario.platform.plant.coil_coefficient_factor,
            "realtime_factor": r.realtime_factor}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--balls", type=int, default=3)
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--duration", type=float, default=SYNC_WITHIN_S + HOLD_S)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--bowl", choices=("4x4", "8x8"), default="4x4",
                    help="the thesis's 4 x 4 platform, or three_ball_sync_8x8's 8 x 8 bowl")
    ap.add_argument("--speed", type=float, help="controller speed_m_s override [m/s]")
    ap.add_argument("--no-peer", action="store_true", help="skip the reference-tracking peer")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    if not 2 <= args.balls <= 4:
        ap.error(f"--balls must be 2..4, got {args.balls}")
    global SPEED
    SPEED = args.speed
    work = [(args.balls, s, args.duration, False, args.bowl) for s in range(args.seeds)]
    peer_work = [] if args.no_peer else [(args.balls, s, args.duration, True, args.bowl)
                                         for s in range(args.seeds)]
    with Pool(args.jobs) as pool:
        runs = pool.map(run_seed, work)
        peer_runs = pool.map(run_seed, peer_work)

    def worst(key, rs):
        vals = [r[key] for r in rs]
        return None if any(v is None for v in vals) else max(vals)

    out = {"balls": args.balls, "bowl": args.bowl, "speed_m_s": args.speed, "seeds": args.seeds,
           "duration_s": args.duration,
           "successes": sum(r["success"] for r in runs),
           "total_collisions": sum(r["collisions"] for r in runs),
           "max_phase_error_frac": worst("phase_error_frac", runs),
           "max_time_to_sync_s": worst("time_to_sync_s", runs),
           "min_distance_m": min(r["min_distance_m"] for r in runs),
           "mean_activation": float(np.mean([r["mean_activation"] for r in runs]))}
    if peer_runs:
        out.update({"peer": "phase-shifted reference tracking (PID on the Sec 5.5.2 "
                            "reference, shifted k T/(2N))",
                    "peer_successes": sum(r["success"] for r in peer_runs),
                    "peer_total_collisions": sum(r["collisions"] for r in peer_runs),
                    "peer_seeds_with_collision": sum(r["collisions"] > 0 for r in peer_runs),
                    "peer_max_phase_error_frac": worst("phase_error_frac", peer_runs),
                    "peer_min_distance_m": min(r["min_distance_m"] for r in peer_runs)})
    out["runs"] = runs
    out["peer_runs"] = peer_runs
    if args.json:
        print(json.dumps(out))
        return
    print_table(runs, out, skip=("runs", "peer_runs"),
                extra=lambda r: f"min dist {r['min_distance_m'] * 1e3:.1f} mm  ")


if __name__ == "__main__":
    main()
