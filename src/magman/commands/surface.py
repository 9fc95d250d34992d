"""``magman surface ...``: design the bowl (Sec 2.3) and export it for printing (Sec 2.4)."""

from __future__ import annotations

import argparse
import contextlib
import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

from magman.cli import print_json

if TYPE_CHECKING:
    from magman.fabrication import FabricationParams
    from magman.surface import SurfaceDesign


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``surface`` and its subcommands."""
    from magman.cli import help_kwargs, locked_output, option_names

    p = sub.add_parser("surface", help="design and export the curved surface",
                       **help_kwargs("magman surface design --alpha-max 28.5 --json"))
    ssub = p.add_subparsers(dest="surface_command", metavar="SUBCOMMAND")
    ssub.required = True
    d = ssub.add_parser("design", help="dimension the toroidal side (Table 2.1)",
                        **help_kwargs("magman surface design --flat-radius 0.053 "
                                      "--plot out/fig_2_1.png"))
    add_design_options(d)
    d.add_argument("--json", action="store_true", help="print one JSON object")
    d.add_argument("--plot", metavar="FILE", help="draw Fig. 2.1 into FILE (PNG/PDF/SVG)")
    d.set_defaults(func=_design, option_names=option_names(d))
    e = ssub.add_parser(
        "export", help="write the printable bowl (STL/3MF) and check it",
        description="Thicken the designed top face along its outer normal, add the base, "
        "rim and mounting holes, write a watertight STL or 3MF (millimetres, print bed at "
        "z = 0) and report the print checks. Lengths in metres.",
        **help_kwargs("magman surface export --out out/bowl.3mf --pictures out --json"))
    add_design_options(e)
    e.set_defaults(fabrication_dests=add_fabrication_options(e))
    e.add_argument("--out", default="out/bowl.stl", metavar="FILE",
                   help="output file (.stl or .3mf; default out/bowl.stl)")
    e.add_argument("--samples", type=int, default=10_000, metavar="N",
                   help="random top-face points for the deviation check (default 10000)")
    e.add_argument("--pictures", metavar="DIR",
                   help="also write bowl_render.png and bowl_drawing.png into DIR")
    e.add_argument("--json", action="store_true", help="print one JSON object")
    e.set_defaults(func=locked_output(_export), option_names=option_names(e))


def add_design_options(p: argparse.ArgumentParser) -> None:
    """The options that define a design, shared by ``design`` and ``export``."""
    from magman.cli import finite_float, positive_float

    p.add_argument("--alpha-max", type=finite_float, default=28.5, metavar="DEG",
                   help="slope at the build radius [deg] (default 28.5 = 28 deg 30')")
    p.add_argument("--flat-radius", type=positive_float, default=0.053, metavar="M",
                   help="radius R of the flat region [m] (default 0.053)")
    p.add_argument("--build-radius", type=positive_float, default=0.103, metavar="M",
                   help="outer radius r_build [m] (default 0.103)")
    p.add_argument("--ball-radius", type=positive_float, default=0.015, metavar="M",
                   help="ball radius r_b [m] (default 0.015)")
    p.add_argument("--profile", choices=("arc", "parabola"), default="arc",
                   help="side profile: circular arc (Eq. 2.3, default) or parabola (Eq. 2.2)")
    p.add_argument("--parabola-a", type=positive_float, default=None, metavar="1/M",
                   help="steepness a of the parabola [1/m] (default: the a whose slope at "
                   "r_build is --alpha-max)")


def add_fabrication_options(p: argparse.ArgumentParser) -> dict[str, str]:
    """Options of :class:`magman.fabrication.FabricationParams` (metres), one per field."""
    from magman.cli import add_dataclass_options
    from magman.fabrication import FabricationParams

    return add_dataclass_options(p.add_argument_group("fabrication (metres)"),
                                 FabricationParams)


def fabrication_from_args(args: argparse.Namespace) -> FabricationParams:
    """The :class:`~magman.fabrication.FabricationParams` the options describe."""
    from magman.cli import dataclass_from_args
    from magman.fabrication import FabricationParams

    return dataclass_from_args(FabricationParams, args, args.fabrication_dests)


def design_from_args(args: argparse.Namespace) -> SurfaceDesign:
    """The :class:`~magman.surface.SurfaceDesign` the options describe."""
    from magman.cli import check_option
    from magman.params import BallParams
    from magman.surface import design_parabola, design_surface

    check_option(args.ball_radius, BallParams, "radius_m", "--ball-radius")  # 15 for 0.015
    profile = getattr(args, "profile", "arc")
    a = getattr(args, "parabola_a", None)
    if profile == "arc":
        if a is not None:
            raise ValueError("--parabola-a needs --profile parabola")
        return design_surface(args.alpha_max, args.flat_radius, args.build_radius,
                              args.ball_radius)
    return design_parabola(args.alpha_max, a, args.flat_radius, args.build_radius,
                           args.ball_radius)


def make_folders(*folders: tuple[str | Path, str]) -> None:
    """Create every (folder, option) before anything is written into any of them.

    ``check_output_dir`` cannot see every refusal (as root every folder passes
    ``os.access``; ``/proc`` refuses ``mkdir`` all the same), so the folders are made
    first; one that cannot be made is bad input naming its option, and the folders
    made before it are removed again: nothing is left behind.
    """
    from magman.params import ParameterError

    made: list[Path] = []
    try:
        for folder, option in folders:
            p = Path(folder)
            new = [q for q in (p, *p.parents) if not q.exists()]
            try:
                p.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise ParameterError(f"{option} {str(folder)!r}: cannot create the folder "
                                     f"({exc.strerror or exc})") from None
            made.extend(new)  # innermost first
    except ParameterError:
        for q in made:
            with contextlib.suppress(OSError):
                q.rmdir()
        raise


MAX_TRIANGLES = 250_000
"""Largest estimated triangle count ``surface export`` accepts.

