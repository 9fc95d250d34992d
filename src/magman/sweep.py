"""Parameter sweeps: many closed-loop runs of one scenario over draws of its keys.

A sweep spec (TOML, docs/sweeps.md) names a scenario, a duration, the metrics
to keep, and draws over *dotted scenario keys* (``"plant.friction_b"``): the
cartesian product of the ``[grid]`` lists and, per grid point, ``n`` draws of
``[random]`` (``uniform = [a, b]`` or ``normal = [mu, sigma]``).

Points are numbered in a fixed order (grid points in row-major order of the
``[grid]`` keys as written, within each its ``n`` random draws, all drawn up
front from one generator), so that every point is a pure function of the spec
and its id, whatever the scheduler (``local``, ``processes``, ``tcp://HOST:PORT``
or ``local-cluster:N``), the number of workers or their order.  Results go to
Parquet with the spec, the version and the seeds in its metadata; each finished
chunk is written as its own part file at once, so a rerun into the same folder
skips the points already there.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import multiprocessing
import os
import time
import tomllib
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from magman._version import __version__
from magman.metrics import Metrics
from magman.outputs import write_atomic
from magman.params import ParameterError
from magman.scenario import SCENARIO_DIR, Scenario, scenario_from_dict

RESULTS_FILE = "results.parquet"
"""Name of the consolidated result file in a sweep folder."""
PARTS_DIR = "parts"
"""Sub-folder of the per-chunk part files (what makes a sweep resumable)."""
SPEC_FILE = "spec.json"
"""The resolved spec, written beside the results (and checked on resume)."""

_SPEC_KEYS = {"scenario", "duration_s", "metrics", "seed", "success", "grid", "random",
              "chunk_size", "description", "marks"}

TASK_METRICS = ("collisions", "time_to_sync_s", "phase_error_frac", "sync_crossings",
                "sync_held_s", "tracking_rms_m", "tracking_max_m", "heights_requested_m",
                "heights_reached_m", "height_error_m")
"""The task figures :func:`magman.metrics.task_metrics` may add to a run's metrics."""


def metric_names() -> tuple[str, ...]:
    """Every name a point's metrics can hold (the keys of ``magman simulate --json``'s
    ``metrics``): the fields of :class:`magman.metrics.Metrics` and the task figures."""
    import dataclasses

    return tuple(f.name for f in dataclasses.fields(Metrics) if f.name != "extra") \
        + TASK_METRICS


@dataclass(frozen=True)
class Success:
    """A point succeeds when its run finished on the surface and ``metric`` is in [min, max]."""

    metric: str
    min: float = -math.inf
    max: float = math.inf

    def __call__(self, row: dict[str, Any]) -> bool:
        """Judge one result row."""
        v = row.get(self.metric)
        if row.get("status") != "ok" or row.get("left_surface") or v is None:
            return False
        v = float(v)
        return math.isfinite(v) and self.min <= v <= self.max


