"""A source whose device is read on its own thread, handing measurements through a queue.

:class:`ThreadedSource` owns the thread and the queue; a subclass implements
``_open`` (check the device: ValueError naming it when missing), ``_read``
(block for at most a short while, return one Measurement or None) and
``_release``.  ``poll(now)`` only drains the queue, so the control loop never
waits for a device.  The loop's clock (``clock``, seconds) stamps the
deliveries; the queue is bounded (old measurements are dropped first and
counted, a loop that falls behind never reads a backlog).
"""

from __future__ import annotations

import threading
import time
from abc import abstractmethod
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np

from magman.measurement import Measurement
from magman.sources.base import Source


class ThreadedSource(Source):
    """Base of the device sources (see the module docstring).

    Parameters
    ----------
    url : str
        For reports and errors.
    clock : callable
        The loop's clock [s] (``time.monotonic`` by default).
    max_queue : int
        Measurements kept until polled.
    """

    def __init__(self, url: str, clock: Callable[[], float] = time.monotonic,
                 max_queue: int = 64) -> None:
        self.url = url
        self.clock = clock
        self._queue: deque[Measurement] = deque(maxlen=max_queue)
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.delivered = 0
        self.overflowed = 0
        self.error: str | None = None
        self.frames_lost = 0
        self._last_frame_id: int | None = None

    @abstractmethod
    def _open(self) -> None:
        """Open and check the device (ValueError naming it when it is not there)."""

    @abstractmethod
    def _read(self) -> Measurement | None:
        """Wait (briefly) for the next measurement; None if nothing came."""

    def _release(self) -> None:
        return None

    def configure(self) -> None:
        """Open the device and start the reader thread."""
        self._open()
        self._thread = threading.Thread(target=self._run, name=f"source {self.url}", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                m = self._read()
            except Exception as exc:  # a dead device ends the stream, the loop sees silence
                self.error = f"{type(exc).__name__}: {exc}"
                return
            if m is None:
                continue
            self._count(m.frame_id)
            with self._lock:
                if len(self._queue) == self._queue.maxlen:
                    self.overflowed += 1
                self._queue.append(m)
                self.delivered += 1

    def _count(self, frame_id: int) -> None:
        if frame_id < 0:
            return
        if self._last_frame_id is not None and frame_id > self._last_frame_id + 1:
            self.frames_lost += frame_id - self._last_frame_id - 1
        if self._last_frame_id is None or frame_id > self._last_frame_id:
            self._last_frame_id = frame_id

    def poll(self, now_s: float) -> list[Measurement]:
        """Everything delivered since the last call, oldest first."""
        if not self._queue:
            return []
        with self._lock:
            out = list(self._queue)
            self._queue.clear()
        return out

    def close(self) -> None:
        """Stop the thread and release the device."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(1.0)
        self._release()

    def stats(self) -> dict[str, Any]:
        """Counters for a run report."""
        return {"source": self.url, "measurements": self.delivered,
                "frames_lost": self.frames_lost, "queue_overflows": self.overflowed,
                "source_error": self.error}


class ClockMap:
    """Maps a device's clock to the loop's: offset = min over a window of (arrival - send).

    A device stamps its messages with its own clock; the smallest observed
    difference between the loop's arrival time and the device's send time is
    the clock offset plus the smallest transport delay (microseconds on
    loopback or a LAN).  The minimum over a sliding window follows a slow
    drift (50 ppm is 3 ms a minute) without being pulled by late messages.

    Parameters
    ----------
    window : int
        Messages in the window.
    """

    def __init__(self, window: int = 256) -> None:
        self._diffs: deque[float] = deque(maxlen=window)
        self.offset_s = float("nan")

    def update(self, arrival_s: float, device_send_s: float) -> float:
        """Add one message; returns the current offset (loop = device + offset) [s]."""
        self._diffs.append(arrival_s - device_send_s)
        self.offset_s = min(self._diffs)
        return self.offset_s


def nan_positions(n: int) -> np.ndarray:
    """(n, 2) NaN: nothing found."""
    return np.full((n, 2), np.nan)
