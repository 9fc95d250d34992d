"""Recordings of closed-loop runs: MCAP written off the loop's thread, npz export, replay.

A recording holds everything that crossed the loop's arrows, tick by tick:
every measurement given to the control step (capture and delivery times,
positions, frame id, source), the coil driver's status when there is one,
every command (activations, estimate, desired and model force, all-off, the
supervisor's faults, the reference, timing stamps), fault events (a fault
turning on or off), and in simulation the plant's true state.  The scenario
(as a TOML-shaped table), the seed and the package version are in a metadata
record named ``magman``.

Format: MCAP (https://mcap.dev), one JSON-encoded channel per arrow with a
JSON Schema, which Foxglove and the ``mcap`` CLI open as they are; see
docs/runtime.md for why MCAP.  Floats are written with Python's shortest
round-trip repr, non-finite ones as the strings ``"nan"``, ``"inf"``,
``"-inf"``, so a replay sees bit-identical inputs.

:class:`Recorder` takes the loop's objects into a queue and serialises and
writes them on its own thread: the loop never waits for the disk (in
``on_full="drop"`` mode, used in wall-clock runs, a full queue drops the message
and counts it; a simulation blocks instead, since it has no deadline).
On :meth:`Recorder.close` a plain array export is written beside the log
(``LOG.npz``, numpy's zip of ``.npy`` arrays).

:func:`replay` re-runs :class:`magman.step.ControlStep` on the recorded
measurements and driver statuses and compares its commands with the recorded
ones bit for bit; :func:`result_from_log` rebuilds a
:class:`magman.simulation.SimulationResult` so the demo's figures can be drawn
from a log.
"""

from __future__ import annotations

import dataclasses
import json
import math
import queue
import threading
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from magman._version import __version__
from magman.measurement import Command, Measurement

_NUM = {"type": ["number", "string"]}
_ARR = {"type": "array"}
SCHEMAS: dict[str, dict[str, Any]] = {
    "/magman/measurement": {
        "title": "magman.Measurement", "type": "object",
        "properties": {"tick": {"type": "integer"}, "t_s": _NUM, "capture_s": _NUM,
                       "delivery_s": _NUM, "positions_m": _ARR, "source": {"type": "string"},
                       "frame_id": {"type": "integer"}}},
    "/magman/command": {
        "title": "magman.Command", "type": "object",
        "properties": {"tick": {"type": "integer"}, "t_s": _NUM, "activations": _ARR,
                       "estimate": _ARR, "force_desired": _ARR, "force_model": _ARR,
                       "all_off": {"type": "boolean"}, "faults": _ARR,
                       "reference": {"type": ["array", "null"]},
                       "stamps": {"type": "object"}}},
    "/magman/driver": {
        "title": "magman.DriverStatus", "type": "object",
        "properties": {"tick": {"type": "integer"}, "t_s": _NUM, "ok": {"type": "boolean"},
                       "sent": {"type": "integer"}, "acked": {"type": "integer"},
                       "last_ack_age_s": _NUM, "currents_a": _ARR,
                       "message": {"type": "string"}}},
    "/magman/truth": {
        "title": "magman.Truth", "type": "object",
        "properties": {"tick": {"type": "integer"}, "t_s": _NUM, "positions_m": _ARR,
                       "velocities_m_s": _ARR}},
    "/magman/fault": {
        "title": "magman.FaultEvent", "type": "object",
        "properties": {"tick": {"type": "integer"}, "t_s": _NUM, "fault": {"type": "string"},
                       "active": {"type": "boolean"}}},
}
"""JSON Schema of each channel."""


class LogError(ValueError):
    """The file is not a readable magman recording."""


def _f(x: float) -> float | str:
    x = float(x)
    return x if math.isfinite(x) else ("nan" if math.isnan(x) else ("inf" if x > 0 else "-inf"))


def _arr(a: np.ndarray | None) -> Any:
    if a is None:
        return None
    a = np.asarray(a, dtype=float)
    if a.ndim == 0:
        return _f(a)
    return [_arr(v) for v in a] if a.ndim > 1 else [_f(v) for v in a]


def _num(v: Any) -> float:
    return float(v)  # numbers and "nan"/"inf"/"-inf" alike