@dataclass(frozen=True)
class SweepSpec:
    """A parsed sweep spec (see the module docstring).

    Attributes
    ----------
    scenario_data : dict
        The scenario's TOML content, before the draws are applied.
    scenario_label : str
        The scenario's name or path as the spec gave it.
    duration_s : float
        Simulated time per point [s].
    metrics : tuple of str
        Metric names kept per point (keys of ``Metrics.to_dict()``).
    seed : int
        Point i runs with scenario seed ``seed + i``.
    grid : dict
        Dotted key -> list of values.
    random_n, random_seed : int
        Number of random draws per grid point, and the draws' generator seed.
    random : dict
        Dotted key -> ("uniform", a, b) or ("normal", mu, sigma).
    success : Success or None
        The success criterion of the report's maps.
    marks : dict
        Dotted key -> value marked on the report's maps (e.g. the thesis's gains).
    chunk_size : int
        Points per unit of work (and per resumable part file).
    """

    scenario_data: dict[str, Any]
    scenario_label: str
    duration_s: float
    metrics: tuple[str, ...]
    seed: int = 0
    grid: dict[str, tuple[Any, ...]] = field(default_factory=dict)
    random_n: int = 0
    random_seed: int = 0
    random: dict[str, tuple[str, float, float]] = field(default_factory=dict)
    success: Success | None = None
    chunk_size: int = 20
    description: str = ""
    marks: dict[str, float] = field(default_factory=dict)

    @property
    def keys(self) -> tuple[str, ...]:
        """Swept keys: the grid's, then the random draws'."""
        return tuple(self.grid) + tuple(self.random)

    @property
    def n_points(self) -> int:
        """Number of points."""
        n_grid = math.prod(len(v) for v in self.grid.values()) if self.grid else 1
        return n_grid * (self.random_n if self.random else 1)

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready form that identifies the sweep (its hash is checked on resume)."""
        return {"scenario": self.scenario_label, "scenario_data": self.scenario_data,
                "duration_s": self.duration_s, "metrics": list(self.metrics),
                "seed": self.seed, "grid": {k: list(v) for k, v in self.grid.items()},
                "random": {"n": self.random_n, "seed": self.random_seed,
                           **{k: {d[0]: [d[1], d[2]]} for k, d in self.random.items()}},
                "success": None if self.success is None else {
                    "metric": self.success.metric, "min": _finite_or_none(self.success.min),
                    "max": _finite_or_none(self.success.max)},
                "chunk_size": self.chunk_size, "description": self.description,
                "marks": dict(self.marks)}

    def digest(self) -> str:
        """SHA-256 of what determines the results (not chunking or the description)."""
        d = self.to_json()
        for k in ("chunk_size", "description", "marks"):
            d.pop(k)
        return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()


def _finite_or_none(v: float) -> float | None:
    return v if math.isfinite(v) else None


def _number(v: Any, where: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ParameterError(f"{where} must be a finite number, got {v!r}")
    return float(v)


def _int(v: Any, where: str, lo: int = 0) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or v < lo:
        raise ParameterError(f"{where} must be an integer >= {lo}, got {v!r}")
    return v


def load_scenario_data(name_or_path: str, base_dir: Path) -> dict[str, Any]:
    """The TOML content of a shipped scenario (by name) or of a file (relative to base_dir)."""
    p = Path(name_or_path)
    if not p.is_absolute():
        p = base_dir / p
    if not p.is_file():
        p = SCENARIO_DIR / f"{name_or_path}.toml"
    if not p.is_file():
        names = sorted(q.stem for q in SCENARIO_DIR.glob("*.toml"))
        raise ParameterError(f"sweep scenario {name_or_path!r} is neither a file nor a shipped "
                             f"scenario ({', '.join(names)})")
    try:
        return tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(f"{p}: invalid TOML: {exc}") from None


def parse_spec(data: dict[str, Any], base_dir: str | Path = ".") -> SweepSpec:
    """Check and build a :class:`SweepSpec` from parsed TOML; errors name the key."""
    unknown = sorted(set(data) - _SPEC_KEYS)
    if unknown:
        raise ParameterError(f"unknown sweep key {unknown[0]!r} (expected one of: "
                             f"{', '.join(sorted(_SPEC_KEYS))})")
    if "scenario" not in data or not isinstance(data["scenario"], str):
        raise ParameterError("sweep spec needs scenario = \"NAME\" or a scenario file path")
    scen = load_scenario_data(data["scenario"], Path(base_dir))
    duration = _number(data.get("duration_s", scen.get("duration_s", 20.0)), "duration_s")
    if not 0 < duration < 1e5:
        raise ParameterError(f"duration_s must be in (0, 1e5) s, got {duration}")
    metrics = data.get("metrics", ["time_to_steady_s", "y_rms_m"])
    if not isinstance(metrics, list) or not metrics \
            or not all(isinstance(m, str) for m in metrics):
        raise ParameterError(f"metrics must be a non-empty list of metric names, "
                             f"got {metrics!r}")
    known = metric_names()
    for m in metrics:
        if m not in known:
            raise ParameterError(f"metrics: unknown metric {m!r} (expected some of: "
                                 f"{', '.join(known)})")
    if len(set(metrics)) != len(metrics):
        dup = next(m for m in metrics if metrics.count(m) > 1)
        raise ParameterError(f"metrics: {dup!r} is listed twice")
    grid_t = data.get("grid", {})
    if not isinstance(grid_t, dict):
        raise ParameterError(f"grid must be a table of dotted key = [values] ([grid]), "
                             f"got {grid_t!r}")
    if "grid" in data and not grid_t:
        raise ParameterError("grid: the [grid] table is empty; give at least one "
                             "\"dotted.key\" = [values] or leave [grid] out")
    grid: dict[str, tuple[Any, ...]] = {}
    for k, v in grid_t.items():
        if not isinstance(v, list) or not v:
            raise ParameterError(f"grid.{k!r} must be a non-empty list, got {v!r}")
        grid[k] = tuple(v)
    if not isinstance(data.get("random", {}), dict):
        raise ParameterError(f"random must be a table ([random]), got {data['random']!r}")
    rnd_t = dict(data.get("random", {}))
    if "random" in data and not set(rnd_t) - {"n", "seed"}:
        raise ParameterError(f"random: the [random] table draws no key ({data['random']!r}); "
                             "give \"dotted.key\" = { uniform = [a, b] } or leave [random] out")
    rnd: dict[str, tuple[str, float, float]] = {}
    n = _int(rnd_t.pop("n", 0), "random.n")
    rseed = _int(rnd_t.pop("seed", 0), "random.seed")
    for k, v in rnd_t.items():
        if not isinstance(v, dict) or len(v) != 1 or next(iter(v)) not in ("uniform", "normal"):
            raise ParameterError(f"random.{k!r} must be {{ uniform = [a, b] }} or "
                                 f"{{ normal = [mu, sigma] }}, got {v!r}")
        kind, args = next(iter(v.items()))
        if not isinstance(args, list) or len(args) != 2:
            raise ParameterError(f"random.{k!r}.{kind} needs two numbers, got {args!r}")
        a, b = (_number(x, f"random.{k!r}.{kind}") for x in args)
        if kind == "uniform" and not a < b:
            raise ParameterError(f"random.{k!r}.uniform needs a < b, got {args!r}")
        if kind == "normal" and b < 0:
            raise ParameterError(f"random.{k!r}.normal needs sigma >= 0, got {b}")
        if k in grid:
            raise ParameterError(f"key {k!r} is both in [grid] and [random]")
        rnd[k] = (kind, a, b)
    if rnd and n < 1:
        raise ParameterError(f"random.n must be >= 1 when keys are drawn, got {n}")
    succ = data.get("success")
    success = None
    if succ is not None:
        if not isinstance(succ, dict) or "metric" not in succ or \
                set(succ) - {"metric", "min", "max"}:
            raise ParameterError(f"success must be {{ metric = NAME, min = A, max = B }}, "
                                 f"got {succ!r}")
        if succ["metric"] not in metrics:
            raise ParameterError(f"success.metric = {succ['metric']!r} is not one of the "
                                 f"sweep's metrics ({', '.join(metrics)})")
        success = Success(str(succ["metric"]),
                          _number(succ["min"], "success.min") if "min" in succ else -math.inf,
                          _number(succ["max"], "success.max") if "max" in succ else math.inf)
    spec = SweepSpec(scenario_data=scen, scenario_label=data["scenario"], duration_s=duration,
                     metrics=tuple(metrics), seed=_int(data.get("seed", 0), "seed"),
                     grid=grid, random_n=n if rnd else 0, random_seed=rseed, random=rnd,
                     success=success, chunk_size=_int(data.get("chunk_size", 20), "chunk_size",
                                                      1),
                     description=str(data.get("description", "")),
                     marks=_marks(data.get("marks", {}), tuple(grid) + tuple(rnd)))
    if spec.n_points < 1:
        raise ParameterError("the sweep has no points")
    if spec.success is not None and spec.success.min > spec.success.max:
        raise ParameterError(f"success needs min <= max, got min = {spec.success.min:g}, "
                             f"max = {spec.success.max:g}")
    # every key and value must be valid in the scenario before anything runs: each grid
    # value, each uniform bound (ranges are intervals) and each normal mean alone in the
    # scenario, so that the message names its key; then the first point, all keys at once
    trials = [(f"grid.{k!r}", k, v) for k, vs in grid.items() for v in vs]
    trials += [(f"random.{k!r}.{kind}", k, v) for k, (kind, a, b) in rnd.items()
               for v in ((a, b) if kind == "uniform" else (a,))]
    for where, k, v in trials:
        try:
            _build_point(spec, 0, {k: v})
        except ParameterError as exc:
            raise ParameterError(f"{where} = {v!r}: {exc}") from None
    point_scenario(spec, 0, draw_values(spec)[0])
    return spec


def _marks(m: Any, swept: tuple[str, ...]) -> dict[str, float]:
    if not isinstance(m, dict):
        raise ParameterError(f"marks must be a table of dotted key = value, got {m!r}")
    for k in m:
        if k not in swept:
            raise ParameterError(f"marks: {k!r} is not a swept key (marks go on the maps of "
                                 f"the keys of [grid] and [random]: "
                                 f"{', '.join(swept) or 'none'})")
    return {k: _number(v, f"marks.{k!r}") for k, v in m.items()}


def load_spec(path: str | Path) -> SweepSpec:
    """Read a sweep spec TOML file; errors name the file and the key."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"sweep spec not found: {p}")
    try:
        data = tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(f"{p}: invalid TOML: {exc}") from None
    try:
        return parse_spec(data, p.parent)
    except ParameterError as exc:
        raise ParameterError(f"{p}: {exc}") from None


