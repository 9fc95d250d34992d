"""``magman surface ...``: design the bowl (Sec 2.3) and export it for printing (Sec 2.4)."""

from __future__ import annotations

import argparse
import functools
import json
import math
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from magman.fabrication import FabricationParams
    from magman.surface import SurfaceDesign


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
    e = ssub.add_parser(
        "export", help="write the printable bowl (STL/3MF) and check it",
        description="Thicken the designed top face along its outer normal, add the base, "
        "rim and mounting holes, write a watertight STL or 3MF (millimetres, print bed at "
        "z = 0) and report the print checks. Lengths in metres.")
    add_design_options(e)
    add_fabrication_options(e)
    e.add_argument("--out", required=True, metavar="FILE", help="output file (.stl or .3mf)")
    e.add_argument("--samples", type=int, default=10_000, metavar="N",
                   help="random top-face points for the deviation check (default 10000)")
    e.add_argument("--pictures", metavar="DIR",
                   help="also write bowl_render.png and bowl_drawing.png into DIR")
    e.add_argument("--json", action="store_true", help="print one JSON object")
    e.set_defaults(func=_export)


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
    p.add_argument("--profile", choices=("arc", "parabola"), default="arc",
                   help="side profile: circular arc (Eq. 2.3, default) or parabola (Eq. 2.2)")
    p.add_argument("--parabola-a", type=float, default=None, metavar="1/M",
                   help="steepness a of the parabola [1/m] (default: the a whose slope at "
                   "r_build is --alpha-max)")


def add_fabrication_options(p: argparse.ArgumentParser) -> None:
    """Options of :class:`magman.fabrication.FabricationParams` (metres)."""
    from magman.fabrication import FabricationParams

    d = FabricationParams()
    g = p.add_argument_group("fabrication (metres)")
    g.add_argument("--thickness", type=float, default=d.thickness_m, metavar="M",
                   help=f"wall thickness along the outer normal (default {d.thickness_m})")
    g.add_argument("--chord-tol", type=float, default=d.chord_tol_m, metavar="M",
                   help=f"largest deviation of the faceted top face (default {d.chord_tol_m})")
    g.add_argument("--base-radius", type=float, default=d.base_radius_m, metavar="M",
                   help=f"radius of the base cylinder; 0 = none (default {d.base_radius_m})")
    g.add_argument("--base-height", type=float, default=None, metavar="M",
                   help="height of the base above the bed (default: up to the top face)")
    g.add_argument("--rim-height", type=float, default=d.rim_height_m, metavar="M",
                   help="height of a vertical rim above the edge; 0 = none (default 0)")
    g.add_argument("--rim-width", type=float, default=None, metavar="M",
                   help="width of the rim (default: the thickness)")
    g.add_argument("--hole-diameter", type=float, default=d.hole_diameter_m, metavar="M",
                   help=f"mounting hole diameter (default {d.hole_diameter_m})")
    g.add_argument("--hole-depth", type=float, default=d.hole_depth_m, metavar="M",
                   help=f"mounting hole depth (default {d.hole_depth_m})")
    g.add_argument("--hole-square", type=float, default=d.hole_square_m, metavar="M",
                   help=f"side of the square of hole centres (default {d.hole_square_m})")
    g.add_argument("--min-wall", type=float, default=d.min_wall_m, metavar="M",
                   help=f"smallest wall accepted around the holes (default {d.min_wall_m})")
    g.add_argument("--density", type=float, default=d.density_kg_m3, metavar="KG/M3",
                   help=f"filament density (default {d.density_kg_m3:g}, PLA)")


def fabrication_from_args(args: argparse.Namespace) -> FabricationParams:
    """The :class:`~magman.fabrication.FabricationParams` the options describe."""
    from magman.fabrication import FabricationParams

    return FabricationParams(
        thickness_m=args.thickness, chord_tol_m=args.chord_tol, base_radius_m=args.base_radius,
        base_height_m=args.base_height, rim_height_m=args.rim_height,
        rim_width_m=args.rim_width, hole_diameter_m=args.hole_diameter,
        hole_depth_m=args.hole_depth, hole_square_m=args.hole_square, min_wall_m=args.min_wall,
        density_kg_m3=args.density)