def _np(v: Any) -> np.ndarray:
    def conv(x: Any) -> Any:
        return [conv(y) for y in x] if isinstance(x, list) else float(x)

    return np.array(conv(v), dtype=float)


def scenario_table(scenario: Any) -> dict[str, Any]:
    """The scenario as the nested table a TOML file would hold (scenario_from_dict reads it)."""
    def plain(obj: Any) -> Any:
        if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
            return {f.name: plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
        if isinstance(obj, (tuple, list)):
            return [plain(v) for v in obj]
        if isinstance(obj, np.ndarray):
            return obj.tolist()
        return obj

    d: dict[str, Any] = {k: getattr(scenario, k) for k in
                         ("name", "description", "model", "duration_s", "seed")}
    for f in dataclasses.fields(scenario.platform):
        d[f.name] = plain(getattr(scenario.platform, f.name))
    for k in ("estimator", "allocation", "sensor", "initial", "faults", "supervisor"):
        if hasattr(scenario, k):
            d[k] = plain(getattr(scenario, k))
    d["controller"] = {"kind": scenario.controller_kind, **plain(scenario.controller)}
    return d


class Recorder:
    """Writes a run into an MCAP file from a queue on its own thread.

    Parameters
    ----------
    path : str or Path
        The ``.mcap`` file (checked by the caller before the run).
    scenario : Scenario
        What is run (stored with its seed and the package version).
    origin : str
        Which command made the run (``"simulate"``, ``"run"``...).
    on_full : {"block", "drop"}
        What :meth:`tick` does when the queue is full: wait (simulation) or
        drop and count (wall-clock runs: the loop never waits).
    queue_size : int
        Messages the queue holds.
    npz : bool
        Write the array export ``LOG.npz`` on close.
    """

    def __init__(self, path: str | Path, scenario: Any, origin: str = "simulate",
                 on_full: str = "block", queue_size: int = 20000, npz: bool = True) -> None:
        from mcap.writer import Writer

        if on_full not in ("block", "drop"):
            raise ValueError(f"on_full must be 'block' or 'drop', got {on_full!r}")
        self.path = Path(path)
        self.npz_path = self.path.with_suffix(".npz") if npz else None
        self.on_full = on_full
        self.dropped = 0
        self.written = 0
        self._faults: tuple[str, ...] = ()
        self._q: queue.Queue = queue.Queue(maxsize=queue_size)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "wb")  # noqa: SIM115 - closed by the writer thread
        self._writer = Writer(self._file)
        self._writer.start(profile="", library=f"magman {__version__}")
        self._channels = {}
        for topic, schema in SCHEMAS.items():
            sid = self._writer.register_schema(name=schema["title"], encoding="jsonschema",
                                               data=json.dumps(schema).encode())
            self._channels[topic] = self._writer.register_channel(
                topic=topic, message_encoding="json", schema_id=sid)
        self._writer.add_metadata("magman", {
            "version": __version__, "origin": origin, "seed": str(scenario.seed),
            "scenario_name": scenario.name, "model": scenario.model,
            "scenario": json.dumps(scenario_table(scenario))})
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="magman-recorder", daemon=True)
        self._thread.start()

    # -- loop side (cheap: no serialisation) ------------------------------------------
    def _put(self, item: tuple) -> None:
        if self.on_full == "block":
            self._q.put(item)
            return
        try:
            self._q.put_nowait(item)
        except queue.Full:
            self.dropped += 1

    def tick(self, k: int, t_s: float, measurements: Sequence[Measurement], driver_status: Any,
             command: Command, truth_positions: np.ndarray | None = None,
             truth_velocities: np.ndarray | None = None,
             stamps: dict[str, float] | None = None) -> None:
        """Queue one tick: what went into the control step and what came out."""
        faults = tuple(command.faults)
        if faults != self._faults:
            for name in sorted(set(faults) ^ set(self._faults)):
                self._put(("fault", k, t_s, name, name in faults))
            self._faults = faults
        self._put(("tick", k, t_s, tuple(measurements), driver_status, command,
                   truth_positions, truth_velocities, stamps))

    # -- writer thread ------------------------------------------------------------------
    def _write(self, topic: str, t_s: float, msg: dict[str, Any]) -> None:
        ns = max(int(round(float(t_s) * 1e9)), 0) if math.isfinite(t_s) else 0
        self._writer.add_message(channel_id=self._channels[topic], log_time=ns,
                                 publish_time=ns, data=json.dumps(msg).encode())
        self.written += 1

    def _run(self) -> None:
        try:
            while True:
                item = self._q.get()
                if item is None:
                    break
                if item[0] == "fault":
                    _, k, t, name, active = item
                    self._write("/magman/fault", t, {"tick": k, "t_s": _f(t), "fault": name,
                                                     "active": bool(active)})
                    continue
                _, k, t, ms, st, cmd, tp, tv, stamps = item
                for m in ms:
                    self._write("/magman/measurement", t, {
                        "tick": k, "t_s": _f(t), "capture_s": _f(m.capture_s),
                        "delivery_s": _f(m.delivery_s), "positions_m": _arr(m.positions_m),
                        "source": str(m.source), "frame_id": int(m.frame_id)})
                if st is not None:
                    self._write("/magman/driver", t, {
                        "tick": k, "t_s": _f(t), "ok": bool(st.ok), "sent": int(st.sent),
                        "acked": int(st.acked), "last_ack_age_s": _f(st.last_ack_age_s),
                        "currents_a": [_f(c) for c in st.currents_a],
                        "message": str(st.message)})
                self._write("/magman/command", t, {
                    "tick": k, "t_s": _f(cmd.t_s), "activations": _arr(cmd.activations),
                    "estimate": _arr(cmd.estimate), "force_desired": _arr(cmd.force_desired),
                    "force_model": _arr(cmd.force_model), "all_off": bool(cmd.all_off),
                    "faults": list(cmd.faults), "reference": _arr(cmd.reference),
                    "stamps": {} if stamps is None else {n: _f(v) for n, v in stamps.items()}})
                if tp is not None:
                    self._write("/magman/truth", t, {"tick": k, "t_s": _f(t),
                                                     "positions_m": _arr(tp),
                                                     "velocities_m_s": _arr(tv)})
        except BaseException as exc:  # reported by close(); the loop must not die of it
            self._error = exc
            while self._q.get() is not None:  # keep draining so the loop never blocks
                pass
        finally:
            try:
                self._writer.finish()
            finally:
                self._file.close()

    def close(self) -> dict[str, Any]:
        """Finish the log (and the npz export); returns what was written."""
        self._q.put(None)
        self._thread.join()
        if self._error is not None:
            raise OSError(f"recording {self.path} failed: {self._error}")
        info: dict[str, Any] = {"log": str(self.path), "messages": self.written,
                                "dropped": self.dropped}
        if self.npz_path is not None:
            export_npz(self.path, self.npz_path)
            info["npz"] = str(self.npz_path)
        return info


