"""The lab's camera tracker, aa4cc/raspi-ballpos, read the two ways it publishes.

* ``raspi-ballpos-shm://3145914?balls=N&calibration=FILE``: a SysV shared-memory
  segment of structs ``"fff"`` per ball (native float32 x, y in image pixels before
  the homography, and the rotation; NaN when not found; zeroed when the tracker
  creates it), guarded by a SysV semaphore with the same key (1 = free; taken with
  semop -1, given back with +1), read through ``sysv_ipc``; ``?format=ff`` reads the
  8-byte (x, y) variant.
* ``raspi-ballpos-http://HOST:5001?calibration=FILE``: ``GET /centers``, a JSON list
  with one ``[x, y, rotation]`` (NaN as ``null``) or ``null`` per ball.

Neither carries a frame counter or a time stamp: the source polls at ``poll_hz``
(100 Hz, twice the tracker's 50 fps) and stamps ``capture = read time - latency_s``
(0.026 s, the thesis's budget).  Pixels become metres through the calibration of
``magman vision calibrate`` (camera model on the curved surface, else homography).

A read is a new frame when the positions changed or, when they did not, when the
tracker showed it is alive (another running process took the semaphore since our
own last operation; for HTTP, the GET succeeded).  Unchanged positions are trusted
for as long as they last while only the tracker and this source are attached to the
segment, else for ``stale_s`` (1 s).  Every way the stream ends -- a stopped,
restarted or killed tracker, a semaphore left taken, failing reads -- raises a
:class:`TrackerError` saying which; the supervisor then declares the balls lost
(all coils off) and the message is the source's ``error``.  docs/runtime.md
("The lab tracker") tables every case and why the semaphore is taken with SEM_UNDO
and non-blocking tries (``sysv_ipc``'s ``acquire(timeout)`` blocks for ever on Linux,
osvenskan/sysv_ipc#69).
"""

from __future__ import annotations

import json
import os
import struct
import time
import urllib.error
import urllib.request
from collections.abc import Callable
from typing import Any

import numpy as np

from magman.measurement import Measurement
from magman.schema import ParameterError
from magman.sources.background import ThreadedSource

DEFAULT_KEY = 3145914
"""The tracker's key for both the segment and the semaphore."""
FORMATS = {"fff": "x, y, rotation", "ff": "x, y"}
"""Item layouts per ball (native float32, as ``struct`` packs them): name -> fields."""
DEFAULT_FORMAT = "fff"
"""The tracker's layout (``sharepos.DEFAULT_FORMAT``)."""
DEFAULT_STALE_S = 1.0
"""Positions unchanged (a ball found) or reads failing for this long end the stream [s]."""


class TrackerError(RuntimeError):
    """The tracker stopped, restarted or left its semaphore taken (the stream ends)."""


def check_format(fmt: str, url: str) -> str:
    """``fmt`` if it is a known item layout, else ParameterError naming ``format``."""
    if fmt not in FORMATS:
        raise ParameterError(f"source {url!r}: format must be one of "
                             f"{', '.join(FORMATS)} (per ball: "
                             f"{'; '.join(f'{k} = {v}' for k, v in FORMATS.items())}), "
                             f"got {fmt!r}")
    return fmt


def check_segment_size(size: int, n_balls: int, fmt: str, url: str) -> None:
    """ParameterError naming ``balls`` or ``format`` when a segment of ``size`` bytes
    cannot hold ``n_balls`` items of ``fmt``."""
    item = struct.calcsize(fmt)
    if size % item:
        fits = [f for f in FORMATS if size % struct.calcsize(f) == 0]
        hint = f" (it is for format={fits[0]}?)" if fits else ""
        raise ParameterError(f"source {url!r}: format={fmt} has {item} bytes per ball, "
                             f"but the segment has {size} bytes, not a multiple{hint}")
    if size < n_balls * item:
        raise ParameterError(f"source {url!r}: balls={n_balls} needs {n_balls * item} bytes "
                             f"({n_balls} x {item}, format={fmt}), the segment has {size} "
                             f"({size // item} balls)")


def process_state(pid: int) -> str:
    """``"running"``, ``"gone"`` (no such process, or a zombie) or ``"unknown"`` (pid 0)."""
    if pid <= 0:
        return "unknown"
    if os.path.isdir("/proc/self"):
        try:
            with open(f"/proc/{pid}/stat") as f:
                state = f.read().rsplit(")", 1)[1].split()[0]
            return "gone" if state in ("Z", "X") else "running"
        except FileNotFoundError:
            return "gone"
        except (OSError, IndexError):
            pass
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return "gone"
    except PermissionError:
        return "running"
    return "running"


