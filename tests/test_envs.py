"""Gymnasium environments: the API checker, what the agent sees, seeding, episode ends."""

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium", reason="gymnasium (magman[rl]) not installed")

import magman.envs  # noqa: E402,F401 - registers the ids
from magman.envs import ENV_IDS  # noqa: E402
from magman.envs.platform import PlatformEnv  # noqa: E402
from magman.envs.policy import ShippedControllerPolicy  # noqa: E402
from magman.scenario import InitialState, builtin_scenario  # noqa: E402


@pytest.mark.parametrize("env_id", list(ENV_IDS))
def test_check_env_passes(env_id):
    from gymnasium.utils.env_checker import check_env

    env = gym.make(env_id, duration_s=0.2)
    check_env(env.unwrapped, skip_render_check=True)


def test_activation_mode_passes_check_env():
    from gymnasium.utils.env_checker import check_env

    check_env(PlatformEnv("natural_oscillation", action="activation", duration_s=0.2),
              skip_render_check=True)


def _rollout(env, seed, n=60):
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for k in range(n):
        a = np.full(env.action_space.shape, 0.01 * ((k % 7) - 3))
        obs, *_ = env.step(a)
        out.append(obs)
    return np.array(out)


def test_seeded_resets_are_reproducible():
    env = gym.make("magman/NaturalOscillation-v0")
    a = _rollout(env, 5)
    b = _rollout(env, 5)
    c = _rollout(env, 6)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)  # the camera noise follows the seed


def test_observation_is_the_delayed_noisy_measurement_not_the_truth():
    env = PlatformEnv("natural_oscillation", duration_s=2.0)
    obs, info = env.reset(seed=1)
    dt = env.dt
    s = env.scenario
    period = 1.0 / s.platform.camera.rate_hz
    delay = s.platform.camera.delay_samples * period
    ages, errs = [], []
    for _ in range(400):
        obs, r, term, trunc, info = env.step(np.array([0.05, 0.0]))
        ages.append(obs[2])
        errs.append(np.linalg.norm(obs[:2] - info["true_positions_m"][0, :2]))
    ages = np.array(ages[60:])
    # the age runs from the camera delay to delay + one frame period (zero-order hold)
    assert ages.min() >= delay - 1e-9 and ages.max() <= delay + period + dt + 1e-9
    assert np.all(np.array(errs) > 0)  # never the exact truth
    assert np.array_equal(obs[3:], [0.05, 0.0])  # the previous action


def test_truncated_at_the_duration_terminated_when_a_ball_leaves():
    env = PlatformEnv("natural_oscillation", duration_s=0.1)
    env.reset(seed=0)
    n = 0
    while True:
        n += 1
        _, _, term, trunc, _ = env.step(np.zeros(2))
        if term or trunc:
            break
    assert trunc and not term and n == round(0.1 * 270)
    s = builtin_scenario("natural_oscillation").replace(
        initial=InitialState(positions_m=((0.05, 0.0),), velocities_m_s=((2.0, 0.0),)))
    env = PlatformEnv(s, duration_s=5.0)
    env.reset(seed=0)
    for _ in range(2000):
        _, _, term, trunc, info = env.step(np.zeros(2))
        if term or trunc:
            break
    assert term and not trunc and info["event"] == "left_surface"


def test_shipped_controller_policy_oscillates():
    env = PlatformEnv("natural_oscillation", duration_s=12.0)
    policy = ShippedControllerPolicy(env)
    obs, _ = env.reset(seed=1)
    xs, total, done = [], 0.0, False
    while not done:
        obs, r, term, trunc, info = env.step(policy(obs))
        total += r
        xs.append(info["true_positions_m"][0, :2])
        done = term or trunc
    xs = np.array(xs)
    late = xs[len(xs) // 2:]
    assert not term
    assert np.ptp(late[:, 0]) > 0.1  # through the flat region and up the slopes
    assert np.max(np.abs(late[:, 1])) < 0.005  # regulated across
    zero = PlatformEnv("natural_oscillation", duration_s=12.0)
    zero.reset(seed=1)
    z = sum(zero.step(np.zeros(2))[1] for _ in range(zero.n_ticks))
    assert total > z + 50.0


def test_render_rgb_array():
    env = gym.make("magman/TwoBallSync-v0", render_mode="rgb_array", duration_s=0.1)
    env.reset(seed=0)
    img = env.render()
    assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3
    assert img.std() > 1.0


def _vec(n):
    envs = gym.make_vec("magman/NaturalOscillation-v0", num_envs=n, duration_s=0.5)
    obs, _ = envs.reset(seed=3)
    assert obs.shape == (n, 5)
    for _ in range(30):  # past the first delivered frame (26 ms = 7 ticks)
        obs, r, term, trunc, _ = envs.step(np.zeros((n, 2)))
    assert obs.shape == (n, 5) and r.shape == (n,) and not term.any()
    # members are seeded seed + i: different noise, same start
    assert len({tuple(o[:2]) for o in obs}) > 1
    envs.close()


def test_vector_env_steps():
    _vec(8)


def test_vector_env_steps_1000_members():
    _vec(1000)
