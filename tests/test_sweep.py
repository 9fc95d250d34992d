"""Parameter sweeps: deterministic draws, scenario keys, resumability, schedulers, the CLI."""

import json
import math

import numpy as np
import pytest

from magman.cli import main
from magman.params import ParameterError
from magman.sweep import (
    draw_values,
    load_spec,
    parse_spec,
    point_scenario,
    read_results,
    run_sweep,
)

pq = pytest.importorskip("pyarrow.parquet", reason="pyarrow (magman[sweep]) not installed")

SPEC = """
scenario = "natural_oscillation"
duration_s = {duration}
metrics = ["y_rms_m", "mean_activation", "time_to_steady_s"]
chunk_size = 3
seed = 5
success = {{ metric = "mean_activation", max = 0.2 }}
[grid]
"plant.friction_b" = [0.05, 0.1]
[random]
n = {n}
seed = 11
"plant.coil_coefficient_factor" = {{ uniform = [0.8, 1.2] }}
"plant.tilt_deg" = {{ normal = [0.5, 0.2] }}
"""


def _spec_file(tmp_path, duration=0.3, n=4):
    f = tmp_path / "spec.toml"
    f.write_text(SPEC.format(duration=duration, n=n))
    return f


def test_draws_are_the_grid_product_times_the_random_draws(tmp_path):
    spec = load_spec(_spec_file(tmp_path, n=4))
    vals = draw_values(spec)
    assert spec.n_points == len(vals) == 8
    assert [v["plant.friction_b"] for v in vals] == [0.05] * 4 + [0.1] * 4
    # one generator, keys drawn in the order written, all points up front
    rng = np.random.default_rng(11)
    u = rng.uniform(0.8, 1.2, 8)
    nrm = rng.normal(0.5, 0.2, 8)
    assert [v["plant.coil_coefficient_factor"] for v in vals] == list(u)
    assert [v["plant.tilt_deg"] for v in vals] == list(nrm)
    assert draw_values(spec) == vals


def test_point_scenario_sets_the_dotted_keys_and_the_seed(tmp_path):
    spec = load_spec(_spec_file(tmp_path))
    s = point_scenario(spec, 3, {"plant.friction_b": 0.07, "controller.pid_y.kp": 0.04})
    assert s.platform.plant.friction_b == 0.07
    assert s.controller.pid_y.kp == 0.04
    assert s.seed == 5 + 3 and s.duration_s == 0.3
    assert s.platform.camera.noise_std_m == 0.0003  # the rest of the scenario file is kept


@pytest.mark.parametrize("data, needle", [
    ({"scenario": "natural_oscillation", "grid": {"plant.frictionb": [0.1]}}, "frictionb"),
    ({"scenario": "natural_oscillation", "random": {"n": 3, "plant.tilt_deg": {"beta": [1, 2]}}},
     "plant.tilt_deg"),
    ({"scenario": "natural_oscillation", "random": {"n": 3, "plant.tilt_deg":
                                                    {"uniform": [2, 1]}}}, "a < b"),
    ({"scenario": "nope"}, "nope"),
    ({"scenario": "natural_oscillation", "metric": []}, "metric"),
    ({"scenario": "natural_oscillation", "grid": {"plant.friction_b": []}}, "friction_b"),
])
def test_bad_specs_name_the_key(data, needle):
    with pytest.raises(ParameterError, match=needle):
        parse_spec(data)


def test_local_sweep_resumes_and_matches_a_fresh_run(tmp_path):
    spec = load_spec(_spec_file(tmp_path))
    s1 = run_sweep(spec, tmp_path / "a", "local")
    assert (s1.points, s1.done, s1.failed, s1.skipped) == (8, 8, 0, 0)
    first = pq.read_table(tmp_path / "a" / "results.parquet")
    # lose the second part (points 3..5) as if the sweep had been killed, and resume
    parts = sorted((tmp_path / "a" / "parts").glob("part-*.parquet"))
    parts[1].unlink()
    s2 = run_sweep(spec, tmp_path / "a", "processes", workers=2)
    assert (s2.done, s2.skipped) == (8, 5)
    again = pq.read_table(tmp_path / "a" / "results.parquet")
    assert again.equals(first)
    rows = first.to_pylist()
    assert [r["point_id"] for r in rows] == list(range(8))
    assert [r["seed"] for r in rows] == [5 + i for i in range(8)]
    assert all(r["status"] == "ok" and math.isfinite(r["y_rms_m"]) for r in rows)
    meta = first.schema.metadata
    assert json.loads(meta[b"magman_sweep_spec"])["random"]["seed"] == 11
    assert meta[b"magman_version"]
    # a different spec into the same folder is refused
    other = load_spec(_spec_file(tmp_path, n=5))
    with pytest.raises(ParameterError, match="different sweep"):
        run_sweep(other, tmp_path / "a", "local")


