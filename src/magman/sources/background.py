"""Sources whose device is read in the background: on a thread, or in a child process.

:class:`ThreadedSource` owns the thread and the queue; a subclass implements
``_open`` (check the device: ValueError naming it when missing), ``_read``
(block for at most a short while, return one Measurement or None) and
``_release``.  ``poll(now)`` only drains the queue, so the control loop never
waits for a device.  The loop's clock (``clock``, seconds) stamps the
deliveries; the queue is bounded (old measurements are dropped first and
counted, a loop that falls behind never reads a backlog).

:class:`ProcessSource` runs the same reader in a child process (forked, so it
shares the loop's clock) and passes the measurements back through a pipe:
for frame sources, whose detection would otherwise hold the interpreter lock
of the control loop's process for milliseconds at a time.  The child dies
with its parent.
"""

from __future__ import annotations

import contextlib
import ctypes
import multiprocessing as mp
import os
import signal
import threading
import time
from abc import abstractmethod
from collections import deque
from collections.abc import Callable
from typing import Any

from magman.measurement import Measurement
from magman.realtime import realtime_priority
from magman.sources.base import Source


def _drain(queue: deque[Measurement], lock: threading.Lock) -> list[Measurement]:
    """Empty ``queue`` (filled by another thread under ``lock``); oldest first."""
    if not queue:  # the common tick: nothing new, no lock taken
        return []
    with lock:
        out = list(queue)
        queue.clear()
    return out


class ThreadedSource(Source):
    """Base of the device sources (module docstring); ``max_queue`` measurements wait for
    :meth:`poll`."""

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
        return _drain(self._queue, self._lock)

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
    """

    def __init__(self, window: int = 256) -> None:
        self._diffs: deque[float] = deque(maxlen=window)
        self.offset_s = float("nan")

    def update(self, arrival_s: float, device_send_s: float) -> float:
        """Add one message; returns the current offset (loop = device + offset) [s]."""
        self._diffs.append(arrival_s - device_send_s)
        self.offset_s = min(self._diffs)
        return self.offset_s


def die_with_parent() -> None:
    """Ask Linux to SIGTERM this (child) process when its parent dies (no-op elsewhere)."""
    with contextlib.suppress(Exception):
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


class ProcessSource(Source):
    """Runs a :class:`ThreadedSource`'s device reader in a forked child process.

    Parameters
    ----------
    inner : ThreadedSource
        The source whose ``_open``/``_read``/``_release`` run in the child;
        its clock must be valid after a fork (``time.monotonic`` or a
        :class:`magman.runtime.WallClock`'s ``now``: both read CLOCK_MONOTONIC).
    warm_up : callable, optional
        Called in the child after ``_open`` (e.g. compile the detector).
    start_timeout_s : float
        How long ``configure`` waits for the child to open the device [s].
    """

    def __init__(self, inner: ThreadedSource, warm_up: Callable[[], None] | None = None,
                 start_timeout_s: float = 60.0) -> None:
        self.inner = inner
        self.url = inner.url
        self.warm_up = warm_up
        self.start_timeout_s = float(start_timeout_s)
        self._queue: deque[Measurement] = deque(maxlen=64)
        self._lock = threading.Lock()
        self._conn: Any = None
        self._proc: Any = None
        self._thread: threading.Thread | None = None
        self._stats: dict[str, Any] = {}
        self.delivered = 0

    def configure(self) -> None:
        """Fork the reader; ValueError (naming the device) when it cannot open it."""
        ctx = mp.get_context("fork")
        parent, child = ctx.Pipe(duplex=True)
        self._proc = ctx.Process(target=_reader_main, name=f"magman source {self.url}",
                                 args=(self.inner, child, parent, self.warm_up), daemon=True)
        self._proc.start()
        child.close()
        self._conn = parent
        msg = parent.recv() if parent.poll(self.start_timeout_s) else \
            f"source {self.url}: the reader did not start within {self.start_timeout_s:g} s"
        if msg != "ok":
            self._proc.join(1.0)
            if self._proc.is_alive():
                self._proc.terminate()
            parent.close()
            raise ValueError(msg)
        self._thread = threading.Thread(target=self._receive, name=f"source {self.url}",
                                        daemon=True)
        self._thread.start()

    def _receive(self) -> None:
        while True:
            try:
                item = self._conn.recv()
            except (EOFError, OSError):
                return
            if isinstance(item, dict):
                self._stats = item
                return
            with self._lock:
                self._queue.append(item)
                self.delivered += 1

    def poll(self, now_s: float) -> list[Measurement]:
        """Everything delivered since the last call, oldest first."""
        return _drain(self._queue, self._lock)

    def close(self) -> None:
        """Stop the child (it reports its counters) and wait for it."""
        if self._proc is None:
            return
        with contextlib.suppress(OSError, BrokenPipeError):
            self._conn.send("stop")
        if self._thread is not None:
            self._thread.join(2.0)
        self._proc.join(2.0)
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(1.0)
        self._conn.close()
        self._proc = None

    def stats(self) -> dict[str, Any]:
        """The child's counters (after ``close``), or what is known so far."""
        return dict(self._stats) if self._stats else {"source": self.url,
                                                      "measurements": self.delivered}


def _reader_main(inner: ThreadedSource, conn: Any, parent_end: Any,
                 warm_up: Callable[[], None] | None) -> None:
    die_with_parent()
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides when to stop
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    parent_end.close()
    try:
        inner._open()
        if warm_up is not None:
            warm_up()
    except Exception as exc:
        msg = str(exc) if isinstance(exc, ValueError) else f"source {inner.url}: {exc}"
        with contextlib.suppress(OSError):
            conn.send(msg)
        os._exit(0)
    realtime_priority(5)  # below the control loop, above everything else
    conn.send("ok")

    def watch() -> None:
        with contextlib.suppress(EOFError, OSError):
            conn.recv()
        inner._stop.set()

    threading.Thread(target=watch, daemon=True).start()
    while not inner._stop.is_set():
        try:
            m = inner._read()
        except Exception as exc:
            inner.error = f"{type(exc).__name__}: {exc}"
            break
        if m is None:
            continue
        inner._count(m.frame_id)
        inner.delivered += 1
        try:
            conn.send(m)
        except OSError:
            break
    inner._stop.wait()
    with contextlib.suppress(Exception):
        inner._release()
    with contextlib.suppress(Exception):
        conn.send(inner.stats())
    os._exit(0)
