"""``magman fmu SCENARIO --part plant|controller --out FILE.fmu``: FMI 2.0 co-simulation FMUs."""

from __future__ import annotations

import argparse
import sys

from magman.cli import print_json


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``fmu``."""
    from magman.cli import help_kwargs, locked_output

    p = sub.add_parser(
        "fmu", help="export the twin's plant or the controller as an FMI 2.0 FMU",
        description="Write an FMI 2.0 co-simulation FMU of one part of a scenario's loop, "
        "for Simulink's FMU Import block, OpenModelica, Dymola or FMPy (docs/fmu.md): "
        "'plant' is the twin's ball model and camera (inputs u[k], outputs x[b], y[b], "
        "x_meas[b], y_meas[b], valid[b]); 'controller' is the firmware's control step "
        "(inputs x_meas[b], y_meas[b], valid[b]; outputs u[k], all_off).  The FMU holds its "
        "C sources and binaries for linux64 and, with mingw-w64 installed, win64; the "
        "scenario's values are its parameters; the communication step is the control "
        "period.",
        **help_kwargs("magman fmu natural_oscillation --part plant --out plant.fmu"))
    p.add_argument("scenario", help="shipped scenario name or TOML file")
    p.add_argument("--part", required=True, choices=("plant", "controller"),
                   help="which side of the loop the FMU holds")
    p.add_argument("--out", required=True, metavar="FILE.fmu", help="the FMU to write")
    p.add_argument("--no-win64", action="store_true",
                   help="build the linux64 binary only (faster)")
    p.add_argument("--json", action="store_true", help="print what was built as JSON")
    p.set_defaults(func=locked_output(_fmu))


def _fmu(args: argparse.Namespace) -> int:
    from magman.commands.runtime import _load
    from magman.fmu import build_fmu
    from magman.fmu.package import fmi_headers
    from magman.outputs import check_output_file

    out = check_output_file(args.out, "--out", suffixes=(".fmu",))
    scenario = _load(args.scenario)
    fmi_headers()  # FMPy's FMI headers: a missing extra is bad input, before any work
    def say(line: str) -> None:
        if not args.json:
            print(f"magman fmu: {line}", file=sys.stderr, flush=True)

    platforms = ("linux64",) if args.no_win64 else ("linux64", "win64")
    report = build_fmu(scenario, args.part, out, platforms=platforms, say=say)
    if args.json:
        print_json(report)
        return 0
    print(f"written: {report['fmu']} ({report['part']}, {report['variables']} variables, "
          f"{', '.join(report['platforms'])}; step {report['step_s']:.9g} s)")
    for plat, why in report["skipped"].items():
        print(f"not built: {plat}: {why}")
    return 0
