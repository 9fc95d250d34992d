"""``magman simulate SCENARIO.toml`` and ``magman demo [NAME]``: closed-loop runs."""

from __future__ import annotations

import argparse
import json
import sys
from typing import TYPE_CHECKING

EXIT_EVENT = 1
"""Exit code of a run that ended in an event (as :data:`magman.cli.EXIT_EVENT`)."""

if TYPE_CHECKING:
    from magman.scenario import Scenario


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``simulate`` and ``demo``."""
    from magman.cli import SCENARIO_DIR, help_kwargs

    s = sub.add_parser("simulate", help="run a scenario file through the closed loop",
                       description="Run a scenario file through the closed loop. Exit code 1 "
                       "if the run ended in an event (a ball left the surface, or the state "
                       "turned non-finite), 2 on bad input.",
                       **help_kwargs(f"magman simulate {SCENARIO_DIR / 'reference_tracking.toml'}"
                                     " --duration 5 --out out --json"))
    s.add_argument("scenario", help=f"scenario TOML file (examples in {SCENARIO_DIR})")
    _common(s)
    s.set_defaults(func=_simulate)
    d = sub.add_parser("demo", help="run a shipped scenario (default: natural_oscillation)",
                       description="Run a shipped scenario by name (magman demo --list). "
                       "Exit codes as for simulate.",
                       **help_kwargs("magman demo two_ball_sync --out out/sync --json"))
    d.add_argument("name", nargs="?", default="natural_oscillation",
                   help="shipped scenario name (default: natural_oscillation)")
    d.add_argument("--list", action="store_true",
                   help="list the shipped scenarios and their folder")
    _common(d)
    d.set_defaults(func=_demo)


def _common(p: argparse.ArgumentParser) -> None:
    from magman.cli import nonnegative_int, positive_float

    p.add_argument("--out", default="out", metavar="DIR",
                   help="directory for figures and metrics.json (default: out)")
    p.add_argument("--json", action="store_true",
                   help="print one JSON object: scenario, seed, model, version, event, "
                   "event_time_s and the metrics")
    p.add_argument("--model", choices=("simplified", "rolling"), help="override the plant model")
    p.add_argument("--duration", type=positive_float, metavar="S", help="override duration_s")
    p.add_argument("--seed", type=nonnegative_int, help="override the noise seed (>= 0)")
    p.add_argument("--no-plots", action="store_true", help="skip the figures")


class _Progress:
    def __init__(self, label: str) -> None:
        self.label = label
        self.tty = sys.stderr.isatty()
        self.last = -1

    def __call__(self, frac: float) -> None:
        pct = int(frac * 100)
        if self.tty:
            bar = "#" * (pct // 4)
            sys.stderr.write(f"\r{self.label} [{bar:<25}] {pct:3d}%")
            if pct >= 100:
                sys.stderr.write("\n")
            sys.stderr.flush()
        elif pct // 25 > self.last // 25 or pct == 100:
            sys.stderr.write(f"{self.label}: {pct}%\n")
        self.last = pct


def run_and_report(scenario: Scenario, args: argparse.Namespace) -> int:
    """Run a scenario, write figures and metrics.json, print the table or JSON."""
    from magman._version import __version__
    from magman.outputs import check_output_dir, make_output_dir
    from magman.params import ParameterError
    from magman.simulation import simulate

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
    result = simulate(scenario, progress=_Progress(f"simulating {scenario.name}"))
    make_output_dir(out)
    data = result.to_dict()
    (out / "metrics.json").write_text(json.dumps(data, indent=2) + "\n")
    files = [] if args.no_plots else result.plot(str(out))
    rc = 0 if result.event is None else EXIT_EVENT
    if args.json:
        print(json.dumps({**data["metrics"], "scenario": scenario.name, "seed": scenario.seed,
                          "model": scenario.model, "version": __version__,
                          "event": result.event, "event_time_s": result.event_time_s,
                          "duration_s": result.duration_s, "out": str(out)}))
    else:
        print(f"scenario {scenario.name} ({scenario.model} model), "
              f"{result.duration_s:.1f} s simulated in {result.wall_time_s:.1f} s "
              f"(x{result.realtime_factor:.0f} real time)")
        if result.event:
            print(f"run ended early: {result.event} at t = {result.event_time_s:.3f} s")
        print(result.metrics().table())
        print(f"wrote {out / 'metrics.json'}" + (f" and {len(files)} figures" if files else ""))
    return rc


def _simulate(args: argparse.Namespace) -> int:
    from magman.scenario import load_scenario

    return run_and_report(load_scenario(args.scenario), args)


def _demo(args: argparse.Namespace) -> int:
    from magman.scenario import SCENARIO_DIR, builtin_scenario

    if args.list:
        from magman._version import __version__
        from magman.scenario import load_scenario

        paths = sorted(SCENARIO_DIR.glob("*.toml"))
        if args.json:
            print(json.dumps({"folder": str(SCENARIO_DIR), "version": __version__,
                              "scenarios": [{"name": p.stem, "file": str(p),
                                             "description": load_scenario(p).description}
                                            for p in paths]}))
            return 0
        width = max(len(p.stem) for p in paths)
        print(f"shipped scenarios in {SCENARIO_DIR}:")
        for p in paths:
            print(f"  {p.stem:<{width}}  {load_scenario(p).description}")
        return 0
    return run_and_report(builtin_scenario(args.name), args)
