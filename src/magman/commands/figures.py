"""``magman figures ...``: reproduce the thesis's figures."""

from __future__ import annotations

import argparse
import json

from magman.cli import print_json


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``figures`` and its subcommands."""
    from magman.cli import help_kwargs, locked_output

    p = sub.add_parser("figures", help="reproduce the thesis's figures",
                       **help_kwargs("magman figures model --out out --json"))
    fsub = p.add_subparsers(dest="figures_command", metavar="SUBCOMMAND", required=True)
    m = fsub.add_parser("model", help="the model simulations of Ch. 3 (Fig. 3.2, 3.3, 3.5) "
                        "with the exact rolling model",
                        **help_kwargs("magman figures model --out out/model --json"))
    m.add_argument("--out", default="out", metavar="DIR",
                   help="directory for the PNG figures and model_figures.json (default out)")
    m.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    m.set_defaults(func=locked_output(_model, folder=True))


def _model(args: argparse.Namespace) -> int:
    from magman.model_figures import compute_model_figures
    from magman.outputs import check_output_dir, make_output_dir, write_atomic

    out = check_output_dir(args.out, "--out")
    figs = compute_model_figures()
    paths = figs.plot(make_output_dir(out))
    summary = figs.to_dict()
    summary["figures"] = [str(p) for p in paths]
    write_atomic(out / "model_figures.json", json.dumps(summary, indent=2))
    if args.json:
        print_json({"model": "rolling", **summary})
        return 0
    r, s = summary["release"], summary["star"]
    print(f"release from {r['rho0_m'] * 1e3:.1f} mm: period {r['period_s']:.6f} s "
          f"(closed form {r['period_closed_form_s']:.6f} s)")
    print(f"star (Eq. 3.46): inner circle |L|/|v| = {s['inner_radius_from_invariants_m'] * 1e3:.4f}"
          f" mm, simulated min rho = {s['inner_radius_min_sampled_m'] * 1e3:.4f} mm")
    for label, c in summary["spin"].items():
        print(f"{label}: max deviation from the simplified model "
              f"{c['max_deviation_from_simplified_m'] * 1e3:.2f} mm, "
              f"tips' radius of curvature {c['tip_radius_of_curvature_m'] * 1e3:.2f} mm")
    print(f"figures and model_figures.json written to {out}")
    return 0
