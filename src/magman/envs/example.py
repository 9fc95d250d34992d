"""Run the shipped controllers as policies in the three environments and print their returns.

    python -m magman.envs.example [--duration S] [--seed N]

Beside each, the zero policy (coils off) on the same seed: the return the task's
reward gives for doing nothing.
"""

from __future__ import annotations

import argparse
import json

import gymnasium as gym
import numpy as np

import magman.envs  # noqa: F401 - registers the ids
from magman.envs import ENV_IDS
from magman.envs.policy import ShippedControllerPolicy


def run_episode(env_id: str, duration_s: float, seed: int, zero: bool = False) -> dict:
    """One episode; returns its return, length and whether a ball left."""
    env = gym.make(env_id, duration_s=duration_s)
    policy = None if zero else ShippedControllerPolicy(env.unwrapped)
    obs, _ = env.reset(seed=seed)
    total, steps, terminated, truncated = 0.0, 0, False, False
    while not (terminated or truncated):
        a = np.zeros(env.action_space.shape) if policy is None else policy(obs)
        obs, r, terminated, truncated, info = env.step(a)
        total += r
        steps += 1
    env.close()
    return {"return": total, "steps": steps, "terminated": terminated,
            "collisions": info["collisions"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    out = {}
    for env_id in ENV_IDS:
        out[env_id] = {"shipped": run_episode(env_id, args.duration, args.seed),
                       "zero": run_episode(env_id, args.duration, args.seed, zero=True)}
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
