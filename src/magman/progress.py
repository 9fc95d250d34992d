"""Progress on stderr for work that takes more than a couple of seconds.

A bar that redraws in place on a terminal; on a pipe or a log file a line at
every quarter, so that logs stay short.  Nothing is written to stdout (which
belongs to ``--json``).
"""

from __future__ import annotations

import sys
import threading
import time
from typing import TextIO


class Progress:
    """Callable progress reporter: ``progress(fraction)`` with fraction in [0, 1].

    ``label`` says what is being done (``"simulating natural_oscillation"``), ``stream``
    defaults to ``sys.stderr``; ``total`` is the number of items when the work is counted in
    items (``step()`` adds one).  Nothing is shown unless the work is still running after
    ``delay_s`` [s] (work that ends sooner needs no progress).
    """

    def __init__(self, label: str, stream: TextIO | None = None, total: int | None = None,
                 delay_s: float = 1.0) -> None:
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.total = total
        self.done = 0
        self.last = -1
        self.delay_s = delay_s
        self.shown = False
        self.t0 = time.perf_counter()

    def __call__(self, frac: float, note: str = "") -> None:
        """Report that ``frac`` of the work is done (``note``: what is being done now)."""
        frac = min(max(float(frac), 0.0), 1.0)
        pct = int(frac * 100)
        elapsed = time.perf_counter() - self.t0
        if not self.shown:
            if elapsed < self.delay_s or pct >= 100:
                self.last = pct
                return
            self.shown = True
            self.last = -1
        count = f" {self.done}/{self.total}" if self.total else ""
        if self.tty:
            bar = "#" * (pct // 4)
            tail = f" {note}" if note else ""
            self.stream.write(f"\r{self.label} [{bar:<25}] {pct:3d}%{count} "
                              f"{elapsed:5.1f} s{tail}\x1b[K")
            if pct >= 100:
                self.stream.write("\n")
            self.stream.flush()
        elif (self.total and frac > 0) or pct // 25 > self.last // 25 or \
                (pct == 100 and self.last < 100):  # counted work: a line per item
            tail = f" ({note})" if note else ""
            self.stream.write(f"{self.label}: {pct}%{count} after {elapsed:.1f} s{tail}\n")
            self.stream.flush()
        self.last = pct

    def step(self, note: str = "") -> None:
        """One more of ``total`` items done."""
        self.done += 1
        self(self.done / self.total if self.total else 1.0, note)


class Ticker:
    """Context manager for work of unknown size: after ``delay_s``, the elapsed time on stderr.

    On a terminal one line redrawn every 0.5 s; elsewhere a line every 5 s (no log stays
    silent for longer), and a last line with the total once it was shown.  Used around the
    first run's kernel compilation, which takes tens of seconds once.  ``label`` says what
    is waited for, ``stream`` defaults to ``sys.stderr``, ``expected_s`` [s] (how long the
    work usually takes) is shown beside the elapsed time; silent for the first ``delay_s`` [s].
    """

    def __init__(self, label: str, stream: TextIO | None = None, delay_s: float = 2.0,
                 expected_s: float | None = None) -> None:
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.delay_s = delay_s
        self.expected_s = expected_s
        self.shown = False
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        t0 = time.perf_counter()
        if self._stop.wait(self.delay_s):
            return
        period = 0.5 if self.tty else 5.0
        of = f" of about {self.expected_s:.0f} s" if self.expected_s else ""
        while True:
            elapsed = time.perf_counter() - t0
            if self.tty:
                self.stream.write(f"\r{self.label} ... {elapsed:5.1f} s{of}\x1b[K")
            else:
                self.stream.write(f"{self.label} ... {elapsed:.0f} s{of}\n")
            self.stream.flush()
            self.shown = True
            if self._stop.wait(period):
                break
        end = "\r" if self.tty else ""
        self.stream.write(f"{end}{self.label} ... done in {time.perf_counter() - t0:.1f} s"
                          + ("\x1b[K\n" if self.tty else "\n"))
        self.stream.flush()

    def __enter__(self) -> Ticker:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()
