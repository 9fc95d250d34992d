"""The base class of every coil driver (a write-only hardware component).

Lifecycle, as ros2_control's components have it: ``configure()`` opens the
port and checks the device, ``send(activations)`` writes one command (never
blocks the control loop for longer than the driver's own timeout),
``all_off()`` switches every coil off and must work in any state (it is what
stop, errors and signals end with), ``status()`` reports the link's health,
``close()`` calls ``all_off()`` and releases the port.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class DriverStatus:
    """Health of a driver's link.

    Attributes
    ----------
    ok : bool
        The device acknowledges commands in time (and nothing failed).
    sent : int
        Commands sent.
    acked : int
        Commands acknowledged (equal to ``sent`` for drivers without acknowledgements).
    last_ack_age_s : float
        How long the link has owed an acknowledgement [s]: for a protocol link the
        longest time one of its newest commands has waited for its ACK (0 when every
        command is answered); NaN if the driver cannot tell.
    currents_a : tuple of float
        Measured coil currents [A] where the device reports them.
    message : str
        Human-readable state (the reason when not ok).
    fatal : bool
        A fault that ends the run (a module rebooted, refused the session, ...): the
        driver sends only ALL_OFF from now on and the runtime stops.
    """

    ok: bool = True
    sent: int = 0
    acked: int = 0
    last_ack_age_s: float = float("nan")
    currents_a: tuple[float, ...] = field(default_factory=tuple)
    message: str = ""
    fatal: bool = False


class Driver(ABC):
    """Takes coil activations in [0, 1] and drives the coils."""

    url: str = ""

    def configure(self) -> None:
        """Open the port and check the device (default: nothing to do)."""
        return None

    @abstractmethod
    def send(self, activations: np.ndarray) -> None:
        """Command activations (K,) in [0, 1] until the next command."""

    @abstractmethod
    def all_off(self) -> None:
        """Switch every coil off now (must work in any state)."""

    def status(self) -> DriverStatus:
        """The link's health (default: healthy, nothing counted)."""
        return DriverStatus()

    def close(self) -> None:
        """Switch the coils off and release the port."""
        self.all_off()

    def __enter__(self) -> Driver:
        self.configure()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
