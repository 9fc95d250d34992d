"""The base class of every measurement source (a read-only hardware component).

Lifecycle, as ros2_control's components have it: ``configure()`` opens the
device and checks it (bad URL, missing device: :class:`ValueError` naming it),
``poll(now_s)`` returns what arrived since the last call (never blocks the
control loop), ``close()`` releases everything.  A source on its own thread or
process hands its measurements over through a queue; ``poll`` only drains it.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

from magman.measurement import Measurement


class Source(ABC):
    """Delivers timestamped :class:`~magman.measurement.Measurement` objects."""

    url: str = ""

    def configure(self) -> None:
        """Open and check the device (default: nothing to do)."""
        return None

    @abstractmethod
    def poll(self, now_s: float) -> list[Measurement]:
        """Measurements delivered since the last call, oldest first (may be empty)."""

    def close(self) -> None:
        """Release the device (default: nothing to do)."""
        return None

    def __enter__(self) -> Source:
        self.configure()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