def draw_values(spec: SweepSpec) -> list[dict[str, Any]]:
    """The swept values of every point, in point-id order (deterministic)."""
    grid_points = list(itertools.product(*spec.grid.values())) if spec.grid else [()]
    n_r = spec.random_n if spec.random else 1
    draws = np.zeros((len(grid_points) * n_r, len(spec.random)))
    rng = np.random.default_rng(spec.random_seed)
    for j, (kind, a, b) in enumerate(spec.random.values()):
        draws[:, j] = rng.uniform(a, b, draws.shape[0]) if kind == "uniform" else \
            rng.normal(a, b, draws.shape[0])
    return [{**dict(zip(spec.grid, gp, strict=True)),
             **{k: float(draws[g * n_r + r, j]) for j, k in enumerate(spec.random)}}
            for g, gp in enumerate(grid_points) for r in range(n_r)]


def _set_dotted(data: dict[str, Any], key: str, value: Any) -> None:
    parts = key.split(".")
    node = data
    for p in parts[:-1]:
        nxt = node.setdefault(p, {})
        if not isinstance(nxt, dict):
            raise ParameterError(f"sweep key {key!r}: {p!r} is a value, not a table")
        node = nxt
    node[parts[-1]] = value


def _build_point(spec: SweepSpec, point_id: int, values: dict[str, Any]) -> Scenario:
    data = json.loads(json.dumps(spec.scenario_data))  # a deep copy of plain TOML data
    for k, v in values.items():
        _set_dotted(data, k, v)
    data["duration_s"] = spec.duration_s
    data["seed"] = spec.seed + point_id
    return scenario_from_dict(data)


