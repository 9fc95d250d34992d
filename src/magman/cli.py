"""The ``magman`` command line: one dispatcher, one module of subcommands per concept.

Each module in :mod:`magman.commands` exposes ``register(subparsers)``, which
adds its subcommands and sets ``func`` on them.  Errors of the user's input
(:class:`ValueError` and friends, including :class:`magman.params.ParameterError`)
end the program with exit code 2 and one line on stderr, never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

COMMAND_MODULES = ("surface", "simulate", "figures", "connector", "vision", "recording",
                   "runtime")
"""Modules of :mod:`magman.commands` whose subcommands make up the CLI."""


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (exit 2)."""

    def error(self, message: str) -> None:  # noqa: D401 - argparse API
        """Print the usage error on one line and exit with code 2."""
        self.exit(2, f"{self.prog}: error: {message}\n")


class UsageError(ValueError):
    """Bad command-line input that argparse cannot detect by itself."""


def build_parser() -> argparse.ArgumentParser:
    """The full argument parser with every registered subcommand."""
    parser = _Parser(prog="magman", description="Magnetic manipulation of steel balls on a "
                     "curved surface: design, model, vision, control, simulation.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    for name in COMMAND_MODULES:
        importlib.import_module(f"magman.commands.{name}").register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``magman`` console command; returns the exit code."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse: --help (0) or a usage error (2, one line)
        return int(exc.code or 0)
    try:
        rc = args.func(args)
    except (ValueError, FileNotFoundError, IsADirectoryError, PermissionError,
            KeyError) as exc:
        msg = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
        print(f"magman: error: {msg}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("magman: interrupted", file=sys.stderr)
        return 130
    return int(rc or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
