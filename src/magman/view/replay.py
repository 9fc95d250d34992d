"""A recording as the page plays it: the layout and snapshots at the view's rate."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from magman.outputs import write_atomic
from magman.view.layout import scenario_layout
from magman.view.publisher import LoopStatus, snapshot


def recording_document(log: str | Path, rate_hz: float = 30.0) -> dict[str, Any]:
    """The page's replay document of a log (``magman view LOG``).

    Parameters
    ----------
    log : path
        A recording written by ``--record``.
    rate_hz : float
        Snapshots per second of run time (the page interpolates nothing; 30 Hz
        is smooth at 1x and still 7 Hz at 4x).

    Returns
    -------
    dict
        ``{"layout": ..., "snapshots": [...]}``, JSON-ready.
    """
    from magman.recording import log_arrays, log_scenario, result_from_log

    scenario, meta = log_scenario(log)
    run = result_from_log(log)
    arrays = log_arrays(log)
    faults, all_off = arrays["faults"], arrays["all_off"]
    has_truth = meta.get("origin", "simulate") == "simulate" or run.positions is not None
    t = np.asarray(run.t)
    due = np.arange(t[0], t[-1] + 1e-12, 1.0 / rate_hz) if t.size else np.zeros(0)
    idx = np.unique(np.minimum(np.searchsorted(t, due - 1e-12), max(t.size - 1, 0)))
    snaps = []
    for k in idx:
        fl = tuple(f for f in str(faults[k]).split(",") if f) if k < len(faults) else ()
        snaps.append(snapshot(
            int(k), float(t[k]), run.activations[k], run.estimates[k], run.force_desired[k],
            run.positions[k] if has_truth else None, run.measured[k],
            None if run.reference is None else run.reference[k],
            LoopStatus(bool(all_off[k]), fl)))
    layout = scenario_layout(scenario, "replay", controls=())
    layout["log"] = str(log)
    return {"layout": layout, "snapshots": snaps}


def write_recording_document(log: str | Path, path: str | Path, rate_hz: float = 30.0) -> int:
    """Write :func:`recording_document` as JSON to ``path``; returns the snapshot count."""
    doc = recording_document(log, rate_hz)
    write_atomic(path, json.dumps(doc, separators=(",", ":")))
    return len(doc["snapshots"])
