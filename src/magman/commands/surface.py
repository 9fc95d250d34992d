"""``magman surface ...``: design the bowl (Sec 2.3)."""

from __future__ import annotations

import argparse
import json


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``surface`` and its subcommands."""
    p = sub.add_parser("surface", help="design and export the curved surface")
    ssub = p.add_subparsers(dest="surface_command", metavar="SUBCOMMAND")
    ssub.required = True
    d = ssub.add_parser("design", help="dimension the toroidal side (Table 2.1)")
    add_design_options(d)
    d.add_argument("--json", action="store_true", help="print one JSON object")
    d.add_argument("--plot", metavar="FILE", help="draw Fig. 2.1 into FILE (PNG/PDF/SVG)")
    d.set_defaults(func=_design)


def add_design_options(p: argparse.ArgumentParser) -> None:
    """The options that define a design, shared by ``design`` and ``export``."""
    p.add_argument("--alpha-max", type=float, default=28.5, metavar="DEG",
                   help="slope at the build radius [deg] (default 28.5 = 28 deg 30')")
    p.add_argument("--flat-radius", type=float, default=0.053, metavar="M",
                   help="radius R of the flat region [m] (default 0.053)")
    p.add_argument("--build-radius", type=float, default=0.103, metavar="M",
                   help="outer radius r_build [m] (default 0.103)")
    p.add_argument("--ball-radius", type=float, default=0.015, metavar="M",
                   help="ball radius r_b [m] (default 0.015)")


def design_from_args(args: argparse.Namespace):
    """The :class:`~magman.surface.SurfaceDesign` the options describe."""
    from magman.surface import design_surface

    return design_surface(args.alpha_max, args.flat_radius, args.build_radius,
                          args.ball_radius)


def _design(args: argparse.Namespace) -> int:
    design = design_from_args(args)
    if args.plot:
        from magman.plotting import plot_surface_design

        plot_surface_design(design, args.plot)
    if args.json:
        print(json.dumps(design.to_dict()))
    else:
        print(design.table())
        if args.plot:
            print(f"figure written to {args.plot}")
    return 0