def point_scenario(spec: SweepSpec, point_id: int, values: dict[str, Any]) -> Scenario:
    """The scenario of one point: the spec's scenario with the drawn values set."""
    try:
        return _build_point(spec, point_id, values)
    except ParameterError as exc:
        raise ParameterError(f"sweep point {point_id} ({values}): {exc}") from None


def _scalar(v: Any) -> Any:
    if isinstance(v, (bool, int, str)) or v is None:
        return v
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    return json.dumps(v)


def _row(spec: SweepSpec, point_id: int, values: dict[str, Any], result: Any = None,
         error: str | None = None) -> dict[str, Any]:
    """One point's table row from its run (or its error)."""
    row: dict[str, Any] = {"point_id": point_id, "seed": spec.seed + point_id}
    row.update({k: _scalar(v) for k, v in values.items()})
    if result is not None:
        m = result.metrics().to_dict()
        row.update({k: _scalar(m.get(k)) for k in spec.metrics})
        row["left_surface"] = bool(m.get("left_surface"))
        row["event"] = result.event
        row["status"], row["error"] = "ok", None
    else:
        row.update({k: None for k in spec.metrics})
        row["left_surface"], row["event"] = None, None
        row["status"], row["error"] = "failed", error
    row["success"] = bool(spec.success(row)) if spec.success is not None else \
        row["status"] == "ok" and not row["left_surface"]
    return row


def run_point(spec: SweepSpec, point_id: int, values: dict[str, Any]) -> dict[str, Any]:
    """Run one point; a failure is a result (status "failed", the error), not an exception."""
    from magman.simulation import simulate

    try:
        return _row(spec, point_id, values, simulate(point_scenario(spec, point_id, values)))
    except Exception as exc:  # noqa: BLE001 - a failed point is recorded, the sweep goes on
        return _row(spec, point_id, values, error=f"{type(exc).__name__}: {exc}")


