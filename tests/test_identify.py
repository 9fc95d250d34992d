"""magman identify (issue 22) on simulated logs: the plant it runs, what it recovers, what it
refuses.

The twin's own recordings (the truth the project never sees, a runtime recording it)
are in tests/test_identify_twin.py.  Here the logs come from ``simulate()``, with the
plant's values drawn and *different from the scenario the log embeds* (the loop's
controller assumed the shipped values), so that nothing can be read off the log's own
scenario: what identification gets right, it got from the measurements.
"""

from __future__ import annotations

import dataclasses
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from magman.dynamics import PlantSpec, make_model
from magman.identify import identify
from magman.identify.recordings import read_recording
from magman.identify.shooting import Shooter, hermite, plant_values
from magman.log_reader import log_arrays
from magman.recording import Recorder, scenario_table
from magman.scenario import builtin_scenario, load_scenario, scenario_from_dict
from magman.simulation import simulate

ROOT = Path(__file__).resolve().parents[1]

TRUTH = {"tilt_deg": 0.83, "tilt_azimuth_deg": 212.0, "coil_coefficient_factor": 1.08,
         "friction_b": 0.155}
"""The plant of the simulated platform; the log's scenario says 0.5 deg at 30 deg, 0.9, 0.1."""
CAMERA = {"noise_std_m": 4.5e-4, "delay_samples": 2}


def _with(scenario, plant=None, camera=None, **kw):
    p = scenario.platform
    return scenario.replace(platform=dataclasses.replace(
        p, plant=dataclasses.replace(p.plant, **(plant or {})),
        camera=dataclasses.replace(p.camera, **(camera or {}))), **kw)


def simulated_log(path: Path, plant: dict, scenario=None, duration_s: float = 40.0) -> Path:
    """A recording of ``scenario`` (default: the shipped natural oscillation, with CAMERA)
    whose plant has the values ``plant``; the log embeds ``scenario`` itself."""
    assumed = scenario or _with(builtin_scenario("natural_oscillation"), camera=CAMERA,
                                duration_s=duration_s, seed=11)
    truth = _with(assumed, plant=plant)
    plant_model = make_model("simplified", PlantSpec.from_platform(truth.platform))
    rec = Recorder(path, assumed)
    simulate(assumed, plant_model=plant_model, recorder=rec)
    rec.close()
    return path


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "magman.cli", "identify", *args],
                          capture_output=True, text=True, timeout=600,
                          env={"PYTHONPATH": str(ROOT / "src"), "PATH": "/usr/bin:/bin"})


@pytest.fixture(scope="module")
def drawn(tmp_path_factory) -> tuple[Path, dict, Path]:
    """The 40 s log of the drawn platform and ``magman identify --json``'s report on it."""
    d = tmp_path_factory.mktemp("identify")
    log = simulated_log(d / "run.mcap", TRUTH)
    r = run_cli(str(log), "--out", str(d / "id"), "--json")
    assert r.returncode == 0, r.stderr
    return log, json.loads(r.stdout), d / "id"


def test_the_windows_run_the_simulated_plant_itself(drawn):
    """From the log's true state, the shooter's plant is simulate()'s, to rounding."""
    log = drawn[0]
    rec = read_recording(log)
    a = log_arrays(log)
    sh = Shooter(rec.scenario, rec.command_t_s, rec.activations, rec.command_t_s[0],
                 rec.t_s[-1])
    k0, n = 2000, 540
    x0 = np.concatenate([a["truth_positions_m"][k0, :, :2],
                         a["truth_velocities_m_s"][k0, :, :2]], axis=1)
    values = np.array([plant_values(_with(rec.scenario, plant=TRUTH).platform.plant)])
    out = sh.run(values, np.array([k0]), np.array([n]), x0[None])
    err = np.abs(out[0, :, :, :2] - a["truth_positions_m"][k0:k0 + n + 1, :, :2]).max()
    assert err < 1e-12  # the same compiled plant; 2 s of integration differ by rounding only


