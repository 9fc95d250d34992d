"""The lab's camera tracker, aa4cc/raspi-ballpos, read the two ways it publishes.

* ``raspi-ballpos-shm://3145914?balls=N&calibration=FILE``: a SysV shared-memory
  segment of N structs ``"ff"`` (two native float32: x, y in image pixels;
  NaN when not found), guarded by a SysV semaphore set with the same key
  (one semaphore, 1 = free; a reader takes it with semop -1, copies, gives it
  back with +1).  Read through the ``sysv_ipc`` package.
* ``raspi-ballpos-http://HOST:5001?calibration=FILE``: ``GET /centers``, a
  JSON list with one ``[x, y]`` (or ``[x, y, angle]``) or ``null`` per ball.

Neither carries a frame counter or a time stamp, so the source polls at
``poll_hz`` (default 100 Hz, twice the tracker's 50 fps) and delivers a
measurement each time the centres change, stamped ``capture = read time -
latency_s`` (default 0.026 s, the thesis's budget: set it for your tracker).
Pixels become metres through the calibration file of ``magman vision
calibrate`` (full camera model on the curved surface, else its homography).
"""

from __future__ import annotations

import json
import struct
import time
import urllib.error
import urllib.request
from collections.abc import Callable
from typing import Any

import numpy as np

from magman.measurement import Measurement
from magman.sources.background import ThreadedSource

DEFAULT_KEY = 3145914
"""The tracker's key for both the segment and the semaphore."""
ITEM = "ff"
"""One ball: x, y (native float32)."""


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
    """Polls a position table, delivers when it changes (no frame counter in the tracker)."""

    def __init__(self, url: str, to_world: Callable[[np.ndarray], np.ndarray], n_balls: int,
                 poll_hz: float, latency_s: float, clock: Callable[[], float]) -> None:
        super().__init__(url, clock)
        self.to_world = to_world
        self.n_balls = int(n_balls)
        self.period = 1.0 / float(poll_hz)
        self.latency_s = float(latency_s)
        self._last: np.ndarray | None = None
        self._k = 0
        self._next: float | None = None
        self.reads = 0

    @staticmethod
    def _same(a: np.ndarray, b: np.ndarray) -> bool:
        return a.shape == b.shape and bool(np.all((a == b) | (np.isnan(a) & np.isnan(b))))

    def _read(self) -> Measurement | None:
        now = self.clock()
        self._next = now if self._next is None else max(self._next + self.period, now - self.period)
        if self._next > now:
            time.sleep(self._next - now)
        px = self._read_pixels()
        self.reads += 1
        t = self.clock()
        if px is None or (self._last is not None and self._same(px, self._last)):
            return None
        self._last = px
        out = np.full((self.n_balls, 2), np.nan)
        ok = np.all(np.isfinite(px), axis=1)
        if np.any(ok):
            out[ok] = self.to_world(px[ok])
        m = Measurement(capture_s=t - self.latency_s, delivery_s=self.clock(), positions_m=out,
                        source=self.url, frame_id=self._k)
        self._k += 1
        return m

    def _read_pixels(self) -> np.ndarray | None:
        raise NotImplementedError

    def stats(self) -> dict:
        """Counters, plus the number of reads."""
        d = super().stats()
        d["reads"] = self.reads
        return d


class ShmSource(_PollingSource):
    """``raspi-ballpos-shm://KEY``: the tracker's SysV segment and semaphore."""

    def __init__(self, key: int, n_balls: int, to_world: Callable[[np.ndarray], np.ndarray],
                 poll_hz: float = 100.0, latency_s: float = 0.026,
                 clock: Callable[[], float] = time.monotonic, url: str = "") -> None:
        super().__init__(url or f"raspi-ballpos-shm://{key}", to_world, n_balls, poll_hz,
                         latency_s, clock)
        self.key = int(key)
        self.size = struct.calcsize(ITEM) * self.n_balls
        self._shm: Any = None
        self._sem: Any = None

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
            raise ValueError(f"source {self.url}: no semaphore with key {self.key}") from None
        if self._shm.size < self.size:
            raise ValueError(f"source {self.url}: segment of {self._shm.size} bytes is too "
                             f"small for {self.n_balls} balls ({self.size} bytes)")
        self._busy = sysv_ipc.BusyError

    def _read_pixels(self) -> np.ndarray | None:
        try:
            self._sem.acquire(0.05)
        except self._busy:
            return None
        try:
            raw = self._shm.read(self.size, 0)
        finally:
            self._sem.release()
        return np.frombuffer(raw, dtype=np.float32).astype(float).reshape(self.n_balls, 2)

    def _release(self) -> None:
        if self._shm is not None:
            self._shm.detach()


class HttpSource(_PollingSource):
    """``raspi-ballpos-http://HOST:PORT``: ``GET /centers`` of the tracker's web interface."""

    def __init__(self, host: str, port: int, n_balls: int,
                 to_world: Callable[[np.ndarray], np.ndarray], poll_hz: float = 100.0,
                 latency_s: float = 0.026, clock: Callable[[], float] = time.monotonic,
                 url: str = "", timeout_s: float = 0.2) -> None:
        super().__init__(url or f"raspi-ballpos-http://{host}:{port}", to_world, n_balls,
                         poll_hz, latency_s, clock)
        self.endpoint = f"http://{host}:{port}/centers"
        self.timeout_s = float(timeout_s)
        self.http_errors = 0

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

    def _read_pixels(self) -> np.ndarray | None:
        try:
            data = self._get()
        except (OSError, urllib.error.URLError, ValueError):
            self.http_errors += 1
            return None
        return centres_from_json(data, self.n_balls)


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
