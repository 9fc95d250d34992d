"""Hardware in the loop: ``magman run`` against ``magman twin serve`` on this machine.

For each camera mode (positions, rendered frames) the twin is started in its
own process for the run's duration + 10 s and ``magman run --twin`` beside it;
both reports are read.  Then a run is killed with SIGKILL and the twin's
watchdog figure is read.  Side by side in the same script:

* the peer of the timing figures: the same HIL run without SCHED_FIFO and
  without the frozen GC (``--no-realtime``), the plain Python loop;
* the peer of the task figures: ``simulate()`` of the same scenario for the
  same time (the simulator, no wall clock, no processes).

Prints the issue's "Must show" checks (time_to_steady_s < 10,
deadline_miss_frac < 0.01, step_latency_p99_s < 0.001, command_seq_gaps
< 0.1 % of commands_received, max_command_silence_to_all_off_s <= 0.06).

    python benchmarks/hil.py [--json] [--duration S] [--skip-frames] [--skip-peer]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import signal
import subprocess
import sys
import time
from pathlib import Path

SRC = str(Path(__file__).resolve().parents[1] / "src")
KEYS_RUN = ("ticks", "deadline_miss_frac", "step_latency_p50_s", "step_latency_p99_s",
            "wake_latency_p99_s", "frame_age_mean_s", "frame_age_p99_s", "frames_lost",
            "commands_sent", "time_to_steady_s", "y_rms_m", "period_s", "scheduler")
KEYS_TWIN = ("commands_received", "command_seq_gaps", "watchdog_trips",
             "max_command_silence_to_all_off_s", "frames_published", "camera_frames_dropped")

sys.path.insert(0, SRC)
from magman.twin import free_port  # noqa: E402


def magman(*args: str) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=SRC + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.Popen([sys.executable, "-m", "magman.cli", *args], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def start_twin(scenario: str, duration: float, camera: str) -> tuple[subprocess.Popen, int]:
    port = free_port()
    p = magman("twin", "serve", scenario, "--port", str(port), "--duration", str(duration),
               "--camera", camera, "--json")
    line = p.stderr.readline()
    if "serving" not in line:
        p.kill()
        raise RuntimeError(f"twin did not start: {line}{p.stderr.read()}")
    return p, port


def finish(p: subprocess.Popen, timeout: float = 300.0) -> dict:
    out, err = p.communicate(timeout=timeout)
    if p.returncode != 0 or not out.strip():
        raise RuntimeError(f"exit {p.returncode}: {err.strip()[-500:]}")
    return json.loads(out)


def hil(scenario: str, duration: float, camera: str, extra: tuple[str, ...] = ()) -> dict:
    twin, port = start_twin(scenario, duration + 10.0, camera)
    try:
        run = magman("run", scenario, "--twin", f"127.0.0.1:{port}", "--duration",
                     str(duration), "--json", *extra)
        rep = finish(run)
        twin.send_signal(signal.SIGTERM)
        trep = finish(twin)
    finally:
        if twin.poll() is None:
            twin.kill()
    out = {k: rep.get(k) for k in KEYS_RUN}
    out.update({k: trep.get(k) for k in KEYS_TWIN})
    out["truth_time_to_steady_s"] = (trep.get("truth") or {}).get("time_to_steady_s")
    out["detect_p50_s"] = rep.get("source_stats", {}).get("detect_p50_s")
    return out


def sigkill(scenario: str, seconds: float = 5.0) -> dict:
    twin, port = start_twin(scenario, 60.0, "positions")
    try:
        run = magman("run", scenario, "--twin", f"127.0.0.1:{port}", "--duration", "50")
        run.stderr.readline()  # "magman run: ..." once it ticks
        time.sleep(seconds)
        run.kill()
        run.communicate()
        time.sleep(0.3)
        twin.send_signal(signal.SIGTERM)
        trep = finish(twin)
    finally:
        if twin.poll() is None:
            twin.kill()
    return {k: trep.get(k) for k in ("commands_received", "watchdog_trips",
                                     "max_command_silence_to_all_off_s")}


def simulated(scenario: str, duration: float) -> dict:
    from magman.scenario import builtin_scenario
    from magman.simulation import simulate

    r = simulate(builtin_scenario(scenario).replace(duration_s=duration))
    m = r.metrics()
    return {"time_to_steady_s": m.time_to_steady_s, "y_rms_m": m.y_rms_m,
            "period_s": m.period_s, "realtime_factor": r.realtime_factor}


def checks(res: dict) -> dict:
    out = {}
    for mode in ("positions", "frames"):
        r = res.get(mode)
        if not r:
            continue
        out[mode] = {
            "time_to_steady_s<10": r["time_to_steady_s"] is not None and
            r["time_to_steady_s"] < 10,
            "deadline_miss_frac<0.01": r["deadline_miss_frac"] < 0.01,
            "step_latency_p99_s<0.001": r["step_latency_p99_s"] < 0.001,
            "command_seq_gaps<0.1%": r["command_seq_gaps"] < 0.001 * r["commands_received"]}
    if "sigkill" in res:
        out["sigkill"] = {"max_command_silence_to_all_off_s<=0.06":
                          0 < res["sigkill"]["max_command_silence_to_all_off_s"] <= 0.06}
    return out


def ratio(a: float | None, b: float | None) -> float | None:
    return None if a is None or b is None or b == 0 else a / b


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--scenario", default="natural_oscillation")
    ap.add_argument("--duration", type=float, default=60.0, help="run time of each HIL run [s]")
    ap.add_argument("--skip-frames", action="store_true", help="no rendered-frames run")
    ap.add_argument("--skip-peer", action="store_true", help="no --no-realtime peer run")
    args = ap.parse_args()

    load0 = os.getloadavg()
    res: dict = {"scenario": args.scenario, "duration_s": args.duration,
                 "cpus": os.cpu_count(), "loadavg_start": load0}
    res["positions"] = hil(args.scenario, args.duration, "positions")
    if not args.skip_frames:
        res["frames"] = hil(args.scenario, args.duration, "frames")
    if not args.skip_peer:
        res["positions_no_realtime"] = hil(args.scenario, args.duration, "positions",
                                           ("--no-realtime",))
    res["sigkill"] = sigkill(args.scenario)
    res["simulated"] = simulated(args.scenario, args.duration)
    res["loadavg_end"] = os.getloadavg()
    res["max_rss_children_mb"] = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    p = res["positions"]
    res["ratios"] = {
        "time_to_steady_hil_over_sim": ratio(p["time_to_steady_s"],
                                             res["simulated"]["time_to_steady_s"]),
        "y_rms_hil_over_sim": ratio(p["y_rms_m"], res["simulated"]["y_rms_m"])}
    if "positions_no_realtime" in res:
        q = res["positions_no_realtime"]
        res["ratios"]["step_p99_no_realtime_over_realtime"] = ratio(q["step_latency_p99_s"],
                                                                    p["step_latency_p99_s"])
        res["ratios"]["miss_no_realtime_over_realtime"] = ratio(
            q["deadline_miss_frac"], p["deadline_miss_frac"] or 1.0 / max(p["ticks"], 1))
    res["checks"] = checks(res)
    if args.json:
        print(json.dumps(res))
        return
    for mode in ("positions", "frames", "positions_no_realtime"):
        if mode in res:
            print(f"[{mode}]")
            for k, v in res[mode].items():
                print(f"  {k:<34} {v:.4g}" if isinstance(v, float) else f"  {k:<34} {v}")
    print("[sigkill]", res["sigkill"])
    print("[simulated]", res["simulated"])
    print("[ratios]", res["ratios"])
    print("[checks]", res["checks"])
    print(f"load average {load0} -> {res['loadavg_end']}")


if __name__ == "__main__":
    main()
