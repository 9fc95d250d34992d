"""Soak: one hour of simulated time with random faults, accelerated (issue 9, Must show).

The demo scenario (natural oscillation) runs for ``--duration`` simulated
seconds (default 3600) with faults drawn at random from ``--seed``: frame loss,
outliers (3 cm, 1e30, NaN), duplicated, out-of-order and late frames at fixed
rates, plus random camera dropouts, stalled-source windows and coil-driver
stalls (one every ~2 minutes each, 0.05-1 s long) and the ball taken off for
10 s in the middle of the run.  Every tick is checked as it happens (the loop
keeps no history: ``simulate(keep_history=False)``): activations finite and in
[0, 1] at the coils, estimate finite.  Resident memory is read from
``/proc/self/status`` at the start, every simulated 10 minutes, and at the end.

Peer, measured in the same run: the same scenario without faults for
``--peer-duration`` simulated seconds, for the cost of the supervisor's work
under faults (real-time factors side by side).

    python benchmarks/soak.py [--duration S] [--peer-duration S] [--seed N] [--json]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from magman.faults import FaultConfig
from magman.scenario import builtin_scenario
from magman.simulation import simulate


def rss_mb() -> float:
    """Resident set size of this process [MB] (Linux)."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def random_windows(rng: np.random.Generator, duration: float, every_s: float,
                   shortest: float, longest: float) -> tuple[tuple[float, float], ...]:
    """Windows starting as a Poisson process of mean spacing ``every_s``."""
    out, t = [], float(rng.exponential(every_s))
    while t < duration - longest:
        length = float(rng.uniform(shortest, longest))
        out.append((t, t + length))
        t += length + float(rng.exponential(every_s))
    return tuple(out)


def soak_faults(rng: np.random.Generator, duration: float) -> FaultConfig:
    """The random fault load of the soak."""
    mid = 0.5 * duration
    return FaultConfig(
        dropout_windows_s=random_windows(rng, duration, 120.0, 0.05, 1.0),
        stall_windows_s=random_windows(rng, duration, 120.0, 0.05, 1.0),
        driver_stall_windows_s=random_windows(rng, duration, 120.0, 0.05, 1.0),
        frame_loss_rate=0.05, outlier_rate=0.05, outlier_offset_m=0.03,
        duplicate_rate=0.02, out_of_order_rate=0.02, late_rate=0.01,
        ball_removed_s=mid, ball_returned_s=mid + 10.0)


class Checker:
    """Checks every tick; keeps counts only (constant memory)."""

    def __init__(self, duration: float) -> None:
        self.ticks = 0
        self.bad_coil = 0
        self.bad_estimate = 0
        self.all_off = 0
        self.max_u = 0.0
        self.rss: list[tuple[float, float]] = [(0.0, rss_mb())]
        self.next_sample = 600.0
        self.duration = duration

    def __call__(self, k: int, t: float, centres: np.ndarray, cmd, u: np.ndarray) -> None:
        self.ticks += 1
        if not (np.all(np.isfinite(u)) and np.all((u >= 0.0) & (u <= 1.0))
                and np.all(np.isfinite(cmd.activations))
                and np.all((cmd.activations >= 0.0) & (cmd.activations <= 1.0))):
            self.bad_coil += 1
        if not np.all(np.isfinite(cmd.estimate)):
            self.bad_estimate += 1
        self.all_off += bool(cmd.all_off)
        self.max_u = max(self.max_u, float(u.max()))
        if t >= self.next_sample:
            self.rss.append((t, rss_mb()))
            self.next_sample += 600.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=3600.0, help="simulated seconds")
    ap.add_argument("--peer-duration", type=float, default=120.0,
                    help="simulated seconds of the fault-free peer")
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()

    base = builtin_scenario("natural_oscillation")
    simulate(base.replace(duration_s=0.5))  # compile the kernels first
    faults = soak_faults(np.random.default_rng(args.seed), args.duration)
    scen = base.replace(name="soak", duration_s=args.duration, seed=args.seed, faults=faults)
    check = Checker(args.duration)
    w0 = time.perf_counter()
    res = simulate(scen, keep_history=False, on_tick=check)
    wall = time.perf_counter() - w0
    check.rss.append((res.ticks / base.platform.rates.control_rate_hz, rss_mb()))

    peer = Checker(args.peer_duration)
    w1 = time.perf_counter()
    simulate(base.replace(duration_s=args.peer_duration), keep_history=False, on_tick=peer)
    peer_wall = time.perf_counter() - w1

    sim_s = res.ticks / base.platform.rates.control_rate_hz
    out = {
        "scenario": scen.name, "seed": args.seed, "model": scen.model,
        "simulated_s": sim_s, "ticks": res.ticks, "event": res.event,
        "crashed": False, "bad_coil_ticks": check.bad_coil,
        "non_finite_estimate_ticks": check.bad_estimate, "all_off_ticks": check.all_off,
        "max_activation": check.max_u,
        "rss_start_mb": check.rss[0][1], "rss_end_mb": check.rss[-1][1],
        "rss_samples_mb": [[t, m] for t, m in check.rss],
        "fault_windows": {"dropout": len(faults.dropout_windows_s),
                          "stall": len(faults.stall_windows_s),
                          "driver_stall": len(faults.driver_stall_windows_s)},
        "supervisor_counts": res.supervisor_counts,
        "wall_s": wall, "realtime_factor": sim_s / wall,
        "peer": "the same loop without faults",
        "peer_realtime_factor": args.peer_duration / peer_wall,
        "ratio_faults_to_peer": (sim_s / wall) / (args.peer_duration / peer_wall),
    }
    if args.json:
        print(json.dumps(out))
        return
    print(f"soak: {sim_s:.0f} s simulated ({res.ticks} ticks) in {wall:.0f} s "
          f"(x{out['realtime_factor']:.0f} real time; fault-free peer "
          f"x{out['peer_realtime_factor']:.0f}, ratio {out['ratio_faults_to_peer']:.2f})")
    print(f"  bad coil ticks {check.bad_coil}, non-finite estimates {check.bad_estimate}, "
          f"all-off ticks {check.all_off}, event {res.event}")
    print(f"  resident memory {out['rss_start_mb']:.1f} MB at start, "
          f"{out['rss_end_mb']:.1f} MB at the end "
          f"(samples: {', '.join(f'{m:.1f}' for _, m in check.rss)})")
    print(f"  supervisor: {res.supervisor_counts}")


if __name__ == "__main__":
    main()
