"""The compiled model: ``magman.compile`` -> Model, its State, the driver ``batch.run``.

The driver is checked against the tick-by-tick loop of ``simulate()`` (the
Python objects, an independent implementation of the same loop): the
expected difference is exactly zero, as in ``tests/test_batch.py``.
"""

from __future__ import annotations

import copy
import dataclasses

import numpy as np
import pytest

import magman
from magman.batch import run
from magman.compiled import FP, FP_TABLE, FS, FS_TABLE, IP, IP_TABLE, IS, IS_TABLE, compile
from magman.layouts import CTRL_KINDS
from magman.params import ParameterError
from magman.scenario import scenario_from_dict
from magman.simulation import simulate
from magman.sweep import SCENARIO_DIR, _set_dotted, load_scenario_data


def _scenario(duration_s: float = 0.4, seed: int = 1, **keys: object):
    data = copy.deepcopy(load_scenario_data("natural_oscillation", SCENARIO_DIR))
    for k, v in keys.items():
        _set_dotted(data, k.replace("__", "."), v)
    data["duration_s"], data["seed"] = duration_s, seed
    return scenario_from_dict(data)


def test_layouts_number_their_tables_in_order() -> None:
    for lay, table in ((FP, FP_TABLE), (IP, IP_TABLE), (IS, IS_TABLE), (FS, FS_TABLE)):
        assert lay._fields == tuple(row[0] for row in table)
        assert tuple(lay) == tuple(range(len(table)))
        assert all(len(row) == 3 and row[1] for row in table), "every field has a unit"


def test_compile_reads_each_member_s_parameters() -> None:
    a = _scenario(seed=3)
    b = _scenario(seed=4, plant__friction_b=0.05, rates__control_rate_hz=180.0)
    model = magman.compile([a, b])
    assert model.n_members == 2 and model.scenarios == (a, b)
    assert model.fp[:, FP.dt].tolist() == [1 / 270.0, 1 / 180.0]
    assert model.fp[:, FP.friction_b].tolist() == [a.platform.plant.friction_b, 0.05]
    assert model.n_ticks.tolist() == [round(0.4 * 270), round(0.4 * 180)]
    assert model.fp[:, FP.cam_period].tolist() == [a.platform.camera.period_s] * 2
    # one scenario is one member, the same arrays as a list of one
    one, listed = compile(a), compile([a])
    for f in dataclasses.fields(one):
        x, y = getattr(one, f.name), getattr(listed, f.name)
        assert np.array_equal(x, y) if isinstance(x, np.ndarray) else x == y, f.name


def test_members_that_share_all_but_the_seed_compile_as_each_alone() -> None:
    """compile() builds a scenario's objects once for members differing in seed alone:
    every member's rows still equal that member compiled by itself (its own draws, and a
    member differing in anything else its own constants)."""
    a = _scenario(seed=3, camera__noise_std_m=2e-3)
    members = [a, a.replace(seed=4), _scenario(seed=4, camera__noise_std_m=2e-3,
                                               plant__friction_b=0.05), a.replace(seed=9)]
    model = compile(members)
    for i, s in enumerate(members):
        alone = compile(s)
        for f in dataclasses.fields(model):
            x, y = getattr(model, f.name), getattr(alone, f.name)
            if isinstance(x, np.ndarray):
                n = y.shape[1] if x.ndim > 1 else 1
                assert np.array_equal(x[i, :n] if x.ndim > 1 else x[i], y[0]), (i, f.name)
    assert not np.array_equal(model.noise[0], model.noise[1])  # the seeds' own draws


def test_run_in_pieces_is_the_simulate_run() -> None:
    """The state carries everything: ticks run in two calls equal one run and simulate()."""
    members = [_scenario(seed=5), _scenario(seed=6, camera__delay_samples=2),
               _scenario(seed=7, plant__tilt_deg=1.0)]
    model = compile(members)
    n = int(model.n_ticks.max())
    out = {}
    for parallel in (False, True):
        state, hist = model.initial_state(), model.new_history()
        run(model, state, 0, n // 3, hist, parallel)
        run(model, state, n // 3, n, hist, parallel)
        out[parallel] = hist
        assert state.ist[:, IS.n_done].tolist() == model.n_ticks.tolist()
    for i, member in enumerate(members):
        alone = simulate(member, engine="objects")
        for name, field in (("positions", "pos"), ("estimates", "est"),
                            ("force_desired", "fdes"), ("activations", "u")):
            want = getattr(alone, name)
            for parallel in (False, True):
                got = getattr(out[parallel], field)[i]
                assert np.array_equal(got, want), (name, parallel)
    # a fresh state starts over: the model is not changed by a run
    again = model.initial_state()
    assert np.array_equal(again.xs, model.x0) and not again.ist.any()


def test_compile_names_what_it_lacks() -> None:
    rolling = _scenario(duration_s=0.1).replace(model="rolling")
    with pytest.raises(ParameterError, match=r"scenarios\[1\]: model = 'rolling'"):
        compile([_scenario(), rolling])
    with pytest.raises(ParameterError, match="one structure per model"):
        compile([_scenario(), _scenario(initial__positions_m=[[-0.02, 0.025], [0.03, -0.01]])])
    with pytest.raises(ParameterError, match="at least one scenario"):
        compile([])
    with pytest.raises(ParameterError, match=r"scenarios\[0\] must be a Scenario"):
        compile(["natural_oscillation"])
    with pytest.raises(ParameterError, match="agent must be None, 'force' or 'activation'"):
        compile(_scenario(), agent="torque")


def test_an_agent_is_the_controller_and_its_action_the_state_s_input() -> None:
    s = _scenario()
    for agent, width in (("force", 2), ("activation", s.platform.coils.n_coils)):
        model = compile(s, agent=agent)
        assert CTRL_KINDS[model.ip[0, IP.ctrl_kind]] == f"agent_{agent}"
        assert model.initial_state().ctrl_in.shape == (1, width)
    assert compile(s).initial_state().ctrl_in.shape == (1, 0)
