"""Old import paths that keep working for one release, with a warning.

A module whose names moved to another module sets
``__getattr__ = moved_names(__name__, {"Name": "magman.new_module"})``: reading
``old_module.Name`` warns (DeprecationWarning, naming the new path) and returns
the object from its new module, imported only then -- so that the old module
need not import the new one (which would often be an import back up a layer).
"""

from __future__ import annotations

import importlib
import warnings
from collections.abc import Callable, Mapping
from typing import Any

__all__ = ["moved_names"]


def moved_names(module: str, moved: Mapping[str, str]) -> Callable[[str], Any]:
    """A module-level ``__getattr__`` for the names ``moved`` maps to their new modules."""
    table = dict(moved)

    def __getattr__(name: str) -> Any:
        if name in table:
            warnings.warn(f"{module}.{name} moved to {table[name]}.{name}; the old path goes "
                          "in the next release", DeprecationWarning, stacklevel=2)
            return getattr(importlib.import_module(table[name]), name)
        raise AttributeError(f"module {module!r} has no attribute {name!r}")

    return __getattr__
