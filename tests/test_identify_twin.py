"""``magman identify`` against the digital twin: values the project never sees, recovered.

The twin runs a plant and camera drawn at random (:func:`identify_truth.draw_truth`);
the runtime runs the *shipped* ``natural_oscillation`` scenario against it and records
the run, so the log holds nothing of the truth but what the physics and the camera
put into it.  ``magman identify`` must recover the tilt (within 0.05 deg, its azimuth
within 5 deg), the coil factor (within 0.02), the friction and the camera noise
(within 20 %) and the camera delay (exactly); from a tracker's position-only log of a
free response (coils off) the tilt and the friction.  The identified scenario must
predict the recorded run: the twin serving it, under the same runtime, reaches steady
oscillation within 10 % of the time the recorded run took.

The contract (issue 22)::

    magman identify LOG... --out DIR [--fit KEYS] [--json]

prints ``{"estimates": {KEY: {"value": v, "ci95": [lo, hi]}, ...}, "scenario":
"DIR/identified.toml", "verification": {...}}`` and writes ``DIR/identified.toml``.

The default suite pays for one 40 s twin recording (draw 7, module-scoped); the slow
tests add the identified scenario's twin run (the time to steady) and 20 more draws,
passing when at least 19 of them pass every check.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from identify_truth import draw_truth, free_response_csv, record_twin, run_against_twin, twin_seed
from twin_helpers import magman, wait_json

# reads the wall clock (deadlines of a real-time loop): make test runs it alone
pytestmark = pytest.mark.realtime

DURATION_S = 40.0
"""Length of each twin recording [s]."""
DEFAULT_SEED = 7
"""The default suite's draw."""
SLOW_SEEDS = range(101, 121)
SLOW_MIN_PASSING = 19
FREE_KEYS = ("plant.tilt_deg", "plant.tilt_azimuth_deg", "plant.friction_b")
"""What a free response (coils off, position only) identifies."""
TIME_TO_STEADY_REL = 0.10

# Tolerances per key: ("abs", x) an absolute difference, ("rel", x) a relative one,
# ("deg", x) a circular difference [deg], ("exact", 0) equality.
TOLERANCE: dict[str, tuple[str, float]] = {
    "plant.tilt_deg": ("abs", 0.05),
    "plant.tilt_azimuth_deg": ("deg", 5.0),
    "plant.coil_coefficient_factor": ("abs", 0.02),
    "plant.friction_b": ("rel", 0.20),
    "camera.noise_std_m": ("rel", 0.20),
    "camera.delay_samples": ("exact", 0.0),
}
CHECKED = tuple(TOLERANCE)

_probe: dict[str, str | None] = {}


def identify_missing() -> str | None:
    """Why ``magman identify`` cannot be tested here (None: it can); asked once."""
    if "reason" not in _probe:
        rc, _, err = wait_json(magman("identify", "--help"), timeout=120.0)
        _probe["reason"] = None if rc == 0 else (
            f"magman identify is not available (magman identify --help exits {rc})")
    return _probe["reason"]


@pytest.fixture(autouse=True)
def _needs_identify() -> None:
    reason = identify_missing()
    if reason is not None:
        pytest.skip(reason)


def circular_diff_deg(a: float, b: float) -> float:
    """a - b wrapped into [-180, 180) [deg]."""
    return (a - b + 180.0) % 360.0 - 180.0


def misses(truth: dict[str, Any], estimates: dict[str, Any],
           keys: tuple[str, ...] = CHECKED) -> dict[str, str]:
    """The checks of ``keys`` that ``estimates`` fail, each with its numbers."""
    out: dict[str, str] = {}
    for key in keys:
        if key not in estimates:
            out[key] = "no estimate"
            continue
        kind, tol = TOLERANCE[key]
        v, t = float(estimates[key]["value"]), float(truth[key])
        err = abs(circular_diff_deg(v, t)) if kind == "deg" else abs(v - t)
        if kind == "rel":
            err /= abs(t)
        if not err <= tol:  # NaN fails too
            out[key] = f"{v:.6g} against {t:.6g} ({kind} error {err:.3g} > {tol:g})"
    return out


def identify(logs: list[Path], out: Path, *extra: str) -> dict[str, Any]:
    """``magman identify LOG... --out DIR --json``; its JSON, after checking its form."""
    rc, rep, err = wait_json(magman("identify", *map(str, logs), "--out", str(out), "--json",
                                    *extra), timeout=900.0)
    assert rc == 0 and rep is not None, f"magman identify failed ({rc}): {err}"
    for key in ("estimates", "scenario", "verification"):
        assert key in rep, f"no {key!r} in the report: {sorted(rep)}"
    assert Path(rep["scenario"]).resolve() == (out / "identified.toml").resolve()
    assert (out / "identified.toml").is_file()
    for key, e in rep["estimates"].items():
        lo, hi = e["ci95"]
        assert lo <= e["value"] <= hi, f"{key}: {e['value']} outside its ci95 {[lo, hi]}"
    return rep


