"""``magman replay|plot|recover LOG``: look at a recorded run again; mend one cut short."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from magman.cli import print_json


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``replay``, ``plot`` and ``recover``."""
    r = sub.add_parser(
        "replay", help="re-run the control step on a log's measurements and compare commands",
        description="Re-run the control step on the measurements recorded in LOG and compare "
                    "its commands with the recorded ones bit for bit.  A log whose run was "
                    "killed is read up to its last complete chunk (a line on stderr says how "
                    "much).  Example: "
                    "magman simulate s.toml --record run.mcap && magman replay run.mcap --json")
    r.add_argument("log", metavar="LOG", help="a recording (.mcap) written by --record")
    r.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    r.set_defaults(func=_replay)
    p = sub.add_parser(
        "plot", help="draw the demo's figures from a log",
        description="Draw the demo's figures from a recording (an unfinished one up to its "
                    "last complete chunk).  Example: magman plot run.mcap --out figs")
    p.add_argument("log", metavar="LOG", help="a recording (.mcap) written by --record")
    p.add_argument("--out", default="out", metavar="DIR",
                   help="folder for the figures (default: out)")
    p.set_defaults(func=_plot)
    c = sub.add_parser(
        "recover", help="rewrite a recording cut short as a complete, indexed file",
        description="Rewrite LOG, whose run was killed or crashed before it closed the file, "
                    "as a complete, indexed MCAP file holding every complete chunk (and write "
                    "LOG.npz).  The new file is written under a temporary name and renamed, so "
                    "an interrupted recovery leaves LOG as it was.  A complete log is left "
                    "alone.  Exit 0 when LOG is complete afterwards, 2 if it is not a "
                    "recording or still being written.  Example: magman recover run.mcap")
    c.add_argument("log", metavar="LOG", help="a recording (.mcap) written by --record")
    c.add_argument("--out", metavar="FILE", default=None,
                   help="write the complete log there instead of replacing LOG")
    c.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    c.set_defaults(func=_recover)


def opened(log: str, need_ticks: bool = True) -> dict[str, Any]:
    """Check LOG (:class:`magman.recording.LogError` if unreadable, or without a complete
    tick when ``need_ticks``) and say on stderr when it was not closed and how much of it
    is read; returns :meth:`LogInfo.to_dict`."""
    from magman.recording import LogError, log_info

    info = log_info(log)
    if info.ticks == 0 and need_ticks:
        why = "" if info.intact else f" ({info.notice()})"
        raise LogError(f"LOG {log!r} holds no complete tick{why}")
    note = info.notice()
    if note is not None:
        print(f"magman: note: {note}", file=sys.stderr, flush=True)
    return info.to_dict()


def _replay(args: argparse.Namespace) -> int:
    from magman.recording import replay

    info = opened(args.log)
    res = replay(args.log)
    res["log"] = info
    if args.json:
        print_json(res)
    else:
        verdict = "identical" if res["commands_identical"] else \
            f"DIFFERENT from tick {res['first_difference_tick']} " \
            f"(max |du| = {res['max_activation_difference']:.3g})"
        print(f"replayed {res['ticks']} ticks of {res['scenario']} (seed {res['seed']}): "
              f"commands {verdict}" + ("" if info["closed"] else " (log not closed)"))
    return 0 if res["commands_identical"] else 1


def _plot(args: argparse.Namespace) -> int:
    from magman.outputs import OutputLock, check_output_dir
    from magman.recording import result_from_log

    out = check_output_dir(args.out)
    opened(args.log)
    result = result_from_log(args.log)
    with OutputLock(out, "--out", folder=True):
        files = plot_atomic(result, out)
    print(f"wrote {len(files)} figures into {out}")
    return 0


def plot_atomic(result: Any, out: Any) -> list[str]:
    """Draw a result's figures into a hidden folder inside ``out``, then rename each into
    ``out``: a reader (or a crash) never meets half a figure."""
    import os
    import shutil
    import tempfile
    from pathlib import Path

    tmp = Path(tempfile.mkdtemp(prefix=".figures-", dir=out))
    try:
        files = result.plot(str(tmp))
        done = []
        for f in files:
            dest = Path(out) / Path(f).relative_to(tmp)
            dest.parent.mkdir(parents=True, exist_ok=True)
            os.replace(f, dest)
            done.append(str(dest))
        return done
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _recover(args: argparse.Namespace) -> int:
    from magman.outputs import check_output_file
    from magman.recording import log_info, recover

    if args.out is not None:
        check_output_file(args.out, "--out", suffixes=(".mcap",))
    opened(args.log, need_ticks=False)
    res = recover(args.log, args.out)
    after = log_info(res["log"]).to_dict()
    res["after"] = after
    if args.json:
        print_json(res)
    elif not res["written"]:
        print(f"{args.log} is complete and intact ({res['ticks']} ticks): nothing to do")
    else:
        before = res["before"]
        print(f"recovered {after['ticks']} ticks ({before['bytes_read']} of "
              f"{before['bytes_total']} bytes readable) into {res['log']}, now a complete, "
              f"indexed log" + (f", and {res['npz']}" if res.get("npz") else ""))
    return 0 if after["intact"] else 2
