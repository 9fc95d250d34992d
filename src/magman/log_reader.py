"""Reading recordings (:mod:`magman.recording`): info, recovery, replay, arrays.

The readers stream an MCAP log without trusting its index, so a log whose writer
was killed is read up to its last complete chunk (:func:`log_info` says how much,
and whether it was closed); :func:`recover` rewrites it as a complete file.
:func:`replay` re-runs :class:`magman.step.ControlStep` on the recorded
measurements and driver statuses and compares its commands with the recorded
ones bit for bit; :func:`result_from_log` rebuilds a
:class:`magman.result.SimulationResult` so the demo's figures can be drawn
from a log.  Every name here is also importable from :mod:`magman.recording`.
"""

from __future__ import annotations

import dataclasses
import json
import zlib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from magman._version import __version__
from magman.drivers.base import DriverStatus
from magman.measurement import Measurement
from magman.outputs import OutputLock, atomic_path, holder
from magman.params import ParameterError
from magman.scenario import scenario_from_dict


class LogError(ValueError):
    """The file is not a readable magman recording."""


def _np(v: Any) -> np.ndarray:
    return np.array(v, dtype=float)  # numbers and "nan"/"inf"/"-inf" alike


# -- reading --------------------------------------------------------------------------

@dataclasses.dataclass
class LogInfo:
    """What a log holds and whether it was closed (see :func:`log_info`).

    Attributes
    ----------
    path : str
        The log.
    closed : bool
        Its writer finished it (footer and end magic are there).
    intact : bool
        Closed, and every checksum (chunks, data section, index) agrees.
    bytes_total, bytes_read : int
        Size of the file, and of the readable part up to its last complete record.
    ticks : int
        Complete ticks (commands) in the readable part.
    first_t_s, last_t_s : float or None
        Time of the first and last of them [s].
    problem : str or None
        Why reading stopped before the end, or which checksum failed.
    writer : str or None
        The live process still writing it (from its lock), if any.
    """

    path: str
    closed: bool
    intact: bool
    bytes_total: int
    bytes_read: int
    ticks: int
    first_t_s: float | None
    last_t_s: float | None
    problem: str | None
    writer: str | None

    def notice(self) -> str | None:
        """One line for the user when the log was not closed or is damaged (else None)."""
        if self.intact:
            return None
        span = "" if self.first_t_s is None else \
            f" ({self.first_t_s:.3f} to {self.last_t_s:.3f} s)"
        got = f"read {self.ticks} complete ticks{span} from its first {self.bytes_read} of " \
              f"{self.bytes_total} bytes"
        if self.writer is not None:
            return (f"LOG {self.path!r} is still being written by {self.writer}: {got} "
                    "(what reached the disk so far)")
        if self.closed:
            return (f"LOG {self.path!r} was closed but {self.problem}: {got}; "
                    f"to rewrite it as a complete, indexed file: magman recover {self.path}")
        return (f"LOG {self.path!r} was not closed (its run was killed or crashed): {got}; "
                f"{self.problem}; to rewrite it as a complete, indexed file: "
                f"magman recover {self.path}")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        return dataclasses.asdict(self)


def _check(path: str | Path) -> Path:
    """The path of a log that exists and is not empty (LogError otherwise)."""
    p = Path(path)
    if not p.is_file():
        raise LogError(f"LOG {str(p)!r} does not exist")
    if p.stat().st_size == 0:
        raise LogError(f"LOG {str(p)!r} is empty: the run that wrote it ended before its first "
                       "byte reached the disk (nothing can be recovered)")
    return p


