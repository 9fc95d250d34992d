"""The package's layers (docs/architecture.md, "Layers"; issue 21).

Two checks:

* the import-linter contracts in ``pyproject.toml`` (``[tool.importlinter]``): every
  module imports only from the layers below it, no cycles between sibling modules;
  import-linter counts function-level imports too;
* a walk over the syntax trees of ``src/magman``: no private name (``_x``) of one
  module used by another, and every function-level import of magman or of a
  third-party package is in :data:`LAZY_IMPORTS` with its reason.

Privacy rule: a private name belongs to its module.  The modules of one
*subpackage* (``magman.vision``, ``magman.vision.detectors``, ...) may share privates
among themselves -- a subpackage is one concept split into files (``vision.render``
and its kernels ``vision.render_kernels``) -- but no module of the top-level package
``magman`` may use another's, and no module may use a private of a module outside
its own subpackage.
"""

from __future__ import annotations

import ast
import fnmatch
import functools
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src" / "magman"

# -- reasons, shared by the entries of LAZY_IMPORTS ----------------------------------------------
CLI = ("start-up: the CLI imports a command's library code only when that command runs "
       "(`magman --help` stays under the start-up budget of tests/test_startup.py)")
MPL = ("start-up: matplotlib (0.3 s) is imported only by the code that draws; the library "
       "never imports it at module level")
CV2 = "start-up: OpenCV (0.1-0.2 s) is imported only where images are read, drawn or warped"
SCIPY = "start-up: scipy's submodules (0.1-0.3 s) only for the one solver that needs them"
ARROW = "extra `sweep`: pyarrow (Parquet tables)"
DASK = "extra `cluster`: dask.distributed"
MUJOCO = "extra `mujoco`: the independent renderer"
HARV = "extra `genicam`: harvesters (GenICam cameras)"
FMPY = "extra `fmu`: FMPy, whose copy of the FMI 2.0 headers magman fmu compiles against"
SYSV = "optional: sysv_ipc is not installed on Windows (a Linux shared-memory source)"
SERIAL = "start-up: pyserial only when a serial link opens"
MCAP = "start-up: mcap only when an MCAP recording is written or read"
FFMPEG = "start-up: imageio-ffmpeg (and PIL) only when a video or GIF is written"
NUMBA = ("start-up: the imported module pulls numba and compiled kernels (1-2 s); only the "
         "code path that needs it pays for it")
SOURCES = ("start-up: a source or driver kind is imported only when a URL of that kind "
           "opens (open_source / open_driver dispatch)")
VISION = ("start-up: the vision pipeline (OpenCV, renderer kernels) only when a rendered "
          "sensor or a camera source is used")
WARMUP = ("start-up: warm-up drives every loop once so that numba compiles before the "
          "first tick; each loop, and the scenario files, are imported only when warmed")
LATE = ("start-up: the view server and its recording reader are imported only when a "
        "page is served")
RECORD = "start-up: a recording's reader and writer import the model only to rebuild a run"
FIRMWARE = ("start-up: the firmware package imports no numba (the header generator, the "
            "wheel check and the C build import it alone); the Python step's numba-backed "
            "parts only where a configuration, a tolerance or a PIL session is computed")

