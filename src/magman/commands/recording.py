"""``magman replay LOG`` and ``magman plot LOG``: looking at a recorded run again."""

from __future__ import annotations

import argparse

from magman.cli import print_json


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``replay`` and ``plot``."""
    r = sub.add_parser(
        "replay", help="re-run the control step on a log's measurements and compare commands",
        description="Re-run the control step on the measurements recorded in LOG and compare "
                    "its commands with the recorded ones bit for bit.  Example: "
                    "magman simulate s.toml --record run.mcap && magman replay run.mcap --json")
    r.add_argument("log", metavar="LOG", help="a recording (.mcap) written by --record")
    r.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    r.set_defaults(func=_replay)
    p = sub.add_parser(
        "plot", help="draw the demo's figures from a log",
        description="Draw the demo's figures from a recording.  Example: "
                    "magman plot run.mcap --out figs")
    p.add_argument("log", metavar="LOG", help="a recording (.mcap) written by --record")
    p.add_argument("--out", default="out", metavar="DIR",
                   help="folder for the figures (default: out)")
    p.set_defaults(func=_plot)


def _replay(args: argparse.Namespace) -> int:
    from magman.recording import replay

    res = replay(args.log)
    if args.json:
        print_json(res)
    else:
        verdict = "identical" if res["commands_identical"] else \
            f"DIFFERENT from tick {res['first_difference_tick']} " \
            f"(max |du| = {res['max_activation_difference']:.3g})"
        print(f"replayed {res['ticks']} ticks of {res['scenario']} (seed {res['seed']}): "
              f"commands {verdict}")
    return 0 if res["commands_identical"] else 1


def _plot(args: argparse.Namespace) -> int:
    from magman.outputs import check_output_dir, make_output_dir
    from magman.recording import result_from_log

    out = check_output_dir(args.out)
    result = result_from_log(args.log)
    make_output_dir(out)
    files = result.plot(str(out))
    print(f"wrote {len(files)} figures into {out}")
    return 0
