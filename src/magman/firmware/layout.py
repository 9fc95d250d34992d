"""The firmware's configuration layout: one field table, read by Python, generated into C.

The C step is configured by one flat ``double`` array (``mm_configure``; the
binding, the test vectors and the serial link's CONFIG frame carry it).  Its
layout, the capacities ``MM_MAX_BALLS``/``MM_MAX_COILS`` and one line per field
(width, C type, unit, meaning) are the table ``firmware/config_fields.toml``.
This module reads it on import; ``include/magman_cfg.h`` (``MM_MAX_*``,
``MM_CFG_<NAME>`` offsets, ``MM_CFG_MAX``) is generated from it by hand, from a
checkout, after a change::

    python firmware/generate_header.py            # --check: exit 1 if it is stale

``tests/test_firmware_layout.py`` checks the committed header against
:func:`render_header` and every offset and width against the compiled C.
"""

from __future__ import annotations

import re
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from magman.firmware import sources

TABLE_NAME = "config_fields.toml"
"""The field table's file name in the firmware directory."""
HEADER_NAME = "magman_cfg.h"
"""The generated header's file name in ``include/``."""
CTYPES = ("int", "float", "double", "mm_tu_t", "mm_pid_gains_t")
"""The C types a field's elements may be stored as (configure.c converts each double)."""

_IDENT = re.compile(r"[a-z][a-z0-9_]*\Z")
_CONST = re.compile(r"MM_[A-Z0-9_]+\Z")


@dataclass(frozen=True)
class ConfigField:
    """One field of the flat configuration: ``width`` elements from index ``offset``.

    ``width_expr`` is the width as the table writes it (``"2 * MM_MAX_COILS"``),
    ``ctype`` the C type configure.c stores each element as (one of :data:`CTYPES`),
    ``unit`` their SI unit (``"1"``: a count or a pure number), ``doc`` one line.
    """

    name: str
    offset: int
    width: int
    width_expr: str
    ctype: str
    unit: str
    doc: str

    @property
    def c_name(self) -> str:
        """``MM_CFG_<NAME>``: the offset's name in C."""
        return f"MM_CFG_{self.name.upper()}"


@dataclass(frozen=True)
class Layout:
    """The whole table: capacities, fields in order, and the array's size."""

    constants: Mapping[str, int]
    constant_docs: Mapping[str, str]
    fields: tuple[ConfigField, ...]
    size: int


def _width(expr: object, constants: Mapping[str, int], where: str) -> tuple[int, str]:
    """Evaluate a width: a positive integer, or a product of integers and constants."""
    if isinstance(expr, int) and not isinstance(expr, bool):
        value, text = expr, str(expr)
    elif isinstance(expr, str) and expr.strip():
        value, text = 1, " ".join(expr.split())
        for factor in expr.split("*"):
            f = factor.strip()
            if f.isdigit():
                value *= int(f)
            elif f in constants:
                value *= constants[f]
            else:
                raise ValueError(f"{where}.width = {expr!r}: {f!r} is neither an integer nor "
                                 f"one of the constants {sorted(constants)}")
    else:
        raise ValueError(f"{where}.width = {expr!r}: expected an integer or a string such as "
                         f"'2 * MM_MAX_COILS'")
    if value < 1:
        raise ValueError(f"{where}.width = {expr!r}: must be at least 1")
    return value, text


