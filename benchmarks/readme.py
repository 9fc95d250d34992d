"""The README's figures, written from ``benchmarks/results.json`` alone.

Every measured number in README.md stands between a pair of markers::

    <!-- bench:NAME -->
    ...generated text...
    <!-- /bench:NAME -->

and this script rewrites what lies between them from the results file, through
the templates below (``{entry.key.subkey:format}`` picks a value from an
entry's JSON; ``{machine.cpu}`` and ``{versions.numpy}`` the file's header).
``tests/test_readme.py`` renders the README from the committed results file and
fails when it differs from the committed README, so a figure cannot be edited by
hand or go stale without the file.  Example::

    python benchmarks/readme.py benchmarks/results.json README.md
    python benchmarks/readme.py benchmarks/results.json README.md --check
"""

from __future__ import annotations

import argparse
import json
import re
import string
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

MARKER = re.compile(r"(<!-- bench:(?P<name>[a-z0-9_]+) -->\n)(?P<body>.*?)"
                    r"(<!-- /bench:(?P=name) -->)", re.S)


class _Missing(KeyError):
    pass


class _Fmt(string.Formatter):
    """``{a.b.c:fmt}`` walks dictionaries (``results[a]['result'][b][c]`` for an entry)."""

    def __init__(self, data: dict) -> None:
        self.data = data

    def get_field(self, field_name: str, args: Any, kwargs: Any) -> tuple[Any, str]:
        head, *rest = field_name.split(".")
        if head in ("machine", "versions", "date"):
            obj: Any = self.data[head]
        else:
            try:
                entry = self.data["results"][head]
            except KeyError:
                raise _Missing(f"no entry {head!r} in the results file") from None
            if rest and rest[0] in ("date", "command", "wall_s"):
                obj = entry
            else:
                obj = entry.get("result")
                if obj is None:
                    raise _Missing(f"entry {head!r} has no result "
                                   f"({entry.get('error', 'see its exit code')})")
        for key in rest:
            try:
                obj = obj[int(key)] if isinstance(obj, list) else obj[key]
            except (KeyError, IndexError, ValueError, TypeError):
                raise _Missing(f"{field_name}: no key {key!r}") from None
        return obj, field_name

    def format_field(self, value: Any, format_spec: str) -> str:
        if format_spec == "day":
            return str(value)[:10]
        if format_spec == "int":  # thousands with a thin space, as the README writes them
            return f"{round(value):,}".replace(",", "\u202f")
        if format_spec == "ms":
            return f"{value * 1e3:.2f}"
        if format_spec == "pct":
            return f"{value * 100:.2f}"
        if format_spec == "g2":
            return f"{value:.2g}"
        return super().format_field(value, format_spec)


def _fill(fmt: _Fmt, template: str) -> str:
    try:
        return fmt.format(template)
    except _Missing as exc:
        return f"(not measured: {exc.args[0]})"


def _bench_table(fmt: _Fmt) -> str:
    """One row per benchmark; a row whose entry is missing says so and the others stand."""
    lines = ["| script | peer, same work, same run | headline |", "|---|---|---|"]
    lines += [f"| {a} | {b} | {_fill(fmt, c)} |" for a, b, c in BENCH_ROWS]
    return "\n".join(lines) + "\n"


