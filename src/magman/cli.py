"""The ``magman`` command line: one dispatcher, one module of subcommands per concept.

Each module in :mod:`magman.commands` exposes ``register(subparsers)``, which adds its
subcommands and sets ``func`` on them.  Only the module of the command being run is
imported (the others are listed from :data:`COMMANDS`), so that ``magman --help`` and
``magman --version`` start without numpy, numba or OpenCV.

Exit codes: 0 success; 1 the work ended in an event (a ball left the surface, a non-finite
state; in ``magman run`` a step that outlasted the device's watchdog while a coil was on,
or a driver fault: ``--json`` says which and when); 2 bad input (one line on stderr naming
the option or key and the value, never a traceback, nothing written) or an output
(``--out``, ``--record``) in use by another live process (named); 130 after SIGINT and 143
after SIGTERM (:mod:`magman.interrupts`): ``simulate`` and ``demo`` end the loop at the
next tick and write what was done, marked ``"cut_short": true``; other commands leave no
half-written file; ``magman run`` runs until a signal by design and exits 0 after one.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import math
import os
import re
import sys
import types
import typing
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from magman._version import __version__

SCENARIO_DIR = Path(__file__).resolve().parent / "scenarios"
"""The shipped scenario files (same folder as :data:`magman.scenario.SCENARIO_DIR`)."""

COMMANDS: dict[str, tuple[str, str]] = {
    "surface": ("surface", "design and export the curved surface"),
    "simulate": ("simulate", "run a scenario file through the closed loop"),
    "demo": ("simulate", "run a shipped scenario (default: natural_oscillation)"),
    "figures": ("figures", "reproduce the thesis's figures"),
    "connector": ("connector", "export the interconnecting part (Fig. 2.3)"),
    "vision": ("vision", "ball detection, annotation, threshold tuning, rendering and "
               "calibration"),
    "twin": ("runtime", "the digital twin as hardware (coil modules + camera)"),
    "run": ("runtime", "close the loop in real time against a camera and the coils"),
    "replay": ("recording", "re-run the control step on a recording and compare its commands"),
    "plot": ("recording", "draw the demo's figures from a recording"),
    "recover": ("recording", "rewrite a recording cut short as a complete, indexed file"),
    "view": ("view", "play a recording in the browser"),
    "animate": ("view", "write a recording's top view and traces as MP4 or GIF"),
    "sweep": ("sweep", "parameter sweeps of a scenario (local processes or Dask), reports"),
    "identify": ("identify", "estimate a platform's plant and camera values from recordings"),
    "fmu": ("fmu", "export the twin's plant or the controller as an FMI 2.0 FMU"),
}
"""Command name -> (module of :mod:`magman.commands`, one-line help)."""

COMMAND_MODULES = tuple(dict.fromkeys(m for m, _ in COMMANDS.values()))
"""Modules of :mod:`magman.commands` whose subcommands make up the CLI."""

EXIT_EVENT = 1
"""Exit code of a run that ended in an event (left the surface, non-finite state, a
watchdog overrun of ``magman run``)."""


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (exit 2)."""

    def error(self, message: str) -> None:  # noqa: D401 - argparse API
        """Print the usage error on one line and exit with code 2."""
        self.exit(2, f"{self.prog}: error: {' '.join(message.split())}\n")

    def parse_known_args(self, args: Any = None, namespace: Any = None) -> Any:
        """As argparse, but refuse ``--opt=--`` (argparse turns that value into [])."""
        ns, rest = super().parse_known_args(args, namespace)
        for a in self._actions:
            if a.option_strings and a.nargs is None and a.type is not None \
                    and getattr(ns, a.dest, None) == []:
                self.error(f"argument {'/'.join(a.option_strings)}: expected a value, got '--'")
        return ns, rest


def epilog(example: str) -> str:
    """The end of every ``--help``: a one-line example and where the shipped scenarios are."""
    return f"example: {example}\nshipped scenarios: {SCENARIO_DIR}"


def print_json(record: dict[str, Any], scenario: Any = None) -> None:
    """Print one JSON object on stdout: ``record`` with ``scenario``, ``seed``, ``model`` and
    ``version`` (taken from ``scenario`` when given; null where no scenario is involved)."""
    import json

    rec = dict(record)
    for k, attr in (("scenario", "name"), ("seed", "seed"), ("model", "model")):
        rec.setdefault(k, None if scenario is None else getattr(scenario, attr))
    rec.setdefault("version", __version__)
    print(json.dumps(rec))


