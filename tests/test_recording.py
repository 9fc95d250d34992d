"""Recordings: MCAP opened with the mcap reader library, npz export, replay, plot, bad logs."""

import dataclasses
import json

import numpy as np
import pytest
from mcap.reader import make_reader

from magman.cli import main
from magman.recording import Recorder, replay, result_from_log, scenario_table
from magman.scenario import builtin_scenario, scenario_from_dict
from magman.simulation import simulate


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    s = builtin_scenario("faults_outliers").replace(duration_s=2.0)
    path = tmp_path_factory.mktemp("rec") / "run.mcap"
    rec = Recorder(path, s)
    result = simulate(s, recorder=rec)
    info = rec.close()
    return s, path, result, info


def test_log_opens_in_the_mcap_reader_with_every_channel(recorded):
    s, path, result, info = recorded
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        topics = {c.topic: c for c in summary.channels.values()}
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        counts = {}
        for _, channel, message in reader.iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            json.loads(message.data)
    assert set(topics) >= {"/magman/measurement", "/magman/command", "/magman/truth",
                           "/magman/fault"}
    assert all(c.message_encoding == "json" for c in topics.values())
    assert {sc.encoding for sc in summary.schemas.values()} == {"jsonschema"}
    assert counts["/magman/command"] == counts["/magman/truth"] == result.ticks == 540
    # a frame every 6 ticks, minus the lost ones (delivered frames only)
    assert 80 <= counts["/magman/measurement"] <= 90
    assert meta["magman"]["seed"] == str(s.seed) and meta["magman"]["version"]
    assert info["dropped"] == 0 and info["messages"] == sum(counts.values())


def test_replay_is_bit_identical(recorded):
    _, path, _, _ = recorded
    res = replay(path)
    assert res["ticks"] == 540 and res["commands_identical"] is True


def test_replay_detects_a_one_ulp_difference(tmp_path):
    class Tamper(Recorder):
        def tick(self, k, t_s, ms, st, cmd, *a, **kw):
            if k == 100:
                u = cmd.activations.copy()
                u[np.argmax(u)] = np.nextafter(u.max(), 2.0)
                cmd = dataclasses.replace(cmd, activations=u)
            super().tick(k, t_s, ms, st, cmd, *a, **kw)

    s = builtin_scenario("natural_oscillation").replace(duration_s=0.5)
    rec = Tamper(tmp_path / "t.mcap", s)
    simulate(s, recorder=rec)
    rec.close()
    res = replay(tmp_path / "t.mcap")
    assert res["commands_identical"] is False and res["first_difference_tick"] == 100


def test_npz_export_and_result_match_the_run(recorded):
    _, path, result, info = recorded
    a = np.load(info["npz"])
    assert np.array_equal(a["activations"], result.activations)
    assert np.array_equal(a["estimate"], result.estimates)
    assert np.array_equal(a["truth_positions_m"], result.positions)
    r = result_from_log(path)
    assert np.array_equal(r.measured, result.measured, equal_nan=True)
    assert r.metrics().to_dict() == result.metrics().to_dict()


def test_scenario_round_trips_through_the_log_table():
    for name in ("natural_oscillation", "two_ball_sync", "faults_ball_lost", "exit_velocity"):
        s = builtin_scenario(name)
        assert scenario_from_dict(json.loads(json.dumps(scenario_table(s)))) == s


def test_full_queue_drops_and_counts_instead_of_waiting(tmp_path):
    s = builtin_scenario("natural_oscillation").replace(duration_s=0.5)
    rec = Recorder(tmp_path / "d.mcap", s, on_full="drop", queue_size=1)
    simulate(s, recorder=rec)
    info = rec.close()
    # a queue of one tick cannot keep up with a simulation: ticks are dropped and
    # counted (the loop went on), and what was written is still a readable log
    assert info["dropped"] > 0
    assert replay(tmp_path / "d.mcap")["ticks"] == 135 - info["dropped"]


def test_cli_record_replay_plot_and_bad_logs(tmp_path, capsys):
    log = tmp_path / "logs" / "run.mcap"
    assert main(["demo", "natural_oscillation", "--duration", "0.5", "--no-plots",
                 "--out", str(tmp_path / "o"), "--record", str(log)]) == 0
    capsys.readouterr()
    assert main(["replay", str(log), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["commands_identical"] is True and out["ticks"] == 135
    assert main(["plot", str(log), "--out", str(tmp_path / "figs")]) == 0
    assert len(list((tmp_path / "figs").glob("*.png"))) >= 4
    capsys.readouterr()
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not a log at all")
    head = tmp_path / "head.mcap"  # cut inside its header: nothing to recover
    head.write_bytes(log.read_bytes()[:12])
    for p in (bad, head, tmp_path / "missing.mcap"):
        for cmd in (["replay", str(p)], ["plot", str(p), "--out", str(tmp_path / "f2")]):
            assert main(cmd) == 2
            err = capsys.readouterr().err
            assert err.count("\n") == 1 and "LOG" in err and str(p) in err
    assert not (tmp_path / "f2").exists()
    assert main(["demo", "--record", str(tmp_path / "x.txt")]) == 2
    assert "--record" in capsys.readouterr().err
