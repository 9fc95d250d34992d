"""Generate ``include/magman_cfg.h`` from ``config_fields.toml`` (run after changing the table).

Usage: ``python firmware/generate_header.py [--check]``.  Reads the table next to
this script and writes the header below it; ``--check`` writes nothing and exits 1
when the header is not what the table gives (``tests/test_firmware_layout.py``
checks the same).  The parser and the header's text are
:func:`magman.firmware.layout.parse_table` and :func:`~magman.firmware.layout.render_header`,
the ones the Python side reads the table with.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from magman.firmware.layout import HEADER_NAME, TABLE_NAME, parse_table, render_header

HERE = Path(__file__).resolve().parent


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true",
                    help="exit 1 when the header differs from the table's (write nothing)")
    args = ap.parse_args(argv)
    table, header = HERE / TABLE_NAME, HERE / "include" / HEADER_NAME
    try:
        text = render_header(parse_table(table.read_text(encoding="utf-8"), TABLE_NAME))
    except (OSError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.check:
        if not header.exists() or header.read_text(encoding="utf-8") != text:
            print(f"{header} is stale: run python {Path(__file__).name} without --check",
                  file=sys.stderr)
            return 1
        return 0
    header.write_text(text, encoding="utf-8")
    print(f"wrote {header}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