def help_kwargs(example: str) -> dict[str, Any]:
    """Keyword arguments of ``add_parser``: its ``--help`` ends with :func:`epilog`."""
    return {"epilog": epilog(example), "formatter_class": argparse.RawDescriptionHelpFormatter}


# -- option types: the message names the value; argparse adds the option ----------------------

def _option_type(name: str, convert: Callable[[str], Any], ok: Callable[[Any], bool],
                 unparsable: str, refused: str, doc: str) -> Callable[[str], Any]:
    """An argparse ``type=``: ``convert`` the text, then require ``ok``; each message says
    what the value must be (``unparsable`` / ``refused``) and names the text."""
    def parse(text: str) -> Any:
        try:
            v = convert(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be {unparsable}, got {text!r}") from None
        if not ok(v):
            raise argparse.ArgumentTypeError(f"must be {refused}, got {text!r}")
        return v

    parse.__name__ = parse.__qualname__ = name
    parse.__doc__ = doc
    return parse


nonnegative_int: Callable[[str], int] = _option_type(
    "nonnegative_int", int, lambda v: v >= 0,
    "an integer >= 0", "an integer >= 0", "An integer >= 0 (seeds).")
positive_float: Callable[[str], float] = _option_type(
    "positive_float", float, lambda v: math.isfinite(v) and v > 0,
    "a number > 0", "a finite number > 0", "A finite number > 0.")
finite_float: Callable[[str], float] = _option_type(
    "finite_float", float, math.isfinite, "a number", "finite", "A finite number.")


def check_option(value: Any, cls: type, field: str, option: str) -> Any:
    """``value`` of ``option`` checked as the schema checks ``cls.field`` in a file (type,
    hard range, plausibility: ``--ball-radius 15`` -> "did you mean 0.015 m?"); None passes.
    Raises :class:`magman.params.ParameterError` naming ``option`` and the value."""
    from magman.schema import check_value, spec_of

    if value is None:
        return None
    return check_value(value, typing.get_type_hints(cls)[field], spec_of(cls, field), option)


# -- option blocks generated from parameter dataclasses -----------------------------------------

_UNIT_SUFFIXES = (("_kg_m3", "KG/M3"), ("_deg", "DEG"), ("_m", "M"), ("_s", "S"), ("_n", "N"))


def _field_docs(cls: type) -> dict[str, str]:
    """First sentence of each attribute in the class's numpy-style ``Attributes`` section."""
    doc = cls.__doc__ or ""
    out: dict[str, str] = {}
    m = re.search(r"Attributes\n\s*-+\n(.*?)(\n\s*\n\s*[A-Z][a-z]+\n\s*-+|\Z)", doc, re.S)
    if not m:
        return out
    names: list[str] = []
    for line in m.group(1).splitlines():
        if re.match(r"^\s{4}\S", line) and " : " in line:
            names = [n.strip() for n in line.split(" : ")[0].split(",")]
            out.update(dict.fromkeys(names, ""))
        elif names and line.strip():
            for n in names:
                out[n] = (out[n] + " " + line.strip()).strip()
    return {k: re.split(r"(?<=[.;])\s", v)[0].rstrip(".;") for k, v in out.items()}


def _option_name(field_name: str) -> tuple[str, str]:
    """(``--option-name``, metavar) of a field: the unit suffix goes into the metavar."""
    for suffix, metavar in _UNIT_SUFFIXES:
        if field_name.endswith(suffix):
            return "--" + field_name.removesuffix(suffix).replace("_", "-"), metavar
    return "--" + field_name.replace("_", "-"), "X"


def add_dataclass_options(p: Any, cls: type, skip: Sequence[str] = (),
                          names: dict[str, str] | None = None) -> dict[str, str]:
    """Add one option per scalar field of the dataclass ``cls`` (every field defaulted) to
    ``p`` (a parser or an argument group); return field name -> ``argparse`` dest of every
    option added (for :func:`dataclass_from_args`).

    The option is the field's name without its unit suffix (``link_length_m`` ->
    ``--link-length M``) unless ``names`` maps the field to another; its type the annotation
    (``float``, ``int``, ``bool`` -> ``--x/--no-x``; ``X | None`` defaults to None); its help
    the first sentence of the field's entry in the class docstring plus the default.
    Tuples and the fields in ``skip`` are left out.
    """
    names = names or {}
    docs = _field_docs(cls)
    hints = typing.get_type_hints(cls)
    defaults = cls()
    dests: dict[str, str] = {}
    for f in dataclasses.fields(cls):
        if f.name in skip:
            continue
        tp = hints[f.name]
        if typing.get_origin(tp) in (typing.Union, types.UnionType):
            tp = next(a for a in typing.get_args(tp) if a is not type(None))
        if tp not in (float, int, bool):
            continue
        opt, metavar = _option_name(f.name)
        opt = names.get(f.name, opt)
        default = getattr(defaults, f.name)
        text = docs.get(f.name, f.name)
        dest = f"{cls.__name__}_{f.name}"
        if tp is bool:
            p.add_argument(opt, dest=dest, action=argparse.BooleanOptionalAction, default=default,
                           help=f"{text} (default {'yes' if default else 'no'})")
        else:
            p.add_argument(opt, dest=dest, type=int if tp is int else finite_float, default=default,
                           metavar="N" if tp is int else metavar,
                           help=f"{text} (default {'none' if default is None else default})")
        dests[f.name] = dest
    return dests


def option_names(p: argparse.ArgumentParser) -> dict[str, str]:
    """Internal key -> the option typed, for every option of ``p`` (call after adding them).

    The library's messages name keys (``fabrication.thickness_m``, ``flat_radius``); the user
    typed options (``--thickness``, ``--flat-radius``).  A key is an option's dest, its field
    for :func:`add_dataclass_options` (``thickness_m``), or a dest with a unit suffix
    (``alpha_max`` -> ``alpha_max_deg``).  Stored as the parser's default ``option_names``,
    it lets :func:`main` rewrite every error.
    """
    out: dict[str, str] = {}
    for a in p._actions:
        longs = [o for o in a.option_strings if o.startswith("--")]
        if not longs or a.dest in (argparse.SUPPRESS, "help"):
            continue
        dest = a.dest
        head, _, field = dest.partition("_")
        if field and head[:1].isupper():  # ClassName_field of add_dataclass_options
            dest = field
        out[dest] = longs[0]
        if not any(dest.endswith(sfx) for sfx, _ in _UNIT_SUFFIXES):
            for sfx, _ in _UNIT_SUFFIXES:
                out.setdefault(dest + sfx, longs[0])
    return out


def as_typed(message: str, names: dict[str, str]) -> str:
    """``message`` with each internal key of ``names`` replaced by its option.

    A key is replaced with its table prefix (``fabrication.thickness_m``); a bare
    key only if it has an underscore (a bare ``out`` may be a word of the text).
    """
    if not names:
        return message
    alts = "|".join(re.escape(k) for k in sorted(names, key=len, reverse=True))
    pat = re.compile(rf"(?<![\w.-])(?:([a-z]\w*)\.)?({alts})(?![\w])")

    def sub(m: re.Match[str]) -> str:
        if m.group(1) is None and "_" not in m.group(2):
            return m.group(0)
        return names[m.group(2)]

    return pat.sub(sub, message)


def dataclass_from_args(cls: type, args: argparse.Namespace, dests: dict[str, str],
                        **extra: Any) -> Any:
    """Build ``cls`` from the options :func:`add_dataclass_options` added (plus ``extra``)."""
    return cls(**{name: getattr(args, dest) for name, dest in dests.items()}, **extra)


# -- the parser --------------------------------------------------------------------------------

def build_parser(argv: Sequence[str] | None = None) -> argparse.ArgumentParser:
    """The argument parser; full options only for the command named in ``argv``.

    With ``argv`` None every command module is registered (for documentation);
    otherwise only the module of the command ``argv`` names, and the others are
    listed by name and help, so that start-up imports nothing heavy.
    """
    parser = _Parser(prog="magman", description="Magnetic manipulation of steel balls on a "
                     "curved surface: design, model, vision, control, simulation.",
                     epilog=epilog("magman demo --out out  (then: magman COMMAND --help)")
                     + "\nexit codes: 0 done; 1 the run ended in an event; 2 bad input or an "
                     "output in use by another process; 130 after Ctrl-C, 143 after SIGTERM "
                     "(simulate/demo write what was done, marked cut_short; magman run exits 0)",
                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=f"magman {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    chosen = next((a for a in argv or () if not a.startswith("-")), None)
    modules = COMMAND_MODULES if argv is None else (
        (COMMANDS[chosen][0],) if chosen in COMMANDS else ())
    registered: set[str] = set()
    for name, (module, text) in COMMANDS.items():
        if module in modules:
            if module not in registered:
                importlib.import_module(f"magman.commands.{module}").register(sub)
                registered.add(module)
        else:
            sub.add_parser(name, help=text, add_help=False)
    return parser


def locked_output(func: Callable[[argparse.Namespace], int | None], folder: bool = False,
                  option: str = "--out") -> Callable[[argparse.Namespace], int | None]:
    """``func`` run holding the lock of its ``--out`` (one writer per output).

    A second process given the same output gets exit 2 at once, naming the first
    (:class:`magman.outputs.OutputLock`); the lock is taken after the path has been
    checked, so a bad path still gets its own one-line error and nothing is written.
    """
    def run(args: argparse.Namespace) -> int | None:
        from magman.outputs import OutputLock, check_output_dir, check_output_file

        path = getattr(args, option.lstrip("-").replace("-", "_"), None)
        if path is None:
            return func(args)
        (check_output_dir if folder else check_output_file)(path, option)
        with OutputLock(path, option, folder=folder):
            return func(args)

    run.__name__ = run.__qualname__ = getattr(func, "__name__", "run")
    run.__doc__ = func.__doc__
    return run


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``magman`` console command; returns the exit code."""
    return _main(argv)[0]


def _main(argv: Sequence[str] | None) -> tuple[int, bool]:
    """:func:`main`, and whether the process may end without the interpreter's finalisation
    (after bad input, or a ``quick_exit`` command that returned: see :func:`console_main`)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        parser = build_parser(argv)
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse: --help/--version (0) or a usage error (2, one line)
        return int(exc.code or 0), exc.code == 2
    rc = _run_command(args)
    return rc, rc == 2 or (rc in (0, 1) and bool(getattr(args, "quick_exit", False)))


def _run_command(args: argparse.Namespace) -> int:
    from magman.interrupts import Interrupted, terminate_as_interrupt

    func: Callable[[argparse.Namespace], int | None] = args.func
    try:
        with terminate_as_interrupt():
            rc = func(args)
    except (ValueError, FileNotFoundError, IsADirectoryError, NotADirectoryError,
            PermissionError, KeyError) as exc:
        msg = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
        text = " ".join(line.strip() for line in str(msg).splitlines())  # one line, values kept
        text = as_typed(text, getattr(args, "option_names", None) or {})
        print(f"magman: error: {text}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:
        code, name = (exc.exit_code, str(exc)) if isinstance(exc, Interrupted) else \
            (130, "SIGINT")
        print(f"magman: stopped by {name} (exit {code}) before the work was done; no output "
              "is left half-written (each is written whole or not at all, a --record log is "
              "closed); run the command again to redo it (a sweep resumes where it stopped)",
              file=sys.stderr)
        return code
    except BrokenPipeError:  # the reader (e.g. head) closed stdout: not an error of ours
        sys.stdout = open(os.devnull, "w")  # noqa: SIM115 - keep Python's exit flush quiet
        return 141
    return int(rc or 0)


def console_main() -> None:
    """The ``magman`` command: :func:`main`, then exit.

    After bad input (exit 2: by contract nothing written, nothing left running), and after a
    command whose parser sets ``quick_exit`` (``demo``, ``simulate``) returned 0 or 1 with all
    it wrote closed and its drawing processes ended, the process ends at once, skipping the
    interpreter's finalisation (0.1-0.9 s with numba's and LLVM's modules loaded; 0.3 s of a
    2 s run): a device that refused the protocol version is answered within the half second
    docs/protocol.md promises.  Children (background sources) end by their own parent-death
    signal.  Not under a profiler or a tracer (cProfile, coverage, a debugger): the
    finalisation writes their data.
    """
    rc, quick = _main(None)
    if quick and sys.getprofile() is None and sys.gettrace() is None:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(rc)
    sys.exit(rc)


if __name__ == "__main__":  # pragma: no cover
    console_main()