LAZY_IMPORTS: dict[tuple[str, str], str] = {
    # (importing module, pattern of the imported module) -> reason; patterns use fnmatch.
    ("magman.cli", "*"): CLI,
    ("magman.commands.*", "*"): CLI,
    # third-party packages, wherever imported
    ("*", "matplotlib*"): MPL,
    ("*", "cv2"): CV2,
    ("*", "scipy*"): SCIPY,
    ("*", "pyarrow*"): ARROW,
    ("*", "distributed"): DASK,
    ("*", "mujoco"): MUJOCO,
    ("magman.fmu.package", "fmpy"): FMPY,
    ("*", "harvesters*"): HARV,
    ("*", "sysv_ipc"): SYSV,
    ("*", "serial*"): SERIAL,
    ("*", "mcap*"): MCAP,
    ("*", "imageio_ffmpeg"): FFMPEG,
    ("*", "PIL*"): FFMPEG,
    # magman's own modules
    ("magman.allocation", "magman.coilfield"): NUMBA,
    ("magman.animation", "magman.coilfield"): NUMBA,
    ("magman.drivers", "magman.drivers.*"): SOURCES,
    ("magman.envs.vector", "magman.vision.*"): VISION,
    ("magman.firmware.*", "magman.step"): FIRMWARE,
    ("magman.firmware.*", "magman.estimation"): FIRMWARE,
    ("magman.firmware.*", "magman.surface"): FIRMWARE,
    ("magman.firmware.*", "magman.coilfield"): FIRMWARE,
    ("magman.envs.vector", "magman.envs"): ("the package imports this module to register its "
                                            "entry points; its env ids are read back lazily"),
    ("magman.figure_workers", "magman.plotting"): ("start-up: matplotlib is imported in the "
                                                   "drawing processes only, never the caller"),
    ("magman.identify.identification", "magman.identify.figures"): (
        "start-up: matplotlib (via the verification figure) only when an identification "
        "is drawn (Identification.plot)"),
    ("magman.log_reader", "magman.*"): RECORD,
    ("magman.result", "magman.plotting"): ("start-up: matplotlib (via magman.plotting) only "
                                           "when a result is drawn (SimulationResult.plot)"),
    ("magman.runtime", "magman.step_backends"): ("start-up: `magman run` builds the control "
                                                 "step (numba, the firmware's backends) only "
                                                 "when a session starts"),
    ("magman.scenario", "magman.surface"): ("start-up: the bowl's geometry (numba) only when "
                                            "a scenario checks its initial positions"),
    ("magman.sources", "magman.*"): SOURCES,
    ("magman.sources.model", "magman.vision.*"): VISION,
    ("magman.sources.frames", "magman.*"): VISION,
    ("magman.sources.raspi_ballpos", "magman.*"): VISION,
    ("magman.supervisor", "magman.coilfield"): NUMBA,
    ("magman.supervisor", "magman.surface"): NUMBA,
    ("magman.step_backends", "magman.firmware"): ("start-up: the firmware package (its "
                                                  "layout table, ctypes bindings and serial "
                                                  "protocol, ~60 ms) only for the C and PIL "
                                                  "backends"),
    ("magman.sweep", "magman.batch"): ("start-up: a sweep imports the loop it runs "
                                       "(simulate_batch) only when it runs"),
    ("magman.sweep", "magman.simulation"): ("start-up: a sweep imports the loop it runs "
                                            "(simulate) only when it runs"),
    ("magman.twin", "magman.vision.*"): ("start-up: the twin's camera process imports the "
                                         "renderer only where it runs"),
    ("magman.view.*", "magman.*"): LATE,
    ("magman.vision.*", "magman.*"): VISION,
    ("magman.warmup", "magman.*"): WARMUP,
}

