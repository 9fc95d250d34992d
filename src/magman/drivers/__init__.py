"""Coil drivers: where the loop's activations go, chosen by URL."""

from magman.drivers.base import Driver, DriverStatus

__all__ = ["Driver", "DriverStatus"]