def _records(p: Path, state: dict[str, Any]) -> Iterator[tuple[str, Any]]:
    """The records of an MCAP file in order, up to the last complete and valid one.

    Yields ``("header", Header)``, ``("schema", Schema)``, ``("channel", Channel)``,
    ``("meta", Metadata)``, ``("msg", (topic, Message))``; a chunk whose
    checksum or decompression fails yields nothing of itself.  Reading never
    seeks (the index is not trusted): ``state`` receives ``bytes_read``,
    ``closed``, ``problem`` and ``intact``.
    """
    from mcap.records import Channel, Chunk, DataEnd, Footer, Header, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader, breakup_chunk

    size = p.stat().st_size  # a log still being written is read as it is now
    state.update(bytes_total=size, bytes_read=0, closed=False, problem=None, intact=False)
    topics: dict[int, str] = {}
    footer, footer_end = None, 0
    with open(p, "rb") as raw:
        f = _Bounded(raw, size)
        reader = StreamReader(f, emit_chunks=True, validate_crcs=True, record_size_limit=size)
        try:
            for rec in reader.records:
                if isinstance(rec, Chunk):
                    inner = breakup_chunk(rec, validate_crc=True)  # all of it, or nothing
                    state["bytes_read"] = f.tell()
                    for r in inner:
                        if isinstance(r, Schema):
                            yield "schema", r
                        elif isinstance(r, Channel):
                            topics[r.id] = r.topic
                            yield "channel", r
                        elif isinstance(r, Message) and r.channel_id in topics:
                            yield "msg", (topics[r.channel_id], r)
                    continue
                if isinstance(rec, Footer):
                    footer, footer_end = rec, f.tell()
                if isinstance(rec, DataEnd):
                    state["data_end"] = True  # every message is in; the index follows
                state["bytes_read"] = f.tell()
                if isinstance(rec, Header):
                    yield "header", rec
                elif isinstance(rec, Metadata):
                    yield "meta", rec
            state["bytes_read"] = f.tell()
        except Exception as exc:  # noqa: BLE001 - where the readable part ends, and why
            why = _why(p, state["bytes_read"], size, exc)
            if state.get("data_end"):  # every message is in: only the index is cut or bad
                cut = "did not finish" in why
                state["closed"] = not cut
                state["problem"] = f"{why} (in its index; every tick is in)" if cut else \
                    f"its index (summary section) is damaged ({exc})"
            else:
                state["problem"] = why
            return
    state["closed"] = footer is not None
    problem = None
    if footer is not None and footer.summary_crc != 0:
        with open(p, "rb") as f:  # the index: from its start to the footer's fields
            start = footer.summary_start or footer_end - 29
            f.seek(start)
            region = f.read(footer_end - 4 - start)
        if zlib.crc32(region) != footer.summary_crc:
            problem = "its index (summary section) fails its checksum"
    state["problem"] = problem
    state["intact"] = state["closed"] and problem is None


class _Bounded:
    """A binary file read no further than ``limit`` bytes (a growing log's size when opened)."""

    def __init__(self, f: Any, limit: int) -> None:
        self.f, self.limit = f, limit

    def read(self, n: int = -1) -> bytes:
        left = self.limit - self.f.tell()
        return self.f.read(left if n < 0 else max(0, min(n, left)))

    def tell(self) -> int:
        return self.f.tell()


def _why(p: Path, good: int, size: int, exc: Exception) -> str:
    """Why reading stopped at byte ``good``: an unfinished last record, or damage."""
    import struct

    if good >= size:
        return "it ends before its closing records"
    with open(p, "rb") as f:
        f.seek(good)
        head = f.read(9)
    if len(head) < 9:
        return f"the last {size - good} bytes are the start of a record the run did not finish"
    _, length = struct.unpack("<BQ", head)
    if good + 9 + length > size:
        return f"the last {size - good} bytes are a record the run did not finish"
    return (f"the record at byte {good} is damaged ({type(exc).__name__}: {exc}); "
            f"the {size - good} bytes from there on are not read")


def _messages(path: str | Path) -> tuple[dict[str, str], Iterator[tuple[str, dict]]]:
    """(metadata, iterator of (topic, message)) of a magman MCAP log; LogError if not one.

    An unfinished log (its writer was killed) is read up to its last complete chunk
    (:func:`log_info` says how much that is).
    """
    p = _check(path)
    meta: dict[str, str] | None = None
    state: dict[str, Any] = {}
    try:
        for kind, rec in _records(p, state):
            if kind == "meta" and rec.name == "magman":
                meta = dict(rec.metadata)
                break
            if kind == "msg":
                break
    except Exception as exc:  # noqa: BLE001 - any parse failure means "not a log"
        raise LogError(f"LOG {str(p)!r} is not an MCAP recording ({exc})") from None
    if meta is None:
        if state.get("bytes_read", 0) == 0:
            raise LogError(f"LOG {str(p)!r} is not an MCAP recording "
                           f"({state.get('problem') or 'no MCAP header'})")
        raise LogError(f"LOG {str(p)!r} is not a magman recording (no 'magman' metadata)")
    if "scenario" not in meta:
        raise LogError(f"LOG {str(p)!r} is not a magman recording (no scenario in its "
                       "metadata)")

    def it() -> Iterator[tuple[str, dict]]:
        try:
            for kind, rec in _records(p, {}):
                if kind == "msg":
                    topic, m = rec
                    yield topic, json.loads(m.data)
        except (ValueError, KeyError) as exc:
            raise LogError(f"LOG {str(p)!r} is damaged ({exc})") from None

    return meta, it()


