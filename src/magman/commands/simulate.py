"""``magman simulate SCENARIO.toml`` and ``magman demo [NAME]``: closed-loop runs."""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING, Any

from magman.cli import EXIT_EVENT, print_json

if TYPE_CHECKING:
    from magman.scenario import Scenario

def register(sub: argparse._SubParsersAction) -> None:
    """Add ``simulate`` and ``demo``."""
    from magman.cli import SCENARIO_DIR, help_kwargs

    s = sub.add_parser("simulate", help="run a scenario file through the closed loop",
                       description="Run a scenario file through the closed loop. Exit code 1 "
                       "if the run ended in an event (a ball left the surface, or the state "
                       "turned non-finite), 2 on bad input or when --out/--record is in use by "
                       "another process (named). Ctrl-C or SIGTERM ends the loop at its next "
                       "tick and writes what was done (marked cut_short in metrics.json and "
                       "--json; the log closed): exit 130 after SIGINT, 143 after SIGTERM.",
                       **help_kwargs(f"magman simulate {SCENARIO_DIR / 'reference_tracking.toml'}"
                                     " --duration 5 --out out --json"))
    s.add_argument("scenario", help=f"scenario TOML file (examples in {SCENARIO_DIR})")
    _common(s)
    s.set_defaults(func=_simulate, quick_exit=True)
    d = sub.add_parser("demo", help="run a shipped scenario (default: natural_oscillation)",
                       description="Run a shipped scenario by name (magman demo --list). "
                       "Exit codes as for simulate.",
                       **help_kwargs("magman demo two_ball_sync --out out/sync --json"))
    d.add_argument("name", nargs="?", default="natural_oscillation",
                   help="shipped scenario name (default: natural_oscillation)")
    d.add_argument("--list", action="store_true",
                   help="list the shipped scenarios and their folder")
    _common(d)
    d.set_defaults(func=_demo, quick_exit=True)


def _common(p: argparse.ArgumentParser) -> None:
    from magman.cli import nonnegative_int, positive_float

    p.add_argument("--out", default="out", metavar="DIR",
                   help="directory for series.npz/.parquet, metrics.json and the figures "
                   "(default: out)")
    p.add_argument("--json", action="store_true",
                   help="print one JSON object: scenario, seed, model, version, event, "
                   "event_time_s and the metrics")
    p.add_argument("--model", choices=("simplified", "rolling"), help="override the plant model")
    p.add_argument("--duration", type=positive_float, metavar="S", help="override duration_s")
    p.add_argument("--seed", type=nonnegative_int, help="override the noise seed (>= 0)")
    p.add_argument("--no-plots", action="store_true", help="skip the figures")
    p.add_argument("--record", metavar="LOG", help="record the run into LOG (.mcap; an "
                   "array export LOG.npz is written beside it)")
    p.add_argument("--view", type=nonnegative_int, metavar="PORT", default=None,
                   help="serve a live view on http://127.0.0.1:PORT/ and pace the simulation "
                   "to wall-clock time (0: any free port)")
    p.add_argument("--speed", type=positive_float, default=None, metavar="X",
                   help="with --view: simulated seconds per wall-clock second (default: 1)")
    p.add_argument("--plugin", action="append", default=[], metavar="MODULE",
                   help="import MODULE (or a .py file) first, to register its controllers "
                   "or estimators (repeatable; installed entry points need no option)")


def run_and_report(scenario: Scenario, args: argparse.Namespace) -> int:
    """Run a scenario; write the series, metrics.json and figures; print the table or JSON.

    ``--out`` and ``--record`` are locked first (exit 2 at once if another process
    writes them).  SIGINT/SIGTERM during the run end the loop at its next tick;
    what was done is written, marked ``cut_short``, and the exit code is 130/143.
    """
    import contextlib

    from magman.interrupts import StopOnSignal

    with StopOnSignal() as stop, contextlib.ExitStack() as held:
        return _run_and_report(scenario, args, stop, held)