IGNORE_STDLIB = frozenset(sys.stdlib_module_names) | {"__future__"}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(SRC.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _package_of(path: Path, module: str) -> str:
    return module if path.name == "__init__.py" else module.rpartition(".")[0]


def _resolve(node: ast.ImportFrom, package: str) -> str:
    if not node.level:
        return node.module or ""
    base = package.split(".")
    if node.level > 1:
        base = base[:-(node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


@functools.cache
def _modules() -> list[tuple[Path, str, ast.Module]]:
    return [(p, _module_name(p), ast.parse(p.read_text(encoding="utf-8"), str(p)))
            for p in sorted(SRC.rglob("*.py"))]


def _is_module(name: str) -> bool:
    parts = name.split(".")
    return (SRC.parent.joinpath(*parts).with_suffix(".py").is_file()
            or SRC.parent.joinpath(*parts, "__init__.py").is_file())


def _may_share_privates(importer: str, owner: str) -> bool:
    """The privacy rule of the module docstring: siblings of one subpackage only."""
    a, b = importer.rpartition(".")[0], owner.rpartition(".")[0]
    if _is_module(importer) and SRC.parent.joinpath(*importer.split("."), "__init__.py").is_file():
        a = importer  # a package's __init__ is part of that package
    if SRC.parent.joinpath(*owner.split("."), "__init__.py").is_file():
        b = owner
    return a == b and a != "magman"


def private_uses(modules=None) -> list[str]:
    """Every use of another module's private name: ``from m import _x`` and ``m._x``."""
    found = []
    for path, mod, tree in modules or _modules():
        pkg = _package_of(path, mod)
        aliases: dict[str, str] = {}  # local name -> magman module it is bound to
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                for a in node.names:
                    if a.name.startswith("magman"):
                        aliases[a.asname or a.name] = a.name if a.asname else a.name
            elif isinstance(node, ast.ImportFrom):
                src = _resolve(node, pkg)
                if not src.startswith("magman"):
                    continue
                for a in node.names:
                    full = f"{src}.{a.name}"
                    if _is_module(full):
                        aliases[a.asname or a.name] = full
                    elif (a.name.startswith("_") and not a.name.startswith("__")
                          and src != mod and not _may_share_privates(mod, src)):
                        found.append(f"{mod}:{node.lineno} from {src} import {a.name}")
        for node in ast.walk(tree):
            if not (isinstance(node, ast.Attribute) and node.attr.startswith("_")
                    and not node.attr.startswith("__")):
                continue
            chain, base = [node.attr], node.value
            while isinstance(base, ast.Attribute):
                chain.append(base.attr)
                base = base.value
            if not isinstance(base, ast.Name) or base.id not in aliases:
                continue
            owner = ".".join([aliases[base.id], *reversed(chain[1:])])
            if owner != mod and _is_module(owner) and not _may_share_privates(mod, owner):
                found.append(f"{mod}:{node.lineno} {owner}.{node.attr}")
    return found


def lazy_imports(modules=None) -> list[tuple[str, str, int]]:
    """Every import of magman or a third-party package inside a function body."""
    if modules is None:
        return _all_lazy_imports()
    return _lazy_imports(modules)


@functools.cache
def _all_lazy_imports() -> list[tuple[str, str, int]]:
    return _lazy_imports(_modules())


def _lazy_imports(modules) -> list[tuple[str, str, int]]:
    found = []
    for path, mod, tree in modules or _modules():
        pkg = _package_of(path, mod)
        stack: list[tuple[ast.AST, bool]] = [(tree, False)]
        while stack:
            node, in_function = stack.pop()
            if in_function and isinstance(node, ast.Import):
                found += [(mod, a.name, node.lineno) for a in node.names]
            elif in_function and isinstance(node, ast.ImportFrom):
                found.append((mod, _resolve(node, pkg), node.lineno))
            inner = in_function or isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef,
                                                     ast.Lambda))
            stack += [(c, inner) for c in ast.iter_child_nodes(node)]
    return sorted(x for x in found if x[1].split(".")[0] not in IGNORE_STDLIB)


def lazy_reason(importer: str, imported: str) -> str | None:
    for (who, what), why in LAZY_IMPORTS.items():
        if fnmatch.fnmatchcase(importer, who) and fnmatch.fnmatchcase(imported, what):
            return why
    return None


def test_import_linter_contracts_are_kept():
    pytest.importorskip("importlinter", reason="import-linter (dev extra) is not installed")
    proc = subprocess.run(
        [sys.executable, "-c", "import sys; from importlinter.cli import lint_imports_command;"
         " sys.exit(lint_imports_command())", "--no-cache"],
        cwd=ROOT, capture_output=True, text=True, timeout=300,
        env={**os.environ, "PYTHONPATH": os.pathsep.join(
            [str(SRC.parent), *filter(None, [os.environ.get("PYTHONPATH")])])})
    out = proc.stdout + proc.stderr
    if proc.returncode != 0:
        broken = out[out.find("Broken contracts"):] if "Broken contracts" in out else out
        pytest.fail(f"import-linter contracts broken (lint-imports):\n{broken}", pytrace=False)


def test_no_import_is_exempted_from_the_contracts():
    """The layers hold without exceptions: no contract lists ``ignored_imports``."""
    import tomllib

    contracts = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8")
                              )["tool"]["importlinter"]["contracts"]
    assert [c["name"] for c in contracts] == ["magman layers (docs/architecture.md)",
                                              "no import cycles between sibling modules"]
    assert {c["name"]: c.get("ignored_imports", []) for c in contracts} == \
        {c["name"]: [] for c in contracts}


def test_no_private_names_across_modules():
    bad = private_uses()
    assert not bad, "private names used across modules:\n" + "\n".join(bad)


def test_every_function_level_import_has_a_reason():
    missing = [f"{m}:{line} imports {what}" for m, what, line in lazy_imports()
               if lazy_reason(m, what) is None]
    assert not missing, ("function-level imports without an entry in LAZY_IMPORTS "
                         "(move them to module level, or add the reason):\n"
                         + "\n".join(missing))