# -- reading --------------------------------------------------------------------------

def _messages(path: str | Path) -> tuple[dict[str, str], Iterator[tuple[str, dict]]]:
    """(metadata, iterator of (topic, message)) of a magman MCAP log; LogError if not one."""
    from mcap.reader import make_reader

    p = Path(path)
    if not p.is_file():
        raise LogError(f"LOG {str(p)!r} does not exist")
    try:
        with open(p, "rb") as f:
            reader = make_reader(f)
            meta = {}
            for md in reader.iter_metadata():
                if md.name == "magman":
                    meta = dict(md.metadata)
    except Exception as exc:  # noqa: BLE001 - any parse failure means "not a log"
        raise LogError(f"LOG {str(p)!r} is not an MCAP recording ({exc})") from None
    if "scenario" not in meta:
        raise LogError(f"LOG {str(p)!r} is not a magman recording (no 'magman' metadata)")

    def it() -> Iterator[tuple[str, dict]]:
        try:
            with open(p, "rb") as f:
                for _, channel, message in make_reader(f).iter_messages(log_time_order=False):
                    yield channel.topic, json.loads(message.data)
        except (ValueError, KeyError, OSError) as exc:
            raise LogError(f"LOG {str(p)!r} is damaged ({exc})") from None
        except Exception as exc:  # noqa: BLE001 - mcap's own record errors
            raise LogError(f"LOG {str(p)!r} is damaged ({exc})") from None

    return meta, it()


