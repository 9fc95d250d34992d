"""``magman simulate SCENARIO.toml`` and ``magman demo [NAME]``: closed-loop runs."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from magman.scenario import Scenario


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``simulate`` and ``demo``."""
    s = sub.add_parser("simulate", help="run a scenario file through the closed loop")
    s.add_argument("scenario", help="scenario TOML file (see magman/scenarios/)")
    _common(s)
    s.set_defaults(func=_simulate)
    d = sub.add_parser("demo", help="run a shipped scenario (default: natural_oscillation)")
    d.add_argument("name", nargs="?", default="natural_oscillation",
                   help="shipped scenario name (default: natural_oscillation)")
    d.add_argument("--list", action="store_true", help="list the shipped scenarios")
    _common(d)
    d.set_defaults(func=_demo)


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", default="out", metavar="DIR",
                   help="directory for figures and metrics.json (default: out)")
    p.add_argument("--json", action="store_true", help="print the metrics object on stdout")
    p.add_argument("--model", choices=("simplified", "rolling"), help="override the plant model")
    p.add_argument("--duration", type=float, metavar="S", help="override duration_s")
    p.add_argument("--seed", type=int, help="override the noise seed")
    p.add_argument("--no-plots", action="store_true", help="skip the figures")
    p.add_argument("--record", metavar="LOG", help="record the run into LOG (.mcap; an "
                   "array export LOG.npz is written beside it)")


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
    from magman.simulation import simulate

    changes = {}
    if args.model:
        changes["model"] = args.model
    if args.duration is not None:
        changes["duration_s"] = args.duration
    if args.seed is not None:
        changes["seed"] = args.seed
    if changes:
        scenario = scenario.replace(**changes)
    recorder = None
    if args.record is not None:
        from magman.outputs import check_output_file
        from magman.recording import Recorder

        check_output_file(args.record, "--record", suffixes=(".mcap",))
        recorder = Recorder(args.record, scenario, origin="simulate")
    try:
        result = simulate(scenario, progress=_Progress(f"simulating {scenario.name}"),
                          recorder=recorder)
    finally:
        if recorder is not None:
            recorder.close()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    data = result.to_dict()
    (out / "metrics.json").write_text(json.dumps(data, indent=2) + "\n")
    files = [] if args.no_plots else result.plot(str(out))
    if args.json:
        print(json.dumps(data["metrics"]))
    else:
        print(f"scenario {scenario.name} ({scenario.model} model), "
              f"{result.duration_s:.1f} s simulated in {result.wall_time_s:.1f} s "
              f"(x{result.realtime_factor:.0f} real time)")
        if result.event:
            print(f"run ended early: {result.event} at t = {result.event_time_s:.3f} s")
        print(result.metrics().table())
        print(f"wrote {out / 'metrics.json'}" + (f" and {len(files)} figures" if files else ""))
    return 0


def _simulate(args: argparse.Namespace) -> int:
    from magman.scenario import load_scenario

    return run_and_report(load_scenario(args.scenario), args)


def _demo(args: argparse.Namespace) -> int:
    from magman.scenario import SCENARIO_DIR, builtin_scenario

    if args.list:
        from magman.scenario import load_scenario

        paths = sorted(SCENARIO_DIR.glob("*.toml"))
        width = max(len(p.stem) for p in paths)
        for p in paths:
            print(f"{p.stem:<{width}}  {load_scenario(p).description}")
        return 0
    return run_and_report(builtin_scenario(args.name), args)