def run_chunk(spec: SweepSpec, ids: Sequence[int], values: Sequence[dict[str, Any]],
              parallel: bool = False) -> list[dict[str, Any]]:
    """Run a chunk of points in one batched loop (:func:`magman.batch.simulate_batch`).

    Each point gets what its own ``simulate()`` run gives (the batched loop is
    bit-identical; points it cannot batch run through ``simulate()``), so results
    do not depend on the chunking or the scheduler.
    A point whose scenario cannot be built is a failed row; if the batch raises,
    the points run one by one so that each failure is recorded alone.
    ``parallel``: spread the batch over numba's threads (in-process sweeps only).
    """
    from magman.batch import simulate_batch

    ids, values = list(ids), list(values)
    rows: dict[int, dict[str, Any]] = {}
    scens, todo = [], []
    for i, v in zip(ids, values, strict=True):
        try:
            scens.append(point_scenario(spec, i, v))
            todo.append((i, v))
        except Exception as exc:  # noqa: BLE001 - recorded as the point's failure
            rows[i] = _row(spec, i, v, error=f"{type(exc).__name__}: {exc}")
    if scens:
        try:
            res = simulate_batch(scens, parallel=parallel)
        except Exception:  # noqa: BLE001 - isolate the failing point(s)
            res = None
        for j, (i, v) in enumerate(todo):
            if res is None:
                rows[i] = run_point(spec, i, v)
                continue
            try:
                rows[i] = _row(spec, i, v, res[j])
            except Exception as exc:  # noqa: BLE001 - e.g. a metric that cannot be computed
                rows[i] = _row(spec, i, v, error=f"{type(exc).__name__}: {exc}")
    return [rows[i] for i in ids]


def _columns(spec: SweepSpec) -> list[str]:
    return ["point_id", "seed", *spec.keys, *spec.metrics, "left_surface", "event", "status",
            "error", "success"]


def _table(spec: SweepSpec, rows: list[dict[str, Any]]) -> Any:
    import pyarrow as pa

    cols = _columns(spec)
    arrays = {c: [r.get(c) for r in rows] for c in cols}
    types = {"point_id": pa.int64(), "seed": pa.int64(), "left_surface": pa.bool_(),
             "event": pa.string(), "status": pa.string(), "error": pa.string(),
             "success": pa.bool_()}
    for k in (*spec.metrics, *spec.keys):  # numbers as float64, anything else as text
        vals = [v for v in arrays[k] if v is not None]
        types[k] = pa.float64() if all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                       for v in vals) else pa.string()
        if types[k] == pa.string():
            arrays[k] = [None if v is None else str(v) for v in arrays[k]]
    schema = pa.schema([(c, types[c]) for c in cols],
                       metadata={b"magman_sweep_spec": json.dumps(spec.to_json()).encode(),
                                 b"magman_version": __version__.encode(),
                                 b"magman_spec_sha256": spec.digest().encode()})
    return pa.Table.from_pydict(arrays, schema=schema)


def _write_table(spec: SweepSpec, rows: list[dict[str, Any]], path: Path) -> None:
    import pyarrow.parquet as pq

    tmp = path.parent / f".{path.name}.tmp"
    pq.write_table(_table(spec, rows), tmp)
    os.replace(tmp, path)  # atomic: a file is whole or absent


def _done_rows(parts: Path) -> list[dict[str, Any]]:
    import pyarrow.parquet as pq

    rows: list[dict[str, Any]] = []
    for f in sorted(parts.glob("part-*.parquet")):
        rows.extend(pq.read_table(f).to_pylist())
    return rows


@dataclass(frozen=True)
class SweepSummary:
    """What a sweep run did.

    Attributes
    ----------
    points : int
        Points in the spec.
    done : int
        Points with a result (including the ones done by an earlier run).
    failed : int
        Points whose run raised.
    skipped : int
        Points already done before this run (resumed).
    successes : int
        Points meeting the spec's success criterion.
    wall_s : float
        Wall-clock time of this run [s].
    results : str
        The Parquet file.
    scheduler : str
        Where the points ran.
    """

    points: int
    done: int
    failed: int
    skipped: int
    successes: int
    wall_s: float
    results: str
    scheduler: str

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        return dict(self.__dict__)


