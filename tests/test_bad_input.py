"""The cases of the outside review (issue 13), each through ``magman`` in-process.

Every case must end with exit code 2 and one line on stderr that names the key
or option (and, where the review found it missing, the value), no traceback,
and nothing written into ``--out``.  The property-based test in
``test_schema.py`` covers every key generically; these are the exact cases found
broken, kept so that each stays fixed.
"""

from __future__ import annotations

import pytest

from magman.cli import main
from magman.scenario import SCENARIO_DIR

SCENARIO_CASES = [
    ('[rates]\ncontrol_rate_hz = "270"\n', "rates.control_rate_hz", "'270'"),
    ('[rates]\nphysics_dt_s = "x"\n', "rates.physics_dt_s", "'x'"),
    ('[camera]\nrate_hz = "45"\n', "camera.rate_hz", "'45'"),
    ('[ball]\nmass_kg = "heavy"\n', "ball.mass_kg", "'heavy'"),
    ('[coils]\ncoefficient = "x"\n', "coils.coefficient", "'x'"),
    ('[controller.pid_y]\nkp = "x"\n', "controller.pid_y.kp", "'x'"),
    ('[estimator]\nkind = "observer"\npoles = ["a", "b"]\n', "estimator.poles", "'a'"),
    ("ball = 5\n", "ball", "5"),
    ("controller = 5\n", "controller", "5"),
    ("initial = 3\n", "initial", "3"),
    ("estimator = [1, 2]\n", "estimator", "[1, 2]"),
    ("duration_s = true\n", "duration_s", "True"),
    ("name = 5\n", "name", "5"),
    ("[initial]\npositions_m = [[20, 15]]\n", "initial.positions_m", "20"),
    ("[initial]\npositions_m = [[0.2, 0.0]]\n", "initial.positions_m", "0.2"),
    ("[initial]\npositions_m = [[0.01, 0.01], [0.01, 0.01]]\n", "initial.positions_m", "0.01"),
    ("[initial]\npositions_m = [[0.0, 0.0], [0.02, 0.0]]\n", "initial.positions_m", "0.02"),
    ("[camera]\nnoise_std_m = 0.3\n", "camera.noise_std_m", "0.3"),
    ('[sensor]\ndetector = "bogus"\n', "sensor.detector", "'bogus'"),
    ('[sensor]\nadd_processing_delay = "yes"\n', "sensor.add_processing_delay", "'yes'"),
    ('[camera]\nnoise_std_m = "x"\n', "camera.noise_std_m", "'x'"),
    ('[controller]\naxis_deg = "x"\n', "controller.axis_deg", "'x'"),
    ("duration_s = 99999\n", "duration_s", "99999"),
    ("", "s.toml", "empty"),
]


@pytest.mark.parametrize("text, key, value", SCENARIO_CASES, ids=[c[1] + ":" + c[2]
                                                                   for c in SCENARIO_CASES])
def test_scenario_case(text, key, value, tmp_path, capsys):
    f = tmp_path / "s.toml"
    f.write_text(text)
    out = tmp_path / "out"
    rc = main(["simulate", str(f), "--out", str(out)])
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert rc == 2 and len(lines) == 1 and "Traceback" not in err
    assert key in lines[0] and value in lines[0], lines[0]
    assert not out.exists()


def test_binary_scenario_file_names_the_file_not_the_codec(tmp_path, capsys):
    f = tmp_path / "s.toml"
    f.write_bytes(b"name = \"x\"\n\xff\xfe\x00\x81")
    rc = main(["simulate", str(f), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert rc == 2 and "s.toml" in err and "codec" not in err
    assert len(err.strip().splitlines()) == 1


def _afile(tmp_path):
    f = tmp_path / "afile"
    f.write_text("x")
    return str(f)


CLI_CASES = [
    (["simulate", str(SCENARIO_DIR / "natural_oscillation.toml"), "--out", "{afile}"], "--out"),
    (["surface", "design", "--plot", "{afile}/x.png"], "--plot"),
    (["surface", "export", "--out", "{tmp}/b.stl", "--pictures", "{afile}"], "--pictures"),
    (["demo", "--out", ""], "--out"),
    (["demo", "../../x", "--out", "{tmp}/o"], "'../../x'"),
    (["demo", "--seed", "-1", "--out", "{tmp}/o"], "--seed"),
    (["surface", "export", "--chord-tol", "1e-7", "--out", "{tmp}/b.stl"], "--chord-tol"),
]


@pytest.mark.parametrize("args, needle", CLI_CASES, ids=[c[1] for c in CLI_CASES])
def test_cli_case(args, needle, tmp_path, capsys):
    subs = {"afile": _afile(tmp_path), "tmp": str(tmp_path)}
    rc = main([a.format(**subs) for a in args])
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert rc == 2 and len(lines) == 1 and needle in lines[0] and "Traceback" not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile"]  # nothing written


@pytest.mark.slow
def test_independent_harness_finds_no_break():
    """benchmarks/bad_inputs.py: 200 fresh bad inputs (seed 1), none breaks the contract."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).parents[1] / "benchmarks" / "bad_inputs.py"
    spec = importlib.util.spec_from_file_location("bad_inputs", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    res = mod.run(200, seed=1)
    assert res["n_cases"] == 200 and res["n_broken"] == 0, res["failures"][:3]
