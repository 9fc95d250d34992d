"""Benchmark: the C99 firmware core against the Python reference, on the host and in QEMU.

* SIL: every shipped single-ball scenario whose estimator and controller the
  firmware has, simulated with ``[controller] backend = "c"`` and with the
  Python step, same seed; the largest relative difference of the continuous
  metrics (flat speed, period, y RMS, estimate RMS) and of the time to steady
  oscillation.  Side by side: the host wall time per tick of both steps (the
  peer is the Python step, numba-compiled), and their ratio.
* Vectors: the full set (:data:`magman.firmware_vectors.STEP_CASES`, kernels) generated
  from the Python reference, run on the host and under ``qemu-system-arm``
  (netduinoplus2, -icount): passed / total, the largest instruction count of
  one step (SysTick under -icount, exact to one instruction), then for each
  case's worst tick an exact trace (one instruction per block, execution log)
  with the Cortex-M4 cycle bound.
* Size: flash and RAM of the controller device firmware (pil.elf).
* PIL: ``magman twin serve`` and ``magman run`` with the step in the emulated
  microcontroller for ``--pil-duration`` s: the time to steady oscillation.

Usage: ``python benchmarks/firmware.py [--json] [--no-pil] [--no-rendered] [--pil-duration S]``.
Needs arm-none-eabi-gcc and qemu-system-arm for the target figures (else null).
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from magman import firmware as fw
from magman import firmware_vectors as fv
from magman._version import __version__
from magman.scenario import SCENARIO_DIR, builtin_scenario
from magman.simulation import simulate

METRICS = ("flat_speed_m_s", "period_s", "y_rms_m", "estimate_rms_m")


def sil(include_rendered: bool) -> dict:
    rows, skipped = [], {}
    for path in sorted(SCENARIO_DIR.glob("*.toml")):
        sc = builtin_scenario(path.stem)
        if sc.initial.n_balls != 1:
            continue
        if sc.sensor.mode == "rendered" and not include_rendered:
            skipped[sc.name] = "rendered sensor (--rendered to include)"
            continue
        try:
            fw.config_array(sc)
        except ValueError as exc:
            skipped[sc.name] = str(exc)
            continue
        t0 = time.perf_counter()
        rp = simulate(sc)
        tp = time.perf_counter() - t0
        t0 = time.perf_counter()
        rc = simulate(sc.replace(controller_backend="c"))
        tc = time.perf_counter() - t0
        mp, mc = rp.metrics().to_dict(), rc.metrics().to_dict()
        rel = {k: abs(mc[k] - mp[k]) / abs(mp[k]) for k in METRICS
               if isinstance(mp.get(k), float) and isinstance(mc.get(k), float) and mp[k] != 0}
        tts = (mp.get("time_to_steady_s"), mc.get("time_to_steady_s"))
        rows.append({"scenario": sc.name, "rel_diff": rel,
                     "time_to_steady_s": {"python": tts[0], "c": tts[1]},
                     "time_to_steady_diff_s": abs(tts[0] - tts[1])
                     if None not in tts else (0.0 if tts == (None, None) else math.inf),
                     "sim_wall_s": {"python": tp, "c": tc}, "ticks": int(rp.ticks)})
    return {"rows": rows, "skipped": skipped}


def host_step_timing() -> dict:
    """Wall time per tick of the Python and the C step on the same recorded inputs."""
    from magman.step import ControlStep

    sc = builtin_scenario("natural_oscillation").replace(duration_s=4.0)
    inputs = fv.recorded_inputs(sc)
    out = {}
    for name, make in (("python", ControlStep), ("c", fw.CControlStep)):
        st = make(sc)
        for t, ms, s in inputs[:300]:  # warm
            st.step(t, ms, driver_status=s)
        st.reset()
        t0 = time.perf_counter()
        for t, ms, s in inputs:
            st.step(t, ms, driver_status=s)
        out[name] = (time.perf_counter() - t0) / len(inputs)
    return {"python_step_us": out["python"] * 1e6, "c_step_us": out["c"] * 1e6,
            "python_over_c": out["python"] / out["c"]}


def vectors(work: Path) -> dict:
    vc = work / "vectors.c"
    t0 = time.perf_counter()
    counts = fv.write_vectors_c(vc)
    gen = time.perf_counter() - t0
    host = fw.parse_runner_output(subprocess.run(
        [str(fw.build_host_runner(vc, work / "run_host"))], capture_output=True,
        text=True).stdout)
    res = {"generated_s": gen, "counts": counts, "host_passed": host.get("passed"),
           "host_total": host.get("total")}
    if fw.cross_compiler() is None or fw.qemu_arm() is None:
        return res
    elf = fw.build_vectors_elf(vc, work / "target")
    q = fw.parse_runner_output(fw.run_qemu(elf))
    res.update({"qemu_passed": q.get("passed"), "qemu_total": q.get("total"),
                "qemu_groups": q["groups"], "icount_instructions": q["max_step_instructions"],
                "worst_tick": q["max_step_at"]})
    names = [c[0] for c in fv.STEP_CASES]
    traces = {}
    for case, tick in q["max_step_at"].items():
        t_elf = fw.build_vectors_elf(vc, work / f"trace_{case}",
                                     f"-DVEC_TRACE_CASE={names.index(case)} "
                                     f"-DVEC_TRACE_TICK={tick}")
        tr = fw.trace_step(t_elf)
        traces[case] = {"tick": tick, "instructions": tr["instructions"],
                        "cycles_bound": tr["cycles_bound"],
                        "top_functions": dict(list(tr["by_function"].items())[:5])}
    res["traces"] = traces
    return res


def pil(duration_s: float) -> dict:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    text = (SCENARIO_DIR / "natural_oscillation.toml").read_text()
    text = text.replace('kind = "natural_oscillation"', 'kind = "natural_oscillation"\n'
                        'backend = "pil"', 1)
    with tempfile.TemporaryDirectory() as d:
        scen = Path(d) / "natural_oscillation_pil.toml"
        scen.write_text(text)
        magman = [sys.executable, "-m", "magman.cli"]
        twin = subprocess.Popen([*magman, "twin", "serve", "natural_oscillation", "--port",
                                 str(port), "--duration", str(duration_s + 15), "--json"],
                                stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        time.sleep(3.0)
        run = subprocess.run([*magman, "run", str(scen), "--twin", f"127.0.0.1:{port}",
                              "--duration", str(duration_s), "--json"], capture_output=True,
                             text=True, timeout=duration_s + 120)
        twin.terminate()
        twin.wait(timeout=30)
    try:
        rep = json.loads(run.stdout)
    except json.JSONDecodeError:
        return {"error": run.stderr.strip().splitlines()[-1:] or ["no output"]}
    keys = ("ticks", "deadline_miss_frac", "step_latency_p50_s", "step_latency_p99_s",
            "time_to_steady_s", "all_off_ticks", "frames_lost")
    return {k: rep.get(k) for k in keys}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--no-pil", action="store_true")
    ap.add_argument("--rendered", action="store_true",
                    help="include natural_oscillation_rendered in the SIL comparison (slow)")
    ap.add_argument("--pil-duration", type=float, default=30.0)
    args = ap.parse_args()
    out: dict = {"version": __version__, "model": "simplified", "seed": "scenario's"}
    s = sil(args.rendered)
    out["sil"] = s
    rels = [v for r in s["rows"] for v in r["rel_diff"].values()]
    out["sil_max_metric_rel_diff"] = max(rels) if rels else None
    out["sil_time_to_steady_max_diff_s"] = max(r["time_to_steady_diff_s"] for r in s["rows"])
    out["host_step"] = host_step_timing()
    with tempfile.TemporaryDirectory() as d:
        v = vectors(Path(d))
    out["vectors"] = v
    out["qemu_vectors_passed"] = v.get("qemu_passed")
    out["qemu_vectors_total"] = v.get("qemu_total")
    tr = v.get("traces", {})
    out["instructions_per_step_max"] = max((t["instructions"] for t in tr.values()),
                                           default=None)
    out["cycles_per_step_bound"] = max((t["cycles_bound"] for t in tr.values()), default=None)
    out["cycle_budget_per_step"] = 168_000_000 // 270
    if fw.cross_compiler() is not None:
        out.update(fw.elf_sizes(fw.build_pil_elf()))
    else:
        out["flash_bytes"] = out["ram_bytes"] = None
    if not args.no_pil and fw.qemu_arm() is not None:
        out["pil"] = pil(args.pil_duration)
        out["pil_time_to_steady_s"] = out["pil"].get("time_to_steady_s")
    else:
        out["pil_time_to_steady_s"] = None
    if args.json:
        print(json.dumps(out, default=float))
        return
    print(f"SIL: max relative metric difference {out['sil_max_metric_rel_diff']:.2e}, "
          f"time to steady max diff {out['sil_time_to_steady_max_diff_s']:.3f} s "
          f"({len(s['rows'])} scenarios; skipped: {', '.join(s['skipped'])})")
    h = out["host_step"]
    print(f"host step: Python {h['python_step_us']:.1f} us, C {h['c_step_us']:.1f} us "
          f"(ratio {h['python_over_c']:.1f})")
    print(f"vectors: host {v['host_passed']}/{v['host_total']}, QEMU "
          f"{out['qemu_vectors_passed']}/{out['qemu_vectors_total']}")
    print(f"instructions per step (max, exact trace): {out['instructions_per_step_max']}; "
          f"cycle bound {out['cycles_per_step_bound']} of {out['cycle_budget_per_step']}")
    for case, t in tr.items():
        print(f"  {case:22s} tick {t['tick']:4d}: {t['instructions']:6d} instructions, "
              f"<= {t['cycles_bound']:6d} cycles")
    print(f"flash {out.get('flash_bytes')} B, RAM {out.get('ram_bytes')} B")
    print(f"PIL: {out.get('pil')}")


if __name__ == "__main__":
    np.seterr(all="ignore")
    main()
