"""Controllers and estimators by name: the one place a scenario's ``kind`` is looked up.

The registries are :data:`magman.scenario.CONTROLLERS` and
:data:`magman.estimation.ESTIMATORS` (also ``magman.CONTROLLERS`` and
``magman.ESTIMATORS``), :class:`Registry` mappings of the package's own classes.
Others join in code, with :func:`register_controller` / :func:`register_estimator`
(class decorators too), or as an entry point of an installed distribution in the
group ``magman.controllers`` or ``magman.estimators`` whose value is the class,
read on the first lookup of an unregistered name (docs/tutorial.md shows both).
The CLI's ``--plugin MODULE`` (``simulate``, ``demo``) imports a module or a
``.py`` file first, for plugins that register themselves in code.

A controller subclasses :class:`magman.control.Controller`, has a class
attribute ``name`` (the scenario's ``[controller] kind``) and a frozen
dataclass ``Config`` whose fields are the rest of the ``[controller]`` table.
An estimator subclasses :class:`magman.estimation.Estimator`, has a ``name``
(``[estimator] kind``) and is constructed as ``cls(model)`` with the
:class:`magman.estimation.EstimatorModel` of the run.
"""

from __future__ import annotations

import dataclasses
import importlib
import importlib.util
import sys
from collections.abc import Callable, Iterator, Mapping
from importlib.metadata import entry_points
from pathlib import Path
from typing import Any, TypeVar

from magman.deprecation import moved_names
from magman.params import ParameterError

T = TypeVar("T", bound=type)


class Registry(Mapping[str, type]):
    """Classes by name, filled from built-ins, :meth:`register` calls and entry points.

    Parameters
    ----------
    what : str
        ``"controller"`` or ``"estimator"`` (used in messages).
    group : str
        The entry-point group read for names not registered in code.
    builtins : mapping or callable
        The package's own classes by name, or a function returning them (called
        on first use, so that building the registry imports nothing).
    base : type or callable
        The class every entry must subclass, or a function returning it (called on
        the first registration; the registry's owner passes it, so this module
        imports neither :mod:`magman.control` nor :mod:`magman.estimation`).
    """

    def __init__(self, what: str, group: str,
                 builtins: Mapping[str, type] | Callable[[], Mapping[str, type]],
                 base: type | Callable[[], type] = object) -> None:
        self.what = what
        self.group = group
        self._builtins = builtins
        self._base = base
        self._classes: dict[str, type] | None = None
        self._entry_points_read = False

    def _table(self) -> dict[str, type]:
        if self._classes is None:
            b = self._builtins() if callable(self._builtins) else self._builtins
            self._classes = dict(b)
        return self._classes

    def _read_entry_points(self) -> None:
        if self._entry_points_read:
            return
        self._entry_points_read = True
        table = self._table()
        for ep in entry_points(group=self.group):
            if ep.name in table:
                continue
            try:
                cls = ep.load()
            except Exception as exc:  # a broken plugin must not hide the others
                raise ParameterError(f"{self.what} entry point {ep.name!r} "
                                     f"({ep.value}) failed to load: {exc}") from None
            self.register(cls, ep.name)

    def register(self, cls: T, name: str | None = None) -> T:
        """Add ``cls`` under ``name`` (default: ``cls.name``); returns ``cls``.

        Re-registering the same class is a no-op; a different class under a taken
        name is a :class:`~magman.params.ParameterError`.
        """
        key = name if name is not None else getattr(cls, "name", None)
        if not isinstance(key, str) or not key or key == "abstract":
            raise ParameterError(f"a {self.what} needs a class attribute 'name' (its scenario "
                                 f"kind), got {key!r} on {getattr(cls, '__qualname__', cls)!r}")
        self._check(cls)
        table = self._table()
        old = table.get(key)
        if old is not None and old is not cls:
            raise ParameterError(f"{self.what} kind {key!r} is already taken by "
                                 f"{old.__module__}.{old.__qualname__}")
        table[key] = cls
        return cls

    def unregister(self, name: str) -> None:
        """Remove a registered class (for tests and interactive sessions)."""
        self._table().pop(name, None)

    def _check(self, cls: Any) -> None:
        base = self._base if isinstance(self._base, type) else self._base()
        if not (isinstance(cls, type) and issubclass(cls, base)):
            raise ParameterError(f"a {self.what} must subclass {base.__module__}."
                                 f"{base.__qualname__}, got {cls!r}")
        if self.what == "controller":
            cfg = getattr(cls, "Config", None)
            if not (dataclasses.is_dataclass(cfg) and isinstance(cfg, type)):
                raise ParameterError(f"controller {cls.__qualname__} needs a dataclass "
                                     "'Config' (the fields of its [controller] table)")

    def __getitem__(self, name: str) -> type:
        table = self._table()
        if name not in table:
            self._read_entry_points()
        return table[name]

    def __iter__(self) -> Iterator[str]:
        self._read_entry_points()
        return iter(self._table())

    def __len__(self) -> int:
        self._read_entry_points()
        return len(self._table())

    def __repr__(self) -> str:
        return f"Registry({self.what!r}, {sorted(self._table())!r})"


# Moved next to the registries they fill (registry must not import its users): the
# old names keep working for one release and warn.
__getattr__ = moved_names(__name__, {"register_controller": "magman.scenario",
                                     "register_estimator": "magman.estimation"})


def load_plugin(spec: str) -> None:
    """Import a plugin: a module name (``my_package.controllers``) or a ``.py`` file.

    The plugin registers its classes when imported.  Errors name ``spec``.
    """
    path = Path(spec)
    if spec.endswith(".py"):
        if not path.is_file():
            raise ParameterError(f"--plugin {spec!r}: no such file")
        name = f"magman_plugin_{path.stem}"
        loader_spec = importlib.util.spec_from_file_location(name, path)
        if loader_spec is None or loader_spec.loader is None:
            raise ParameterError(f"--plugin {spec!r}: cannot be imported")
        module = importlib.util.module_from_spec(loader_spec)
        sys.modules[name] = module
        try:
            loader_spec.loader.exec_module(module)
        except Exception as exc:
            sys.modules.pop(name, None)
            raise ParameterError(f"--plugin {spec!r} failed: {type(exc).__name__}: {exc}"
                                 ) from None
        return
    try:
        importlib.import_module(spec)
    except ModuleNotFoundError as exc:
        raise ParameterError(f"--plugin {spec!r}: module not found ({exc.name})") from None
    except Exception as exc:
        raise ParameterError(f"--plugin {spec!r} failed: {type(exc).__name__}: {exc}") from None
