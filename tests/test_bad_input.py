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


# -- the cases of the second outside review (issue: exit 0 on bad input, 10 of 448) -----------

_SWEEP = 'scenario = "natural_oscillation"\nduration_s = 0.3\n'
SWEEP_CASES = [
    ('success = { metric = "nope", max = 1.0 }\n', "success.metric", "'nope'"),
    ('metrics = ["y_rms_m", "y_rms"]\n', "metrics", "'y_rms'"),
    ('marks = { "plant.frictionb" = 0.1 }\n[grid]\n"plant.friction_b" = [0.1, 0.2]\n',
     "marks", "'plant.frictionb'"),
    ("[grid]\n", "grid", "[grid]"),
    ('[grid]\n"plant.friction_b" = [0.1, "x"]\n', "plant.friction_b", "'x'"),
    ('[random]\nn = 3\n"plant.friction_b" = { uniform = [-1.0, 0.1] }\n', "plant.friction_b",
     "-1.0"),
]


@pytest.mark.parametrize("text, key, value", SWEEP_CASES, ids=[c[1] + ":" + c[2]
                                                                for c in SWEEP_CASES])
def test_sweep_spec_case(text, key, value, tmp_path, capsys):
    f = tmp_path / "spec.toml"
    f.write_text(_SWEEP + text)
    out = tmp_path / "out"
    rc = main(["sweep", str(f), "--out", str(out), "--scheduler", "local"])
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert rc == 2 and len(lines) == 1 and "Traceback" not in err, err
    assert key in lines[0] and value in lines[0], lines[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["spec.toml"]  # nothing written


def test_odd_coil_array_is_refused(tmp_path, capsys):
    # the platform is built of modules of 2 x 2 coils (Sec 1.3): no array has 3 columns
    f = tmp_path / "s.toml"
    f.write_text("[coils]\ncols = 3\n")
    rc = main(["simulate", str(f), "--out", str(tmp_path / "out")])
    line = capsys.readouterr().err.strip()
    assert rc == 2 and "\n" not in line and "coils.cols = 3" in line and "2 x 2" in line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.toml"]


def test_shipped_scenarios_use_even_arrays():
    import tomllib

    for f in SCENARIO_DIR.glob("*.toml"):
        coils = tomllib.loads(f.read_text()).get("coils", {})
        assert coils.get("rows", 4) % 2 == 0 and coils.get("cols", 4) % 2 == 0, f.name


CLI_CASES_2 = [
    (["vision", "calibrate", "--synthetic", "--image-size", "0x0", "--out", "{tmp}/c.json"],
     "--image-size", "0x0"),
    (["vision", "calibrate", "--synthetic", "--image-size", "abc", "--out", "{tmp}/c.json"],
     "--image-size", "abc"),
    (["vision", "calibrate", "--synthetic", "--image-size", "640x480", "--out",
      "{tmp}/c.json"], "--image-size", "640x480"),
    (["vision", "calibrate", "--points", "{afile}", "--image-size", "0x480", "--out",
      "{tmp}/c.json"], "--image-size", "0x480"),
    (["demo", "--speed", "2", "--out", "{tmp}/o"], "--speed", "2"),
    (["surface", "export", "--pictures", "/proc/nope", "--out", "{tmp}/o/bowl.stl"],
     "--pictures", "/proc/nope"),
    (["connector", "export", "--pictures", "/proc/nope", "--out", "{tmp}/o/c.stl"],
     "--pictures", "/proc/nope"),
    (["run", "natural_oscillation", "--twin", "[::1:7700", "--duration", "1"], "--twin",
     "[::1:7700"),
    (["vision", "detect", "{tmp}", "--calibration", "{afile}", "--ball-radius", "15"],
     "--ball-radius", "0.015 m"),
]


@pytest.mark.parametrize("args, option, value", CLI_CASES_2, ids=[c[1] + ":" + c[2]
                                                                   for c in CLI_CASES_2])
def test_cli_case_2(args, option, value, tmp_path, capsys):
    subs = {"afile": _afile(tmp_path), "tmp": str(tmp_path)}
    rc = main([a.format(**subs) for a in args])
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert rc == 2 and len(lines) == 1 and "Traceback" not in err, err
    assert option in lines[0] and value in lines[0] and "Errno" not in lines[0], lines[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile"]  # nothing written


# surface/connector: the message names the option typed, never the internal key
TYPED_CASES = [
    (["surface", "export", "--thickness", "-0.002"], "--thickness", "-0.002"),
    (["surface", "export", "--min-wall", "0"], "--min-wall", "0"),
    (["surface", "export", "--density", "0"], "--density", "0"),
    (["surface", "export", "--hole-diameter", "0.2"], "--hole-diameter", "0.2"),
    (["surface", "export", "--base-radius", "0.2"], "--base-radius", "0.2"),
    (["surface", "export", "--hole-depth", "0.05"], "--hole-depth", "0.05"),
    (["surface", "export", "--hole-segments", "3"], "--hole-segments", "3"),
    (["surface", "export", "--flat-radius", "0.2"], "--flat-radius", "0.2"),
    (["surface", "design", "--alpha-max", "95"], "--alpha-max", "95"),
    (["surface", "design", "--ball-radius", "15"], "--ball-radius", "did you mean 0.015 m"),
    (["connector", "export", "--peg-diameter", "0.01"], "--peg-diameter", "0.01"),
    (["connector", "export", "--link-width", "0.005"], "--link-width", "0.005"),
    (["connector", "export", "--peg-length", "0"], "--peg-length", "0"),
]


@pytest.mark.parametrize("args, option, value", TYPED_CASES, ids=[c[1] for c in TYPED_CASES])
def test_surface_and_connector_name_the_option_typed(args, option, value, tmp_path, capsys):
    out = ["--out", str(tmp_path / "o" / "part.stl")] if args[1] == "export" else []
    rc = main([*args, *out])
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert rc == 2 and len(lines) == 1, err
    assert option in lines[0] and value in lines[0], lines[0]
    for internal in ("fabrication.", "connector.", "surface.", "_m ", "_m=", "_deg"):
        assert internal not in lines[0], lines[0]
    assert not (tmp_path / "o").exists()
