"""``magman connector ...``: the part that fixes the bowl to the rack (Sec 2.4.2, Fig. 2.3)."""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``connector`` and its subcommands."""
    from magman.cli import add_dataclass_options, help_kwargs, locked_output, option_names
    from magman.fabrication.connector import ConnectorParams

    p = sub.add_parser("connector", help="export the interconnecting part (Fig. 2.3)",
                       **help_kwargs("magman connector export --link-length 0.03 --json"))
    csub = p.add_subparsers(dest="connector_command", metavar="SUBCOMMAND")
    csub.required = True
    e = csub.add_parser(
        "export", help="write the connector (STL/3MF) and check it",
        description="Two pegs (diameter 8.0 mm) for the bowl's 8.2 mm mounting holes, "
        "joined by a horizontal link of adjustable length. Lengths in metres; the file is "
        "in millimetres.",
        **help_kwargs("magman connector export --out out/connector.stl --link-length 0.035"))
    e.add_argument("--out", default="out/connector.stl", metavar="FILE",
                   help="output file (.stl or .3mf; default out/connector.stl)")
    dests = add_dataclass_options(e.add_argument_group("connector (metres)"), ConnectorParams)
    e.add_argument("--same-side", dest=dests["opposite"], action="store_false",
                   help="both pegs on the top of the link (same as --no-opposite)")
    e.add_argument("--pictures", metavar="DIR",
                   help="also write connector_render.png and connector_drawing.png into DIR")
    e.add_argument("--json", action="store_true", help="print one JSON object")
    e.set_defaults(func=locked_output(_export), connector_dests=dests, option_names=option_names(e))


def _export(args: argparse.Namespace) -> int:
    from magman.cli import dataclass_from_args
    from magman.commands.surface import write_part
    from magman.fabrication import build_connector, check_connector
    from magman.fabrication.connector import ConnectorParams
    from magman.outputs import check_output_dir, check_output_file

    out = check_output_file(args.out, "--out", suffixes=(".stl", ".3mf"))
    if args.pictures is not None:
        check_output_dir(args.pictures, "--pictures")
    params = dataclass_from_args(ConnectorParams, args, args.connector_dests)
    solid = build_connector(params)
    return write_part(args, out, solid, check_connector(solid), "magman connector",
                      {"connector": params.to_dict()}, "connector", "lowest point at z = 0")