def log_info(path: str | Path) -> LogInfo:
    """How much of a log is readable, and whether it was closed (reads it once, no JSON).

    Raises
    ------
    LogError
        Missing, empty, or not a magman recording.
    """
    meta, _ = _messages(path)
    p = Path(path)
    state: dict[str, Any] = {}
    n, first, last = 0, None, None
    for kind, rec in _records(p, state):
        if kind == "msg" and rec[0] == "/magman/command":
            t = rec[1].log_time * 1e-9
            n += 1
            first = t if first is None else first
            last = t
    return LogInfo(str(path), state["closed"], state["intact"], state["bytes_total"],
                   state["bytes_read"], n, first, last, state["problem"],
                   holder(p) if not state["closed"] else None)


def recover(path: str | Path, out: str | Path | None = None, npz: bool = True
            ) -> dict[str, Any]:
    """Rewrite a log cut short (or with a damaged index) as a complete, indexed MCAP file.

    Everything readable is copied (header, schemas, channels, metadata, every
    message of every complete chunk), plus a metadata record ``magman_recovered``
    saying how much of what was kept.  The new file is written under a temporary
    name and renamed over ``out`` (default: ``path`` itself), so a crash during
    the recovery leaves the old file as it was.

    Parameters
    ----------
    path : path
        The log.
    out : path, optional
        Where to write the complete log (default: in place).
    npz : bool
        Also write the array export beside it (``.npz``).

    Returns
    -------
    dict
        ``log``, ``written`` (False when the log was already complete and intact
        and written in place), ``ticks``, and :class:`LogInfo` as ``before``.

    Raises
    ------
    LogError
        Not a log, or a live process still writes it.
    """
    from mcap.writer import Writer

    info = log_info(path)
    if info.writer is not None:
        raise LogError(f"LOG {str(path)!r} is still being written by {info.writer}: recover "
                       "it once that process has ended (stop it with kill -TERM <pid>)")
    target = Path(out) if out is not None else Path(path)
    res: dict[str, Any] = {"log": str(target), "ticks": info.ticks, "before": info.to_dict()}
    if info.intact and out is None:
        res["written"] = False
        return res
    with OutputLock(target, "--out" if out is not None else "LOG"), \
            atomic_path(target) as tmp:
        with open(tmp, "wb") as f:
            w = Writer(f, enable_data_crcs=True)
            schemas: dict[int, int] = {}
            channels: dict[int, int] = {}
            started = False
            for kind, rec in _records(Path(path), {}):
                if kind == "header":
                    w.start(profile=rec.profile, library=rec.library)
                    started = True
                    continue
                if not started:
                    w.start(profile="", library=f"magman {__version__}")
                    started = True
                if kind == "schema":
                    schemas[rec.id] = w.register_schema(rec.name, rec.encoding, rec.data)
                elif kind == "channel":
                    channels[rec.id] = w.register_channel(
                        rec.topic, rec.message_encoding, schemas.get(rec.schema_id, 0),
                        dict(rec.metadata))
                elif kind == "meta":
                    w.add_metadata(rec.name, dict(rec.metadata))
                elif kind == "msg":
                    m = rec[1]
                    w.add_message(channels[m.channel_id], m.log_time, m.data, m.publish_time,
                                  m.sequence)
            w.add_metadata("magman_recovered", {
                "by_version": __version__, "ticks": str(info.ticks),
                "bytes_read": str(info.bytes_read), "bytes_total": str(info.bytes_total),
                "closed": str(info.closed).lower(), "problem": str(info.problem)})
            w.finish()
    res["written"] = True
    if npz:
        res["npz"] = str(export_npz(target, target.with_suffix(".npz")))
    return res