def test_hermite_is_exact_for_a_cubic():
    """The interpolant of position and velocity at the ticks reproduces any cubic exactly."""
    dt = 1 / 270
    t = np.arange(11) * dt
    c = np.array([0.01, -0.3, 2.0, 40.0])
    pos = np.polyval(c[::-1], t)
    vel = np.polyval(np.polyder(c[::-1]), t)
    states = np.zeros((11, 1, 4))
    states[:, 0, 0], states[:, 0, 2] = pos, vel
    states[:, 0, 1], states[:, 0, 3] = -pos, -vel
    q = np.linspace(0, 10 * dt, 77)
    got = hermite(states, dt, q)
    assert np.abs(got[:, 0, 0] - np.polyval(c[::-1], q)).max() < 1e-15
    assert np.abs(got[:, 0, 1] + np.polyval(c[::-1], q)).max() < 1e-15


def test_each_command_drives_the_control_tick_nearest_to_it():
    """A runtime stamps its ticks when it wakes, some 10-100 us either side of k dt: each
    command still holds from its own tick (the command in force at each tick would hold
    every late one back a whole period, an actuation delay the fit then absorbs)."""
    from magman.coilfield import activation_to_weight
    from magman.identify.shooting import command_phase

    sc = builtin_scenario("natural_oscillation")
    dt = 1.0 / sc.platform.rates.control_rate_hz
    n = 400
    rng = np.random.default_rng(5)
    jitter = rng.uniform(-80e-6, 80e-6, n)
    t_cmd = 0.3 + dt * np.arange(n) + jitter
    act = np.zeros((n, sc.platform.coils.n_coils))
    act[:, 3] = np.linspace(0.05, 0.95, n)  # every command tells itself apart
    sh = Shooter(sc, t_cmd, act, float(t_cmd[0]), float(t_cmd[-1]))
    want = activation_to_weight(act, sc.platform.coils)
    np.testing.assert_array_equal(sh.weights[:n], want)
    # the grid sits on the commands' own schedule, not on the first one's jitter
    assert abs(sh.grid_t[0] - (0.3 + np.median(jitter))) < 1e-9
    assert command_phase(t_cmd, dt) == pytest.approx(np.median(jitter - jitter[0]), abs=1e-12)


def test_the_jacobian_is_the_central_difference_of_the_residuals(drawn):
    """The batched Jacobian (every perturbed member in one call) equals, column by column,
    the central difference of the residual function with the same steps, to rounding."""
    from magman.identify.fit import GLOBAL, STATE_STEP, STEP, Problem
    from magman.identify.windows import cut

    rec = read_recording(drawn[0])
    sh = Shooter(rec.scenario, rec.command_t_s, rec.activations, rec.command_t_s[0],
                 rec.t_s[-1] + 0.5)
    fit_w, _ = cut([rec], [sh], 2.0)
    free = ("tilt_x", "tilt_y", "coil", "friction", "offset")
    prob = Problem([rec], [sh], fit_w[:3], free)
    z = prob.z0()
    z[:4] = [0.5, -0.3, 1.05, 0.12]  # away from the start: no column is special
    J = prob.jacobian(z)
    steps = [STEP[GLOBAL.index(k)] for k in free] + [STATE_STEP[j % 4] for j in range(8)]
    for c, h in enumerate(steps):
        e = np.zeros_like(z)
        e[c] = h
        d = (prob.residuals(z + e) - prob.residuals(z - e)) / (2 * h)
        assert np.abs(J[:, c] - d).max() <= 1e-9 * np.abs(d).max(), (c, free[c] if c < 5 else c)


def test_the_drawn_platform_is_recovered_within_the_issue_tolerances(drawn):
    log, report, out = drawn
    e = {k: v["value"] for k, v in report["estimates"].items()}
    assert abs(e["plant.tilt_deg"] - TRUTH["tilt_deg"]) <= 0.05
    daz = (e["plant.tilt_azimuth_deg"] - TRUTH["tilt_azimuth_deg"] + 180) % 360 - 180
    assert abs(daz) <= 5.0
    assert abs(e["plant.coil_coefficient_factor"] - TRUTH["coil_coefficient_factor"]) <= 0.02
    assert abs(e["plant.friction_b"] / TRUTH["friction_b"] - 1) <= 0.2
    assert abs(e["camera.noise_std_m"] / CAMERA["noise_std_m"] - 1) <= 0.2
    assert e["camera.delay_samples"] == CAMERA["delay_samples"]
    for k, v in report["estimates"].items():
        lo, hi = v["ci95"]
        assert lo <= v["value"] <= hi, k
    # identified.toml is a scenario file: loads, and holds the estimates
    s = load_scenario(report["scenario"])
    assert s.platform.plant.tilt_deg == pytest.approx(e["plant.tilt_deg"], rel=1e-6)
    assert s.platform.camera.delay_samples == e["camera.delay_samples"]
    assert s.controller_kind == "natural_oscillation"  # the log's loop, the platform's values
    assert (out / "verification.png").stat().st_size > 10_000