def log_scenario(path: str | Path) -> tuple[Any, dict[str, str]]:
    """The recorded scenario and the metadata of a log."""
    from magman.params import ParameterError
    from magman.scenario import scenario_from_dict

    meta, _ = _messages(path)
    try:
        return scenario_from_dict(json.loads(meta["scenario"])), meta
    except (ParameterError, json.JSONDecodeError, TypeError) as exc:
        raise LogError(f"LOG {str(path)!r}: its scenario does not load ({exc})") from None


def _measurement(m: dict) -> Measurement:
    return Measurement(_num(m["capture_s"]), _num(m["delivery_s"]), _np(m["positions_m"]),
                       source=m["source"], frame_id=int(m["frame_id"]))


def _status(d: dict) -> Any:
    from magman.drivers.base import DriverStatus

    return DriverStatus(ok=d["ok"], sent=d["sent"], acked=d["acked"],
                        last_ack_age_s=_num(d["last_ack_age_s"]),
                        currents_a=tuple(_num(c) for c in d["currents_a"]),
                        message=d["message"])


def ticks(path: str | Path) -> Iterator[tuple[float, list[Measurement], Any, dict]]:
    """Per recorded tick: (t_s, measurements, driver status or None, command message)."""
    _, it = _messages(path)
    ms: list[Measurement] = []
    st = None
    for topic, msg in it:
        if topic == "/magman/measurement":
            ms.append(_measurement(msg))
        elif topic == "/magman/driver":
            st = _status(msg)
        elif topic == "/magman/command":
            yield _num(msg["t_s"]), ms, st, msg
            ms, st = [], None


def replay(path: str | Path) -> dict[str, Any]:
    """Re-run the control step on a log's inputs; compare with its commands bit for bit.

    Returns
    -------
    dict
        ``ticks``, ``commands_identical``, ``first_difference_tick`` (or None),
        ``max_activation_difference``, and the recorded scenario's identity.
    """
    from magman.step import ControlStep

    scenario, meta = log_scenario(path)
    step = ControlStep(scenario)
    n, identical, first, worst = 0, True, None, 0.0
    for t_s, ms, st, msg in ticks(path):
        cmd = step.step(t_s, ms, driver_status=st)
        rec = _np(msg["activations"])
        same = rec.shape == cmd.activations.shape and \
            np.array_equal(rec.view(np.uint64), cmd.activations.view(np.uint64)) and \
            bool(msg["all_off"]) == cmd.all_off
        if not same:
            if first is None:
                first = int(msg["tick"])
            identical = False
            if rec.shape == cmd.activations.shape:
                worst = max(worst, float(np.max(np.abs(rec - cmd.activations))))
        n += 1
    if n == 0:
        raise LogError(f"LOG {str(path)!r} holds no commands")
    return {"scenario": scenario.name, "seed": scenario.seed, "model": scenario.model,
            "version": __version__, "recorded_version": meta.get("version"),
            "ticks": n, "commands_identical": identical, "first_difference_tick": first,
            "max_activation_difference": worst}


