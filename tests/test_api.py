"""The Python API: a light ``import magman``, its exports, plugins, saved runs, --json records."""

import json
import os
import subprocess
import sys
import textwrap
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

import magman
from magman.params import ParameterError

SRC = str(Path(magman.__file__).resolve().parents[1])
RECORD_KEYS = {"scenario", "seed", "model", "version", "event", "event_time_s"}
TICKS = 54  # 0.2 s at 270 Hz: enough for several camera frames, fast


def _env(*paths):
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([*map(str, paths), SRC])
    return env


def _cli(args, *paths, cwd=None):
    return subprocess.run([sys.executable, "-m", "magman.cli", *args], capture_output=True,
                          text=True, env=_env(*paths), cwd=cwd, timeout=600)


# -- a light import -------------------------------------------------------------------

def test_import_magman_loads_no_heavy_library():
    code = ("import sys, magman; print(magman.__version__); "
            "print(sorted(m for m in ('numpy', 'numba', 'scipy', 'matplotlib', 'cv2', "
            "'trimesh', 'pyarrow') if m in sys.modules))")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       env=_env(), timeout=60)
    version, loaded = p.stdout.splitlines()
    assert p.returncode == 0 and loaded == "[]"
    from magman._version import __version__
    assert version == __version__


def test_every_export_resolves_to_its_definition():
    import importlib

    assert set(magman.__all__) == {"__version__", *magman._EXPORTS}
    for name, module in magman._EXPORTS.items():
        assert getattr(magman, name) is getattr(importlib.import_module(module), name), name
    assert set(magman.__all__) <= set(dir(magman))
    with pytest.raises(AttributeError, match="no_such_thing"):
        magman.no_such_thing  # noqa: B018


def test_py_typed_ships_with_the_package():
    assert (Path(magman.__file__).parent / "py.typed").is_file()


def test_matplotlib_backend_is_left_alone():
    code = ("import matplotlib; matplotlib.use('pdf'); import magman, magman.plotting; "
            "print(matplotlib.get_backend())")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       env=_env(), timeout=120)
    assert p.returncode == 0 and p.stdout.strip() == "pdf", p.stderr


def test_no_module_calls_matplotlib_use_or_pyplot():
    offenders = []
    for path in Path(magman.__file__).parent.rglob("*.py"):
        text = path.read_text()
        if "matplotlib.use(" in text or "import matplotlib.pyplot" in text:
            offenders.append(str(path))
    assert offenders == []


# -- a controller and an estimator defined outside the package ------------------------

@dataclass(frozen=True)
class _PushConfig:
    force_n: tuple[float, float] = (0.004, -0.002)


class ConstantPush(magman.Controller):
    """The same force on every ball, every tick: its trace in the result is unmistakable."""

    name = "test_constant_push"
    Config = _PushConfig
    calls = 0

    def reset(self):
        pass

    def compute(self, t, estimate):
        type(self).calls += 1
        return np.tile(np.asarray(self.config.force_n, dtype=float), (estimate.shape[0], 1))


@pytest.fixture
def push_registered():
    magman.register_controller(ConstantPush)
    ConstantPush.calls = 0
    yield ConstantPush
    magman.CONTROLLERS.unregister(ConstantPush.name)


def test_registered_controller_runs_through_simulate(push_registered):
    sc = magman.scenario_from_dict({"duration_s": TICKS / 270.0, "controller": {
        "kind": "test_constant_push", "force_n": [0.004, -0.002]}})
    r = magman.simulate(sc)
    assert push_registered.calls == TICKS
    # what the allocation was asked for is exactly what the outside controller returned
    assert np.array_equal(r.force_desired, np.tile([0.004, -0.002], (TICKS, 1, 1)))
    assert sc.to_dict()["controller"]["kind"] == "test_constant_push"