def table(rows: list[tuple[int, dict[str, Any], dict[str, Any], dict[str, str]]]) -> str:
    """Each draw's truth against its estimate, one line per draw and key."""
    lines = [f"{'seed':>5} {'key':<31} {'truth':>12} {'estimate':>12} {'ci95':>27}  check"]
    for seed, truth, est, bad in rows:
        for key in CHECKED:
            e = est.get(key)
            v = "-" if e is None else f"{e['value']:.6g}"
            ci = "-" if e is None else f"[{e['ci95'][0]:.5g}, {e['ci95'][1]:.5g}]"
            lines.append(f"{seed:>5} {key:<31} {truth[key]:>12.6g} {v:>12} {ci:>27}  "
                         f"{'FAIL' if key in bad else 'ok'}")
    return "\n".join(lines)


# -- one draw, in the default suite ----------------------------------------------------------

@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict[str, Any], Path]:
    """The default draw and its 40 s twin recording (once per module)."""
    if identify_missing() is not None:  # no 40 s recording for tests that skip
        pytest.skip(identify_missing())
    truth = draw_truth(DEFAULT_SEED)
    return truth, record_twin(truth, DURATION_S, tmp_path_factory.mktemp("twin7"))


@pytest.fixture(scope="module")
def identified(recording: tuple[dict[str, Any], Path],
               tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """``magman identify`` of the default recording (once per module)."""
    return identify([recording[1]], tmp_path_factory.mktemp("identified7"))


def test_identify_recovers_the_twins_plant_and_camera(recording, identified):
    truth, _ = recording
    bad = misses(truth, identified["estimates"])
    assert not bad, f"seed {DEFAULT_SEED}: {bad}\n" + table(
        [(DEFAULT_SEED, truth, identified["estimates"], bad)])
    # The latency the delay stands for is reported too (the twin's, from mid-exposure on).
    assert "camera.latency_s" in identified["estimates"]


@pytest.mark.slow
def test_the_twin_of_the_identified_scenario_reaches_steady_as_the_platform_did(
        recording, identified, tmp_path_factory):
    """The twin serving identified.toml, under the same runtime and camera-noise seed,
    reaches steady oscillation within 10 % of the time the recorded run took.

    Both times come from the two runs' logs, computed alike (a log holds no truth, so
    the estimate stands in for the state: :func:`magman.log_reader.result_from_log`).
    """
    from magman.log_reader import result_from_log

    truth, log = recording
    again = tmp_path_factory.mktemp("twin7_identified") / "run.mcap"
    run_against_twin(identified["scenario"], twin_seed(truth["seed"]), DURATION_S, again)
    recorded = result_from_log(log).metrics().time_to_steady_s
    replayed = result_from_log(again).metrics().time_to_steady_s
    print(f"\ntime to steady: recorded {recorded} s, the identified scenario's twin "
          f"{replayed} s")
    assert recorded is not None, "the recorded run never became steady"
    assert replayed is not None, f"the identified twin never becomes steady " \
                                 f"(recorded: {recorded:.3f} s)"
    assert abs(replayed - recorded) <= TIME_TO_STEADY_REL * recorded, (
        f"time to steady {replayed:.3f} s with the identified scenario against "
        f"{recorded:.3f} s recorded")


def test_identify_free_response_gives_tilt_and_friction(tmp_path):
    truth = draw_truth(DEFAULT_SEED)
    csv = free_response_csv(truth, tmp_path / "free.csv")
    rep = identify([csv], tmp_path / "out", "--fit", ",".join(FREE_KEYS))
    bad = misses(truth, rep["estimates"], FREE_KEYS)
    assert not bad, f"seed {DEFAULT_SEED}, free response: {bad}"


# -- twenty draws (slow) -----------------------------------------------------------------------

@pytest.mark.slow
def test_identify_twenty_draws(tmp_path):
    rows, failed = [], {}
    for seed in SLOW_SEEDS:
        truth = draw_truth(seed)
        log = record_twin(truth, DURATION_S, tmp_path / f"seed{seed}")
        est = identify([log], tmp_path / f"out{seed}")["estimates"]
        bad = misses(truth, est)
        rows.append((seed, truth, est, bad))
        if bad:
            failed[seed] = bad
    print("\n" + table(rows))
    passing = len(rows) - len(failed)
    assert passing >= SLOW_MIN_PASSING, (f"{passing} of {len(rows)} draws pass every check "
                                         f"(at least {SLOW_MIN_PASSING}): {failed}")
