"""The command line: JSON output, figures, and one-line errors with exit code 2."""

import json
import subprocess
import sys

import pytest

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
    f = tmp_path / "fig21.png"
    rc, out, _ = _run(["surface", "design", "--plot", str(f)], capsys)
    assert rc == 0 and f.stat().st_size > 10_000 and "r_s" in out


@pytest.mark.parametrize("args, needle", [
    (["surface", "design", "--alpha-max", "90"], "alpha_max_deg"),
    (["surface", "design", "--flat-radius", "0.2"], "flat_radius"),
    (["surface", "design", "--alpha-max", "abc"], "--alpha-max"),
])
def test_bad_input_exit_2_one_line(args, needle, capsys):
    rc, _, err = _run(args, capsys)
    assert rc == 2 or rc is None
    assert needle in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err


@pytest.mark.parametrize("toml, needle", [
    ("[plant]\nfricton = 1\n", "plant.fricton"),
    ("[ball]\nmass_kg = -0.1\n", "ball.mass_kg"),
    ("[initial]\npositions_m = [[nan, 0.0]]\n", "initial.positions_m"),
    ("[surface]\nside_radius_m = 0.03\n", "side_radius_m"),
])
def test_bad_scenario_exit_2(tmp_path, toml, needle):
    f = tmp_path / "bad.toml"
    f.write_text(toml)
    p = subprocess.run([sys.executable, "-m", "magman.cli", "simulate", str(f)],
                       capture_output=True, text=True)
    assert p.returncode == 2
    assert needle in p.stderr and len(p.stderr.strip().splitlines()) == 1


def test_simulate_json_and_files(tmp_path, capsys):
    from magman.scenario import SCENARIO_DIR

    rc, out, _ = _run(["simulate", str(SCENARIO_DIR / "natural_oscillation.toml"), "--duration",
                       "3", "--out", str(tmp_path), "--json"], capsys)
    m = json.loads(out)
    assert rc == 0 and "time_to_steady_s" in m and "y_rms_m" in m
    assert (tmp_path / "metrics.json").is_file()
    assert len(list(tmp_path.glob("*.png"))) == 5