def test_registered_controller_is_named_by_the_batched_loop(push_registered):
    """No compiled law: compile() names what it lacks; simulate_batch runs it tick by tick."""
    from magman.compiled import compile as compile_model

    sc = magman.scenario_from_dict({"duration_s": TICKS / 270.0, "controller": {
        "kind": "test_constant_push", "force_n": [0.004, -0.002]}})
    with pytest.raises(magman.ParameterError,
                       match=r"controller.kind = 'test_constant_push': ConstantPush has no "
                             r"compiled law"):
        compile_model(sc)
    res = magman.simulate_batch([sc])
    assert res.batched == [] and "no compiled law" in res.fallback[0]
    assert np.array_equal(res[0].force_desired, np.tile([0.004, -0.002], (TICKS, 1, 1)))


def test_registry_refuses_what_it_cannot_run(push_registered):
    class Other(ConstantPush):
        pass

    with pytest.raises(ParameterError, match="already taken"):
        magman.register_controller(Other)  # same name, another class
    magman.register_controller(ConstantPush)  # the same class again: fine
    with pytest.raises(ParameterError, match="must subclass"):
        magman.register_controller(dict, "a_dict")
    with pytest.raises(ParameterError, match="name"):
        magman.register_controller(type("NoName", (magman.Controller,), {}))
    with pytest.raises(ParameterError, match="controller.kind"):
        magman.scenario_from_dict({"controller": {"kind": "never_registered"}})


class HeldCopy(magman.HeldMeasurement):
    """An outside estimator (the held measurement under another name)."""

    name = "test_held_copy"
    made = 0

    def __init__(self, model):
        super().__init__(model)
        type(self).made += 1


def test_registered_estimator_runs_through_simulate():
    magman.register_estimator(HeldCopy)
    try:
        HeldCopy.made = 0
        sc = magman.scenario_from_dict({"duration_s": TICKS / 270.0,
                                        "estimator": {"kind": "test_held_copy"}})
        r = magman.simulate(sc)
    finally:
        magman.ESTIMATORS.unregister(HeldCopy.name)
    assert HeldCopy.made == 1
    seen = np.all(np.isfinite(r.measured[:, 0]), axis=1)
    assert seen.sum() > 5
    # a held measurement: the estimate is the newest delivered camera position
    assert np.array_equal(r.estimates[seen, 0, :2], r.measured[seen, 0])


_PLUGIN = '''
from dataclasses import dataclass

import numpy as np

import magman


@dataclass(frozen=True)
class Config:
    force_n: float = 0.003


class PushX(magman.Controller):
    name = "plugin_push_x"
    Config = Config

    def reset(self):
        pass

    def compute(self, t, estimate):
        f = np.zeros((estimate.shape[0], 2))
        f[:, 0] = self.config.force_n
        return f
'''


def _plugin_files(tmp_path, register_in_code):
    (tmp_path / "outside_plugin.py").write_text(
        _PLUGIN + ("\nmagman.register_controller(PushX)\n" if register_in_code else ""))
    scen = tmp_path / "push.toml"
    scen.write_text(textwrap.dedent(f"""\
        name = "plugin_push"
        duration_s = {TICKS / 270.0}
        seed = 7
        [controller]
        kind = "plugin_push_x"
        force_n = 0.002
        """))
    return scen


def _check_plugin_run(p, out):
    assert p.returncode == 0, p.stderr
    rec = json.loads(p.stdout)
    assert RECORD_KEYS <= set(rec) and rec["scenario"] == "plugin_push" and rec["seed"] == 7
    with np.load(out / "series.npz") as z:
        assert np.array_equal(z["force_desired"], np.tile([0.002, 0.0], (TICKS, 1, 1)))


def test_cli_plugin_option_registers_an_outside_controller(tmp_path):
    scen = _plugin_files(tmp_path, register_in_code=True)
    out = tmp_path / "run"
    p = _cli(["simulate", str(scen), "--plugin", str(tmp_path / "outside_plugin.py"),
              "--no-plots", "--out", str(out), "--json"])
    _check_plugin_run(p, out)


