"""The digital twin as a Gymnasium environment: the agent is the platform's controller.

One ``step`` is one control tick (1/270 s).  Below the agent sit what a
controller on the platform has below it: the camera model (zero-order hold,
delay, noise, any ``[faults]``), and -- with ``action="force"`` -- the
scenario's delay-compensating estimator and the exact allocation, which turns
the desired in-plane forces [N] into coil activations at the estimated
positions, as ``simulate()`` does.  With ``action="activation"`` the agent sets
the K coil activations in [0, 1] directly (clipped; NaN -> 0).

Observation (float64, flat): for every ball the newest delivered measurement
(x, y) [m] (the initial position until the first frame arrives), then its age
[s] (now minus its capture time), then the previous action.  Never the true
state.  ``info`` carries the truth for analysis (``true_positions_m``).

Reward: the task's own figures of merit per tick (see :class:`TaskReward`).
``terminated`` when a ball leaves the surface; ``truncated`` at the scenario's
duration.  ``reset(seed=...)`` reseeds the camera noise (default: the
scenario's seed), so equal seeds give equal episodes.  ``render_mode=
"rgb_array"`` renders the overhead camera's view (:mod:`magman.vision.render`).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

try:
    import gymnasium as gym
    from gymnasium import spaces
except ImportError as exc:  # pragma: no cover - the optional extra
    raise ImportError("magman.envs needs gymnasium: pip install 'magman[rl]'") from exc

from magman.allocation import Allocator
from magman.coilfield import activation_to_weight
from magman.dynamics import PlantSpec, make_model
from magman.metrics import Y_BAND_M
from magman.params import ParameterError
from magman.scenario import Scenario, builtin_scenario
from magman.sources.model import build_source
from magman.step import build_estimator, control_context, controller_field
from magman.surface import Bowl

COLLISION_PENALTY = 10.0
"""Reward per ball-ball impact (TwoBallSync) [-]."""


class TaskReward:
    """Per-tick reward from the task's figures of merit (dimensionless, per second).

    * oscillation (``natural_oscillation``, ``sync_oscillation``): on the flat
      region, the along-axis speed as a fraction of the target speed (capped at
      1), minus (across-axis distance / 5 mm)^2 -- the two conditions of a steady
      oscillation in :mod:`magman.metrics`; sync adds -10 per collision.
    * tracking (``reference_tracking``): -(distance from the reference / 5 mm)^2.

    Multiplied by the tick length, so that an episode's return is in seconds.
    """

    def __init__(self, scenario: Scenario, controller: Any) -> None:
        c = scenario.controller
        kind = scenario.controller_kind
        n = scenario.initial.n_balls
        self.kind = "tracking" if kind == "reference_tracking" else "oscillation"
        angles = np.radians(np.resize(np.asarray(getattr(c, "axis_deg", (0.0,)), float), n))
        self.axis = np.column_stack([np.cos(angles), np.sin(angles)])
        self.perp = np.column_stack([-self.axis[:, 1], self.axis[:, 0]])
        p = scenario.platform
        self.flat = p.surface.flat_radius_m
        # target flat speed: the controller's nominal speed, or F_m / b (Sec 5.5.3)
        v = getattr(c, "speed_m_s", None)
        if v is None:
            v = getattr(c, "force_n", 0.025) * p.ball.force_scale / max(p.plant.friction_b, 1e-9)
            v = min(v, getattr(c, "v_max_m_s", v))
        self.v_target = float(v)
        self.controller = controller  # for the reference of the tracking task
        self.collisions = kind == "sync_oscillation"

    def __call__(self, t: float, dt: float, pos: np.ndarray, vel: np.ndarray,
                 new_impacts: int) -> float:
        """Reward of one tick [s]."""
        xy, v = pos[:, :2], vel[:, :2]
        if self.kind == "tracking":
            ref = self.controller.reference_positions(t)
            if ref is None:  # ReferenceTracking: the along-axis reference of each ball
                along = np.array([self.controller.reference(t - ph)[0]
                                  for ph in self.controller.phase])
                ref = along[:, None] * self.axis
            return -dt * float(np.sum((np.linalg.norm(xy - ref, axis=1) / Y_BAND_M) ** 2))
        across = np.einsum("ij,ij->i", xy, self.perp)
        along_v = np.abs(np.einsum("ij,ij->i", v, self.axis))
        inside = np.linalg.norm(xy, axis=1) < self.flat
        r = np.sum(np.where(inside, np.minimum(along_v / self.v_target, 1.0), 0.0))
        r -= np.sum((across / Y_BAND_M) ** 2)
        out = dt * float(r)
        if self.collisions:
            out -= COLLISION_PENALTY * new_impacts
        return out


class PlatformEnv(gym.Env):
    """A shipped or given scenario as an environment (see the module docstring).

    Parameters
    ----------
    scenario : str or Scenario
        A shipped scenario name or a :class:`Scenario`.
    action : str
        ``"force"`` (desired forces (B, 2) [N], flattened) or ``"activation"`` (K).
    render_mode : str, optional
        ``"rgb_array"`` or None.
    duration_s : float, optional
        Episode length [s]; default the scenario's.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 45}

    def __init__(self, scenario: str | Scenario = "natural_oscillation", action: str = "force",
                 render_mode: str | None = None, duration_s: float | None = None) -> None:
        s = builtin_scenario(scenario) if isinstance(scenario, str) else scenario
        if duration_s is not None:
            s = s.replace(duration_s=float(duration_s))
        if action not in ("force", "activation"):
            raise ParameterError(f"action must be 'force' or 'activation', got {action!r}")
        if render_mode not in (None, "rgb_array"):
            raise ParameterError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.scenario = s
        self.action_mode = action
        self.render_mode = render_mode
        p = s.platform
        self.dt = 1.0 / p.rates.control_rate_hz
        self.n_ticks = int(round(s.duration_s / self.dt))
        self.n_balls = s.initial.n_balls
        self.n_coils = p.coils.n_coils
        self.plant_spec = PlantSpec.from_platform(p)
        self.surface = Bowl(p.surface).centre(p.ball.radius_m)
        self.force_limit = 0.2 * p.ball.force_scale
        if action == "force":
            self.action_space = spaces.Box(-self.force_limit, self.force_limit,
                                           (2 * self.n_balls,), np.float64)
        else:
            self.action_space = spaces.Box(0.0, 1.0, (self.n_coils,), np.float64)
        reach = p.surface.build_radius_m + 0.05
        n_act = self.action_space.shape[0]
        low = np.concatenate([np.full(2 * self.n_balls, -reach), [0.0],
                              self.action_space.low])
        high = np.concatenate([np.full(2 * self.n_balls, reach), [s.duration_s + 1.0],
                               self.action_space.high])
        self.observation_space = spaces.Box(low, high, (2 * self.n_balls + 1 + n_act,),
                                            np.float64)
        self._renderer = None
        self._seed = s.seed

    # -- episode ---------------------------------------------------------------------

    def reset(self, *, seed: int | None = None, options: dict | None = None
              ) -> tuple[np.ndarray, dict]:
        """Start an episode at the scenario's initial state; ``seed`` reseeds the camera noise."""
        super().reset(seed=seed)
        if seed is not None:
            self._seed = int(seed)
        s = self.scenario.replace(seed=self._seed)
        self.plant = make_model(s.model, self.plant_spec)
        pos0, vel0, spin0 = s.initial.arrays()
        self.x = self.plant.initial_state(pos0, vel0, spin=spin0)
        self._state: dict[str, Any] = {}
        has_orient = hasattr(self.plant, "orientation")

        def truth():
            return self._state["c"], self._state["v"], \
                self.plant.orientation(self._state["x"]) if has_orient else None

        self.source = build_source(s, np.random.default_rng(self._seed), truth)
        self.estimator = build_estimator(s, self.surface)
        self.allocator = Allocator(controller_field(s), s.platform.coils, s.allocation)
        controller = s.controller_class(s.controller, control_context(s, self.surface))
        self.reward_fn = TaskReward(s, controller)
        self.k = 0
        self.t = 0.0
        self.applied = np.zeros((self.n_balls, 2))
        self.last_meas = pos0.copy()
        self.last_capture = 0.0
        self.prev_action = np.zeros(self.action_space.shape, np.float64)
        self.impacts = 0
        self._sense()
        return self._obs(), self._info()

    def _sense(self) -> None:
        """Read the plant's kinematics and deliver what the camera has for this tick."""
        c, v = self.plant.kinematics(self.x)
        self._state.update(c=c, v=v, x=self.x)
        self.delivered = self.source.poll(self.t)
        for m in self.delivered:
            ok = np.all(np.isfinite(m.positions_m), axis=1)
            if np.any(ok) and m.capture_s >= self.last_capture:
                self.last_meas = np.where(ok[:, None], m.positions_m, self.last_meas)
                self.last_capture = m.capture_s

    def _obs(self) -> np.ndarray:
        lim = self.observation_space.high[0]
        meas = np.clip(self.last_meas.ravel(), -lim, lim)
        age = min(max(self.t - self.last_capture, 0.0), self.observation_space.high[2 *
                                                                               self.n_balls])
        return np.concatenate([meas, [age], self.prev_action]).astype(np.float64)

    def _info(self) -> dict[str, Any]:
        return {"t_s": self.t, "true_positions_m": self._state["c"].copy(),
                "true_velocities_m_s": self._state["v"].copy(), "collisions": self.impacts}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        """Apply ``action`` for one control tick."""
        a = np.nan_to_num(np.asarray(action, dtype=np.float64).reshape(self.action_space.shape),
                          nan=0.0, posinf=0.0, neginf=0.0)
        a = np.clip(a, self.action_space.low, self.action_space.high)
        est = self.estimator.update(self.t, self.delivered, self.applied)
        if self.action_mode == "force":
            est_h = self.surface.height(est[:, 0], est[:, 1])
            alloc = self.allocator.solve(np.column_stack([est[:, :2], est_h]),
                                         a.reshape(self.n_balls, 2))
            u = np.clip(alloc.activations, 0.0, 1.0)
            self.applied = alloc.force_n
        else:
            u = a
            w = activation_to_weight(u, self.scenario.platform.coils)
            est_h = self.surface.height(est[:, 0], est[:, 1])
            G = self.allocator.gain_matrix(np.column_stack([est[:, :2], est_h]))
            self.applied = (G @ w).reshape(self.n_balls, 2)
        w = activation_to_weight(u, self.scenario.platform.coils)
        before = int(self.plant.impacts[0])
        self.x, event = self.plant.advance(self.x, w, self.t, self.dt)
        new_impacts = int(self.plant.impacts[0]) - before
        self.impacts += new_impacts
        self.k += 1
        self.t = self.k * self.dt
        self.prev_action = a
        terminated = event is not None
        if not terminated:
            self._sense()
        else:
            c, v = self.plant.kinematics(self.x)
            self._state.update(c=c, v=v, x=self.x)
            self.delivered = []
        c, v = self._state["c"], self._state["v"]
        reward = self.reward_fn(self.t, self.dt, c, v, new_impacts)
        truncated = (not terminated) and self.k >= self.n_ticks
        info = self._info()
        info["activations"] = u
        if event is not None:
            info["event"] = event
        return self._obs(), float(reward), terminated, truncated, info

    def render(self) -> np.ndarray | None:
        """The overhead camera's view of the true state (H, W, 3) uint8."""
        if self.render_mode != "rgb_array":
            return None
        if self._renderer is None:
            from magman.vision.pinhole import PinholeCamera
            from magman.vision.render import Renderer, default_looks

            p = self.scenario.platform
            self._renderer = Renderer(PinholeCamera.overhead(), p.surface)
            self._looks = default_looks(self.n_balls, p.ball.radius_m)
        c = self._state["c"]
        rb = self.scenario.platform.ball.radius_m
        world = np.column_stack([c[:, :2], c[:, 2] + rb])
        return self._renderer.render(world, self._looks, seed=self.k).image


def make_task_env(task: str, **kwargs: Any) -> PlatformEnv:
    """Entry point of the registered ids: the task's shipped scenario as a PlatformEnv."""
    scen = {"natural_oscillation": "natural_oscillation", "tracking": "reference_tracking",
            "two_ball_sync": "two_ball_sync"}[task]
    kwargs.setdefault("scenario", scen)
    return PlatformEnv(**kwargs)


def episode_return(rewards: list[float]) -> float:
    """Sum of an episode's rewards [s] (NaN-safe helper for examples)."""
    return float(math.fsum(r for r in rewards if math.isfinite(r)))
