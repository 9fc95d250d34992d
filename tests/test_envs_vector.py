"""The environments: the compiled control tick with the agent as the controller.

Against ``simulate()`` (written and tested on its own): fed the forces or the
activations that ``simulate()`` asked for, a member reproduces its run bit for
bit -- plant, camera, supervisor (a lost ball: all coils off), estimator and
allocation are the same functions.  Against Gymnasium's SyncVectorEnv of
``PlatformEnv`` (each its own one-member env): N members stepped together are
N independent members, across seeding, truncation and autoreset, bit for bit.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium", reason="gymnasium (magman[rl]) not installed")

import magman.envs  # noqa: E402,F401 - registers the ids
from magman.envs import ENV_IDS  # noqa: E402
from magman.envs.platform import PlatformEnv  # noqa: E402
from magman.envs.vector import ENV, BatchedPlatformVectorEnv  # noqa: E402
from magman.params import ParameterError  # noqa: E402
from magman.scenario import InitialState, builtin_scenario, scenario_from_dict  # noqa: E402
from magman.simulation import simulate  # noqa: E402
from magman.sweep import SCENARIO_DIR, _set_dotted, load_scenario_data  # noqa: E402

TRUTH = ("t_s", "true_positions_m", "true_velocities_m_s", "collisions", "activations",
         "event")


def _pair(env_id, n, **kwargs):
    batched = gym.make_vec(env_id, num_envs=n, **kwargs)
    sync = gym.make_vec(env_id, num_envs=n, vectorization_mode="sync", **kwargs)
    assert isinstance(batched, BatchedPlatformVectorEnv)
    assert isinstance(sync, gym.vector.SyncVectorEnv)
    return batched, sync


def _assert_info_equal(ib, is_):
    assert set(ib) == set(is_)
    for key in is_:
        assert np.array_equal(ib[key], is_[key]), key


def _lockstep(batched, sync, steps, seed, actions=None):
    """Step both with the same seeded random actions; returns the flags seen."""
    ob, ib = batched.reset(seed=seed)
    os_, is_ = sync.reset(seed=seed)
    assert np.array_equal(ob, os_)
    _assert_info_equal(ib, is_)
    sync.action_space.seed(seed)
    flags = np.zeros(2, int)
    for k in range(steps):
        a = sync.action_space.sample() if actions is None else actions(k)
        ob, rb, tb, trb, ib = batched.step(a)
        os_, rs, ts, trs, is_ = sync.step(a)
        assert np.array_equal(ob, os_), f"step {k}: observations differ"
        assert np.array_equal(tb, ts) and np.array_equal(trb, trs), f"step {k}: flags differ"
        assert np.array_equal(rb, rs), f"step {k}: rewards differ"
        _assert_info_equal(ib, is_)
        flags += tb.sum(), trb.sum()
    return flags


@pytest.mark.parametrize("action", ["force", "activation"])
@pytest.mark.parametrize("env_id", list(ENV_IDS))
def test_members_equal_sync_env_across_truncation_and_autoreset(env_id, action):
    # 0.1 s = 27 ticks: 80 steps cross two truncations and autoresets per member
    batched, sync = _pair(env_id, 8, duration_s=0.1, action=action)
    flags = _lockstep(batched, sync, 80, seed=11)
    assert flags[1] == 2 * 8 and flags[0] == 0
    # reseeding a list, then a partial reset, then no seed (each keeps its own)
    seeds = [3, 1, 4, 1, 5, 9, 2, 6]
    ob, _ = batched.reset(seed=seeds)
    os_, _ = sync.reset(seed=seeds)
    assert np.array_equal(ob, os_)
    for _ in range(10):
        a = sync.action_space.sample()
        assert np.array_equal(batched.step(a)[0], sync.step(a)[0])
    mask = np.array([True, False] * 4)
    ob, ib = batched.reset(options={"reset_mask": mask})
    os_, is_ = sync.reset(options={"reset_mask": mask.copy()})
    assert np.array_equal(ob, os_)
    _assert_info_equal(ib, is_)
    for _ in range(30):
        a = sync.action_space.sample()
        rb, rs = batched.step(a), sync.step(a)
        assert np.array_equal(rb[0], rs[0]) and np.array_equal(rb[3], rs[3])


def test_members_on_the_slope_equal_sync_env():
    # released on the slope: the allocation works at the estimate's height h > 0
    s = builtin_scenario("natural_oscillation").replace(
        initial=InitialState(positions_m=((0.075, 0.01),)))
    assert s.platform.surface.flat_radius_m < 0.07
    batched, sync = _pair("magman/NaturalOscillation-v0", 8, scenario=s, duration_s=0.2)
    flags = _lockstep(batched, sync, 80, seed=5)
    assert flags[1] == 8


def test_termination_and_collisions_equal_sync_env():
    # a ball thrown off the surface (terminated, event) ...
    s = builtin_scenario("natural_oscillation").replace(
        initial=InitialState(positions_m=((0.05, 0.0),), velocities_m_s=((2.0, 0.0),)))
    batched, sync = _pair("magman/NaturalOscillation-v0", 4, scenario=s, duration_s=1.0)
    flags = _lockstep(batched, sync, 150, seed=2, actions=lambda k: np.zeros((4, 2)))
    assert flags[0] >= 4  # every member left the surface and was reset
    # ... and two balls rolled into each other (collision penalty in the reward)
    s = builtin_scenario("two_ball_sync").replace(
        initial=InitialState(positions_m=((-0.03, 0.0), (0.03, 0.0)),
                             velocities_m_s=((0.4, 0.0), (-0.4, 0.0))))
    batched, sync = _pair("magman/TwoBallSync-v0", 3, scenario=s, duration_s=0.5)
    _lockstep(batched, sync, 60, seed=4, actions=lambda k: np.zeros((3, 4)))
    assert np.all(batched._env[0][:, ENV.collisions] > 0)


def test_thousand_members_step():
    n = 1000
    envs = gym.make_vec("magman/NaturalOscillation-v0", num_envs=n, duration_s=0.5)
    assert isinstance(envs, BatchedPlatformVectorEnv)
    obs, info = envs.reset(seed=0)
    assert obs.shape == (n, 5) and info["true_positions_m"].shape == (n, 1, 3)
    envs.action_space.seed(0)
    for _ in range(60):  # past the first delivered frame (26 ms = 7 ticks)
        obs, r, term, trunc, info = envs.step(envs.action_space.sample())
    assert obs.shape == (n, 5) and r.shape == (n,) and term.shape == trunc.shape == (n,)
    assert obs.dtype == np.float64 and np.all(np.isfinite(obs)) and np.all(np.isfinite(r))
    assert envs.observation_space.contains(obs)
    # members are seeded 0 + i: different noise, so different measurements
    assert len({tuple(o[:2]) for o in obs}) == n
    assert len({tuple(p[0, :2]) for p in info["true_positions_m"]}) == n
    envs.close()


def _scenario(**keys):
    data = copy.deepcopy(load_scenario_data("natural_oscillation", SCENARIO_DIR))
    for k, v in keys.items():
        _set_dotted(data, k, v)
    data["duration_s"] = 0.2
    return scenario_from_dict(data)


@pytest.mark.parametrize("keys, named", [
    ({"model": "rolling"}, "model = 'rolling'"),
    ({"sensor.mode": "rendered"}, "sensor.mode = 'rendered'"),
])
def test_unsupported_structure_is_refused_by_name(keys, named):
    s = _scenario(**keys)
    for make in (lambda: BatchedPlatformVectorEnv(2, s), lambda: PlatformEnv(s),
                 lambda: gym.make_vec("magman/NaturalOscillation-v0", num_envs=2, scenario=s)):
        with pytest.raises(ParameterError, match=named):
            make()


def _replay(scenario, action, duration_s, push=None):
    """simulate()'s run, and one env member fed simulate()'s forces or activations.

    ``push(t)``: a force (2,) [N] added to the action at t (None: none).
    """
    s = scenario.replace(duration_s=duration_s)
    ref = simulate(s)
    env = PlatformEnv(s, action=action)
    env.reset(seed=s.seed)
    n = ref.positions.shape[0]
    pos, act = [], []
    for k in range(n - 1):
        a = ref.force_desired[k].ravel() if action == "force" else ref.activations[k]
        if push is not None:
            a = a + push(ref.t[k])
        _, _, term, trunc, info = env.step(a)
        assert not term
        pos.append(info["true_positions_m"])
        act.append(info["activations"])
    return ref, np.array(pos), np.array(act)


@pytest.mark.parametrize("action", ["force", "activation"])
def test_fed_simulates_actions_a_member_reproduces_simulate(action):
    ref, pos, act = _replay(builtin_scenario("natural_oscillation"), action, 3.0)
    assert np.array_equal(act, ref.activations[:-1])
    assert np.array_equal(pos, ref.positions[1:])


def test_the_supervisor_switches_the_coils_off_while_the_ball_is_lost():
    # faults_ball_lost: the ball is taken away at 8 s and put back at 11 s; the
    # env's supervisor switches every coil off whatever the agent asks for, and
    # the member follows simulate() through the loss and the re-acquisition
    s = builtin_scenario("faults_ball_lost")
    lost = (8.5, 11.0)  # the supervisor's timeout (0.2 s) after the removal, the return

    def push(t):  # the agent asks for a force while the ball is away
        return np.array([0.02, 0.0]) if lost[0] < t < lost[1] else np.zeros(2)

    ref, pos, act = _replay(s, "force", 12.0, push)
    t = ref.t[:-1]
    assert np.all(ref.force_desired[:-1][(t > lost[0]) & (t < lost[1])] == 0.0)
    assert np.all(act[(t > lost[0]) & (t < lost[1])] == 0.0)
    assert np.any(act[ref.t[:-1] > 11.5] > 0.0)
    assert np.array_equal(act, ref.activations[:-1])
    assert np.array_equal(pos, ref.positions[1:])


@pytest.mark.parametrize("kind", ["observer", "none"])
def test_other_compiled_estimators_serve_the_agent(kind):
    # the agent sees the camera, not the estimate; the estimator feeds the allocation
    ref, pos, act = _replay(_scenario(**{"estimator.kind": kind}), "force", 0.2)
    assert np.array_equal(act, ref.activations[:-1])
    assert np.array_equal(pos, ref.positions[1:])


@pytest.mark.parametrize("kwargs, named", [
    ({"action": "torque"}, "action"),
    ({"num_envs": 0}, "num_envs"),
    ({"render_mode": "human"}, "render_mode"),
])
def test_bad_options_raise_parameter_error(kwargs, named):
    kwargs = {"num_envs": 2, **kwargs}
    with pytest.raises(ParameterError, match=named):
        BatchedPlatformVectorEnv(scenario="natural_oscillation", **kwargs)


def test_unseeded_reset_uses_the_scenarios_seed_for_every_member():
    batched, sync = _pair("magman/Tracking-v0", 3, duration_s=0.1)
    ob, os_ = batched.reset()[0], sync.reset()[0]
    assert np.array_equal(ob, os_)
    sync.action_space.seed(0)
    for _ in range(12):
        a = sync.action_space.sample()
        ob, os_ = batched.step(a)[0], sync.step(a)[0]
        assert np.array_equal(ob, os_)


def test_bad_actions_and_step_before_reset():
    envs = BatchedPlatformVectorEnv(2, "natural_oscillation", duration_s=0.1)
    with pytest.raises(gym.error.ResetNeeded):
        envs.step(np.zeros((2, 2)))
    envs.reset(seed=0)
    with pytest.raises(ParameterError, match="actions"):
        envs.step(np.zeros((3, 2)))
    # NaN and +-inf -> 0, then clipped to the action space
    obs, *_ = envs.step(np.array([[np.nan, 5.0], [-np.inf, 0.01]]))
    lim = envs.single_action_space.high[0]
    assert np.array_equal(obs[:, 3:], [[0.0, lim], [0.0, 0.01]])


def test_render_is_the_first_members_view():
    batched, sync = _pair("magman/TwoBallSync-v0", 2, render_mode="rgb_array", duration_s=0.1)
    batched.reset(seed=1)
    sync.reset(seed=1)
    for _ in range(3):
        a = sync.action_space.sample()
        batched.step(a)
        sync.step(a)
    img = batched.render()
    assert img.dtype == np.uint8 and img.ndim == 3
    assert np.array_equal(img, sync.render()[0])