def check_scheduler(scheduler: str) -> str:
    """Validate a scheduler string (see the module docstring)."""
    if scheduler in ("local", "processes"):
        return scheduler
    if scheduler.startswith("local-cluster:"):
        n = scheduler.split(":", 1)[1]
        if not n.isdigit() or int(n) < 1:
            raise ParameterError(f"--scheduler local-cluster:N needs N >= 1, got {scheduler!r}")
        return scheduler
    if scheduler.startswith("tcp://"):
        host, _, port = scheduler[6:].rpartition(":")
        if not host or not port.isdigit():
            raise ParameterError(f"--scheduler tcp://HOST:PORT, got {scheduler!r}")
        return scheduler
    raise ParameterError(f"--scheduler must be local, processes, tcp://HOST:PORT or "
                         f"local-cluster:N, got {scheduler!r}")


def check_reachable(scheduler: str, timeout_s: float = 3.0) -> None:
    """For ``tcp://HOST:PORT``: fail early (nothing written) if nothing listens there."""
    if not scheduler.startswith("tcp://"):
        return
    import socket

    host, _, port = scheduler[6:].rpartition(":")
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s):
            pass
    except OSError as exc:
        raise ParameterError(f"--scheduler {scheduler}: cannot connect ({exc})") from None


def _warm_up(spec: SweepSpec) -> None:
    """Compile (or load from numba's disk cache) every kernel once, before any worker starts."""
    from magman.batch import simulate_batch
    from magman.simulation import simulate

    s = point_scenario(spec, 0, draw_values(spec)[0])
    dt = 1.0 / s.platform.rates.control_rate_hz
    simulate(s.replace(duration_s=10 * dt))
    # the workers' batched driver (serial: no numba threads start before the fork)
    simulate_batch([s.replace(duration_s=10 * dt)], parallel=False)


def _chunks(todo: list[int], size: int) -> list[list[int]]:
    return [todo[i:i + size] for i in range(0, len(todo), size)]


def _run_processes(spec, chunks, values, n_workers, on_done) -> None:
    ctx = multiprocessing.get_context("fork" if os.name == "posix" else "spawn")
    with ctx.Pool(n_workers) as pool:
        pending = [pool.apply_async(run_chunk, (spec, c, [values[i] for i in c]))
                   for c in chunks]
        while pending:  # in the order they finish
            for a in [a for a in pending if a.ready()]:
                on_done(a.get())
                pending.remove(a)
            if pending:
                pending[0].wait(0.2)


