"""Writing an identification: the scenario, the report and the verification figure."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import tomli_w

from magman.outputs import make_output_dir, savefig_atomic, write_atomic
from magman.recording import scenario_table

__all__ = ["save_identification", "scenario_toml"]


def _clean(x: Any) -> Any:
    # TOML has no null: a key left out takes its default, which is what None meant
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items() if v is not None}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    return x


def scenario_toml(ident: Any) -> str:
    """The identified scenario as a TOML file's text, what was identified in its header."""
    lines = ["# Written by `magman identify` from "
             + ", ".join(r["path"] for r in ident.recordings) + ".",
             "# Identified (95 % interval):"]
    for k, e in ident.estimates.items():
        if e.value is not None:
            lo, hi = e.ci95
            lines.append(f"#   {k} = {e.value:.6g}  [{lo:.4g}, {hi:.4g}]")
    held = [f"#   {k}: {e.why}" for k, e in ident.estimates.items() if e.value is None]
    if held:
        lines += ["# Not identified (the schema's default is kept; a tilt that is identified "
                  "keeps its fitted direction):", *held]
    return "\n".join(lines) + "\n\n" + tomli_w.dumps(_clean(scenario_table(ident.scenario)))


def save_identification(ident: Any, out: str | Path) -> dict[str, Any]:
    """Write ``identified.toml``, ``identification.json`` and ``verification.png`` into ``out``.

    Each file is written whole or not at all (:func:`magman.outputs.write_atomic`).
    Returns the report written (``ident.to_dict()`` with the files' paths in
    ``scenario`` and ``figure``).
    """
    d = make_output_dir(out)
    paths = {"scenario": d / "identified.toml", "report": d / "identification.json",
             "figure": d / "verification.png"}
    write_atomic(paths["scenario"], scenario_toml(ident))
    report = ident.to_dict()
    report.update(scenario=str(paths["scenario"]), figure=str(paths["figure"]),
                  report=str(paths["report"]))
    write_atomic(paths["report"], json.dumps(report, indent=1))
    savefig_atomic(ident.plot(), paths["figure"], dpi=110)
    return report
