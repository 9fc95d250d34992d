"""The digital twin as a Gymnasium environment: the agent is the platform's controller.

:class:`PlatformEnv` is one member of :class:`magman.envs.vector.BatchedPlatformVectorEnv`
(N = 1): the same compiled control tick, with the agent's action instead of
the controller law.  One ``step`` is one control tick (1/270 s).  Below the
agent sit what a controller on the platform has below it: the camera model
(zero-order hold, delay, noise, the compiled ``[faults]``), the control step's
supervisor (a lost ball switches every coil off whatever the action), the
scenario's estimator and -- with ``action="force"`` -- the exact allocation,
which turns the desired in-plane forces [N] into coil activations at the
estimated positions, as ``simulate()`` does.  With ``action="activation"``
the agent sets the K coil activations in [0, 1] directly (clipped; NaN -> 0).

Observation (float64, flat): for every ball the newest delivered measurement
(x, y) [m] (the initial position until the first frame arrives), then its age
[s] (now minus its capture time), then the previous action.  Never the true
state.  ``info`` carries the truth for analysis (``true_positions_m``).

Reward: the task's own figures of merit per tick
(:class:`magman.envs.reward.TaskReward`).  ``terminated`` when a ball leaves the
surface; ``truncated`` at the scenario's duration.  ``reset(seed=...)``
reseeds the camera noise (default: the scenario's seed), so equal seeds give
equal episodes.  ``render_mode="rgb_array"`` renders the overhead camera's
view (:mod:`magman.vision.render`).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

try:
    import gymnasium as gym
except ImportError as exc:  # pragma: no cover - the optional extra
    raise ImportError("magman.envs needs gymnasium: pip install 'magman[rl]'") from exc

from magman.envs.reward import COLLISION_PENALTY, TaskReward
from magman.envs.vector import BatchedPlatformVectorEnv
from magman.scenario import Scenario

__all__ = ["COLLISION_PENALTY", "PlatformEnv", "TaskReward", "episode_return",
           "make_task_env"]


class PlatformEnv(gym.Env):
    """A shipped or given scenario as an environment (see the module docstring).

    Parameters
    ----------
    scenario : str or Scenario
        A shipped scenario name or a :class:`Scenario` (the structure that
        :func:`magman.envs.vector.unsupported_reason` accepts).
    action : str
        ``"force"`` (desired forces (B, 2) [N], flattened) or ``"activation"`` (K).
    render_mode : str, optional
        ``"rgb_array"`` or None.
    duration_s : float, optional
        Episode length [s]; default the scenario's.

    Raises
    ------
    ParameterError
        Unsupported scenario structure (naming the key and value), bad
        ``action`` or ``render_mode``.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 45}

    def __init__(self, scenario: str | Scenario = "natural_oscillation", action: str = "force",
                 render_mode: str | None = None, duration_s: float | None = None) -> None:
        self.members = BatchedPlatformVectorEnv(1, scenario, action=action,
                                                render_mode=render_mode,
                                                duration_s=duration_s)
        v = self.members
        self.scenario = v.scenario
        self.action_mode = action
        self.render_mode = render_mode
        self.action_space = v.single_action_space
        self.observation_space = v.single_observation_space
        self.dt, self.n_ticks, self.force_limit = v.dt, v.n_ticks, v.force_limit
        self.n_balls, self.n_coils, self.surface = v.n_balls, v.n_coils, v.surface
        self._ended = True

    def reset(self, *, seed: int | None = None, options: dict | None = None
              ) -> tuple[np.ndarray, dict]:
        """Start an episode at the scenario's initial state; ``seed`` reseeds the camera noise."""
        super().reset(seed=seed)
        obs, info = self.members.reset(seed=None if seed is None else [int(seed)])
        self._ended = False
        return obs[0].copy(), _one(info)

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        """Apply ``action`` for one control tick."""
        if self._ended:
            raise gym.error.ResetNeeded("the episode ended (or never began): call reset()")
        a = np.asarray(action, dtype=np.float64).reshape(1, -1)
        obs, r, term, trunc, info = self.members.step(a)
        self._ended = bool(term[0] or trunc[0])
        return obs[0].copy(), float(r[0]), bool(term[0]), bool(trunc[0]), _one(info)

    def render(self) -> np.ndarray | None:
        """The overhead camera's view of the true state (H, W, 3) uint8."""
        return self.members.render()


def _one(info: dict[str, Any]) -> dict[str, Any]:
    """The member's info from the batched one (the keys its mask marks)."""
    out: dict[str, Any] = {}
    for key, value in info.items():
        if key.startswith("_") or not info[f"_{key}"][0]:
            continue
        v = value[0]
        out[key] = v.copy() if isinstance(v, np.ndarray) else \
            (v.item() if isinstance(v, np.generic) else v)
    return out


def make_task_env(task: str, **kwargs: Any) -> PlatformEnv:
    """Entry point of the registered ids: the task's shipped scenario as a PlatformEnv."""
    scen = {"natural_oscillation": "natural_oscillation", "tracking": "reference_tracking",
            "two_ball_sync": "two_ball_sync"}[task]
    kwargs.setdefault("scenario", scen)
    return PlatformEnv(**kwargs)


def episode_return(rewards: list[float]) -> float:
    """Sum of an episode's rewards [s] (NaN-safe helper for examples)."""
    return float(math.fsum(r for r in rewards if math.isfinite(r)))