def _run_dask(spec, chunks, values, scheduler: str, on_done) -> None:
    try:
        from distributed import Client, LocalCluster, as_completed
    except ImportError:
        raise ParameterError(f"--scheduler {scheduler} needs Dask: pip install "
                             f"'magman[cluster]'") from None
    cluster = None
    if scheduler.startswith("local-cluster:"):
        cluster = LocalCluster(n_workers=int(scheduler.split(":")[1]), threads_per_worker=1,
                               processes=True, dashboard_address=None)
        client = Client(cluster)
    else:
        client = Client(scheduler, timeout=10)
    try:
        fspec = client.scatter(spec, broadcast=True)
        futs = [client.submit(run_chunk, fspec, c, [values[i] for i in c], pure=False)
                for c in chunks]
        for fut in as_completed(futs):
            on_done(fut.result())
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def run_sweep(spec: SweepSpec, out_dir: str | Path, scheduler: str = "processes",
              workers: int | None = None,
              progress: Callable[[int, int], None] | None = None) -> SweepSummary:
    """Run (or resume) a sweep into ``out_dir``.

    Parameters
    ----------
    out_dir : str or Path
        Folder (checked by the caller); holds ``spec.json``, ``parts/`` and
        ``results.parquet``.
    scheduler : str
        ``local``, ``processes``, ``tcp://HOST:PORT`` or ``local-cluster:N``.
    workers : int, optional
        Processes for ``processes`` (default: the CPU count).
    progress : callable, optional
        Called with (points done, points) after every finished chunk.
    """
    scheduler = check_scheduler(scheduler)
    try:
        import pyarrow  # noqa: F401
    except ImportError:
        raise ParameterError("magman sweep writes Parquet: pip install 'magman[sweep]'") from None
    out = Path(out_dir)
    spec_path = out / SPEC_FILE
    if spec_path.is_file():
        old = json.loads(spec_path.read_text())
        if old.get("sha256") != spec.digest():
            raise ParameterError(f"--out {str(out)!r} holds a different sweep (spec hash "
                                 f"differs); choose another folder")
    parts = out / PARTS_DIR
    parts.mkdir(parents=True, exist_ok=True)
    write_atomic(spec_path, json.dumps({"sha256": spec.digest(), "version": __version__,
                                        "spec": spec.to_json()}, indent=1) + "\n")
    wall0 = time.perf_counter()
    values = draw_values(spec)
    rows = _done_rows(parts)
    done_ids = {r["point_id"] for r in rows}
    skipped = len(done_ids)
    todo = [i for i in range(spec.n_points) if i not in done_ids]
    n_done = [len(done_ids)]

    def on_done(chunk_rows: list[dict[str, Any]]) -> None:
        _write_table(spec, chunk_rows, parts / f"part-{chunk_rows[0]['point_id']:09d}.parquet")
        rows.extend(chunk_rows)
        n_done[0] += len(chunk_rows)
        if progress is not None:
            progress(n_done[0], spec.n_points)

    if progress is not None:
        progress(n_done[0], spec.n_points)
    if todo:
        chunks = _chunks(todo, spec.chunk_size)
        if scheduler == "local":
            for c in chunks:
                on_done(run_chunk(spec, c, [values[i] for i in c], parallel=True))
        elif scheduler == "processes":
            _warm_up(spec)
            n = workers or os.cpu_count() or 1
            _run_processes(spec, chunks, values, min(n, len(chunks)), on_done)
        else:
            _warm_up(spec)
            _run_dask(spec, chunks, values, scheduler, on_done)
    rows.sort(key=lambda r: r["point_id"])
    res = out / RESULTS_FILE
    _write_table(spec, rows, res)
    return SweepSummary(points=spec.n_points, done=len(rows),
                        failed=sum(r["status"] == "failed" for r in rows), skipped=skipped,
                        successes=sum(bool(r["success"]) for r in rows),
                        wall_s=time.perf_counter() - wall0, results=str(res),
                        scheduler=scheduler)


def read_results(out_dir: str | Path) -> tuple[SweepSpec, list[dict[str, Any]]]:
    """The spec and the rows of a finished sweep folder."""
    import pyarrow.parquet as pq

    res = Path(out_dir) / RESULTS_FILE
    if not res.is_file():
        raise FileNotFoundError(f"no sweep results in {str(out_dir)!r} (missing {RESULTS_FILE})")
    table = pq.read_table(res)
    meta = table.schema.metadata or {}
    if b"magman_sweep_spec" not in meta:
        raise ParameterError(f"{res} is not a magman sweep result (no spec in its metadata)")
    spec_json = json.loads(meta[b"magman_sweep_spec"])
    spec = spec_from_json(spec_json)
    return spec, table.to_pylist()


def spec_from_json(d: dict[str, Any]) -> SweepSpec:
    """Rebuild a :class:`SweepSpec` from :meth:`SweepSpec.to_json` output."""
    rnd = dict(d["random"])
    n, seed = rnd.pop("n"), rnd.pop("seed")
    succ = d.get("success")
    return SweepSpec(
        scenario_data=d["scenario_data"], scenario_label=d["scenario"],
        duration_s=d["duration_s"], metrics=tuple(d["metrics"]), seed=d["seed"],
        grid={k: tuple(v) for k, v in d["grid"].items()}, random_n=n, random_seed=seed,
        random={k: (next(iter(v)), *next(iter(v.values()))) for k, v in rnd.items()},
        success=None if succ is None else Success(
            succ["metric"], -math.inf if succ["min"] is None else succ["min"],
            math.inf if succ["max"] is None else succ["max"]),
        chunk_size=d["chunk_size"], description=d.get("description", ""),
        marks=dict(d.get("marks", {})))


def numeric_column(rows: Iterable[dict[str, Any]], key: str) -> np.ndarray:
    """One column as floats (None -> NaN)."""
    return np.array([np.nan if r.get(key) is None else float(r[key]) for r in rows])