def pixel_mapper(calibration: str, scenario: Any, what: str
                 ) -> Callable[[np.ndarray], np.ndarray]:
    """(N, 2) pixels -> (N, 2) metres through a calibration file."""
    from magman.surface import Bowl
    from magman.vision.calibration import load_calibration
    from magman.vision.correction import pixel_to_world

    if not calibration:
        raise ValueError(f"source {what}: needs ?calibration=FILE "
                         "(a calibration from magman vision calibrate)")
    cal = load_calibration(calibration)
    rb = scenario.platform.ball.radius_m
    if cal.camera is not None:
        surface = Bowl(scenario.platform.surface).centre(rb)
        cam = cal.camera
        return lambda px: pixel_to_world(cam, px, surface, rb)[:, :2]
    if cal.homography is not None:
        return cal.homography.apply
    raise ValueError(f"source {what}: {calibration!r} has neither a camera nor a homography")


class _PollingSource(ThreadedSource):
    """Polls a position table, delivers new frames (the module docstring's rule).

    A subclass's ``_read_frame`` returns None (nothing readable this time) or
    ``(key, pixels, alive, sure)``: ``key`` compares frames (bytes), ``pixels``
    is (n_balls, 2) with NaN for a ball not found, ``alive`` says the tracker
    showed it is running since the previous read, ``sure`` that this evidence
    can only have come from the tracker since the positions last changed
    (then unchanged positions are trusted beyond ``stale_s``).
    """

    def __init__(self, url: str, to_world: Callable[[np.ndarray], np.ndarray], n_balls: int,
                 poll_hz: float, latency_s: float, clock: Callable[[], float],
                 stale_s: float = DEFAULT_STALE_S) -> None:
        super().__init__(url, clock)
        self.to_world = to_world
        self.n_balls = int(n_balls)
        self.period = 1.0 / float(poll_hz)
        self.latency_s = float(latency_s)
        self.stale_s = float(stale_s)
        self._last_key: bytes | None = None
        self._changed_t: float | None = None
        self._alive_t: float | None = None
        self._k = 0
        self._next: float | None = None
        self.reads = 0
        self.repeated = 0

    def _read(self) -> Measurement | None:
        now = self.clock()
        self._next = now if self._next is None else max(self._next + self.period, now - self.period)
        if self._next > now:
            time.sleep(self._next - now)
        frame = self._read_frame()
        self.reads += 1
        t = self.clock()
        if self._changed_t is None:
            self._changed_t = t
        if frame is None:  # nothing read: only the clock runs
            if t - self._changed_t > self.stale_s:
                raise TrackerError(self._failing_message(t - self._changed_t))
            return None
        key, px, alive, sure = frame
        if alive:
            self._alive_t = t
        if key != self._last_key:
            self._last_key, self._changed_t = key, t
        elif not np.any(np.isfinite(px)):  # no ball found: nothing to drive, nothing stale
            self._changed_t = t
            return None
        else:
            if t - self._changed_t > self.stale_s:  # alive lately, or silent?
                recent = self._alive_t is not None and t - self._alive_t < 0.5 * self.stale_s
                if not (recent and sure):
                    raise TrackerError(self._unchanged_message(t - self._changed_t, recent))
            if not alive:
                return None
            self.repeated += 1
        out = np.full((self.n_balls, 2), np.nan)
        ok = np.all(np.isfinite(px), axis=1)
        if np.any(ok):
            out[ok] = self.to_world(px[ok])
        m = Measurement(capture_s=t - self.latency_s, delivery_s=self.clock(), positions_m=out,
                        source=self.url, frame_id=self._k)
        self._k += 1
        return m

    def _read_frame(self) -> tuple[bytes, np.ndarray, bool, bool] | None:
        raise NotImplementedError

    def _unchanged_message(self, age_s: float, alive: bool) -> str:
        raise NotImplementedError

    def _failing_message(self, age_s: float) -> str:
        raise NotImplementedError

    def stats(self) -> dict:
        """Counters, plus the reads and the unchanged frames delivered."""
        return {**super().stats(), "reads": self.reads, "repeated_frames": self.repeated}