def log_arrays(path: str | Path) -> dict[str, np.ndarray]:
    """Every recorded series as plain arrays (what the npz export holds)."""
    _, it = _messages(path)
    cols: dict[str, list] = {k: [] for k in (
        "tick", "t_s", "activations", "estimate", "force_desired", "force_model", "all_off",
        "faults", "reference", "m_tick", "m_capture_s", "m_delivery_s", "m_positions_m",
        "m_frame_id", "truth_tick", "truth_positions_m", "truth_velocities_m_s",
        "fault_tick", "fault_t_s", "fault_name", "fault_active", "driver_tick", "driver_ok",
        "driver_last_ack_age_s")}
    stamps: dict[str, list] = {}
    for topic, m in it:
        if topic == "/magman/command":
            cols["tick"].append(m["tick"])
            cols["t_s"].append(_num(m["t_s"]))
            for k in ("activations", "estimate", "force_desired", "force_model"):
                cols[k].append(_np(m[k]))
            cols["all_off"].append(m["all_off"])
            cols["faults"].append(",".join(m["faults"]))
            cols["reference"].append(None if m["reference"] is None else _np(m["reference"]))
            for name, v in m.get("stamps", {}).items():
                stamps.setdefault(name, []).append(_num(v))
        elif topic == "/magman/measurement":
            cols["m_tick"].append(m["tick"])
            cols["m_capture_s"].append(_num(m["capture_s"]))
            cols["m_delivery_s"].append(_num(m["delivery_s"]))
            cols["m_positions_m"].append(_np(m["positions_m"]))
            cols["m_frame_id"].append(m["frame_id"])
        elif topic == "/magman/truth":
            cols["truth_tick"].append(m["tick"])
            cols["truth_positions_m"].append(_np(m["positions_m"]))
            cols["truth_velocities_m_s"].append(_np(m["velocities_m_s"]))
        elif topic == "/magman/fault":
            cols["fault_tick"].append(m["tick"])
            cols["fault_t_s"].append(_num(m["t_s"]))
            cols["fault_name"].append(m["fault"])
            cols["fault_active"].append(m["active"])
        elif topic == "/magman/driver":
            cols["driver_tick"].append(m["tick"])
            cols["driver_ok"].append(m["ok"])
            cols["driver_last_ack_age_s"].append(_num(m["last_ack_age_s"]))
    refs = cols.pop("reference")
    out = {k: np.array(v) for k, v in cols.items() if k not in ("m_positions_m",)}
    out["m_positions_m"] = np.array(cols["m_positions_m"], dtype=float)
    if refs and all(r is not None for r in refs):
        out["reference"] = np.array(refs)
    for name, v in stamps.items():
        out[f"stamp_{name}"] = np.array(v)
    return out


def export_npz(path: str | Path, npz_path: str | Path) -> Path:
    """Write the plain array export of a log (numpy ``.npz``, no pickles)."""
    arrays = log_arrays(path)
    out = Path(npz_path)
    np.savez_compressed(out, **{k: (v.astype(str) if v.dtype == object else v)
                                for k, v in arrays.items()})
    return out


def result_from_log(path: str | Path) -> Any:
    """A :class:`magman.simulation.SimulationResult` rebuilt from a log (for the figures).

    Without a true state (a log of a real run) the estimate stands in for it.
    """
    from magman.coilfield import activation_to_weight
    from magman.coilfield import force as coil_force
    from magman.dynamics import PlantSpec
    from magman.simulation import SimulationResult
    from magman.surface import Bowl

    scenario, _ = log_scenario(path)
    a = log_arrays(path)
    n = len(a["t_s"])
    if n == 0:
        raise LogError(f"LOG {str(path)!r} holds no commands")
    p = scenario.platform
    est = a["estimate"]
    n_balls = est.shape[1]
    if len(a["truth_tick"]) == n:
        pos, vel = a["truth_positions_m"], a["truth_velocities_m_s"]
    else:
        surf = Bowl(p.surface).centre(p.ball.radius_m)
        pos = np.concatenate([est[:, :, :2], surf.height(est[:, :, 0], est[:, :, 1])[..., None]],
                             axis=2)
        vel = np.concatenate([est[:, :, 2:4], np.zeros((n, n_balls, 1))], axis=2)
    measured = np.full((n, n_balls, 2), np.nan)
    held = np.full((n_balls, 2), np.nan)
    j = 0
    for i, k in enumerate(a["tick"]):
        while j < len(a["m_tick"]) and a["m_tick"][j] <= k:
            held = a["m_positions_m"][j]
            j += 1
        measured[i] = held
    field = PlantSpec.from_platform(p).field  # the plant's coils, as simulate() records
    w = activation_to_weight(a["activations"], p.coils)
    f_plant = np.array([coil_force(field, pos[i], w[i]) for i in range(n)])
    return SimulationResult(
        scenario=scenario, t=a["t_s"], positions=pos, velocities=vel, estimates=est,
        measured=measured, force_desired=a["force_desired"], force_model=a["force_model"],
        force_plant=f_plant, activations=a["activations"],
        allocation_residual=np.linalg.norm(a["force_desired"] - a["force_model"], axis=2),
        reference=a.get("reference"), ticks=n)
