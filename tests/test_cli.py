"""The command line: JSON output, figures, one-line errors with exit code 2, a light start."""

import json
import subprocess
import sys

import pytest

from magman._version import __version__
from magman.cli import main


def _run(args, capsys):
    rc = main(args)
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_surface_design_json(capsys):
    rc, out, _ = _run(["surface", "design", "--json"], capsys)
    d = json.loads(out)
    assert rc == 0
    for key in ("flat_radius_m", "build_radius_m", "side_radius_m", "max_slope_deg",
                "v_max_m_s"):
        assert key in d
    assert abs(d["side_radius_m"] - 0.1045) < 0.0005


def test_surface_design_plot(tmp_path, capsys):
    f = tmp_path / "new" / "fig21.png"
    rc, out, _ = _run(["surface", "design", "--plot", str(f)], capsys)
    assert rc == 0 and f.stat().st_size > 10_000 and "r_s" in out


@pytest.mark.parametrize("args, needle", [
    (["surface", "design", "--alpha-max", "90"], "--alpha-max"),  # as typed, not alpha_max_deg
    (["surface", "design", "--flat-radius", "0.2"], "--flat-radius"),
    (["surface", "design", "--alpha-max", "abc"], "--alpha-max"),
    (["demo", "--seed", "-1"], "--seed"),
    (["demo", "../../x"], "'../../x'"),
    (["demo", "--out", "  "], "--out must name a folder, got '  '"),  # the value as given
    (["demo", "--duration", "99999"], "--duration"),
    (["surface", "export", "--chord-tol", "1e-7"], "--chord-tol"),
])
def test_bad_input_exit_2_one_line(args, needle, capsys):
    rc, _, err = _run(args, capsys)
    assert rc == 2
    assert needle in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_bad_scenario_exit_2_in_a_real_process(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text("[ball]\nmass_kg = 'heavy'\n")
    p = subprocess.run([sys.executable, "-m", "magman.cli", "simulate", str(f), "--out",
                        str(tmp_path / "out")], capture_output=True, text=True)
    assert p.returncode == 2
    assert "ball.mass_kg" in p.stderr and len(p.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("args, option", [
    (["simulate", "{scenario}", "--out", "{file}"], "--out"),
    (["demo", "--out", ""], "--out"),
    (["surface", "design", "--plot", "{file}/x.png"], "--plot"),
    (["surface", "export", "--out", "{tmp}/b.stl", "--pictures", "{file}"], "--pictures"),
    (["surface", "export", "--out", "{file}/b.stl"], "--out"),
    (["connector", "export", "--out", "{tmp}/c.stl", "--pictures", "{file}"], "--pictures"),
    (["figures", "model", "--out", "{file}"], "--out"),
])
def test_output_paths_are_checked_before_the_work(args, option, tmp_path, capsys):
    from magman.scenario import SCENARIO_DIR

    afile = tmp_path / "afile"
    afile.write_text("x")
    subs = {"scenario": str(SCENARIO_DIR / "natural_oscillation.toml"), "file": str(afile),
            "tmp": str(tmp_path)}
    rc, out, err = _run([a.format(**subs) for a in args], capsys)
    assert rc == 2 and option in err and len(err.strip().splitlines()) == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile"]  # nothing written


def test_simulate_json_and_files(tmp_path, capsys):
    from magman.scenario import SCENARIO_DIR

    rc, out, _ = _run(["simulate", str(SCENARIO_DIR / "natural_oscillation.toml"), "--duration",
                       "3", "--out", str(tmp_path), "--json"], capsys)
    m = json.loads(out)
    assert rc == 0 and "time_to_steady_s" in m and "y_rms_m" in m
    assert (m["scenario"], m["seed"], m["model"], m["version"], m["event"]) == (
        "natural_oscillation", 1, "simplified", __version__, None)
    assert (tmp_path / "metrics.json").is_file()
    assert len(list(tmp_path.glob("*.png"))) == 5


def test_a_run_that_ends_in_an_event_says_so_and_exits_1(tmp_path, capsys):
    # Launched outward at 2 m/s from 80 mm, the ball passes the edge (centre's
    # rho_max ~ 96 mm) within ~10 ms: no controller force of <= 0.7 N can stop it.
    f = tmp_path / "leave.toml"
    f.write_text("duration_s = 1.0\n[initial]\npositions_m = [[0.08, 0.0]]\n"
                 "velocities_m_s = [[2.0, 0.0]]\n")
    rc, out, _ = _run(["simulate", str(f), "--out", str(tmp_path / "o"), "--json",
                       "--no-plots"], capsys)
    m = json.loads(out)
    assert rc == 1 and m["event"] == "left_surface" and 0 < m["event_time_s"] < 0.1


def test_version_and_light_help():
    code = ("import sys; from magman.cli import main; rc = main(['--help']); "
            "print(rc, sorted(m for m in ('numpy', 'numba', 'cv2', 'scipy') if m in sys.modules))")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert p.stdout.strip().splitlines()[-1] == "0 []"
    assert "example: magman" in p.stdout and "shipped scenarios: " in p.stdout
    p = subprocess.run([sys.executable, "-m", "magman.cli", "--version"], capture_output=True,
                       text=True)
    assert p.returncode == 0 and p.stdout.strip() == f"magman {__version__}"


def test_a_profiler_gets_its_data_though_the_command_may_exit_at_once(tmp_path):
    """Bad input leaves at once (os._exit), but not under a profiler: cProfile writes its file."""
    prof = tmp_path / "run.prof"
    p = subprocess.run([sys.executable, "-m", "cProfile", "-o", str(prof), "-m", "magman.cli",
                        "simulate", "natural_oscillation", "--duration", "nope"],
                       capture_output=True, text=True)
    assert "error: argument --duration" in p.stderr  # (cProfile's own exit code is 0)
    assert prof.is_file() and prof.stat().st_size > 0


@pytest.mark.parametrize("cmd", [["surface"], ["surface", "design"], ["surface", "export"],
                                 ["connector", "export"], ["simulate"], ["demo"],
                                 ["figures", "model"]])
def test_every_help_has_an_example_and_the_scenario_folder(cmd, capsys):
    from magman.scenario import SCENARIO_DIR

    rc, out, _ = _run([*cmd, "--help"], capsys)
    assert rc == 0 and f"example: magman {cmd[0]}" in out
    assert f"shipped scenarios: {SCENARIO_DIR.resolve()}" in out


def test_demo_list_json_is_one_object(capsys):
    from magman.scenario import SCENARIO_DIR

    rc, out, _ = _run(["demo", "--list", "--json"], capsys)
    d = json.loads(out)
    assert rc == 0 and d["folder"] == str(SCENARIO_DIR.resolve())
    assert "natural_oscillation" in [s["name"] for s in d["scenarios"]]
    rc, out, _ = _run(["demo", "--list"], capsys)
    assert str(SCENARIO_DIR.resolve()) in out


def test_connector_options_come_from_its_dataclass(tmp_path, capsys):
    from dataclasses import fields

    from magman.fabrication.connector import ConnectorParams

    rc, out, _ = _run(["connector", "export", "--help"], capsys)
    scalar = [f.name for f in fields(ConnectorParams) if f.name not in ("build_volume_m",
                                                                        "opposite")]
    for name in scalar:
        opt = "--" + name.removesuffix("_kg_m3").removesuffix("_m").replace("_", "-")
        assert opt in out, opt
    f = tmp_path / "c.stl"
    rc, out, _ = _run(["connector", "export", "--out", str(f), "--link-length", "0.04",
                       "--same-side", "--json"], capsys)
    d = json.loads(out)
    assert rc == 0 and d["connector"]["link_length_m"] == 0.04
    assert d["connector"]["opposite"] is False


@pytest.mark.parametrize("argv, out", [
    (["figures", "model"], "out"),
    (["surface", "export"], "out/bowl.stl"),
    (["connector", "export"], "out/connector.stl"),
    (["demo"], "out"),
    (["simulate", "x.toml"], "out"),
])
def test_file_writing_commands_default_to_out(argv, out):
    from magman.cli import build_parser

    assert build_parser(argv).parse_args(argv).out == out


@pytest.mark.parametrize("option, value", [
    ("--duration", "0"), ("--duration", "-1"), ("--duration", "nan"), ("--duration", "inf"),
    ("--seed", "-1"), ("--seed", "1.5"), ("--speed", "0"), ("--view", "-3"),
])
def test_option_types_refuse_values_outside_their_range(option, value, capsys, tmp_path):
    out = tmp_path / "out"
    rc, _, err = _run(["demo", option, value, "--out", str(out), "--no-plots"], capsys)
    lines = err.strip().splitlines()
    assert rc == 2 and len(lines) == 1 and option in lines[0] and value in lines[0]
    assert not out.exists()


@pytest.mark.parametrize("args", [
    ["surface", "design", "--json"],
    ["connector", "export", "--json"],
    ["demo", "--list", "--json"],
    ["demo", "--duration", "0.5", "--no-plots", "--json"],
])
def test_every_json_record_names_scenario_seed_model_and_version(args, capsys, tmp_path):
    from magman._version import __version__

    extra = ["--out", str(tmp_path / ("x.stl" if "connector" in args else "out"))] \
        if args[0] in ("connector", "demo") and "--list" not in args else []
    rc, out, _ = _run(args + extra, capsys)
    d = json.loads(out)
    assert rc == 0 and {"scenario", "seed", "model", "version"} <= set(d)
    assert d["version"] == __version__