def parse_table(text: str, source: str = TABLE_NAME) -> Layout:
    """The layout a field table's TOML text describes (validated).

    Raises
    ------
    ValueError
        A malformed table: the message names the field and key (and ``source``).
    """
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{source}: {exc}") from None
    extra = set(doc) - {"constants", "field"}
    if extra:
        raise ValueError(f"{source}: unknown top-level keys {sorted(extra)}")
    constants: dict[str, int] = {}
    constant_docs: dict[str, str] = {}
    for name, entry in doc.get("constants", {}).items():
        where = f"{source}: constants.{name}"
        if not _CONST.match(name):
            raise ValueError(f"{where}: a constant's name is MM_ and upper case")
        if not isinstance(entry, dict) or set(entry) != {"value", "doc"}:
            raise ValueError(f"{where} = {entry!r}: expected {{ value = N, doc = \"...\" }}")
        value = entry["value"]
        if not isinstance(value, int) or isinstance(value, bool) or value < 1:
            raise ValueError(f"{where}.value = {value!r}: expected a positive integer")
        constants[name] = value
        constant_docs[name] = str(entry["doc"])
    fields: list[ConfigField] = []
    seen: set[str] = set()
    offset = 0
    entries = doc.get("field", [])
    if not entries:
        raise ValueError(f"{source}: no [[field]] entries")
    for i, entry in enumerate(entries):
        name = entry.get("name")
        where = f"{source}: field {i} ({name!r})"
        keys = {"name", "width", "ctype", "unit", "doc"}
        if set(entry) != keys:
            raise ValueError(f"{where}: keys {sorted(entry)}, expected {sorted(keys)}")
        if not isinstance(name, str) or not _IDENT.match(name):
            raise ValueError(f"{where}.name = {name!r}: expected a lower-case identifier")
        if name in seen:
            raise ValueError(f"{where}.name = {name!r}: appears twice")
        seen.add(name)
        width, width_expr = _width(entry["width"], constants, where)
        if entry["ctype"] not in CTYPES:
            raise ValueError(f"{where}.ctype = {entry['ctype']!r}: expected one of {CTYPES}")
        for key in ("unit", "doc"):
            v = entry[key]
            if not isinstance(v, str) or not v.strip() or "\n" in v or "*/" in v:
                raise ValueError(f"{where}.{key} = {v!r}: expected one non-empty line")
        fields.append(ConfigField(name, offset, width, width_expr, entry["ctype"],
                                  entry["unit"], entry["doc"]))
        offset += width
    return Layout(constants, constant_docs, tuple(fields), offset)


def table_path() -> Path:
    """The field table in the firmware directory in use."""
    return sources.FIRMWARE_DIR / TABLE_NAME


def header_path() -> Path:
    """The generated header in the firmware directory in use."""
    return sources.FIRMWARE_DIR / "include" / HEADER_NAME


def load_layout(path: Path | None = None) -> Layout:
    """Read and validate the field table (default :func:`table_path`)."""
    path = table_path() if path is None else Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise FileNotFoundError(f"the firmware's field table {path} cannot be read "
                                f"({exc.strerror}): a wheel installs it as "
                                f"magman/_firmware/{TABLE_NAME}") from None
    return parse_table(text, str(path.name))


def render_header(layout: Layout) -> str:
    """The C header (``magman_cfg.h``) for a layout."""
    o = ["/* The firmware's flat configuration: MM_CFG_* are offsets into one double array.",
         " *",
         f" * Generated by generate_header.py (magman.firmware.layout) from {TABLE_NAME};",
         " * do not edit: change the table and run the generator (the tests check both).",
         " * Per field: width, the C type configure.c stores it as [unit]: what it is;",
         " * then its offset. */",
         "#ifndef MAGMAN_CFG_H", "#define MAGMAN_CFG_H", ""]
    for name, value in layout.constants.items():
        o.append(f"#define {name} {value} /* {layout.constant_docs[name]} */")
    o.append("")
    for f in layout.fields:
        o.append(f"/* {f.width_expr} {f.ctype} [{f.unit}]: {f.doc} */")
        o.append(f"#define {f.c_name} {f.offset}")
    o += [f"#define MM_CFG_MAX {layout.size} /* elements in all */", "", "#endif", ""]
    return "\n".join(o)


LAYOUT = load_layout()
"""The layout of the firmware directory in use (read on import)."""
MAX_BALLS = LAYOUT.constants["MM_MAX_BALLS"]
"""Balls the firmware tracks (``MM_MAX_BALLS``)."""
MAX_COILS = LAYOUT.constants["MM_MAX_COILS"]
"""Coils the firmware drives (``MM_MAX_COILS``)."""
FIELDS: tuple[ConfigField, ...] = LAYOUT.fields
"""The fields in order."""
CONFIG_FIELDS: tuple[tuple[str, int], ...] = tuple((f.name, f.width) for f in FIELDS)
"""(name, width) of every field in order."""
OFFSET: dict[str, int] = {f.name: f.offset for f in FIELDS}
"""Each field's offset in the array, by name."""
CONFIG_SIZE = LAYOUT.size
"""Elements of the flat configuration (``MM_CFG_MAX``)."""

