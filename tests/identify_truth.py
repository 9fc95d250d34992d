"""The truth side of the identification tests: twin recordings of values drawn at random.

The plant and camera values of a draw (:func:`draw_truth`) go into a scenario that
only the twin reads (:func:`write_truth_scenario`); the runtime runs the *shipped*
``natural_oscillation`` scenario against it and records the run
(:func:`record_twin`), so a log holds nothing of the truth but what the physics and
the camera put into it.  :func:`free_response_csv` gives the position-only log a
tracker such as aa4cc/raspi-ballpos records of a ball let go with the coils off.

Run as a script it writes the recordings the identification is developed against::

    PYTHONPATH=src python tests/identify_truth.py /tmp/idlogs 1 2 3 --shipped
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import time
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from twin_helpers import TwinProcess, magman, wait_json

SHIPPED = "natural_oscillation"
"""The scenario the runtime runs, and the base of every truth scenario."""
RATE_HZ = 45.0
"""Camera frame rate of the shipped scenario [Hz] (the twin's frames come at this rate)."""
EXPOSURE_S = 0.0075
"""Camera exposure of the shipped scenario [s] (CameraParams' default)."""
TWIN_MARGIN_S = 40.0
"""The twin serves this much longer than the run [s]: its start-up, the runtime's
start-up (compiled kernels loaded), then the run; it is stopped by SIGTERM when the
run has ended, as tests/test_runtime.py does."""

PLANT_KEYS = ("plant.tilt_deg", "plant.tilt_azimuth_deg", "plant.coil_coefficient_factor",
              "plant.friction_b")
CAMERA_KEYS = ("camera.noise_std_m", "camera.delay_samples", "camera.latency_s")
TRUTH_KEYS = PLANT_KEYS + CAMERA_KEYS
"""The identified keys, as ``magman identify`` names them (``table.key``)."""


def latency_for(delay_samples: int, rate_hz: float = RATE_HZ,
                exposure_s: float = EXPOSURE_S) -> float:
    """The twin's camera latency [s] that makes a frame ``delay_samples`` periods old.

    The twin sends frame k at its exposure start + ``latency_s`` and measures the
    position at mid-exposure, so on arrival the position is ``latency_s -
    exposure_s / 2`` old: ``delay_samples`` periods for this latency.
    """
    return delay_samples / rate_hz + exposure_s / 2.0


def twin_seed(seed: int) -> int:
    """The twin's camera-noise seed for the draw ``seed`` (not the draw's own stream)."""
    return 1000 + int(seed)


def draw_truth(seed: int) -> dict[str, Any]:
    """Plant and camera values drawn with ``numpy.random.default_rng(seed)``.

    Returns
    -------
    dict
        ``seed`` and the keys of :data:`TRUTH_KEYS` (SI: deg, kg/s, m, s):
        tilt in U[0.2, 1.0] deg, azimuth in U[0, 360) deg, coil factor in
        U[0.85, 1.15], friction in U[0.05, 0.2] kg/s, noise in U[1e-4, 6e-4] m,
        delay 1 or 2 frames and the latency that gives it (:func:`latency_for`).
    """
    rng = np.random.default_rng(seed)
    truth: dict[str, Any] = {"seed": int(seed)}
    # One draw after the other in this order (a dict literal would fix it too; this says so).
    # At most 1 deg: the slope's pull m g sin(tilt) on the 110 g ball is then 18.8 mN,
    # three quarters of the natural oscillation's push F_m = 25 mN; a steeper platform
    # holds the ball against the coils (no oscillation to identify from: at 1.3 deg the
    # pull equals F_m, and the run shows only a ball held at one spot).
    truth["plant.tilt_deg"] = float(rng.uniform(0.2, 1.0))
    truth["plant.tilt_azimuth_deg"] = float(rng.uniform(0.0, 360.0))
    truth["plant.coil_coefficient_factor"] = float(rng.uniform(0.85, 1.15))
    truth["plant.friction_b"] = float(rng.uniform(0.05, 0.2))
    truth["camera.noise_std_m"] = float(rng.uniform(1e-4, 6e-4))
    d = int(rng.integers(1, 3))
    truth["camera.delay_samples"] = d
    truth["camera.latency_s"] = latency_for(d)
    return truth


def shipped_truth() -> dict[str, Any]:
    """The shipped scenario's own plant and camera values, in the form of :func:`draw_truth`.

    The latency is the one that gives the shipped ``delay_samples`` exactly
    (1/45 + 7.5 ms / 2 = 25.97 ms, not the 26.1 ms the scenario leaves at its
    default), so the log's delay is a whole number of frames as in a draw.
    """
    from magman.scenario import builtin_scenario

    sc = builtin_scenario(SHIPPED)
    p, c = sc.platform.plant, sc.platform.camera
    return {"seed": int(sc.seed),
            "plant.tilt_deg": p.tilt_deg, "plant.tilt_azimuth_deg": p.tilt_azimuth_deg,
            "plant.coil_coefficient_factor": p.coil_coefficient_factor,
            "plant.friction_b": p.friction_b, "camera.noise_std_m": c.noise_std_m,
            "camera.delay_samples": c.delay_samples,
            "camera.latency_s": latency_for(c.delay_samples, c.rate_hz, c.exposure_s)}


# -- the truth scenario -------------------------------------------------------------------

def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return repr(float(v))  # shortest text that reads back to the same double
    if isinstance(v, str):
        return json.dumps(v)  # a JSON string is a TOML basic string
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"no TOML form for {v!r}")