def test_verification_is_on_held_out_windows_and_improves(drawn):
    v = drawn[1]["verification"]
    assert v["windows"] >= 5 and v["horizons_s"] == [0.5, 1.0, 2.0]
    before, after = v["rms_error_m"]["before"], v["rms_error_m"]["after"]
    for h in ("0.5", "1", "2"):  # the log's assumed values are far off this platform's
        assert after[h] < before[h]
    fit = drawn[1]["fit"]
    assert fit["fit_windows"] + v["windows"] <= 20  # 40 s in 2 s blocks: none used twice


def free_response(truth_plant: dict, seconds: float = 8.0, seed: int = 3
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Frame times [s] and true centres (n, 3) [m] of the ball let go on the slope."""
    base = builtin_scenario("natural_oscillation")
    plant = make_model("simplified", PlantSpec.from_platform(
        _with(base, plant=truth_plant).platform))
    x = plant.initial_state(np.array([[-0.05, 0.04]]), np.zeros((1, 2)))
    w = np.zeros(base.platform.coils.n_coils)
    t, c = [], []
    for k in range(int(seconds * 45)):
        t.append(k / 45)
        c.append(plant.kinematics(x)[0][0])
        x, _ = plant.advance(x, w, k / 45, 1 / 45)
    return np.array(t), np.array(c)


def test_a_free_response_csv_gives_tilt_and_friction_and_says_what_it_cannot(tmp_path):
    """A position log with the coils off (the thesis's Fig. 5.6): no coil factor, no delay."""
    t, c = free_response({"tilt_deg": 0.7, "tilt_azimuth_deg": 300.0, "friction_b": 0.12})
    xy = c[:, :2] + np.random.default_rng(3).normal(0, 3e-4, (len(t), 2))
    rows = ["t_s,x0_m,y0_m"] + [f"{a:.6f},{x:.7f},{y:.7f}"
                                for a, (x, y) in zip(t, xy, strict=True)]
    (tmp_path / "free.csv").write_text("\n".join(rows) + "\n")
    ident = identify([tmp_path / "free.csv"])
    e = ident.estimates
    assert abs(e["plant.tilt_deg"].value - 0.7) <= 0.05
    assert abs((e["plant.tilt_azimuth_deg"].value - 300.0 + 180) % 360 - 180) <= 5
    assert abs(e["plant.friction_b"].value / 0.12 - 1) <= 0.2
    for k in ("plant.coil_coefficient_factor", "camera.delay_samples", "camera.latency_s"):
        assert e[k].value is None and e[k].why.startswith("not excited"), k
    # the tilt alone asked for: its direction is the fitted one, never the log's (30 deg)
    only = identify([tmp_path / "free.csv"], fit=["plant.tilt_deg"])
    assert set(only.estimates) == {"plant.tilt_deg"}
    az = only.scenario.platform.plant.tilt_azimuth_deg
    assert abs((az - 300.0 + 180) % 360 - 180) <= 5


def test_a_free_response_in_pixels_is_read_through_the_calibration(tmp_path):
    """A tracker's pixel log: the centres seen by a calibrated camera (silhouette
    centroids, 0.3 px noise), mapped back through the calibration file."""
    from magman.vision.calibration import save_calibration
    from magman.vision.pinhole import PinholeCamera

    truth = {"tilt_deg": 0.45, "tilt_azimuth_deg": 135.0, "friction_b": 0.08}
    t, c = free_response(truth)
    cam = PinholeCamera.overhead()
    rb = builtin_scenario("natural_oscillation").platform.ball.radius_m
    world = c.copy()
    world[:, 2] += rb  # kinematics gives the centre above the surface's centre surface
    noise = np.random.default_rng(5).normal(0, 0.3, (len(t), 2))
    px = cam.silhouette(world, rb).centres_px + noise
    rows = ["t_s,x0_px,y0_px"] + [f"{a:.6f},{u:.3f},{v:.3f}"
                                  for a, (u, v) in zip(t, px, strict=True)]
    (tmp_path / "px.csv").write_text("\n".join(rows) + "\n")
    cal = save_calibration(tmp_path / "cal.json", cam)
    ident = identify([tmp_path / "px.csv"], calibration=str(cal),
                     fit=["plant.tilt_deg", "plant.tilt_azimuth_deg", "plant.friction_b"])
    e = ident.estimates
    assert abs(e["plant.tilt_deg"].value - 0.45) <= 0.05
    assert abs((e["plant.tilt_azimuth_deg"].value - 135.0 + 180) % 360 - 180) <= 5
    assert abs(e["plant.friction_b"].value / 0.08 - 1) <= 0.2


def test_a_ball_held_at_one_spot_cannot_tell_tilt_from_coil_factor(tmp_path):
    """The issue's example: the log shows only the coils' pull balancing the slope."""
    t = scenario_table(builtin_scenario("natural_oscillation"))
    t.update(name="hold", duration_s=20.0, seed=2,
             controller={"kind": "position_hold", "target_m": [[0.02, 0.01]]},
             initial={"positions_m": [[0.02, 0.01]]})
    held = scenario_from_dict(t)
    log = simulated_log(tmp_path / "hold.mcap", {"tilt_deg": 0.6, "tilt_azimuth_deg": 20.0,
                                                 "coil_coefficient_factor": 0.95}, held)
    ident = identify([log])
    for k in ("plant.tilt_deg", "plant.tilt_azimuth_deg", "plant.coil_coefficient_factor"):
        e = ident.estimates[k]
        assert e.value is None and "cannot tell the tilt from the coil factor" in e.why
    assert ident.estimates["camera.noise_std_m"].value == pytest.approx(3e-4, rel=0.2)
    # and the scenario written keeps the schema's defaults for them, not a guess
    assert ident.scenario.platform.plant.tilt_deg == 0.0
    assert ident.scenario.platform.plant.coil_coefficient_factor == 1.0


def _csv(path: Path, text: str) -> str:
    path.write_text(text)
    return str(path)


def test_bad_logs_get_exit_2_one_line_and_nothing_written(drawn, tmp_path):
    log = drawn[0]
    cut = tmp_path / "cut.mcap"
    data = log.read_bytes()
    cut.write_bytes(data[:len(data) // 2])
    cases = {
        "truncated": ([str(cut)], "cut short"),
        "no ball seen": ([_csv(tmp_path / "a.csv", "t_s,x0_m,y0_m\n"
                               + "".join(f"{k / 45},nan,\n" for k in range(200)))],
                         "no ball seen"),
        "one sample": ([_csv(tmp_path / "b.csv", "t_s,x0_m,y0_m\n0.0,0.01,0.02\n")],
                       "seen in 1 frame"),
        "bad header": ([_csv(tmp_path / "c.csv", "time,x,y\n0,0,0\n")], "header"),
        "not a number": ([_csv(tmp_path / "d.csv", "t_s,x0_m,y0_m\n0,abc,0\n")],
                         "'abc' is not a number"),
        "pixels without calibration": ([_csv(tmp_path / "e.csv", "t_s,x0_px,y0_px\n0,1,2\n")],
                                       "--calibration"),
        "missing": ([str(tmp_path / "nope.mcap")], "does not exist"),
        "unknown key": ([str(log), "--fit", "plant.mass"], "--fit: 'plant.mass'"),
        "window": ([str(log), "--window", "5"], "--window"),
    }
    for name, (args, words) in cases.items():
        out = tmp_path / f"out_{name.replace(' ', '_')}"
        r = run_cli(*args, "--out", str(out))
        assert r.returncode == 2, (name, r.stderr)
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("magman: error:"), (name, r.stderr)
        assert words in lines[0], (name, lines[0])
        assert not out.exists(), name


def test_the_report_names_every_estimate_with_its_interval(drawn):
    report = drawn[1]
    for k in ("plant.tilt_deg", "plant.tilt_azimuth_deg", "plant.coil_coefficient_factor",
              "plant.friction_b", "camera.noise_std_m", "camera.delay_samples",
              "camera.latency_s"):
        est = report["estimates"][k]
        assert set(est) >= {"value", "ci95", "unit", "identified", "why"}
        assert est["identified"] and math.isfinite(est["value"])
    assert report["scenario"].endswith("identified.toml")
    assert set(report["verification"]["rms_error_m"]) == {"before", "after"}
    assert report["fit"]["simulated_windows"] > 0
