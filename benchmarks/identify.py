"""Identification of 40 s of recording, and its Jacobian against a one-window-at-a-time peer.

The recording: ``simulate()`` of the shipped natural oscillation for 40 s with a plant
whose tilt, coil factor and friction differ from the scenario the log embeds (as in
tests/test_identify.py), camera noise 0.45 mm, a 2-frame delay.

Ours: ``magman.identify.identify`` on it, whole (reading, the fit with its growing
horizons and two robust passes, the intervals, the verification), wall time; and the
time per simulated window (the fit's wall time over every window run it made, the
members of all perturbed Jacobian calls included).

Side by side, one Jacobian of the same multiple-shooting problem at the fit's start:
ours runs every perturbed member of every window in one parallel compiled call per
recording (:meth:`magman.identify.fit.Problem.jacobian`); the peer is what the same
least-squares problem costs with one simulation at a time -- central differences with
the same steps, each perturbed residual vector computed window by window by the
project's own plant object (``SimplifiedModel.advance``, compiled RK4, one control
period per call), as a user of ``scipy.optimize.least_squares(jac="3-point")`` on a
serial residual function would have it.  Both Jacobians are compared entry by entry.

    python benchmarks/identify.py [--json]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from magman.dynamics import PlantSpec, make_model
from magman.identify import identify
from magman.identify.fit import GLOBAL, STATE_STEP, STEP, Problem
from magman.identify.recordings import read_recording
from magman.identify.shooting import Shooter, hermite
from magman.identify.windows import cut
from magman.recording import Recorder
from magman.scenario import builtin_scenario
from magman.simulation import simulate


def record(path: Path, duration_s: float) -> Path:
    base = builtin_scenario("natural_oscillation")
    p = base.platform
    assumed = base.replace(duration_s=duration_s, seed=11, platform=dataclasses.replace(
        p, camera=dataclasses.replace(p.camera, noise_std_m=4.5e-4, delay_samples=2)))
    truth = dataclasses.replace(assumed.platform, plant=dataclasses.replace(
        p.plant, tilt_deg=0.83, tilt_azimuth_deg=212.0, coil_coefficient_factor=1.08,
        friction_b=0.155))
    rec = Recorder(path, assumed)
    simulate(assumed, plant_model=make_model("simplified", PlantSpec.from_platform(truth)),
             recorder=rec)
    rec.close()
    return path


def serial_residuals(problem: Problem, z: np.ndarray) -> np.ndarray:
    """The problem's residuals, each window simulated alone by the plant object."""
    g = problem.shared(z)
    x = problem.states(z)
    out = []
    for w, win in enumerate(problem.windows):
        rec, sh = problem.recs[win.log], problem.shooters[win.log]
        p = rec.scenario.platform
        tilt = np.hypot(g[0], g[1])
        plant = dataclasses.replace(
            p.plant, tilt_deg=float(tilt),
            tilt_azimuth_deg=float(np.degrees(np.arctan2(g[1], g[0]))),
            coil_coefficient_factor=float(g[2]), friction_b=float(g[3]),
            rolling_resistance=float(g[4]))
        model = make_model("simplified", PlantSpec.from_platform(
            dataclasses.replace(p, plant=plant)))
        xs = x[w].copy()
        states = [xs.copy()]
        for k in range(win.steps):
            xs, ev = model.advance(xs, sh.weights[win.start + k], 0.0, sh.dt)
            states.append(xs.copy() if ev is None else np.full_like(xs, np.nan))
        pred = hermite(np.array(states), sh.dt, win.t_rel_s + g[5])
        out.append(np.nan_to_num(pred, nan=1.0).ravel())
    return np.concatenate(out) - problem.meas


def serial_jacobian(problem: Problem, z: np.ndarray) -> np.ndarray:
    steps = np.concatenate([STEP[problem.idx],
                            np.tile(STATE_STEP, problem.B * len(problem.windows))])
    J = np.empty((problem.meas.size, z.size))
    for j in range(z.size):
        zp, zm = z.copy(), z.copy()
        zp[j] += steps[j]
        zm[j] -= steps[j]
        J[:, j] = (serial_residuals(problem, zp) - serial_residuals(problem, zm)) / (2 * steps[j])
    return J


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--duration", type=float, default=40.0, help="recorded s (40)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        log = record(Path(d) / "run.mcap", args.duration)
        identify([log])  # compile or load the kernels; the timed run below is warm
        t = time.perf_counter()
        ident = identify([log])
        wall = time.perf_counter() - t
        rec = read_recording(log)
        sh = Shooter(rec.scenario, rec.command_t_s, rec.activations, rec.command_t_s[0],
                     rec.t_s[-1] + 0.5)
        fit_w, _ = cut([rec], [sh])
        free = tuple(n for n in GLOBAL if n != "rolling")
        problem = Problem([rec], [sh], fit_w, free)
        z = problem.z0()
        problem.jacobian(z)
        n0 = problem.evaluations
        t = time.perf_counter()
        J_ours = problem.jacobian(z)
        ours_s = time.perf_counter() - t
        members = problem.evaluations - n0
        t = time.perf_counter()
        J_peer = serial_jacobian(problem, z)
        peer_s = time.perf_counter() - t
    scale = np.abs(J_peer).max(axis=0)
    agree = float(np.max(np.abs(J_ours - J_peer) / np.where(scale > 0, scale, 1.0)))
    est = {k: e.value for k, e in ident.estimates.items()}
    out = {
        "recorded_s": args.duration, "cores": os.cpu_count(),
        "identify_wall_s": wall, "under_30_s": wall < 30.0,
        "fit_wall_s": ident.info["fit_wall_s"],
        "simulated_windows": ident.info["simulated_windows"],
        "wall_s_per_simulated_window": ident.info["wall_s_per_simulated_window"],
        "fit_windows": ident.info["fit_windows"], "estimates": est,
        "jacobian": {"windows": len(fit_w), "unknowns": int(z.size),
                     "members_per_call": members, "ours_s": ours_s, "peer_s": peer_s,
                     "ratio": peer_s / ours_s,
                     "ours_s_per_window_run": ours_s / members,
                     "peer_s_per_window_run": peer_s / ((z.size + 1) * len(fit_w)),
                     "max_relative_difference": agree},
    }
    if args.json:
        print(json.dumps(out))
        return
    j = out["jacobian"]
    print(f"identify, {args.duration:g} s recording: {wall:.1f} s wall "
          f"({'under' if wall < 30 else 'OVER'} 30 s), fit {out['fit_wall_s']:.1f} s over "
          f"{out['simulated_windows']} simulated windows = "
          f"{1e3 * out['wall_s_per_simulated_window']:.2f} ms per window")
    print("  estimates: " + ", ".join(f"{k} = {v:.4g}" if v is not None else f"{k} = -"
                                      for k, v in est.items()))
    print(f"one Jacobian ({j['windows']} windows, {j['unknowns']} unknowns): ours "
          f"{1e3 * j['ours_s']:.0f} ms ({j['members_per_call']} window runs in one parallel "
          f"call, {1e6 * j['ours_s_per_window_run']:.0f} us each), peer {j['peer_s']:.2f} s "
          f"(one window at a time, {1e3 * j['peer_s_per_window_run']:.2f} ms each): "
          f"{j['ratio']:.0f}x; largest difference {j['max_relative_difference']:.1e} "
          "of a column's scale")


if __name__ == "__main__":
    main()
