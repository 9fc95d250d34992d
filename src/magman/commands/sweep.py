"""``magman sweep SPEC.toml`` and ``magman sweep report DIR``: parameter sweeps."""

from __future__ import annotations

import argparse
import sys
import time

from magman.cli import print_json


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``sweep``."""
    p = sub.add_parser(
        "sweep", help="run a parameter sweep (or draw its report)",
        description="Run the closed loop over draws of scenario keys; results to Parquet. "
        "Example: magman sweep docs/sweeps/oscillation_robustness.toml --out out/sweep ; "
        "then: magman sweep report out/sweep --out out/sweep/figures",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("spec", metavar="SPEC.toml|report",
                   help="the sweep spec, or 'report' followed by the sweep folder")
    p.add_argument("folder", nargs="?", metavar="DIR", help="(report) the sweep folder")
    p.add_argument("--out", default="out", metavar="DIR",
                   help="sweep: results folder; report: figure folder (default: out)")
    p.add_argument("--scheduler", default="processes",
                   help="local | processes (default) | tcp://HOST:PORT | local-cluster:N")
    p.add_argument("--workers", type=int, metavar="N",
                   help="processes for --scheduler processes (default: CPU count)")
    p.add_argument("--bins", type=int, default=8, help="report: cells per random key")
    p.add_argument("--json", action="store_true", help="print one JSON summary on stdout")
    p.set_defaults(func=_sweep)


class _Bar:
    def __init__(self) -> None:
        self.tty = sys.stderr.isatty()
        self.t0 = time.perf_counter()
        self.last = -1

    def __call__(self, done: int, total: int) -> None:
        pct = int(100 * done / total) if total else 100
        el = time.perf_counter() - self.t0
        if self.tty:
            bar = "#" * (pct // 4)
            sys.stderr.write(f"\rsweep [{bar:<25}] {done}/{total} {el:.0f} s")
            if done >= total:
                sys.stderr.write("\n")
            sys.stderr.flush()
        elif pct // 10 > self.last // 10 or done >= total:
            sys.stderr.write(f"sweep: {done}/{total} points, {el:.0f} s\n")
        self.last = pct


def _sweep(args: argparse.Namespace) -> int:
    from magman._version import __version__
    from magman.outputs import check_output_dir, make_output_dir

    if args.spec == "report":
        if not args.folder:
            raise ValueError("magman sweep report needs the sweep folder: "
                             "magman sweep report DIR --out FIGDIR")
        from magman.sweep import read_results
        from magman.sweep_report import draw_report

        if args.bins < 1:
            raise ValueError(f"--bins must be >= 1, got {args.bins}")
        spec, rows = read_results(args.folder)
        out = check_output_dir(args.out)
        paths = draw_report(spec, rows, make_output_dir(out), bins=args.bins,
                            marks=spec.marks)
        d = {"points": len(rows), "figures": paths}
        text = "\n".join(f"wrote {p}" for p in paths)
    else:
        if args.folder:
            raise ValueError(f"unexpected argument {args.folder!r} (only 'report' takes a "
                             "folder)")
        from magman.sweep import check_reachable, check_scheduler, load_spec, run_sweep

        spec = load_spec(args.spec)
        check_scheduler(args.scheduler)
        check_reachable(args.scheduler)
        if args.workers is not None and args.workers < 1:
            raise ValueError(f"--workers must be >= 1, got {args.workers}")
        from magman.outputs import OutputLock

        out = check_output_dir(args.out)
        with OutputLock(out, "--out", folder=True):  # one sweep per folder (exit 2 naming it)
            d = run_sweep(spec, make_output_dir(out), args.scheduler, args.workers,
                          progress=None if args.json and not sys.stderr.isatty()
                          else _Bar()).to_dict()
        text = (f"{d['done']}/{d['points']} points ({d['skipped']} already done, "
                f"{d['failed']} failed, {d['successes']} successes) in {d['wall_s']:.1f} s; "
                f"results in {d['results']}")
    if args.json:
        print_json({"scenario": spec.scenario_label, "seed": spec.seed,
                    "model": spec.scenario_data.get("model", "simplified"),
                    "version": __version__, **d})
    else:
        print(text)
    return 0