def design_from_args(args: argparse.Namespace) -> SurfaceDesign:
    """The :class:`~magman.surface.SurfaceDesign` the options describe."""
    from magman.surface import design_surface

    profile = getattr(args, "profile", "arc")
    a = getattr(args, "parabola_a", None)
    if profile == "arc":
        if a is not None:
            raise ValueError("--parabola-a needs --profile parabola")
        return design_surface(args.alpha_max, args.flat_radius, args.build_radius,
                              args.ball_radius)
    return _parabola_design(args.alpha_max, a, args.flat_radius, args.build_radius,
                            args.ball_radius)


def _parabola_design(alpha_max_deg: float, a: float | None, flat_radius: float,
                     build_radius: float, ball_radius: float):
    """A parabolic side z = a (rho - R)^2 (Eq. 2.2) as a SurfaceDesign.

    Without ``a`` the side is as steep at r_build as ``alpha_max_deg``:
    a = tan(alpha) / (2 (r_build - R)).
    """
    from magman.params import G_EARTH, ParameterError, SurfaceParams
    from magman.surface import Bowl, check_finite_open_angle

    span = build_radius - flat_radius
    if a is None:
        alpha = check_finite_open_angle(alpha_max_deg)
        if span <= 0:
            raise ParameterError(f"flat_radius = {flat_radius} m must be smaller than "
                                 f"build_radius = {build_radius} m")
        a = math.tan(math.radians(alpha)) / (2.0 * span)
    params = SurfaceParams(flat_radius_m=flat_radius, build_radius_m=build_radius,
                           profile="parabola", parabola_a=a)
    edge = a * span * span
    centre = Bowl(params).centre(ball_radius)
    hc = float(centre.height_rho(centre.rho_max))
    design_cls = _parabola_design_cls()
    return design_cls(params=params, alpha_max_deg=math.degrees(math.atan(2.0 * a * span)),
                      v_max_m_s=math.sqrt(10.0 * G_EARTH / 7.0 * edge),
                      v_max_centre_m_s=math.sqrt(10.0 * G_EARTH / 7.0 * hc),
                      edge_height_m=edge)


@functools.cache
def _parabola_design_cls() -> type:
    """A SurfaceDesign whose side is a parabola (made on first use: keeps the CLI import light)."""
    from dataclasses import dataclass

    from magman.surface import SurfaceDesign

    @dataclass(frozen=True)
    class ParabolaDesign(SurfaceDesign):
        """A SurfaceDesign whose side is a parabola: reports a instead of r_s."""

        def to_dict(self) -> dict[str, float | str]:
            d = super().to_dict()
            d.pop("side_radius_m", None)
            d["parabola_a"] = self.params.parabola_a
            return d

        def table(self) -> str:
            rows = super().table().splitlines()
            a = f"{self.params.parabola_a:.4g} 1/m"
            # Rows are "label  symbol  value" with widths w, 9 and 12.
            return "\n".join(
                f"{'Steepness of the parabola':<{len(r) - 25}}  {'a':>9}  {a:>12}"
                if "Radius of curved side" in r else r for r in rows)

    return ParabolaDesign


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


def _export(args: argparse.Namespace) -> int:
    from magman.fabrication import build_bowl, check_bowl, write_mesh
    from magman.fabrication.meshio import mesh_format
    from magman.params import ParameterError

    mesh_format(args.out)  # fail before the work if the suffix is wrong
    if args.samples < 100:
        raise ParameterError(f"--samples must be >= 100, got {args.samples}")
    design = design_from_args(args)
    fab = fabrication_from_args(args)
    solid = build_bowl(design.params, fab)
    report = check_bowl(solid, n_samples=args.samples)
    path = write_mesh(solid.print_mesh(), args.out, title=f"magman bowl ({design.params.profile})")
    pictures = []
    if args.pictures:
        from magman.fabrication.pictures import write_bowl_pictures

        pictures = [str(p) for p in write_bowl_pictures(solid, args.pictures)]
    if args.json:
        out = {"file": str(path), "design": design.to_dict(), "fabrication": fab.to_dict(),
               **report.to_dict(), "pictures": pictures}
        print(json.dumps(out))
    else:
        print(f"wrote {path} (millimetres, print bed at z = 0)")
        print(report.text())
        for p in pictures:
            print(f"picture written to {p}")
    return 0