class ShmSource(_PollingSource):
    """``raspi-ballpos-shm://KEY``: the tracker's SysV segment and semaphore.

    ``key`` names both; the first ``n_balls`` items of layout ``fmt`` (a key of
    :data:`FORMATS`) are read ``poll_hz`` times a second [Hz]; ``to_world`` maps
    (N, 2) pixels to metres; capture = read time on ``clock`` - ``latency_s`` [s].
    """

    def __init__(self, key: int, n_balls: int, to_world: Callable[[np.ndarray], np.ndarray],
                 poll_hz: float = 100.0, latency_s: float = 0.026,
                 clock: Callable[[], float] = time.monotonic, url: str = "",
                 fmt: str = DEFAULT_FORMAT, stale_s: float = DEFAULT_STALE_S) -> None:
        super().__init__(url or f"raspi-ballpos-shm://{key}", to_world, n_balls, poll_hz,
                         latency_s, clock, stale_s)
        self.key = int(key)
        self.fmt = check_format(fmt, self.url)
        self.item = struct.calcsize(self.fmt)
        self.size = self.item * self.n_balls
        self.lock_wait_s = 0.5 * self.period
        self._shm: Any = None
        self._sem: Any = None
        self._had_data = False
        self._holder = self._other = self._max_attached = 0  # pids, a count
        self.busy = 0

    def _open(self) -> None:
        import sysv_ipc

        try:
            self._shm = sysv_ipc.SharedMemory(self.key)
        except sysv_ipc.ExistentialError:
            raise ValueError(f"source {self.url}: no shared-memory segment with key "
                             f"{self.key} (is raspi-ballpos running?)") from None
        try:
            self._sem = sysv_ipc.Semaphore(self.key)
        except sysv_ipc.ExistentialError:
            self._shm.detach()
            raise ValueError(f"source {self.url}: no semaphore with key {self.key}") from None
        try:
            check_segment_size(self._shm.size, self.n_balls, self.fmt, self.url)
            self._check_attached()
        except ParameterError:
            self._shm.detach()
            raise
        except TrackerError as exc:
            self._shm.detach()
            raise ValueError(str(exc)) from None
        self._sem.undo = True  # the kernel gives it back if we die holding it
        self._sem.block = False  # IPC_NOWAIT: _acquire bounds the wait itself
        self._busy_error = sysv_ipc.BusyError
        self._gone_error = sysv_ipc.ExistentialError

    def _acquire(self) -> bool:
        """Take the semaphore within ``lock_wait_s``; False if it stayed taken."""
        deadline = time.monotonic() + self.lock_wait_s
        while True:
            try:
                self._sem.acquire()
                return True
            except self._busy_error:
                if time.monotonic() >= deadline:
                    return False
                time.sleep(2e-4)

    def _gone(self) -> TrackerError:
        return TrackerError(f"source {self.url}: the semaphore of key {self.key} was removed: "
                            "raspi-ballpos exited or restarted (it removes both when it exits)")

    def _read_frame(self) -> tuple[bytes, np.ndarray, bool, bool] | None:
        try:
            last = self._sem.last_pid  # someone else took it since our own last operation?
            if not self._acquire():
                self.busy += 1
                self._holder = self._sem.last_pid
                if process_state(self._holder) == "gone":
                    raise TrackerError(
                        f"source {self.url}: the semaphore of key {self.key} is held by pid "
                        f"{self._holder}, which is no longer running (killed while copying, "
                        "without SEM_UNDO); restart raspi-ballpos (it resets the semaphore)")
                return None
        except self._gone_error:
            raise self._gone() from None
        try:
            raw = self._shm.read(self.size, 0)
        finally:
            try:
                self._sem.release()
            except self._gone_error:
                raise self._gone() from None
        self._holder = 0
        if any(raw):
            self._had_data = True
        elif self._had_data:
            raise TrackerError(f"source {self.url}: the segment of key {self.key} was zeroed "
                               "after it held positions: raspi-ballpos restarted (its balls "
                               "may be numbered anew); start the run again")
        attached = self._check_attached()
        changed = raw != self._last_key
        self._max_attached = attached if changed else max(self._max_attached, attached)
        other = last not in (0, os.getpid())
        if other:
            self._other = last
        alive = other and (changed or process_state(last) != "gone")
        sure = self._max_attached <= 2  # the tracker and this source: the touches are its
        items = np.frombuffer(raw, dtype=np.float32).reshape(self.n_balls, self.item // 4)
        px = items[:, :2].astype(float)
        px[~np.any(items.view(np.uint32), axis=1)] = np.nan  # zeroed: not written yet
        return raw, px, alive, sure

    def _check_attached(self) -> int:
        """Processes attached to the segment; TrackerError when only this one is."""
        n = int(self._shm.number_attached)
        if n <= 1:
            raise TrackerError(f"source {self.url}: no other process is attached to the "
                               f"segment of key {self.key}: raspi-ballpos is not running (it "
                               "stays attached while it runs; a segment left by a killed "
                               f"tracker goes with ipcrm -M {self.key})")
        return n

    def _who(self) -> str:
        if not self._other:
            return "no other process has taken it since the source opened"
        state = {"gone": "no longer running", "running": "still running",
                 "unknown": "unknown"}[process_state(self._other)]
        return f"pid {self._other}, the last other process to take the semaphore, is {state}"

    def _unchanged_message(self, age_s: float, alive: bool) -> str:
        head = f"source {self.url}: the positions have not changed for {age_s:.2f} s"
        if not alive:
            return (f"{head} and no other process takes the semaphore: raspi-ballpos stopped "
                    f"writing ({self._who()})")
        return (f"{head} while another process keeps taking the semaphore ({self._who()}) "
                f"and up to {self._max_attached} processes were attached to the segment "
                "(another reader's, not only the tracker's): a ball lying perfectly still "
                "under a noise-free tracker (raise ?stale_s=), or raspi-ballpos stopped or "
                "left and another reader remains")

    def _failing_message(self, age_s: float) -> str:
        state = process_state(self._holder)
        return (f"source {self.url}: no frame for {age_s:.2f} s: the semaphore of key "
                f"{self.key} stays held by pid {self._holder} "
                f"({'running' if state == 'running' else state})")

    def _release(self) -> None:
        if self._shm is not None:
            self._shm.detach()
            self._shm = None

    def stats(self) -> dict:
        """Counters, plus the reads that found the semaphore taken."""
        return {**super().stats(), "semaphore_busy": self.busy}


class HttpSource(_PollingSource):
    """``raspi-ballpos-http://HOST:PORT``: ``GET /centers`` of the tracker's web interface."""

    def __init__(self, host: str, port: int, n_balls: int,
                 to_world: Callable[[np.ndarray], np.ndarray], poll_hz: float = 100.0,
                 latency_s: float = 0.026, clock: Callable[[], float] = time.monotonic,
                 url: str = "", timeout_s: float = 0.2,
                 stale_s: float = DEFAULT_STALE_S) -> None:
        super().__init__(url or f"raspi-ballpos-http://{host}:{port}", to_world, n_balls,
                         poll_hz, latency_s, clock, stale_s)
        self.endpoint = f"http://{host}:{port}/centers"
        self.timeout_s = float(timeout_s)
        self.http_errors = 0
        self._last_error = ""

    def _get(self) -> Any:
        with urllib.request.urlopen(self.endpoint, timeout=self.timeout_s) as r:
            return json.loads(r.read().decode("utf-8"))

    def _open(self) -> None:
        try:
            self._get()
        except (OSError, urllib.error.URLError, ValueError) as exc:
            reason = getattr(exc, "reason", exc)
            raise ValueError(f"source {self.url}: GET {self.endpoint} failed ({reason})") \
                from None

    def _read_frame(self) -> tuple[bytes, np.ndarray, bool, bool] | None:
        try:
            data = self._get()
        except (OSError, urllib.error.URLError, ValueError) as exc:
            self.http_errors += 1
            self._last_error = str(getattr(exc, "reason", exc))
            return None
        px = centres_from_json(data, self.n_balls)
        # An answer: the tracker's process runs, though maybe not its camera loop.
        return px.tobytes(), px, True, False

    def _unchanged_message(self, age_s: float, alive: bool) -> str:
        return (f"source {self.url}: GET {self.endpoint} has answered the same positions for "
                f"{age_s:.2f} s: a ball lying perfectly still under a noise-free tracker "
                "(raise ?stale_s=), or raspi-ballpos's camera loop stopped")

    def _failing_message(self, age_s: float) -> str:
        return (f"source {self.url}: GET {self.endpoint} has failed for {age_s:.2f} s "
                f"({self._last_error})")

    def stats(self) -> dict:
        """Counters, plus the failed GETs."""
        return {**super().stats(), "http_errors": self.http_errors}


def centres_from_json(data: Any, n_balls: int) -> np.ndarray:
    """(n_balls, 2) pixels from the tracker's JSON (null or missing -> NaN)."""
    out = np.full((n_balls, 2), np.nan)
    if not isinstance(data, list):
        return out
    for i, c in enumerate(data[:n_balls]):
        if isinstance(c, (list, tuple)) and len(c) >= 2:
            try:
                out[i] = float(c[0]), float(c[1])
            except (TypeError, ValueError):
                pass
    out[~np.all(np.isfinite(out), axis=1)] = np.nan
    return out