def test_cli_finds_an_installed_entry_point(tmp_path):
    scen = _plugin_files(tmp_path, register_in_code=False)
    dist = tmp_path / "outside_plugin-1.0.dist-info"  # what pip writes for an installed plugin
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: outside-plugin\nVersion: 1.0\n")
    (dist / "entry_points.txt").write_text(
        "[magman.controllers]\nplugin_push_x = outside_plugin:PushX\n")
    out = tmp_path / "run"
    p = _cli(["simulate", str(scen), "--no-plots", "--out", str(out), "--json"], tmp_path)
    _check_plugin_run(p, out)


def test_cli_bad_plugin_is_one_line_exit_2(tmp_path):
    out = tmp_path / "never"
    p = _cli(["demo", "--plugin", "no_such_plugin_module", "--out", str(out)])
    assert p.returncode == 2 and "no_such_plugin_module" in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1 and not out.exists()


# -- saved runs and --json records -------------------------------------------------------

@pytest.fixture(scope="module")
def short_run():
    sc = magman.builtin_scenario("natural_oscillation").replace(duration_s=TICKS / 270.0)
    return magman.simulate(sc)


def test_save_run_round_trip(short_run, tmp_path):
    paths = magman.save_run(short_run, tmp_path)
    rec, series = magman.load_run(tmp_path)
    assert RECORD_KEYS <= set(rec) and rec["version"] == magman.__version__
    # the recorded scenario is a scenario file that rebuilds the run's scenario exactly
    assert magman.scenario_from_dict(rec["scenario_config"]) == short_run.scenario
    for name in ("t", "positions", "velocities", "estimates", "measured", "force_desired",
                 "force_plant", "activations"):
        assert np.array_equal(series[name], getattr(short_run, name), equal_nan=True), name
    i_max = short_run.scenario.platform.coils.i_max_a
    assert np.array_equal(series["coil_currents_a"], short_run.activations * i_max)
    if "parquet" in paths:
        import pyarrow.parquet as pq

        table = pq.read_table(paths["parquet"])
        assert table.num_rows == TICKS
        assert np.array_equal(table.column("positions_b0_x").to_numpy(),
                              short_run.positions[:, 0, 0])


def test_record_names_what_was_run(short_run):
    rec = magman.run_record(short_run)
    sc = short_run.scenario
    assert (rec["scenario"], rec["seed"], rec["model"]) == (sc.name, sc.seed, sc.model)
    assert rec["time_to_steady_s"] == short_run.metrics().to_dict()["time_to_steady_s"]
    assert "excluding start-up" in rec["realtime_factor_measures"]
    json.dumps(rec, allow_nan=False)  # strict JSON: no NaN


def test_json_outputs_are_records(tmp_path):
    p = _cli(["demo", "--list", "--json"])
    listing = json.loads(p.stdout)
    assert p.returncode == 0 and "version" in listing
    assert {s["name"] for s in listing["scenarios"]} == set(magman.builtin_scenario_names())
    out = tmp_path / "run"
    p = _cli(["demo", "--duration", str(TICKS / 270.0), "--no-plots", "--out", str(out),
              "--json"])
    rec = json.loads(p.stdout)
    assert p.returncode == 0 and RECORD_KEYS <= set(rec) and "y_rms_m" in rec
    saved = json.loads((out / "metrics.json").read_text())
    assert RECORD_KEYS <= set(saved) and saved["scenario_config"]["name"] == rec["scenario"]
    assert {k: saved[k] for k in RECORD_KEYS} == {k: rec[k] for k in RECORD_KEYS}


def test_no_module_imports_from_the_cli_commands():
    """The CLI only parses and calls the library: nothing else imports ``magman.commands``."""
    import ast

    pkg = Path(magman.__file__).parent
    offenders = []
    for path in pkg.rglob("*.py"):
        rel = path.relative_to(pkg.parent).with_suffix("")
        if rel.parts[:2] == ("magman", "commands") or rel.parts == ("magman", "cli"):
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            names = []
            if isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
                if node.module == "magman":
                    names += [f"magman.{a.name}" for a in node.names]
            elif isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            if any(n == "magman.commands" or n.startswith("magman.commands.") for n in names):
                offenders.append(str(rel))
    assert offenders == []