def test_every_table_entry_is_used():
    used = {(who, what) for (who, what) in LAZY_IMPORTS
            if any(fnmatch.fnmatchcase(m, who) and fnmatch.fnmatchcase(i, what)
                   for m, i, _ in lazy_imports())}
    stale = sorted(set(LAZY_IMPORTS) - used)
    assert not stale, f"LAZY_IMPORTS entries that match no import any more: {stale}"


@pytest.mark.parametrize("module, absent", [
    ("magman.firmware", "numba"),      # FIRMWARE: the package alone loads no numba
    ("magman.scenario", "magman.surface"),  # the bowl's geometry only when a scenario checks
    ("magman.result", "matplotlib"),   # a result draws only when asked to
    ("magman.simulation", "matplotlib"),
    ("magman.simulation", "magman.firmware"),  # the C and PIL backends on first use only
])
def test_the_start_up_reasons_hold(module, absent):
    """What a start-up entry of LAZY_IMPORTS defers is really not imported with the module."""
    code = f"import sys, {module}; print({absent!r} in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120, check=True,
                         env={**os.environ, "PYTHONPATH": str(SRC.parent)}).stdout
    assert out.strip() == "False"


def test_the_walk_sees_what_it_guards():
    """The AST checks on a two-module fixture: a private import, an attribute, a lazy import."""
    a = ast.parse("import magman.params as p\n"
                  "from magman.schema import _hints\n"
                  "def f():\n    import cv2\n    from magman.outputs import write_atomic\n"
                  "    return p._private\n")
    mods = [(SRC / "zz_fixture.py", "magman.zz_fixture", a)]
    assert private_uses(mods) == ["magman.zz_fixture:2 from magman.schema import _hints",
                                  "magman.zz_fixture:6 magman.params._private"]
    assert [x[1] for x in lazy_imports(mods)] == ["cv2", "magman.outputs"]
    assert lazy_reason("magman.zz_fixture", "magman.outputs") is None


def test_old_import_paths_warn_and_give_the_moved_object():
    import magman.estimation
    import magman.firmware
    import magman.firmware.vectors
    import magman.firmware_vectors
    import magman.protocol
    import magman.protocol_device
    import magman.registry
    import magman.scenario
    import magman.step
    import magman.step_backends
    import magman.vision.render
    import magman.vision.samples

    for old, new, name in [(magman.registry, magman.scenario, "register_controller"),
                           (magman.registry, magman.estimation, "register_estimator"),
                           (magman.vision.render, magman.vision.samples, "render_samples"),
                           (magman.protocol, magman.protocol_device, "DeviceEndpoint"),
                           (magman.step, magman.step_backends, "make_control_step"),
                           (magman.firmware, magman.firmware_vectors, "write_vectors_c"),
                           (magman.firmware.vectors, magman.firmware_vectors,
                            "recorded_inputs")]:
        with pytest.warns(DeprecationWarning, match=name):
            assert getattr(old, name) is getattr(new, name)
    with pytest.raises(AttributeError):
        magman.registry.no_such_name  # noqa: B018 - the shim still refuses unknown names


def test_profile_plot_warns_and_draws_the_figure():
    pytest.importorskip("matplotlib")
    from magman.vision.correction import correction_profile

    with pytest.warns(DeprecationWarning, match="plot_correction"):
        fig = correction_profile(n=11).plot()
    assert fig.axes


def test_the_old_live_view_arguments_warn_and_still_open_a_view():
    """runtime and twin take the view from the interface layer; the old port forms warn."""
    import types

    from magman.runtime import run_session
    from magman.scenario import builtin_scenario
    from magman.twin import Twin

    sc = builtin_scenario("natural_oscillation")
    with pytest.warns(DeprecationWarning, match="open_view"), pytest.raises(ValueError):
        run_session(sc, "no-such-scheme://x", "null://", view_port=0)  # the URL fails first
    holder = types.SimpleNamespace(scenario=sc, view=None)
    urls = []
    with pytest.warns(DeprecationWarning, match="LiveView"):
        Twin.attach_view(holder, 0, announce=urls.append)
    try:
        assert urls == [holder.view.url] and holder.view.url.startswith("http://")
    finally:
        holder.view.close()
