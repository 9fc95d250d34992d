"""Moved to :mod:`magman.firmware_vectors` (above the loops); this path warns for one release."""

from __future__ import annotations

from magman.deprecation import moved_names
from magman.firmware import _MOVED

__getattr__ = moved_names(__name__, _MOVED)