# A table row per benchmark: (command, peer, headline); ``{id.key}`` reads entry ``id``.
BENCH_ROWS: list[tuple[str, str, str]] = [
    ("`hil.py --json`", "the same HIL run without SCHED_FIFO/GC freeze; `simulate()` of the "
     "scenario",
     "twin + `magman run`, {hil.duration_s:.0f} s at 270 Hz: steady at "
     "{hil.positions.time_to_steady_s:.2f} s (simulated {hil.simulated.time_to_steady_s:.2f} s), "
     "deadline misses {hil.positions.deadline_miss_frac:pct} %, step latency p50 "
     "{hil.positions.step_latency_p50_s:ms} ms / p99 {hil.positions.step_latency_p99_s:ms} ms "
     "(peer p99 {hil.positions_no_realtime.step_latency_p99_s:ms} ms), "
     "{hil.positions.command_seq_gaps} of {hil.positions.commands_received:int} commands lost; "
     "rendered frames: p99 {hil.frames.step_latency_p99_s:ms} ms, misses "
     "{hil.frames.deadline_miss_frac:pct} %; SIGKILL of the runtime → coils off after "
     "{hil.sigkill.max_command_silence_to_all_off_s:.3f} s (watchdog)"),
    ("`startup_stalls.py --runs 30 --json`", "—",
     "{startup_stalls.runs} starts of `magman run` against a fresh twin: the largest step "
     "latency over each run's first 300 ticks min/median/p90/max "
     "{startup_stalls.this.first_300_ticks_max_step_latency.min_s:ms}/"
     "{startup_stalls.this.first_300_ticks_max_step_latency.median_s:ms}/"
     "{startup_stalls.this.first_300_ticks_max_step_latency.p90_s:ms}/"
     "{startup_stalls.this.first_300_ticks_max_step_latency.max_s:ms} ms, "
     "{startup_stalls.this.first_300_ticks_max_step_latency.under_5ms} of "
     "{startup_stalls.runs} under 5 ms; {startup_stalls.this.watchdog_overruns} watchdog "
     "overruns"),
    ("`view_overhead.py --json`", "the same HIL run without a viewer, runs alternated",
     "with a headless Chromium watching: p99 {view_overhead.median.with.step_latency_p99_s:ms} ms "
     "against {view_overhead.median.without.step_latency_p99_s:ms} ms (ratio "
     "{view_overhead.step_latency_p99_ratio_with_over_without:.2f}), misses "
     "{view_overhead.median.with.deadline_miss_frac:pct} %, page redraws "
     "{view_overhead.median.with.page_updates_per_s:.1f} /s"),
    ("`firmware.py --json`", "the Python step on the same inputs",
     "SIL metrics within {firmware.sil_max_metric_rel_diff:g2} (time to steady "
     "{firmware.sil_time_to_steady_max_diff_s:g2} s); {firmware.qemu_vectors_passed}/"
     "{firmware.qemu_vectors_total} vectors pass under QEMU; "
     "{firmware.instructions_per_step_max:int} instructions per step at most (≤ "
     "{firmware.cycles_per_step_bound:int} cycles of {firmware.cycle_budget_per_step:int} at "
     "168 MHz/270 Hz); flash {firmware.flash_bytes:int} B, RAM {firmware.ram_bytes:int} B; "
     "PIL steady at {firmware.pil.time_to_steady_s:.2f} s (deadline misses "
     "{firmware.pil.deadline_miss_frac:pct} %: the emulator, not a board)"),
    ("`closed_loop.py --json`", "the same loop with a `solve_ivp` RK45 plant",
     "{closed_loop.realtime_factor:.0f}× real time compiled (one kernel; tick by tick "
     "{closed_loop.objects_realtime_factor:.0f}×, the same run), {closed_loop.speedup:.0f}× "
     "the peer "
     "({closed_loop.peer_realtime_factor:.1f}× real time), "
     "{closed_loop.cpu_s_per_10_s_simulated:.2f} s CPU per 10 s simulated"),
    ("`allocation.py --json`", "`scipy.optimize.lsq_linear` (bvls, tol 1e-14)",
     "4×4: {allocation.ours_median_us:.1f} µs median, {allocation.speedup:.0f}× faster, costs "
     "equal to {allocation.max_rel_cost_diff:g2}; 16×16 with 4 balls: "
     "{allocation.ours_16x16_4ball_median_us:.0f} µs median (bvls "
     "{allocation.lsq_linear_16x16_4ball_median_us:int} µs), "
     "{allocation.max_rel_cost_diff_16x16_4ball:g2}"),
    ("`rolling.py --json`", "scipy DOP853 (rtol 1e-10)",
     "{rolling.speedup_vs_scipy_dop853:.1f}× faster; {rolling.ensemble_size:int}-ball ensemble "
     "{rolling.ensemble_ball_seconds_per_wall_second:int} ball-s per wall s at "
     "{rolling.max_rel_energy_drift:g2} energy drift"),
    ("`two_balls.py --seeds 20 --json`", "phase-shifted `ReferenceTracking` (0, T/4); two "
     "independent oscillators",
     "cascade {two_balls.successes}/{two_balls.seeds} in sync, {two_balls.total_collisions} "
     "collisions, sync ≤ {two_balls.max_time_to_sync_s:.2f} s; phase-shifted tracking "
     "{two_balls.peers.phase_shifted_reference.successes}/{two_balls.seeds} "
     "({two_balls.peers.phase_shifted_reference.total_collisions} collisions in "
     "{two_balls.peers.phase_shifted_reference.seeds_with_collision} seeds; median sync "
     "{two_balls.peers.phase_shifted_reference.median_time_to_sync_s:.1f} s); independent "
     "{two_balls.peers.independent.successes}/{two_balls.seeds}"),
    ("`batched.py --json`", "the same members through `simulate()` one by one, and in one "
     "process per core",
     "{batched.batch_size:int} demo runs of {batched.duration_s:.0f} s (own seeds, friction, "
     "coil error, tilt): {batched.ball_seconds_per_wall_second:int} ball-s per wall s (best of "
     "{batched.repeats}; median {batched.ball_seconds_per_wall_second_median:int}), "
     "{batched.speedup_vs_sequential:.1f}× one by one "
     "({batched.sequential_ball_seconds_per_wall_second:.1f}), "
     "{batched.speedup_vs_processes:.1f}× in processes "
     "({batched.processes_ball_seconds_per_wall_second:.1f}); "
     "{batched.identical_members} of {batched.sequential_members} checked members "
     "bit-identical to their `simulate()`"),
    ("`structures.py --json`", "`simulate()` of the same members in one process per core",
     "{structures.n_structures} shipped structures (all but the rendered) in the kernel: "
     "{structures.n_meeting_goal} at ≥ 1500 ball-s per wall s, the slowest "
     "{structures.min_scenario} {structures.min_ball_seconds_per_wall_second:int} "
     "({structures.min_speedup_vs_processes:.1f}× the processes); "
     "{structures.fallback_total} fallbacks; {structures.identical_total} of "
     "{structures.checked_total} checked members bit-identical"),
    ("`c_peer.py --json`", "the same work in C99 at `-O3 -march=native` (the firmware's "
     "`plant.c`; its `allocation.c` in float64; a whole C loop of the float32 step and "
     "`plant.c`)",
     "demo, µs per member tick on one core: plant {c_peer.demo.us_per_member_tick.our_plant:.2f} "
     "against C {c_peer.demo.us_per_member_tick.c_plant:.2f} (end states equal bit for bit: "
     "{c_peer.all_plants_equal}), allocation {c_peer.demo.us_per_member_tick.our_alloc:.2f} "
     "against C {c_peer.demo.us_per_member_tick.c_alloc:.2f}, our whole tick "
     "{c_peer.demo.us_per_member_tick.our_tick:.2f} against the C loop's "
     "{c_peer.demo.c_loop.us_per_tick:.2f}; plant and allocation alone at the faster of each, "
     "{c_peer.demo.floor_us:.2f} µs, cap {c_peer.cores} cores at "
     "{c_peer.demo.ceiling_ball_s_per_s:int} ball-s per wall s (the C loop at "
     "{c_peer.demo.c_loop.ceiling_ball_s_per_s:int}) against issue 21's "
     "{c_peer.demo.goal:int}; that cap reaches its structure's goal for "
     "{c_peer.n_ceiling_meets_goal} of {c_peer.n_structures}"),
    ("`compile.py --json`", "the same kernels loaded from numba's cache",
     "{compile.kernel_sets} kernel sets ({compile.signatures} signatures) compiled in "
     "{compile.compile.wall_s:.0f} s wall ({compile.compile.cpu_s:.0f} s CPU) from an empty "
     "cache, by {compile.jobs_compiling} of the {compile.warm_up_jobs} warm-up jobs (the others "
     "run on kernels compiled before them); loaded from it in "
     "{compile.load_cached.wall_s:.1f} s"),
    ("`identify.py --json`", "the same least-squares problem's Jacobian with one window "
     "simulated at a time (the plant object, central differences)",
     "{identify.recorded_s:.0f} s recording identified in {identify.identify_wall_s:.1f} s wall "
     "({identify.simulated_windows:int} windows simulated, "
     "{identify.wall_s_per_simulated_window:ms} ms each); one Jacobian "
     "({identify.jacobian.windows} windows, {identify.jacobian.unknowns} unknowns) "
     "{identify.jacobian.ours_s:ms} ms against {identify.jacobian.peer_s:.2f} s, "
     "{identify.jacobian.ratio:.0f}×, the two equal to "
     "{identify.jacobian.max_relative_difference:g2} of a column's scale"),
    ("`vector_env.py --json`", "Gymnasium's `SyncVectorEnv` of the same members",
     "{vector_env.num_envs:int} members: {vector_env.batched_steps_per_s:int} member-steps per "
     "s, {vector_env.speedup:.1f}× ({vector_env.sync_steps_per_s:int}); "
     "{vector_env.identical_members}/{vector_env.sync_envs} members identical"),
    ("`n_balls.py --balls 3 --seeds 20 --json`", "phase-shifted reference tracking",
     "thesis bowl (4×4): {n_balls_4x4.successes}/{n_balls_4x4.seeds}, "
     "{n_balls_4x4.total_collisions} collisions (peer {n_balls_4x4.peer_successes}/"
     "{n_balls_4x4.seeds}, {n_balls_4x4.peer_total_collisions}); `--bowl 8x8`: "
     "{n_balls_8x8.successes}/{n_balls_8x8.seeds}, {n_balls_8x8.total_collisions} collisions "
     "(`docs/sweeps.md` says why)"),
    ("`vision.py --json`", "`cv2.HoughCircles` pipelines doing the same work",
     "one ball {vision.same_work.one_ball_hough_pipeline_over_thesis:.0f}× faster than the whole "
     "Hough pipeline for one colour, four balls "
     "{vision.same_work.four_balls_hough_pipeline_over_search:.1f}× (search) and "
     "{vision.same_work.four_balls_hough_pipeline_over_tracking:.0f}× (tracking); on MuJoCo's "
     "independent renderer: flat mean {vision.mujoco_flat_mean_mm:.3f} mm, slopes p95 "
     "{vision.mujoco_slope_p95_mm:.3f} mm, {vision.mujoco_missed} balls missed (Hough through "
     "the same correction {vision.mujoco_hough_flat_mean_mm:.3f} mm); our renderer: flat mean "
     "{vision.r15mm_flat_mean_mm:.3f} mm, slopes p95 {vision.r15mm_slope_corrected_p95_mm:.2f} mm "
     "corrected ({vision.r15mm_slope_homography_p95_mm:.1f} mm homography)"),
    ("`soak.py --json`", "a fault-free run of the same length",
     "{soak.simulated_s:int} simulated s with random dropouts, stalls, outliers, "
     "lost balls and driver stalls: {soak.ticks:int} ticks at {soak.realtime_factor:.0f}× real "
     "time (fault-free peer {soak.peer_realtime_factor:.0f}×), crashed: "
     "{soak.crashed}, {soak.bad_coil_ticks} ticks with a bad coil value, "
     "{soak.non_finite_estimate_ticks} non-finite estimates, "
     "{soak.supervisor_counts.ball_lost} losses, {soak.supervisor_counts.reacquired} "
     "re-acquired, resident memory {soak.rss_start_mb:.1f} → {soak.rss_end_mb:.1f} MB"),
    ("`bad_inputs.py --n 200 --json`", "— (its own spoiling rules, not the schema's)",
     "{bad_inputs.n_cases} fresh bad inputs ({bad_inputs.n_scenario_files} scenario files, "
     "{bad_inputs.n_sweep_specs} sweep specs, {bad_inputs.n_command_lines} command lines): "
     "{bad_inputs.n_broken} break the contract"),
    ("`startup.py --json`", "`python -c pass`; `python -c 'import numpy, numba, "
     "matplotlib.figure'`",
     "`magman --help` {startup.help.wall_s:.3f} s; a second `magman demo --out DIR --json` "
     "{startup.demo.wall_s:.2f} s wall (median of runs from {startup.demo.wall_min_s:.2f} to "
     "{startup.demo.wall_max_s:.2f} s; CPU of all its processes {startup.demo.cpu_s:.2f} s)"),
]