def log_scenario(path: str | Path) -> tuple[Any, dict[str, str]]:
    """The recorded scenario and the metadata of a log."""
    meta, _ = _messages(path)
    try:
        return scenario_from_dict(json.loads(meta["scenario"])), meta
    except (ParameterError, json.JSONDecodeError, TypeError) as exc:
        raise LogError(f"LOG {str(path)!r}: its scenario does not load ({exc})") from None


def _measurement(m: dict) -> Measurement:
    return Measurement(float(m["capture_s"]), float(m["delivery_s"]), _np(m["positions_m"]),
                       source=m["source"], frame_id=int(m["frame_id"]))


def _status(d: dict) -> Any:
    return DriverStatus(ok=d["ok"], sent=d["sent"], acked=d["acked"],
                        last_ack_age_s=float(d["last_ack_age_s"]),
                        currents_a=tuple(float(c) for c in d["currents_a"]),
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
            yield float(msg["t_s"]), ms, st, msg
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
            cols["t_s"].append(float(m["t_s"]))
            for k in ("activations", "estimate", "force_desired", "force_model"):
                cols[k].append(_np(m[k]))
            cols["all_off"].append(m["all_off"])
            cols["faults"].append(",".join(m["faults"]))
            cols["reference"].append(None if m["reference"] is None else _np(m["reference"]))
            for name, v in m.get("stamps", {}).items():
                stamps.setdefault(name, []).append(float(v))
        elif topic == "/magman/measurement":
            cols["m_tick"].append(m["tick"])
            cols["m_capture_s"].append(float(m["capture_s"]))
            cols["m_delivery_s"].append(float(m["delivery_s"]))
            cols["m_positions_m"].append(_np(m["positions_m"]))
            cols["m_frame_id"].append(m["frame_id"])
        elif topic == "/magman/truth":
            cols["truth_tick"].append(m["tick"])
            cols["truth_positions_m"].append(_np(m["positions_m"]))
            cols["truth_velocities_m_s"].append(_np(m["velocities_m_s"]))
        elif topic == "/magman/fault":
            cols["fault_tick"].append(m["tick"])
            cols["fault_t_s"].append(float(m["t_s"]))
            cols["fault_name"].append(m["fault"])
            cols["fault_active"].append(m["active"])
        elif topic == "/magman/driver":
            cols["driver_tick"].append(m["tick"])
            cols["driver_ok"].append(m["ok"])
            cols["driver_last_ack_age_s"].append(float(m["last_ack_age_s"]))
    n_truth = len(cols["truth_tick"])
    if 0 < n_truth < len(cols["tick"]):  # cut between a tick's command and its truth
        for k in ("tick", "t_s", "activations", "estimate", "force_desired", "force_model",
                  "all_off", "faults", "reference"):
            cols[k] = cols[k][:n_truth]
        stamps = {name: v[:n_truth] for name, v in stamps.items()}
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
    with atomic_path(out) as tmp, open(tmp, "wb") as f:
        np.savez_compressed(f, **{k: (v.astype(str) if v.dtype == object else v)
                                  for k, v in arrays.items()})
    return out


def result_from_log(path: str | Path) -> Any:
    """A :class:`magman.result.SimulationResult` rebuilt from a log (for the figures).

    Without a true state (a log of a real run) the estimate stands in for it.
    """
    from magman.coilfield import activation_to_weight
    from magman.coilfield import force as coil_force
    from magman.dynamics import PlantSpec
    from magman.result import SimulationResult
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
    measured = np.full((n, n_balls, 2), np.nan)  # each tick: the newest measurement so far
    j = np.searchsorted(a["m_tick"], a["tick"], side="right") - 1
    if len(a["m_tick"]):
        measured[j >= 0] = a["m_positions_m"][j[j >= 0]]
    field = PlantSpec.from_platform(p).field  # the plant's coils, as simulate() records
    w = activation_to_weight(a["activations"], p.coils)
    f_plant = np.array([coil_force(field, pos[i], w[i]) for i in range(n)])
    return SimulationResult(
        scenario=scenario, t=a["t_s"], positions=pos, velocities=vel, estimates=est,
        measured=measured, force_desired=a["force_desired"], force_model=a["force_model"],
        force_plant=f_plant, activations=a["activations"],
        allocation_residual=np.linalg.norm(a["force_desired"] - a["force_model"], axis=2),
        reference=a.get("reference"), ticks=n)