def _toml_table(prefix: str, table: dict[str, Any], out: list[str]) -> None:
    flat = {k: v for k, v in table.items() if not isinstance(v, dict)}
    subs = {k: v for k, v in table.items() if isinstance(v, dict)}
    if prefix:
        out.append(f"\n[{prefix}]")
    out.extend(f"{k} = {_toml_value(v)}" for k, v in flat.items())
    for k, v in subs.items():
        _toml_table(f"{prefix}.{k}" if prefix else k, v, out)


def toml_text(data: dict[str, Any]) -> str:
    """TOML text of a nested table of scalars and lists (the package writes no TOML)."""
    out: list[str] = []
    _toml_table("", data, out)
    return "\n".join(out) + "\n"


def truth_table(truth: dict[str, Any]) -> dict[str, Any]:
    """The shipped scenario's table with the truth's values in ``[plant]`` and ``[camera]``."""
    from magman.scenario import SCENARIO_DIR

    data = tomllib.loads((SCENARIO_DIR / f"{SHIPPED}.toml").read_text())
    data["name"] = f"identify_truth_{truth['seed']}"
    data["description"] = "identification truth (tests/identify_truth.py)"
    for key in TRUTH_KEYS:
        table, name = key.split(".")
        data.setdefault(table, {})[name] = truth[key]
    data["camera"].setdefault("exposure_s", EXPOSURE_S)
    return data


def write_truth_scenario(truth: dict[str, Any], path: str | Path) -> Path:
    """Write the twin's scenario of ``truth`` to ``path`` (TOML) and check it loads.

    Returns
    -------
    Path
        ``path``.
    """
    from magman.scenario import load_scenario

    p = Path(path)
    p.write_text(toml_text(truth_table(truth)))
    sc = load_scenario(p)
    for key in TRUTH_KEYS:  # what the twin will run is what was drawn
        table, name = key.split(".")
        got = getattr(getattr(sc.platform, table), name)
        assert got == truth[key], (key, got, truth[key])
    return p


# -- the recording ------------------------------------------------------------------------

def run_against_twin(scenario: str | Path, seed: int, duration_s: float,
                     log: Path) -> tuple[dict, dict, float]:
    """``magman run natural_oscillation --record LOG`` against ``magman twin serve SCENARIO``.

    Returns the runtime's and the twin's JSON reports and the wall time [s].
    """
    for stale in (log, log.with_suffix(".npz")):  # --record refuses an existing file
        stale.unlink(missing_ok=True)
    t0 = time.monotonic()
    twin = TwinProcess("--seed", str(seed), scenario=str(scenario),
                       duration=duration_s + TWIN_MARGIN_S)
    try:
        run = magman("run", SHIPPED, "--twin", f"127.0.0.1:{twin.port}", "--duration",
                     str(duration_s), "--record", str(log), "--json")
        rc, rep, err = wait_json(run, timeout=duration_s + 300.0)
        twin.proc.send_signal(signal.SIGTERM)
        rep_twin = twin.report(timeout=60.0)
    finally:
        twin.kill()
    assert rc == 0 and rep is not None, f"magman run failed ({rc}): {err}"
    assert log.is_file(), f"no log written: {err}"
    return rep, rep_twin, time.monotonic() - t0


