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

A recording survives every way a run ends (docs/runtime.md): the header and
the scenario are fsynced before the first tick, whole-tick chunks reach the OS
every :data:`FLUSH_S` of wall time (read by the writer thread only), and the
readers (:mod:`magman.log_reader`, re-exported here: info, recovery, replay,
arrays) read a log whose writer was killed up to its last complete chunk.  One
process writes a log at a time (:class:`magman.outputs.OutputLock`).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import queue
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from magman._version import __version__
from magman.log_reader import LogError as LogError
from magman.log_reader import LogInfo as LogInfo
from magman.log_reader import export_npz as export_npz
from magman.log_reader import log_arrays as log_arrays
from magman.log_reader import log_info as log_info
from magman.log_reader import log_scenario as log_scenario
from magman.log_reader import recover as recover
from magman.log_reader import replay as replay
from magman.log_reader import result_from_log as result_from_log
from magman.log_reader import ticks as ticks
from magman.measurement import Command, Measurement
from magman.outputs import OutputLock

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


FLUSH_S = 0.2
"""Longest wall time a written tick waits in the writer before it reaches the OS [s].

A recording killed by SIGKILL (or a crash) loses at most this much of its last
ticks plus the queue (5 % of 4 s); the OS writes the page cache out by itself.
"""

SYNC_S = 1.0
"""The writer fsyncs the log at most this often [s] (a power cut loses about this much)."""

CHUNK_BYTES = 256 * 1024
"""A chunk ends (and is written) when its uncompressed messages reach this size [bytes]."""

QUEUE_TICKS_BLOCK = 64
"""Ticks a simulation may run ahead of the writer (more would be lost by a SIGKILL)."""

QUEUE_TICKS_DROP = 20000
"""Ticks a wall-clock run may queue before it drops (it never waits for the disk)."""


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
    origin : str
        Which command made the run (``"simulate"``, ``"run"``...).
    on_full : {"block", "drop"}
        What :meth:`tick` does when the queue is full: wait (simulation) or
        drop and count (wall-clock runs: the loop never waits).
    queue_size : int, optional
        Ticks the queue holds (default :data:`QUEUE_TICKS_BLOCK` or
        :data:`QUEUE_TICKS_DROP`).
    npz : bool
        Write the array export ``LOG.npz`` on close (a stale one is removed at once).
    flush_s, chunk_bytes : float, int
        A tick reaches the OS at most ``flush_s`` after it was written [s] (fsynced
        every :data:`SYNC_S`), or sooner when the chunk holds ``chunk_bytes``.

    Raises
    ------
    magman.outputs.OutputInUse
        Another live process records into ``path``.
    """

    def __init__(self, path: str | Path, scenario: Any, origin: str = "simulate",
                 on_full: str = "block", queue_size: int | None = None, npz: bool = True,
                 flush_s: float = FLUSH_S, chunk_bytes: int = CHUNK_BYTES) -> None:
        from mcap.writer import Writer

        if on_full not in ("block", "drop"):
            raise ValueError(f"on_full must be 'block' or 'drop', got {on_full!r}")
        self.path = Path(path)
        self.npz_path = self.path.with_suffix(".npz") if npz else None
        self.on_full = on_full
        self.flush_s, self.chunk_bytes = float(flush_s), int(chunk_bytes)
        self.dropped = self.written = self.flushes = 0
        self._faults: tuple[str, ...] = ()
        if queue_size is None:
            queue_size = QUEUE_TICKS_BLOCK if on_full == "block" else QUEUE_TICKS_DROP
        self._q: queue.Queue = queue.Queue(maxsize=queue_size)
        self._pending = 0
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock = OutputLock(self.path, "--record")  # one writer; released on close
        try:
            if self.npz_path is not None:  # an export of the log this one replaces
                self.npz_path.unlink(missing_ok=True)
            self._file = open(self.path, "wb")  # noqa: SIM115 - closed by the writer thread
            # chunks are cut by _run (whole ticks, by time and size), never inside a tick
            self._writer = Writer(self._file, chunk_size=1 << 40, enable_data_crcs=True)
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
                "scenario": json.dumps(scenario_table(scenario)),
                "started_unix_s": repr(time.time()), "pid": str(os.getpid())})
            # header and scenario on disk before the first tick
            self._writer.flush()
            os.fsync(self._file.fileno())
        except BaseException:
            self._lock.release()
            raise
        self._error: BaseException | None = None
        self._closed: dict[str, Any] | None = None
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
        data = json.dumps(msg).encode()
        self._writer.add_message(channel_id=self._channels[topic], log_time=ns,
                                 publish_time=ns, data=data)
        self._pending += len(data) + 31  # + the message record's header
        self.written += 1

    def _item(self, item: tuple) -> None:
        if item[0] == "fault":
            _, k, t, name, active = item
            self._write("/magman/fault", t, {"tick": k, "t_s": _f(t), "fault": name,
                                             "active": bool(active)})
            return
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

    def _flush(self, sync: bool) -> None:
        """End the chunk (whole ticks only) and hand it to the OS; fsync when asked."""
        self._writer.flush()
        if sync:
            os.fsync(self._file.fileno())
        self.flushes += 1
        self._pending = 0

    def _run(self) -> None:
        # Wall time is read here, in the writer's thread, never by the loop that ticks.
        self._pending = 0  # bytes in the chunk being built
        last_flush = last_sync = time.monotonic()
        try:
            while True:
                wait = None if self._pending == 0 else \
                    max(0.0, last_flush + self.flush_s - time.monotonic())
                try:
                    item = self._q.get(timeout=wait)
                except queue.Empty:
                    item = ()
                if item is None:
                    break
                if item:
                    self._item(item)
                now = time.monotonic()
                if self._pending and (self._pending >= self.chunk_bytes or
                                      now - last_flush >= self.flush_s):
                    sync = now - last_sync >= SYNC_S
                    self._flush(sync)
                    last_flush = now
                    if sync:
                        last_sync = now
        except BaseException as exc:  # reported by close(); the loop must not die of it
            self._error = exc
            while self._q.get() is not None:  # keep draining so the loop never blocks
                pass
        finally:
            try:
                self._writer.finish()
                self._file.flush()
                os.fsync(self._file.fileno())
            finally:
                self._file.close()

    def close(self) -> dict[str, Any]:
        """Finish the log (and the npz export); returns what was written."""
        if self._closed is not None:
            return self._closed
        self._q.put(None)
        self._thread.join()
        try:
            if self._error is not None:
                raise OSError(f"recording {self.path} failed: {self._error}")
            info: dict[str, Any] = {"log": str(self.path), "messages": self.written,
                                    "dropped": self.dropped, "flushes": self.flushes}
            if self.npz_path is not None:
                export_npz(self.path, self.npz_path)
                info["npz"] = str(self.npz_path)
        finally:
            self._lock.release()
        self._closed = info
        return info