The default tolerance (0.02 mm) gives about 8 000 triangles (estimated 12 000).
``--chord-tol 1e-6`` (1 um, far below what a printer resolves) is estimated at
230 000 and took 14 s to build and check on this 2-core machine, idle; 5e-7 took
two minutes under load and 1e-7 (2.3 million) would take far longer.
"""


def _design(args: argparse.Namespace) -> int:
    from magman.outputs import check_output_file

    if args.plot is not None:
        check_output_file(args.plot, "--plot", suffixes=(".png", ".pdf", ".svg"))
    design = design_from_args(args)
    if args.plot:
        from magman.plotting import plot_surface_design

        make_folders((Path(args.plot).parent, "--plot"))
        plot_surface_design(design, args.plot)
    if args.json:
        print_json(design.to_dict())
    else:
        print(design.table())
        if args.plot:
            print(f"figure written to {args.plot}")
    return 0


def _estimated_triangles(design: SurfaceDesign, fab: FabricationParams) -> int:
    """Upper estimate of the bowl's triangles from its facet plan (before building it).

    Revolving a section of V vertices over n_theta steps gives 2 V n_theta
    triangles; the section has the top face's n_rho samples and as many under
    it, so about 4 n_theta n_rho (measured: 7 712 of the estimated 11 856 at the
    default tolerance, 28 096 of 46 176 at 5 um).
    """
    from magman.fabrication.solid import WallProfile, plan_facets
    from magman.surface import Bowl

    # Both counts grow as tol^-1/2 (sagitta ~ step^2): below 1 um plan at 1 um and scale,
    # since planning itself takes seconds at 1e-9.
    tol = max(fab.chord_tol_m, 1e-6)
    plan = plan_facets(WallProfile(Bowl(design.params).physical, fab.thickness_m), tol)
    return math.ceil(4 * plan.n_theta * len(plan.rho) * tol / fab.chord_tol_m)


def _export(args: argparse.Namespace) -> int:
    from magman.fabrication import build_bowl, check_bowl
    from magman.outputs import check_output_dir, check_output_file
    from magman.params import ParameterError

    out = check_output_file(args.out, "--out", suffixes=(".stl", ".3mf"))
    if args.pictures is not None:
        check_output_dir(args.pictures, "--pictures")
    if args.samples < 100:
        raise ParameterError(f"--samples must be >= 100, got {args.samples}")
    if args.samples > 10_000_000:
        raise ParameterError(f"--samples must be <= 10000000, got {args.samples}")
    design = design_from_args(args)
    fab = fabrication_from_args(args)
    n_tri = _estimated_triangles(design, fab)
    if n_tri > MAX_TRIANGLES:
        raise ParameterError(
            f"--chord-tol {args.FabricationParams_chord_tol_m:g} would need about {n_tri} "
            f"triangles, above the bound of {MAX_TRIANGLES} (minutes of work for a deviation "
            f"no printer resolves); use a coarser tolerance")
    solid = build_bowl(design.params, fab)
    report = check_bowl(solid, n_samples=args.samples)
    return write_part(args, out, solid, report, f"magman bowl ({design.params.profile})",
                      {"design": design.to_dict(), "fabrication": fab.to_dict()}, "bowl",
                      "print bed at z = 0")


def write_part(args: argparse.Namespace, out: Path, solid: Any, report: Any, title: str,
               doc: dict[str, Any], kind: str, frame: str) -> int:
    """Write a checked part's print mesh to ``out`` (and, with ``--pictures``, the pictures
    of the ``kind`` "bowl" or "connector"), then print ``doc``, the report and the files as
    JSON or the report as text."""
    from magman.fabrication import write_mesh

    make_folders((out.parent, "--out"), *([(args.pictures, "--pictures")] if args.pictures
                                          else []))
    path = write_mesh(solid.print_mesh(), out, title=title)
    pictures = []
    if args.pictures:
        from magman.fabrication import pictures as pics

        write = pics.write_bowl_pictures if kind == "bowl" else pics.write_connector_pictures
        pictures = [str(p) for p in write(solid, args.pictures)]
    if args.json:
        print_json({"file": str(path), **doc, **report.to_dict(), "pictures": pictures})
    else:
        print(f"wrote {path} (millimetres, {frame})")
        print(report.text())
        for p in pictures:
            print(f"picture written to {p}")
    return 0