def record_twin(truth: dict[str, Any], duration_s: float, out_dir: str | Path) -> Path:
    """Record ``magman run natural_oscillation`` against a twin of ``truth``.

    Writes ``out_dir/truth_scenario.toml`` (what the twin runs), ``out_dir/run.mcap``
    (and the ``.npz`` export the runtime writes beside it) and ``out_dir/truth.json``
    (the truth, ``twin_seed``, ``duration_s``, ``wall_s`` and the twin's and the
    runtime's JSON reports).

    Returns
    -------
    Path
        The ``.mcap`` log.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    toml = write_truth_scenario(truth, out / "truth_scenario.toml")
    log = out / "run.mcap"
    rep, rep_twin, wall = run_against_twin(toml, twin_seed(truth["seed"]), duration_s, log)
    record = {"truth": truth, "twin_seed": twin_seed(truth["seed"]), "duration_s": duration_s,
              "wall_s": wall, "scenario_toml": str(toml), "log": str(log),
              "twin": rep_twin, "run": rep}
    (out / "truth.json").write_text(json.dumps(record, indent=1) + "\n")
    return log


# -- a free response, as a tracker logs it ---------------------------------------------------

def free_response_csv(truth: dict[str, Any], out_path: str | Path, duration_s: float = 8.0,
                      seed: int = 0, release_radius_m: float = 0.06) -> Path:
    """A position-only log of the ball let go at rest on the bowl's slope, coils off.

    The plant is the project's (``make_model("simplified", PlantSpec.from_platform(...))``
    as :class:`magman.twin.Twin` builds it) with the truth's tilt and friction; it is
    sampled at the camera's rate (45 Hz) at mid-exposure, with Gaussian noise of the
    truth's ``camera.noise_std_m`` per axis.  The release direction is drawn from
    ``seed`` and the truth's seed.

    The file: a header ``t_s,x0_m,y0_m`` and one row per frame, time [s] from the
    release, positions [m]; a frame after the ball left the surface has ``nan``.

    Returns
    -------
    Path
        ``out_path``.
    """
    from magman.dynamics import PlantSpec, make_model
    from magman.scenario import scenario_from_dict

    sc = scenario_from_dict(truth_table(truth))
    p = sc.platform
    plant = make_model("simplified", PlantSpec.from_platform(p))
    rng = np.random.default_rng([int(truth["seed"]), int(seed), 77])
    phi = rng.uniform(0.0, 2.0 * math.pi)
    pos0 = np.array([[release_radius_m * math.cos(phi), release_radius_m * math.sin(phi)]])
    x = plant.initial_state(pos0, np.zeros_like(pos0))
    w = np.zeros(p.coils.n_coils)
    period, t_plant = p.camera.period_s, 0.0
    n = int(math.floor(duration_s / period)) + 1
    rows = np.full((n, 3), np.nan)
    event = None
    for k in range(n):
        t = k * period  # mid-exposure of frame k, from the release
        if event is None and t > t_plant:
            x, event = plant.advance(x, w, t_plant, t - t_plant)
            t_plant = t
        rows[k, 0] = t
        if event is None:
            c, _ = plant.kinematics(x)
            rows[k, 1:] = c[0, :2] + rng.normal(0.0, truth["camera.noise_std_m"], 2)
    out = Path(out_path)
    out.parent.mkdir(parents=True, exist_ok=True)
    with out.open("w") as f:
        f.write("t_s,x0_m,y0_m\n")
        for r in rows:
            f.write(",".join("nan" if not math.isfinite(v) else f"{v:.6f}" if i == 0
                             else f"{v:.7f}" for i, v in enumerate(r)) + "\n")
    return out


def _main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description="write identification truth recordings")
    ap.add_argument("root", type=Path)
    ap.add_argument("seeds", type=int, nargs="*")
    ap.add_argument("--duration", type=float, default=40.0)
    ap.add_argument("--shipped", action="store_true", help="also the shipped values")
    ap.add_argument("--no-record", action="store_true", help="only the free-response CSVs")
    a = ap.parse_args(argv)
    jobs = [(f"seed{s}", draw_truth(s)) for s in a.seeds]
    if a.shipped:
        jobs.append(("shipped", shipped_truth()))
    for name, truth in jobs:
        out = a.root / name
        free_response_csv(truth, out / "free.csv")
        if not a.no_record:
            log = record_twin(truth, a.duration, out)
            rec = json.loads((out / "truth.json").read_text())
            r, tw = rec["run"], rec["twin"]
            print(f"{name}: {log} wall {rec['wall_s']:.1f} s, plant event "
                  f"{tw['plant_event']}, all-off ticks {r['all_off_ticks']}, faults "
                  f"{r['fault_ticks']}, time_to_steady {r.get('time_to_steady_s')}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(_main(sys.argv[1:]))
