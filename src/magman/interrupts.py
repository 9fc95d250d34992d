"""SIGINT and SIGTERM as a clean stop: the loop ends at its next tick, what was done is written.

Every ``magman`` command treats SIGTERM as Ctrl-C (:func:`terminate_as_interrupt`):
it unwinds, so every ``finally`` runs (a recording is closed, coils go off) and,
since outputs are written under a temporary name and renamed, no half-written file
is left.  The commands that run a closed loop (``simulate``, ``demo``) go further
with :class:`StopOnSignal`: the first signal ends the loop at its next tick and the
run's outputs -- the log, ``LOG.npz``, ``--out`` -- are written for the ticks done,
marked ``"cut_short": true``; a second signal stops at once.

Exit codes (the shell's own convention for a process ended by a signal):
130 after SIGINT (Ctrl-C), 143 after SIGTERM, whether or not outputs were written
(their ``cut_short`` says).  ``magman run`` is the exception: it runs until a signal
by design and exits 0 after it (see ``magman run --help``).
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator
from typing import Any

SIGNALS = (signal.SIGINT, signal.SIGTERM)


def exit_code(signum: int) -> int:
    """The exit code after a signal: 128 + its number (130 SIGINT, 143 SIGTERM)."""
    return 128 + int(signum)


class Interrupted(KeyboardInterrupt):
    """A stop by SIGINT or SIGTERM (a KeyboardInterrupt, so it unwinds like Ctrl-C)."""

    def __init__(self, signum: int) -> None:
        self.signum = int(signum)
        super().__init__(signal.Signals(signum).name)

    @property
    def exit_code(self) -> int:
        """128 + the signal's number."""
        return exit_code(self.signum)


def _raise(signum: int, frame: Any) -> None:
    raise Interrupted(signum)


@contextlib.contextmanager
def terminate_as_interrupt() -> Iterator[None]:
    """Within the block, SIGINT and SIGTERM raise :class:`Interrupted` (main thread only)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = {s: signal.signal(s, _raise) for s in SIGNALS}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


class StopOnSignal:
    """The first SIGINT/SIGTERM asks a loop to stop; before :meth:`arm`, or a second
    signal, raises :class:`Interrupted` at once.

    It is also the ``controls`` of :func:`magman.simulation.simulate`, which reads
    ``stop`` (and ``all_off``, always False here) before every tick.

    Attributes
    ----------
    signum : int or None
        The first signal received.
    """

    all_off = False
    stop_only = True  # never switches the coils off: simulate() may run compiled

    def __init__(self) -> None:
        self.signum: int | None = None
        self._graceful = False
        self._old: dict[int, Any] = {}

    @property
    def stop(self) -> bool:
        """Whether a signal asked to stop."""
        return self.signum is not None

    @property
    def name(self) -> str | None:
        """``"SIGTERM"`` / ``"SIGINT"`` or None."""
        return None if self.signum is None else signal.Signals(self.signum).name

    def _handle(self, signum: int, frame: Any) -> None:
        first = self.signum is None
        if first:
            self.signum = signum
        if not (first and self._graceful):
            raise Interrupted(signum)

    def arm(self) -> None:
        """From now on the first signal only sets :attr:`stop` (one that came before: stop now)."""
        if self.signum is not None:
            raise Interrupted(self.signum)
        self._graceful = True

    def __enter__(self) -> StopOnSignal:
        if threading.current_thread() is threading.main_thread():
            self._old = {s: signal.signal(s, self._handle) for s in SIGNALS}
        return self

    def __exit__(self, *exc: object) -> None:
        for s, h in self._old.items():
            signal.signal(s, h)
        self._old = {}
