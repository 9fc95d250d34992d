"""The schema of parameter dataclasses: every key's type, unit, range and plausibility.

A scenario file (and every parameter dataclass it fills) is checked against
declarations made once, on the dataclass fields themselves.  The *type* of a key
is its annotation (``float``, ``int``, ``bool``, ``str``, ``tuple[float, ...]``,
``tuple[tuple[float, float], ...]``, ``X | None``, or another dataclass, which is
a sub-table); the *unit*, the hard *range* (outside it the value has no physical
or numerical meaning), the *plausible* interval (outside it the value cannot be
meant: typically millimetres typed where metres belong) and the *choices* of a
string are declared with :func:`key`::

    from dataclasses import dataclass
    from magman.schema import key, validate

    @dataclass(frozen=True)
    class FaultParams:
        '''Faults injected into the loop.'''

        drop_probability: float = key(0.0, unit="-", ge=0.0, le=1.0)
        stuck_coil: int = key(-1, ge=-1, plausible=(-1, 256))
        mode: str = key("none", choices=("none", "drop", "stuck"))

        def __post_init__(self) -> None:
            validate(self, "faults")   # the same checks for the Python API

That is all a new table needs: :func:`build` (used by :mod:`magman.scenario`
for every table) then refuses wrong types (booleans for numbers, tables for
values and the reverse), NaN and infinities, values out of range or
implausible, and unknown keys, each with one line naming the dotted key and the
value.  A new table is a new dataclass-typed field of
:class:`magman.scenario.Scenario` (table ``[name]``) or of
:class:`magman.params.Platform`; a new ``[controller]`` key beside ``kind`` is a
Scenario field ``controller_<key>``.  ``tests/test_schema.py`` walks every table
and key through :func:`walk`, so it covers new ones without change.

Fields without a declaration are still type-checked from their annotation;
their range can be declared from outside with :func:`declare`.  Plausibility
is checked only on input from files and the command line (``plausibility=True``):
a study through the Python API may explore implausible values on purpose.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import numbers
import types
import typing
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, fields
from typing import Any


class ParameterError(ValueError):
    """A parameter has a value outside its physical or numerical domain.

    Re-exported as :class:`magman.params.ParameterError` (defined here so that
    :mod:`magman.params` can declare its fields with :func:`key`).
    """

__all__ = ["Spec", "key", "declare", "spec_of", "check_value", "build", "validate", "walk",
           "Key", "ParameterError"]


@dataclass(frozen=True)
class Spec:
    """What one key accepts besides its annotated type.

    Attributes
    ----------
    unit : str
        SI unit shown in messages (``""``: dimensionless or not a number).
    gt, ge, lt, le : float or None
        Hard bounds (exclusive / inclusive).  For a tuple they apply to every number.
    plausible : (float or None, float or None) or None
        Inclusive interval outside of which a value from a file cannot be meant.
    choices : tuple of str, callable or None
        Allowed strings, or a function returning them (for registries filled late).
    min_items, max_items : int or None
        Allowed number of items of a tuple.
    hint : str
        Appended to the message of an implausible value.
    multiple_of : int or None
        An integer must be a multiple of this (e.g. 2: the coil array is made of
        2 x 2 modules); ``hint`` says why.
    """

    unit: str = ""
    gt: float | None = None
    ge: float | None = None
    lt: float | None = None
    le: float | None = None
    plausible: tuple[float | None, float | None] | None = None
    choices: tuple[str, ...] | Callable[[], Iterable[str]] | None = None
    min_items: int | None = None
    max_items: int | None = None
    hint: str = ""
    multiple_of: int | None = None

    def allowed(self) -> tuple[str, ...] | None:
        """The allowed strings (resolving a callable), or None for any."""
        if self.choices is None:
            return None
        c = self.choices() if callable(self.choices) else self.choices
        return tuple(sorted(c))

    def range_text(self) -> str:
        """The hard range in words, e.g. ``> 0`` or ``>= 0 and <= 1``."""
        lo = (f"> {_num(self.gt)}" if self.gt is not None else
              f">= {_num(self.ge)}" if self.ge is not None else "")
        hi = (f"< {_num(self.lt)}" if self.lt is not None else
              f"<= {_num(self.le)}" if self.le is not None else "")
        return " and ".join(x for x in (lo, hi) if x)

    def in_range(self, v: float) -> bool:
        """Whether ``v`` satisfies the hard bounds."""
        return not ((self.gt is not None and not v > self.gt)
                    or (self.ge is not None and not v >= self.ge)
                    or (self.lt is not None and not v < self.lt)
                    or (self.le is not None and not v <= self.le))

    def is_plausible(self, v: float) -> bool:
        """Whether ``v`` lies in the plausible interval (True if none is declared)."""
        if self.plausible is None:
            return True
        lo, hi = self.plausible
        return (lo is None or v >= lo) and (hi is None or v <= hi)


def _num(x: float) -> str:
    return str(x) if isinstance(x, int) else f"{x:g}"


_META = "magman.schema"
_DECLARED: dict[type, dict[str, Spec]] = {}
_DEFAULT = Spec()


class SpecOptions(typing.TypedDict, total=False):
    """The keyword arguments of :func:`key` besides the default: the fields of :class:`Spec`."""

    unit: str
    gt: float | None
    ge: float | None
    lt: float | None
    le: float | None
    plausible: tuple[float | None, float | None] | None
    choices: tuple[str, ...] | Callable[[], Iterable[str]] | None
    min_items: int | None
    max_items: int | None
    hint: str
    multiple_of: int | None


def key(default: Any = dataclasses.MISSING, *,
        default_factory: Callable[[], Any] | Any = dataclasses.MISSING,
        **spec: typing.Unpack[SpecOptions]) -> Any:
    """A dataclass field with its schema (see the module docstring).

    Parameters
    ----------
    default, default_factory
        As for :func:`dataclasses.field`.
    **spec
        ``unit``, ``gt``, ``ge``, ``lt``, ``le``, ``plausible``, ``choices``,
        ``min_items``, ``max_items``, ``hint``, ``multiple_of``: see :class:`Spec`
        (any other name is a ``TypeError``).
    """
    return dataclasses.field(default=default, default_factory=default_factory,
                             metadata={_META: Spec(**spec)})


def declare(cls: type, **specs: Spec) -> None:
    """Declare the schema of fields of ``cls`` from outside its module.

    ``specs``: one :class:`Spec` per field name of the dataclass ``cls``.
    """
    names = {f.name for f in fields(cls)}
    bad = sorted(set(specs) - names)
    if bad:
        raise TypeError(f"{cls.__qualname__} has no field {bad[0]!r}")
    _DECLARED.setdefault(cls, {}).update(specs)
    _leaf_fields.cache_clear()


def spec_of(cls: type, name: str) -> Spec:
    """The :class:`Spec` of field ``name`` of ``cls`` (metadata, then :func:`declare`)."""
    for f in fields(cls):
        if f.name == name and _META in f.metadata:
            return f.metadata[_META]
    return _DECLARED.get(cls, {}).get(name, _DEFAULT)


@functools.cache
def type_hints(cls: type) -> dict[str, Any]:
    """The resolved field types of dataclass ``cls`` (``typing.get_type_hints``)."""
    return typing.get_type_hints(cls)


def _show(value: Any) -> str:
    s = repr(value)
    return s if len(s) <= 60 else s[:57] + "..."


def _join(where: str, name: str) -> str:
    return f"{where}.{name}" if where else name


def _type_name(tp: Any) -> str:
    if isinstance(tp, type):
        if dataclasses.is_dataclass(tp):
            return "a table"
        return {float: "a number", int: "an integer", bool: "true or false",
                str: "a string"}.get(tp, tp.__name__)
    if typing.get_origin(tp) is tuple:
        return "a list"
    return str(tp)


def _optional(tp: Any) -> tuple[Any, bool]:
    """(the type without None, whether None is allowed)."""
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) == 1:
            return args[0], len(args) < len(typing.get_args(tp))
    return tp, False


def _unit(spec: Spec) -> str:
    return f" {spec.unit}" if spec.unit and spec.unit != "-" else ""


def _check_number(value: Any, tp: type, spec: Spec, where: str, plausibility: bool) -> Any:
    if isinstance(value, dict):
        raise ParameterError(f"{where} must be {_type_name(tp)}, not a table: got {_show(value)}")
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ParameterError(f"{where} must be {_type_name(tp)}, got {_show(value)}")
    if tp is int:
        if not isinstance(value, numbers.Integral):
            raise ParameterError(f"{where} must be an integer, got {_show(value)}")
        v: float | int = int(value)
    else:
        v = float(value)
        if not math.isfinite(v):
            raise ParameterError(f"{where} must be finite, got {_show(value)}")
    if not spec.in_range(v):
        raise ParameterError(f"{where} = {_show(value)}{_unit(spec)}: must be "
                             f"{spec.range_text()}{_unit(spec)}")
    if spec.multiple_of is not None and v % spec.multiple_of:
        why = f" ({spec.hint})" if spec.hint else ""
        raise ParameterError(f"{where} = {_show(value)}: must be a multiple of "
                             f"{spec.multiple_of}{why}")
    if plausibility and not spec.is_plausible(v):
        lo, hi = spec.plausible or (None, None)
        span = (f"between {lo:g} and {hi:g}" if lo is not None and hi is not None else
                f"at least {lo:g}" if lo is not None else f"at most {hi:g}")
        hint = spec.hint or ("values are SI (metres, not millimetres)"
                             if spec.unit.startswith("m") else "values are SI")
        if spec.unit == "m" and spec.is_plausible(v / 1000.0):
            hint = f"did you mean {v / 1000.0:g} m? {hint}"
        raise ParameterError(f"{where} = {_show(value)}{_unit(spec)} is not plausible: "
                             f"expected {span}{_unit(spec)}; {hint}")
    return v


def check_value(value: Any, tp: Any, spec: Spec, where: str, plausibility: bool = True) -> Any:
    """Check one value against its annotated type and :class:`Spec`; return it converted.

    TOML lists become tuples and integers become floats where a float belongs.

    Parameters
    ----------
    value : Any
        The value as read (TOML) or given (Python).
    tp : type
        The field's annotation.
    where : str
        The dotted key, named in every error.
    plausibility : bool
        Also refuse implausible values (input from files and the command line).

    Raises
    ------
    ParameterError
        One line naming ``where`` and the value.
    """
    tp, optional = _optional(tp)
    if value is None and optional:
        return None
    if tp is Any:
        return value
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        if isinstance(value, tp):
            return value
        if not isinstance(value, dict):
            raise ParameterError(f"{where} must be a table ([{where}]), got {_show(value)}")
        return build(tp, value, where, plausibility=plausibility)
    if typing.get_origin(tp) is tuple:
        if isinstance(value, dict):
            raise ParameterError(f"{where} must be a list, not a table: got {_show(value)}")
        if isinstance(value, str) or not isinstance(value, Iterable):
            raise ParameterError(f"{where} must be a list, got {_show(value)}")
        items = list(value)
        args = typing.get_args(tp)
        kinds = [args[0]] * len(items) if len(args) == 2 and args[1] is Ellipsis else list(args)
        if len(items) != len(kinds):
            raise ParameterError(f"{where} needs {len(args)} values, got {_show(value)}")
        if spec.min_items is not None and len(items) < spec.min_items:
            raise ParameterError(f"{where} needs at least {spec.min_items} item(s), "
                                 f"got {_show(value)}")
        if spec.max_items is not None and len(items) > spec.max_items:
            raise ParameterError(f"{where} takes at most {spec.max_items} item(s), "
                                 f"got {_show(value)}")
        inner = dataclasses.replace(spec, min_items=None, max_items=None)
        return tuple(check_value(v, k, inner, f"{where}[{i}]", plausibility)
                     for i, (v, k) in enumerate(zip(items, kinds, strict=True)))
    if tp is bool:
        if not isinstance(value, bool):
            raise ParameterError(f"{where} must be true or false, got {_show(value)}")
        return value
    if tp in (int, float):
        return _check_number(value, tp, spec, where, plausibility)
    if tp is str:
        if not isinstance(value, str):
            raise ParameterError(f"{where} must be a string, got {_show(value)}")
        allowed = spec.allowed()
        if allowed is not None and value not in allowed:
            raise ParameterError(f"{where} must be one of {', '.join(map(repr, allowed))}, "
                                 f"got {_show(value)}")
        return value
    return value


def build(cls: type, table: Any, where: str, base: Any = None,
          plausibility: bool = True) -> Any:
    """Build the dataclass ``cls`` from a TOML table, checking every key against the schema.

    Parameters
    ----------
    table : dict
        The parsed table; a non-table is refused.
    where : str
        Its dotted name (``"ball"``, ``"controller.pid_y"``).
    base : instance of cls, optional
        Values of the keys the table omits (default: the dataclass defaults).
    plausibility : bool
        Refuse implausible values too.

    Raises
    ------
    ParameterError
        Unknown keys, wrong types, out of range or implausible values, or the
        dataclass's own cross-checks; the message names the key.
    """
    if not isinstance(table, dict):
        raise ParameterError(f"{where} must be a table ([{where}]), got {_show(table)}")
    known = [f.name for f in fields(cls) if f.init]
    unknown = sorted(set(table) - set(known))
    if unknown:
        names = ", ".join(f"'{_join(where, u)}'" for u in unknown[:5])
        raise ParameterError(f"unknown key{'s' if len(unknown) > 1 else ''} {names} "
                             f"(expected one of: {', '.join(sorted(known))})")
    hints = type_hints(cls)
    kwargs = {k: check_value(v, hints[k], spec_of(cls, k), _join(where, k), plausibility)
              for k, v in table.items()}
    try:
        return dataclasses.replace(base, **kwargs) if base is not None else cls(**kwargs)
    except ParameterError as exc:
        msg = str(exc)
        raise ParameterError(msg if (not where or where in msg) else f"[{where}] {msg}") from None
    except (TypeError, ValueError) as exc:
        raise ParameterError(f"[{where}] {exc}") from None


def validate(obj: Any, where: str) -> None:
    """Check every field of a dataclass instance (types and hard ranges, no plausibility).

    Call it first in ``__post_init__`` so that the Python API refuses what a
    scenario file would.

    Raises
    ------
    ParameterError
        Naming ``where.field`` and the value.
    """
    for name, tp, spec in _leaf_fields(type(obj)):
        check_value(getattr(obj, name), tp, spec, _join(where, name), plausibility=False)


@functools.cache
def _leaf_fields(cls: type) -> tuple[tuple[str, Any, Spec], ...]:
    """(name, annotation, spec) of the fields that are not sub-tables (these validate
    themselves).  Cached: a declaration made later with :func:`declare` clears it."""
    hints = type_hints(cls)
    out = []
    for f in fields(cls):
        base, _ = _optional(hints[f.name])
        if not (isinstance(base, type) and dataclasses.is_dataclass(base)):
            out.append((f.name, hints[f.name], spec_of(cls, f.name)))
    return tuple(out)


@dataclass(frozen=True)
class Key:
    """One leaf key of the schema, as :func:`walk` yields it.

    Attributes
    ----------
    path : tuple of str
        Table names and the key (``("controller", "pid_y", "kp")``).
    type : type
        The annotation.
    spec : Spec
        The declaration.
    default : Any
        The default value.
    context : dict
        Other entries a file needs for this key to apply (``{"controller":
        {"kind": "position_hold"}}`` for that controller's keys).
    """

    path: tuple[str, ...]
    type: Any
    spec: Spec
    default: Any
    context: dict[str, Any] = dataclasses.field(default_factory=dict)

    @property
    def dotted(self) -> str:
        """The dotted key (``controller.pid_y.kp``)."""
        return ".".join(self.path)


def walk(cls: type, path: tuple[str, ...] = (), skip: Iterable[str] = (),
         context: dict[str, Any] | None = None) -> Iterator[Key]:
    """Every key of ``cls`` and of its sub-tables (a sub-table itself is a Key too).

    Parameters
    ----------
    path : tuple of str
        Prefix of the yielded paths.
    skip : iterable of str
        Field names of ``cls`` to leave out.
    context : dict, optional
        Passed on to every :class:`Key`.
    """
    skip = set(skip)
    context = context or {}
    defaults = cls()
    hints = type_hints(cls)
    for f in fields(cls):
        if f.name in skip or not f.init:
            continue
        tp = hints[f.name]
        k = Key((*path, f.name), tp, spec_of(cls, f.name), getattr(defaults, f.name), context)
        yield k
        base, _ = _optional(tp)
        if isinstance(base, type) and dataclasses.is_dataclass(base):
            yield from walk(base, k.path, context=context)