def test_point_result_equals_its_own_simulation(tmp_path):
    from magman.simulation import simulate

    spec = load_spec(_spec_file(tmp_path))
    run_sweep(spec, tmp_path / "a", "local")
    _, rows = read_results(tmp_path / "a")
    m = simulate(point_scenario(spec, 6, draw_values(spec)[6])).metrics().to_dict()
    assert rows[6]["y_rms_m"] == m["y_rms_m"]
    assert rows[6]["mean_activation"] == m["mean_activation"]


def _dask_equal(tmp_path, n):
    pytest.importorskip("distributed", reason="dask distributed (magman[sweep]) not installed")
    spec = load_spec(_spec_file(tmp_path, duration=0.3, n=n))
    run_sweep(spec, tmp_path / "local", "local")
    run_sweep(spec, tmp_path / "dask", "local-cluster:2")
    a = pq.read_table(tmp_path / "local" / "results.parquet")
    b = pq.read_table(tmp_path / "dask" / "results.parquet")
    assert a.num_rows == 2 * n
    assert a.equals(b)


def test_local_and_local_cluster_give_identical_parquet(tmp_path):
    _dask_equal(tmp_path, 3)


def test_200_point_sweep_identical_locally_and_on_local_cluster(tmp_path):
    # 6 s with the batched loop under both schedulers (13 min before it)
    _dask_equal(tmp_path, 100)


def test_cli_sweep_json_and_report(tmp_path, capsys):
    f = _spec_file(tmp_path, n=2)
    rc = main(["sweep", str(f), "--out", str(tmp_path / "o"), "--scheduler", "local", "--json"])
    d = json.loads(capsys.readouterr().out)
    assert rc == 0
    assert {"points", "done", "failed", "wall_s", "results", "scenario", "seed", "model",
            "version"} <= set(d)
    assert d["points"] == d["done"] == 4 and d["failed"] == 0
    rc = main(["sweep", "report", str(tmp_path / "o"), "--out", str(tmp_path / "fig"),
               "--json"])
    d = json.loads(capsys.readouterr().out)
    assert rc == 0 and any(p.endswith("success_maps.png") for p in d["figures"])
    assert all((tmp_path / "fig" / p.split("/")[-1]).stat().st_size > 5000 for p in d["figures"])


@pytest.mark.parametrize("args, needle", [
    (["--scheduler", "nowhere"], "--scheduler"),
    (["--scheduler", "local-cluster:0"], "local-cluster"),
    (["--workers", "0"], "--workers"),
    (["--scheduler", "tcp://127.0.0.1:9"], "cannot connect"),
])
def test_cli_bad_input_exit_2_nothing_written(tmp_path, capsys, args, needle):
    f = _spec_file(tmp_path, n=2)
    out = tmp_path / "o"
    rc = main(["sweep", str(f), "--out", str(out), *args])
    err = capsys.readouterr().err
    assert rc == 2 and needle in err and len(err.strip().splitlines()) == 1
    assert not out.exists()


def test_cli_report_of_a_missing_sweep_exit_2(tmp_path, capsys):
    rc = main(["sweep", "report", str(tmp_path), "--out", str(tmp_path / "fig")])
    assert rc == 2 and "results.parquet" in capsys.readouterr().err
    assert not (tmp_path / "fig").exists()


def test_metric_names_are_the_names_a_run_reports():
    # the names a spec may keep are checked against metric_names(): every key of a real
    # run's metrics must be among them (else a valid name would be refused)
    from magman.scenario import builtin_scenario
    from magman.simulation import simulate
    from magman.sweep import metric_names

    for name in ("natural_oscillation", "reference_tracking"):
        s = builtin_scenario(name).replace(duration_s=0.2)
        assert set(simulate(s).metrics().to_dict()) <= set(metric_names()), name
