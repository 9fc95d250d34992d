"""``null://``: a driver that drives nothing and keeps what it was sent."""

from __future__ import annotations

import numpy as np

from magman.drivers.base import Driver, DriverStatus
from magman.protocol import dequantise, quantise


class NullDriver(Driver):
    """Records the (sanitised, quantised) activations; always healthy.

    Parameters
    ----------
    n_coils : int
        Coils.
    keep : int
        Most recent commands kept in :attr:`history` (bounded memory).
    """

    url = "null://"

    def __init__(self, n_coils: int, keep: int = 100_000) -> None:
        self.n_coils = int(n_coils)
        self.keep = int(keep)
        self.history: list[np.ndarray] = []
        self.sent = 0
        self.all_offs = 0
        self.last = np.zeros(self.n_coils)

    def send(self, activations: np.ndarray) -> None:
        """Keep the activations as the wire would carry them (16-bit codes)."""
        u = np.asarray(activations, dtype=float).ravel()
        if u.size != self.n_coils:
            raise ValueError(f"driver {self.url}: {u.size} activations for {self.n_coils} coils")
        self.last = dequantise(quantise(u))
        self.sent += 1
        self.history.append(self.last)
        if len(self.history) > self.keep:
            del self.history[: len(self.history) - self.keep]

    def all_off(self) -> None:
        """Record an all-off command."""
        self.last = np.zeros(self.n_coils)
        self.all_offs += 1

    def status(self) -> DriverStatus:
        """Always ok; ``acked`` equals ``sent``."""
        return DriverStatus(ok=True, sent=self.sent, acked=self.sent, message="null driver")

    def stats(self) -> dict:
        """Counters for a run report."""
        return {"driver": self.url, "commands_sent": self.sent, "all_off_commands": self.all_offs}
