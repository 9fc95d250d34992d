"""``magman identify LOG... --out DIR``: make the twin match a platform from its recordings."""

from __future__ import annotations

import argparse
import sys

from magman.cli import print_json


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``identify``."""
    from magman.cli import help_kwargs, locked_output
    from magman.identify.fit import KEYS
    from magman.identify.identification import DEFAULT_KEYS

    p = sub.add_parser(
        "identify", help="estimate the plant and camera values of a platform from recordings",
        description="Estimate from recordings what a real platform does not tell (its tilt "
        "and the tilt's direction, the coils' strength against the model, friction, the "
        "camera's noise and delay), by output error over many short windows started from "
        "measured states (docs/identification.md); write DIR/identified.toml (the log's "
        "scenario with the identified values), DIR/identification.json and "
        "DIR/verification.png (model against measurement on held-out windows, before and "
        "after).  LOG: .mcap recordings of magman run/simulate --record, or .csv position "
        "logs (t_s,x0_m,y0_m,... or _px columns with --calibration; no commands: a free "
        "response with the coils off).  The plant and camera values the log's scenario holds "
        "are never used as estimates.",
        **help_kwargs("magman identify out/run.mcap --out out/identified --json"))
    p.add_argument("logs", nargs="+", metavar="LOG", help="recordings of one platform")
    p.add_argument("--out", required=True, metavar="DIR", help="directory for the results")
    p.add_argument("--fit", metavar="KEYS", default=",".join(DEFAULT_KEYS),
                   help="comma-separated keys to estimate (default: all but "
                   f"plant.rolling_resistance; any of {', '.join(KEYS)})")
    p.add_argument("--scenario", metavar="SCENARIO", default=None,
                   help="platform geometry for CSV logs (shipped name or TOML; default "
                   "natural_oscillation)")
    p.add_argument("--calibration", metavar="FILE", default=None,
                   help="calibration file (magman vision calibrate) for CSV logs in pixels")
    p.add_argument("--window", type=float, default=2.0, metavar="S",
                   help="length of each fit window in seconds (0.2..2; default 2)")
    p.add_argument("--json", action="store_true", help="print the report as one JSON object")
    p.set_defaults(func=locked_output(_identify, folder=True))


def _identify(args: argparse.Namespace) -> int:
    from magman.commands.runtime import _load
    from magman.identify import identify, save_identification
    from magman.identify.identification import check_keys
    from magman.outputs import check_output_dir

    out = check_output_dir(args.out, "--out")
    keys = check_keys(args.fit.split(","))
    if not 0.2 <= args.window <= 2.0:
        raise ValueError(f"--window must be in 0.2..2 s, got {args.window:g}")
    scenario = _load(args.scenario) if args.scenario else None
    def say(line: str) -> None:  # each stage on stderr: a fit takes some seconds
        print(f"magman identify: {line}", file=sys.stderr, flush=True)

    ident = identify(args.logs, keys, scenario=scenario, calibration=args.calibration,
                     fit_window_s=args.window, progress=say)
    report = save_identification(ident, out)
    if args.json:
        print_json(report)
        return 0
    print(f"{'key':32s} {'estimate':>12s}  95 % interval")
    for k, e in ident.estimates.items():
        if e.value is None:
            print(f"{k:32s} {'-':>12s}  {e.why}")
        else:
            print(f"{k:32s} {e.value:12.6g}  [{e.ci95[0]:.4g}, {e.ci95[1]:.4g}]")
    v = report["verification"]["rms_error_m"]
    print("position error on held-out windows (RMS):  "
          + "  ".join(f"{h} s: {_mm(v['before'][h])} -> {_mm(v['after'][h])}"
                      for h in v["before"]))
    print(f"written: {report['scenario']}, {report['report']}, {report['figure']}")
    return 0


def _mm(e: float | None) -> str:
    return "-" if e is None else f"{1e3 * e:.2f} mm"
