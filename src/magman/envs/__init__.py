"""Gymnasium environments of the digital twin (optional extra: ``pip install 'magman[rl]'``).

Importing :mod:`magman.envs` registers

* ``magman/NaturalOscillation-v0`` -- the demo scenario (one 110 g ball),
* ``magman/Tracking-v0`` -- ``reference_tracking`` (follow the Sec 5.5.2 reference),
* ``magman/TwoBallSync-v0`` -- ``two_ball_sync`` (two small balls, collisions cost),

all :class:`magman.envs.platform.PlatformEnv`; keyword arguments of
``gymnasium.make`` (``action="activation"``, ``render_mode="rgb_array"``,
``duration_s=...``, ``scenario=...``) go to it.

Vector environments: ``gymnasium.make_vec(ID, num_envs=N, **kwargs)`` gives
:class:`magman.envs.vector.BatchedPlatformVectorEnv` (the ids' vector entry
point): all N members stepped in one compiled call on all cores, the control
tick of ``simulate()`` with the agent as the controller (supervisor included);
``PlatformEnv`` is its one member, so each member is bit-identical to its own
``PlatformEnv`` (seeded ``seed + i``, next-step autoreset, as Gymnasium's
SyncVectorEnv, which ``vectorization_mode="sync"`` gives).  Both serve the
compiled structure (the simplified plant, the camera model with the compiled
faults, every compiled estimator; every shipped scenario but the rendered
ones); any other ``scenario=`` is refused naming its key::

    envs = gym.make_vec("magman/NaturalOscillation-v0", num_envs=1000)
    obs, info = envs.reset(seed=0)
    obs, reward, terminated, truncated, info = envs.step(envs.action_space.sample())

Example -- the shipped controllers as a policy (``python -m magman.envs.example``)::

    import gymnasium as gym
    import magman.envs
    from magman.envs.policy import ShippedControllerPolicy

    env = gym.make("magman/NaturalOscillation-v0", duration_s=20.0)
    policy = ShippedControllerPolicy(env.unwrapped)
    obs, info = env.reset(seed=1)
    total, done = 0.0, False
    while not done:
        obs, r, terminated, truncated, info = env.step(policy(obs))
        total += r
        done = terminated or truncated
"""

from __future__ import annotations

from gymnasium.envs.registration import register, registry

ENV_IDS = {"magman/NaturalOscillation-v0": "natural_oscillation",
           "magman/Tracking-v0": "tracking",
           "magman/TwoBallSync-v0": "two_ball_sync"}
"""Registered ids and their task."""

for _id, _task in ENV_IDS.items():
    if _id not in registry:
        register(id=_id, entry_point="magman.envs.platform:make_task_env",
                 vector_entry_point="magman.envs.vector:make_task_vector_env",
                 kwargs={"task": _task}, disable_env_checker=False)