TEMPLATES: dict[str, str | Callable[[_Fmt], str]] = {
    "machine": "Figures measured by `make bench` on {date:day} ({machine.cpu}, "
               "{machine.cores} cores, {machine.memory_gib} GiB; Python {machine.python}, "
               "numpy {versions.numpy}, numba {versions.numba}, scipy {versions.scipy}); every "
               "number below is in `benchmarks/results.json` with its command and its date.\n",
    "benchmarks": _bench_table,
    "tests": "`make test` runs the default suite: {tests.passed:int} passed, "
             "{tests.skipped} skipped and {tests.deselected_slow} slow ones deselected, in "
             "{tests.suite_wall_s:.0f} s on this machine once installed (the tests that do not "
             "read the wall clock on every core, then those that do one at a time: "
             "`tools/run_tests.py`); from a fresh clone "
             "`bash .ci/run` (install, compilation of the kernels the tests call, the suite) "
             "took {fresh_clone.ci_wall_s:.0f} s.\n",
    "first_run": "On the machine of the figures below, the first `make demo` from a fresh "
                 "clone took {fresh_demo.first_wall_s:.0f} s (every package downloaded, the "
                 "tick-by-tick loop's kernels compiled once). It also starts the one-kernel "
                 "loop's compile in the background, ready "
                 "{fresh_demo.fast_loop_ready_after_first_s:.0f} s after the first demo "
                 "ended; a demo in the meantime runs tick by tick "
                 "({fresh_demo.second_at_once_wall_s:.1f} s, the same results), and every "
                 "demo after it takes {fresh_demo.second_wall_s:.1f} s.\n",
}

def render(readme: str, results: dict) -> str:
    """``readme`` with every marked block rewritten from ``results``."""
    fmt = _Fmt(results)

    def sub(m: re.Match[str]) -> str:
        name = m["name"]
        if name not in TEMPLATES:
            raise KeyError(f"README block bench:{name} has no template in benchmarks/readme.py")
        t = TEMPLATES[name]
        body = t(fmt) if callable(t) else _fill(fmt, t).rstrip("\n") + "\n"
        return m.group(1) + body + m.group(4)

    return MARKER.sub(sub, readme)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("results", help="benchmarks/results.json")
    ap.add_argument("readme", help="README.md")
    ap.add_argument("--check", action="store_true", help="exit 1 if the README differs")
    args = ap.parse_args(argv)
    results = json.loads(Path(args.results).read_text())
    path = Path(args.readme)
    old = path.read_text()
    new = render(old, results)
    if args.check:
        if new != old:
            print(f"{path} differs from what {args.results} gives: run make readme",
                  file=sys.stderr)
            return 1
        return 0
    if new != old:
        tmp = path.with_suffix(".md.tmp")
        tmp.write_text(new)
        tmp.replace(path)
        print(f"rewrote the measured blocks of {path}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
