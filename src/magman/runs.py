"""Saved runs: the full time series of a closed-loop run and the record that explains it.

A run directory holds

* ``series.npz`` -- every history of the :class:`~magman.result.SimulationResult`
  at the control rate, SI units (``t`` [s], ``positions`` [m], ``velocities``
  [m/s], ``estimates`` [m, m/s], ``measured`` [m], forces [N], ``activations``
  u in [0, 1], ``coil_currents_a`` [A] = u i_max, ...), readable with
  ``numpy.load`` alone;
* ``series.parquet`` -- the same as one flat table (one row per control tick,
  one column per scalar, e.g. ``positions_b0_x``), when pyarrow is installed;
* ``metrics.json`` -- :func:`run_record`: scenario name and the full scenario
  (as a scenario file would hold it), seed, model, package version, the event
  that ended the run early (if any), the metrics, and the timing of the loop.

The ``--json`` output of ``magman simulate`` and ``magman demo`` is the same
record without the scenario table.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from magman._version import __version__
from magman.outputs import atomic_path, write_atomic
from magman.recording import scenario_table as table  # one definition, shared with logs
from magman.scenario import builtin_names

SERIES = ("t", "positions", "velocities", "estimates", "measured", "force_desired",
          "force_model", "force_plant", "activations", "allocation_residual", "spin",
          "reference")
"""Histories of a result written to ``series.npz`` (those that are not None)."""

UNITS = {"t": "s", "positions": "m", "velocities": "m/s", "estimates": "m, m/s",
         "measured": "m", "force_desired": "N", "force_model": "N", "force_plant": "N",
         "activations": "1", "coil_currents_a": "A", "allocation_residual": "N",
         "spin": "rad/s", "reference": "m"}
"""Unit of every saved series."""


builtin_scenario_names = builtin_names
"""Names of the shipped scenarios, sorted (:func:`magman.scenario.builtin_names`)."""


def _clean(obj: Any) -> Any:
    """JSON-ready: tuples -> lists, numpy scalars -> Python, non-finite floats -> None."""
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _clean(obj.tolist())
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(float(obj)) else None
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    return obj


def scenario_table(scenario: Any) -> dict[str, Any]:
    """The scenario as a scenario file holds it (``[ball]``, ``[coils]``, ... at the top).

    ``magman.scenario_from_dict(scenario_table(s))`` rebuilds ``s``; written as
    TOML it is a scenario file that reproduces the run.
    """
    return _clean(table(scenario))


def run_record(result: Any, full_scenario: bool = True) -> dict[str, Any]:
    """The record of a run: what was run, by which version, what came out.

    Parameters
    ----------
    result : SimulationResult
        The run.
    full_scenario : bool
        Include ``scenario_config``, the whole scenario as a scenario file holds
        it (:func:`scenario_table`).

    Returns
    -------
    dict
        ``scenario`` (name), ``seed``, ``model``, ``version``, ``event``,
        ``event_time_s``, ``duration_s`` (simulated), ``loop_wall_time_s`` and
        ``realtime_factor`` (simulated seconds per wall second of the closed
        loop alone: after the compiled kernels are loaded, without start-up,
        figures or files), then every metric of
        :meth:`~magman.metrics.Metrics.to_dict` at the top level, and
        ``scenario_config`` if asked.
    """
    sc = result.scenario
    rec: dict[str, Any] = {
        "scenario": sc.name, "seed": sc.seed, "model": sc.model, "version": __version__,
        "event": result.event, "event_time_s": result.event_time_s,
        "duration_s": result.duration_s, "loop_wall_time_s": result.wall_time_s,
        "realtime_factor": result.realtime_factor,
        "realtime_factor_measures": "simulated s per wall s of the closed loop, "
                                    "excluding start-up, figures and files",
    }
    for k, v in result.metrics().to_dict().items():
        rec.setdefault(k, v)
    if sc.faults.active:  # the reactions to the injected faults (magman.faults)
        rec.update(result.fault_metrics())
        rec["supervisor_counts"] = dict(result.supervisor_counts)
    if full_scenario:
        rec["scenario_config"] = scenario_table(sc)
    return _clean(rec)


def series_arrays(result: Any) -> dict[str, np.ndarray]:
    """The histories of a result as named arrays (see :data:`SERIES`), plus coil currents."""
    arrays = {n: np.asarray(getattr(result, n)) for n in SERIES
              if getattr(result, n, None) is not None}
    if "activations" in arrays:
        arrays["coil_currents_a"] = arrays["activations"] * \
            result.scenario.platform.coils.i_max_a
    return arrays


def _flat_columns(arrays: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    labels = {"positions": "xyz", "velocities": "xyz", "force_plant": "xyz",
              "estimates": ("x", "y", "vx", "vy"), "measured": "xy", "force_desired": "xy",
              "force_model": "xy", "reference": "xy"}
    cols: dict[str, np.ndarray] = {}
    for name, a in arrays.items():
        if a.ndim == 1:
            cols[name] = a
        elif name in ("activations", "coil_currents_a"):
            for k in range(a.shape[1]):
                cols[f"{name}_{k}"] = a[:, k]
        elif a.ndim == 2:
            for b in range(a.shape[1]):
                cols[f"{name}_b{b}"] = a[:, b]
        else:
            lab = labels.get(name, [str(i) for i in range(a.shape[2])])
            for b in range(a.shape[1]):
                for i in range(a.shape[2]):
                    cols[f"{name}_b{b}_{lab[i]}"] = a[:, b, i]
    return cols


def save_run(result: Any, out_dir: str | os.PathLike[str], parquet: bool | None = None,
             extra: dict[str, Any] | None = None) -> dict[str, Path]:
    """Write ``series.npz``, ``series.parquet`` (if pyarrow is there) and ``metrics.json``.

    Parameters
    ----------
    result : SimulationResult
        The run.
    out_dir : path
        Directory (created if missing).
    parquet : bool, optional
        Write Parquet; default: when pyarrow can be imported.
    extra : dict, optional
        More facts for ``metrics.json`` (e.g. the figures written, ``cut_short``).

    Notes
    -----
    Every file is written under a temporary name beside it, fsynced and renamed
    (:func:`magman.outputs.atomic_path`): a reader sees the old file or the new
    one, and a crash leaves no half-written file in place.

    Returns
    -------
    dict
        The written paths by kind (``"npz"``, ``"parquet"``, ``"metrics"``).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    arrays = series_arrays(result)
    paths = {"npz": out / "series.npz", "metrics": out / "metrics.json"}
    with atomic_path(paths["npz"]) as tmp, open(tmp, "wb") as f:
        np.savez(f, **arrays)  # uncompressed: 2 MB for the demo, 40 ms faster
    if parquet is None:
        try:
            import pyarrow  # noqa: F401
            parquet = True
        except ImportError:
            parquet = False
    if parquet:
        import pyarrow as pa
        import pyarrow.parquet as pq

        table = pa.table(_flat_columns(arrays))
        table = table.replace_schema_metadata({"magman_version": __version__,
                                               "scenario": result.scenario.name,
                                               "units": json.dumps(UNITS)})
        paths["parquet"] = out / "series.parquet"
        with atomic_path(paths["parquet"]) as tmp:
            pq.write_table(table, tmp)
    rec = run_record(result)
    rec["series"] = {k: str(v.name) for k, v in paths.items() if k != "metrics"}
    rec["units"] = {k: UNITS[k] for k in arrays if k in UNITS}
    if extra:
        rec.update(_clean(extra))
    write_atomic(paths["metrics"], json.dumps(rec, indent=2) + "\n")
    return paths


def load_run(run_dir: str | os.PathLike[str]) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Read a saved run: ``(record, series)`` from ``metrics.json`` and ``series.npz``."""
    d = Path(run_dir)
    rec_path, npz_path = d / "metrics.json", d / "series.npz"
    for p in (rec_path, npz_path):
        if not p.is_file():
            raise FileNotFoundError(f"not a saved run: {p} is missing")
    rec = json.loads(rec_path.read_text())
    with np.load(npz_path) as z:
        series = {k: z[k] for k in z.files}
    return rec, series
