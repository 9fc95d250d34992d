"""``magman connector ...``: the part that fixes the bowl to the rack (Sec 2.4.2, Fig. 2.3)."""

from __future__ import annotations

import argparse
import json


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``connector`` and its subcommands."""
    from magman.fabrication.connector import ConnectorParams

    d = ConnectorParams()
    p = sub.add_parser("connector", help="export the interconnecting part (Fig. 2.3)")
    csub = p.add_subparsers(dest="connector_command", metavar="SUBCOMMAND")
    csub.required = True
    e = csub.add_parser(
        "export", help="write the connector (STL/3MF) and check it",
        description="Two pegs (diameter 8.0 mm) for the bowl's 8.2 mm mounting holes, "
        "joined by a horizontal link of adjustable length. Lengths in metres; the file is "
        "in millimetres.")
    e.add_argument("--out", required=True, metavar="FILE", help="output file (.stl or .3mf)")
    e.add_argument("--link-length", type=float, default=d.link_length_m, metavar="M",
                   help=f"distance between the peg axes (default {d.link_length_m})")
    e.add_argument("--peg-diameter", type=float, default=d.peg_diameter_m, metavar="M",
                   help=f"peg diameter (default {d.peg_diameter_m})")
    e.add_argument("--peg-length", type=float, default=d.peg_length_m, metavar="M",
                   help=f"peg length (default {d.peg_length_m})")
    e.add_argument("--link-width", type=float, default=d.link_width_m, metavar="M",
                   help=f"link width (default {d.link_width_m})")
    e.add_argument("--link-thickness", type=float, default=d.link_thickness_m, metavar="M",
                   help=f"link thickness (default {d.link_thickness_m})")
    e.add_argument("--same-side", action="store_true",
                   help="both pegs on the top of the link (default: opposite faces)")
    e.add_argument("--hole-diameter", type=float, default=d.hole_diameter_m, metavar="M",
                   help=f"the hole the pegs must fit (default {d.hole_diameter_m})")
    e.add_argument("--hole-depth", type=float, default=d.hole_depth_m, metavar="M",
                   help=f"depth of that hole (default {d.hole_depth_m})")
    e.add_argument("--density", type=float, default=d.density_kg_m3, metavar="KG/M3",
                   help=f"filament density (default {d.density_kg_m3:g}, PLA)")
    e.add_argument("--pictures", metavar="DIR",
                   help="also write connector_render.png and connector_drawing.png into DIR")
    e.add_argument("--json", action="store_true", help="print one JSON object")
    e.set_defaults(func=_export)


def _export(args: argparse.Namespace) -> int:
    from magman.fabrication import build_connector, check_connector, write_mesh
    from magman.fabrication.connector import ConnectorParams
    from magman.fabrication.meshio import mesh_format

    mesh_format(args.out)
    params = ConnectorParams(
        link_length_m=args.link_length, peg_diameter_m=args.peg_diameter,
        peg_length_m=args.peg_length, link_width_m=args.link_width,
        link_thickness_m=args.link_thickness, opposite=not args.same_side,
        hole_diameter_m=args.hole_diameter, hole_depth_m=args.hole_depth,
        density_kg_m3=args.density)
    solid = build_connector(params)
    report = check_connector(solid)
    path = write_mesh(solid.print_mesh(), args.out, title="magman connector")
    pictures = []
    if args.pictures:
        from magman.fabrication.pictures import write_connector_pictures

        pictures = [str(p) for p in write_connector_pictures(solid, args.pictures)]
    if args.json:
        print(json.dumps({"file": str(path), "connector": params.to_dict(),
                          **report.to_dict(), "pictures": pictures}))
    else:
        print(f"wrote {path} (millimetres, lowest point at z = 0)")
        print(report.text())
        for p in pictures:
            print(f"picture written to {p}")
    return 0