def _run_and_report(scenario: Scenario, args: argparse.Namespace, stop: Any, held: Any) -> int:
    from magman.commands.recording import plot_atomic
    from magman.interrupts import exit_code
    from magman.outputs import OutputLock, check_output_dir
    from magman.params import ParameterError
    from magman.progress import Progress, Ticker
    from magman.runs import run_record, save_run
    from magman.simulation import simulate
    from magman.warmup import warm_up

    if args.speed is not None and args.view is None:
        raise ParameterError(f"--speed {args.speed:g} goes with --view PORT (it paces the live "
                             "view); without --view the run goes as fast as it can")
    out = check_output_dir(args.out, "--out")
    changes = {}
    if args.model:
        changes["model"] = args.model
    if args.duration is not None:
        changes["duration_s"] = args.duration
    if args.seed is not None:
        changes["seed"] = args.seed
    if changes:
        try:
            scenario = scenario.replace(**changes)
        except ParameterError as exc:
            opts = [o for o, k in (("--duration", "duration_s"), ("--seed", "seed"),
                                   ("--model", "model")) if k in changes]
            raise ParameterError(f"{', '.join(opts)}: {exc}") from None
    if args.record is not None:
        from magman.outputs import check_output_file

        check_output_file(args.record, "--record", suffixes=(".mcap",))
        held.enter_context(OutputLock(args.record, "--record"))  # one writer: exit 2 now
    held.enter_context(OutputLock(out, "--out", folder=True))
    # The drawing processes import matplotlib while the loop runs on the other core.
    workers = None
    if not args.no_plots and args.view is None:
        from magman.figure_workers import start_figure_workers

        workers = start_figure_workers()
        if workers is not None:
            held.callback(workers.close)
    # Load (or, on the first run, compile) the kernels before the timed run, so that the
    # real-time factor measures the loop alone.
    # Silent when the kernels load from the cache (well under the ticker's 2 s); the first
    # run of a kind of loop compiles them once, and the ticker says so.
    with Ticker("compiling the kernels this run needs (first use only; later runs load "
                "them from the cache)", expected_s=35.0 if _is_demo_loop(scenario) else None):
        warm_s = warm_up(scenario)
    stop.arm()  # from here on the first signal ends the loop and what was done is written
    recorder = None
    if args.record is not None:
        from magman.recording import Recorder

        recorder = Recorder(args.record, scenario, origin="simulate")
    try:
        if args.view is not None:
            from magman.runs import builtin_scenario_names
            from magman.scenario import builtin_scenario
            from magman.view.live import simulate_viewed

            result = simulate_viewed(
                scenario, args.view, speed=1.0 if args.speed is None else args.speed,
                scenarios=builtin_scenario_names(), load=builtin_scenario, recorder=recorder,
                stop=stop,
                announce=lambda url: print(f"live view on {url}", file=sys.stderr, flush=True))
        else:
            result = simulate(scenario, progress=Progress(f"simulating {scenario.name}"),
                              recorder=recorder, controls=stop)
    finally:
        if recorder is not None:
            recorder.close()
    cut = stop.name if result.event == "stopped" and stop.stop else None
    if cut:
        print(f"magman: {cut}: the run was stopped at t = {result.event_time_s:.3f} s; "
              "writing what was done (cut_short)", file=sys.stderr, flush=True)
    files: list[str] = []
    if workers is not None:  # they draw (into a hidden folder) while this process saves
        tmp = Path(tempfile.mkdtemp(prefix=".figures-", dir=out))
        held.callback(shutil.rmtree, tmp, ignore_errors=True)
        workers.submit(result, tmp)
        files = [str(out / Path(f).name) for f in workers.paths()]
    elif not args.no_plots:
        files = plot_atomic(result, out)
    paths = save_run(result, out, extra={"figures": [str(f) for f in files],
                                         "warm_up_wall_time_s": warm_s,
                                         "cut_short": bool(cut), "stopped_by": cut})
    if workers is not None:  # each figure appears whole or not at all
        files = []
        for f in workers.wait():
            os.replace(f, out / Path(f).name)
            files.append(str(out / Path(f).name))
    rc = 0 if result.event in (None, "stopped") else EXIT_EVENT
    if stop.signum is not None:
        rc = exit_code(stop.signum)
    if args.json:
        print_json({**run_record(result, full_scenario=False), "cut_short": bool(cut),
                    "stopped_by": cut})
    else:
        print(f"scenario {scenario.name} ({scenario.model} model, seed {scenario.seed}): "
              f"{result.duration_s:.1f} s simulated in {result.wall_time_s:.2f} s of closed "
              f"loop (x{result.realtime_factor:.0f} real time, without start-up)")
        if result.event:
            print(f"run ended early: {result.event} at t = {result.event_time_s:.3f} s"
                  + (f" ({cut}: cut short, exit {rc})" if cut else ""))
        print(result.metrics().table())
        written = ", ".join(p.name for p in paths.values())
        print(f"wrote {out}/: {written}" + (f" and {len(files)} figures" if files else ""))
    _compile_fast_loop_later(scenario, args)
    return rc


def _compile_fast_loop_later(scenario: Scenario, args: argparse.Namespace) -> None:
    """Once this run's work is done (so that it does not slow the run), start the one-kernel
    loop's compile in the background if this kind of run would use it and it is not ready."""
    from magman.simulation import compiled_reason

    if compiled_reason(scenario) is None and args.view is None:
        from magman.loop_cache import compile_in_background

        if compile_in_background():
            print("magman: compiling the fast (one-kernel) closed loop in the background, "
                  "once (1-2 min on 2 cores); until it is ready runs go tick by tick, with "
                  "the same results", file=sys.stderr, flush=True)


def _is_demo_loop(scenario: Scenario) -> bool:
    """Whether the run compiles the demo's kernels (whose compile time is known: ~35 s)."""
    return scenario.model == "simplified" and scenario.sensor.mode == "model"


def _load_plugins(args: argparse.Namespace) -> None:
    if not args.plugin:
        return
    from magman.registry import load_plugin

    for spec in args.plugin:
        load_plugin(spec)


def _simulate(args: argparse.Namespace) -> int:
    from magman.scenario import load_scenario

    _load_plugins(args)
    return run_and_report(load_scenario(args.scenario), args)


def _demo(args: argparse.Namespace) -> int:
    from magman.scenario import builtin_scenario

    _load_plugins(args)
    if args.list:
        from magman._version import __version__
        from magman.runs import builtin_scenario_names
        from magman.scenario import SCENARIO_DIR, load_scenario

        names = builtin_scenario_names()
        desc = {n: load_scenario(SCENARIO_DIR / f"{n}.toml").description for n in names}
        if args.json:
            print_json({"version": __version__, "folder": str(SCENARIO_DIR.resolve()),
                              "scenarios": [{"name": n, "description": desc[n]}
                                            for n in names]})
            return 0
        width = max(len(n) for n in names)
        for n in names:
            print(f"{n:<{width}}  {desc[n]}")
        print(f"(files in {SCENARIO_DIR.resolve()})")
        return 0
    return run_and_report(builtin_scenario(args.name), args)
