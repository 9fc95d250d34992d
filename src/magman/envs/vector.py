"""A vector environment on the compiled loop: N members of one scenario in one compiled call.

:class:`BatchedPlatformVectorEnv` is ``gymnasium.make_vec(ID, num_envs=N)`` for
the registered ids (see :mod:`magman.envs`), and
:class:`magman.envs.platform.PlatformEnv` is its one member (N = 1).  The
members are a compiled model (:func:`magman.compiled.compile` with
``agent=``): the agent is the controller, and every ``step`` advances all
members by one control tick (1/270 s) in ONE call of a numba kernel spread
over the cores (``numba.prange``).

Each member runs the control tick of ``simulate()``, the very compiled
functions of :mod:`magman.batch` (:func:`~magman.batch.sense_tick`: the camera
model with any compiled ``[faults]``; :func:`~magman.batch.act_tick`: the
supervisor's gate and verdict, the scenario's estimator and its reset, then the
agent's action instead of the controller law -- the desired forces, which the
exact allocation turns into activations at the estimate, or the activations
themselves -- and the coil weights) and the plant
(:func:`magman.member_steps.advance_one`).  With the supervisor included, a
lost ball switches every coil off whatever the action (``info["activations"]``
says what the coils got).  Fed the forces (or activations) that ``simulate()``
asked for, a member therefore reproduces ``simulate()``'s run bit for bit
(``tests/test_envs_vector.py``).

Observation (float64, flat): for every ball the newest delivered measurement
(x, y) [m] (the initial position until the first frame arrives), then its age
[s] (now minus its capture time), then the previous action.  Never the true
state; ``info`` carries the truth (``true_positions_m``) for analysis.  The
reward is :class:`magman.envs.reward.TaskReward`.  ``terminated`` when a ball
leaves the surface; ``truncated`` at the scenario's duration.

Autoreset follows Gymnasium's ``AutoresetMode.NEXT_STEP`` as SyncVectorEnv
does: the ``step`` after a member's episode ended resets that member (its
action ignored; reward 0, both flags False, its ``info`` the reset's).  A
member reset without a seed restarts with the seed it had (its episode
repeats).  ``info`` holds the truth of every member as SyncVectorEnv batches
``PlatformEnv``'s info (each key with its ``_key`` mask).

Supported structure: what :func:`magman.compiled.plant_side_reason` accepts
(the simplified plant, ``sensor.mode = "model"``, the compiled faults, any
compiled estimator); others raise :class:`magman.params.ParameterError`
naming the key (``simulate()`` runs them with the scenario's controller).
``render()`` returns the first member's camera view.

Memory: the camera noise of a whole episode is drawn at reset, N x (duration
x f_cam + 3) x (B + 3) x 2 doubles (1000 members of the 20 s demo: 44 MB).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import fields, replace
from typing import Any

import numba as nb
import numpy as np

try:
    import gymnasium as gym
    from gymnasium import spaces
    from gymnasium.vector import AutoresetMode, VectorEnv
    from gymnasium.vector.utils import batch_space
except ImportError as exc:  # pragma: no cover - the optional extra
    raise ImportError("magman.envs needs gymnasium: pip install 'magman[rl]'") from exc

from magman.batch import act_tick, sense_tick
from magman.compiled import IS, compile, member_draws, plant_side_reason
from magman.dynamics import EVENTS
from magman.envs.reward import TaskReward
from magman.layouts import ENDED, FP, layout
from magman.member_steps import advance_one
from magman.params import ParameterError
from magman.scenario import Scenario, builtin_scenario
from magman.surface import Bowl, surface_local

__all__ = ["BatchedPlatformVectorEnv", "env_spaces", "render_view", "unsupported_reason"]

ENV = layout("ENV", (
    ("tick", "-", "control ticks of the episode so far"),
    ("n_due", "-", "frames delivered at this tick, not yet given to the control step"),
    ("collisions", "-", "ball-ball impacts in the episode"),
    ("new_impacts", "-", "impacts of the last tick"),
    ("event", "-", "the plant's event code of the last tick (magman.dynamics.EVENTS)"),
    ("error", "-", "nonzero: the member left the compiled path (1 camera, 2 control step)"),
))
"""Columns of the env's own integer state ``env_i`` (M, len(ENV))."""

_STEP, _RESET, _KEEP = 0, 1, 2
"""What the kernel does with a member: a step with its action, a reset, nothing."""


def unsupported_reason(scenario: Scenario) -> str | None:
    """Why ``scenario`` cannot run in the environments (None: it can).

    Names the scenario key and its value (the agent is the controller, so only
    the plant, camera and estimator matter: :func:`magman.compiled.plant_side_reason`).
    """
    return plant_side_reason(scenario)


def env_spaces(scenario: Scenario, action: str) -> tuple[spaces.Box, spaces.Box, float]:
    """One member's (action space, observation space, force limit [N]).

    ``action="force"``: the desired in-plane forces (2 B,) [N] within +-0.2 N
    scaled to the ball; ``"activation"``: the K coil activations in [0, 1].
    """
    p = scenario.platform
    n = scenario.initial.n_balls
    limit = 0.2 * p.ball.force_scale
    if action == "force":
        act = spaces.Box(-limit, limit, (2 * n,), np.float64)
    else:
        act = spaces.Box(0.0, 1.0, (p.coils.n_coils,), np.float64)
    reach = p.surface.build_radius_m + 0.05
    low = np.concatenate([np.full(2 * n, -reach), [0.0], act.low])
    high = np.concatenate([np.full(2 * n, reach), [scenario.duration_s + 1.0], act.high])
    return act, spaces.Box(low, high, (2 * n + 1 + act.shape[0],), np.float64), limit


# -- the compiled step ------------------------------------------------------------------

@nb.njit(cache=True)
def _sense(m: int, k: int, kind: int, model: tuple, state: tuple, env: tuple,
           camera: bool) -> None:
    """Member m at tick k: its truth, the frames the camera delivers, the newest measurement.

    The measurement is the newest delivered frame (as delivered, before the
    supervisor's gate) with a finite ball: its finite balls replace the held
    ones.  ``camera`` False (a terminated tick): nothing is delivered.
    """
    env_i, env_f, last_meas, prev_a, obs, cen, vel = env
    sp = model[2]
    x = state[2][0][m]
    pend_t, pend_y = state[3]
    p = sp[m]
    B = x.shape[0]
    for b in range(B):  # the centre and its velocity on the surface (SimplifiedModel.kinematics)
        h, hx, hy, _, _, _ = surface_local(kind, p, x[b, 0], x[b, 1])
        cen[m, b, 0] = x[b, 0]
        cen[m, b, 1] = x[b, 1]
        cen[m, b, 2] = h
        vel[m, b, 0] = x[b, 2]
        vel[m, b, 1] = x[b, 3]
        vel[m, b, 2] = hx * x[b, 2] + hy * x[b, 3]
    env_i[m, ENV.n_due] = 0
    if not camera:
        return
    n_due = sense_tick(m, k, model, state)
    if n_due < 0:  # queue overflow / out-of-order delivery: impossible at a fixed delay
        env_i[m, ENV.error] = 1
        return
    env_i[m, ENV.n_due] = n_due
    for j in range(n_due):
        c = pend_t[m, j, 0]
        any_ok = False
        for b in range(B):
            if np.isfinite(pend_y[m, j, b, 0]) and np.isfinite(pend_y[m, j, b, 1]):
                any_ok = True
        if any_ok and c >= env_f[m, 0]:
            for b in range(B):
                if np.isfinite(pend_y[m, j, b, 0]) and np.isfinite(pend_y[m, j, b, 1]):
                    last_meas[m, b, 0] = pend_y[m, j, b, 0]
                    last_meas[m, b, 1] = pend_y[m, j, b, 1]
            env_f[m, 0] = c


@nb.njit(cache=True)
def _observe(m: int, t: float, env: tuple, lim: float, age_max: float) -> None:
    """The agent's observation: clipped measurement, its age [s], the previous action."""
    env_i, env_f, last_meas, prev_a, obs, cen, vel = env
    B = last_meas.shape[1]
    for b in range(B):
        obs[m, 2 * b] = min(max(last_meas[m, b, 0], -lim), lim)
        obs[m, 2 * b + 1] = min(max(last_meas[m, b, 1], -lim), lim)
    obs[m, 2 * B] = min(max(t - env_f[m, 0], 0.0), age_max)
    for i in range(prev_a.shape[1]):
        obs[m, 2 * B + 1 + i] = prev_a[m, i]


@nb.njit(cache=True)
def _member(m: int, mode: int, kind: int, model: tuple, state: tuple, env: tuple,
            limits: tuple) -> None:
    """A reset (at tick 0) or a step of member m; its state was reset by the caller."""
    env_i, env_f, last_meas, prev_a, obs, cen, vel = env
    lim, age_max = limits
    dt = model[0][m, FP.dt]
    ist, plant = state[0], state[2]
    ctrl_in = state[7][4]
    if mode == _RESET:
        for j in range(env_i.shape[1]):
            env_i[m, j] = 0
        env_f[m, 0] = 0.0
        last_meas[m] = state[4][0][m]  # the estimator's start: the initial positions
        prev_a[m] = 0.0
        _sense(m, 0, kind, model, state, env, True)
        _observe(m, 0.0, env, lim, age_max)
        return
    k = env_i[m, ENV.tick]
    env_i[m, ENV.new_impacts] = 0
    env_i[m, ENV.event] = 0
    if not act_tick(m, k, env_i[m, ENV.n_due], kind, model, state):
        env_i[m, ENV.error] = 2
        return
    impacts = plant[1]
    before = impacts[m, 0]
    advance_one(m, kind, model, plant, ist)
    env_i[m, ENV.new_impacts] = impacts[m, 0] - before
    env_i[m, ENV.collisions] += impacts[m, 0] - before
    ended = ist[m, IS.status] == ENDED
    if ended:
        env_i[m, ENV.event] = ist[m, IS.event]
    k += 1
    env_i[m, ENV.tick] = k
    for i in range(prev_a.shape[1]):
        prev_a[m, i] = ctrl_in[m, i]
    _sense(m, k, kind, model, state, env, not ended)
    _observe(m, k * dt, env, lim, age_max)


@nb.njit(parallel=True, cache=True)
def _step_members(mode: np.ndarray, kind: int, model: tuple, state: tuple, env: tuple,
                  limits: tuple) -> None:  # pragma: no cover - compiled
    # A parallel loop takes arrays, not tuples of them: the leaves go in, each
    # member rebuilds the same tuples.
    fp, ip, sp, coils, axes, noise = model
    ist, fst, plant, cam, pred, alloc, sup, ctrl = state
    xs, impacts, pwork, wpl = plant
    pend_t, pend_y = cam
    e_pos, e_vel, z_pos, z_vel, pcov, seg_t, seg_f, scr_f, scr_dt, scr_f2, applied = pred
    apos, fdes, wsG, wsF, wsub, wsstat, wsw, wsM, wsr, wsy, wsws, wsgn, wse, wsout = alloc
    held, sb, ss, sc, sidx, est_prev = sup
    est, cs0, pid, cs, ctrl_in = ctrl
    env_i, env_f, last_meas, prev_a, obs, cen, vel = env
    for m in nb.prange(fp.shape[0]):
        if mode[m] == _KEEP:
            continue
        _member(m, mode[m], kind, (fp, ip, sp, coils, axes, noise),
                (ist, fst, (xs, impacts, pwork, wpl), (pend_t, pend_y),
                 (e_pos, e_vel, z_pos, z_vel, pcov, seg_t, seg_f, scr_f, scr_dt, scr_f2,
                  applied),
                 (apos, fdes, wsG, wsF, wsub, wsstat, wsw, wsM, wsr, wsy, wsws, wsgn, wse,
                  wsout),
                 (held, sb, ss, sc, sidx, est_prev), (est, cs0, pid, cs, ctrl_in)),
                (env_i, env_f, last_meas, prev_a, obs, cen, vel), limits)


@nb.njit(cache=True)
def _step_members_serial(mode: np.ndarray, kind: int, model: tuple, state: tuple, env: tuple,
                         limits: tuple) -> None:  # pragma: no cover - compiled
    # one member (PlatformEnv): a parallel launch costs more than the tick itself, and
    # on a busy machine it waits milliseconds for the other thread
    for m in range(model[0].shape[0]):
        if mode[m] != _KEEP:
            _member(m, mode[m], kind, model, state, env, limits)


# -- the environment ----------------------------------------------------------------------


class BatchedPlatformVectorEnv(VectorEnv):
    """N independent members of one scenario stepped in one compiled call (module docstring).

    Parameters
    ----------
    num_envs : int
        Number of members N (>= 1).
    scenario : str or Scenario
        A shipped scenario name or a :class:`Scenario` (supported structure only).
    action : str
        ``"force"`` (desired in-plane forces (N, 2 B) [N]) or ``"activation"``
        (coil activations (N, K) in [0, 1]).
    render_mode : str, optional
        ``"rgb_array"`` (``render()`` draws the first member) or None.
    duration_s : float, optional
        Episode length [s]; default the scenario's.

    Raises
    ------
    ParameterError
        Unsupported scenario structure (naming the key and value), bad
        ``action``, ``render_mode`` or ``num_envs``.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 45,
                "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int, scenario: str | Scenario = "natural_oscillation",
                 action: str = "force", render_mode: str | None = None,
                 duration_s: float | None = None) -> None:
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) \
                or num_envs < 1:
            raise ParameterError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        if action not in ("force", "activation"):
            raise ParameterError(f"action must be 'force' or 'activation', got {action!r}")
        if render_mode not in (None, "rgb_array"):
            raise ParameterError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        s = builtin_scenario(scenario) if isinstance(scenario, str) else scenario
        if duration_s is not None:
            s = s.replace(duration_s=float(duration_s))
        why = unsupported_reason(s)
        if why is not None:
            raise ParameterError(f"{why}: the environments run the compiled loop; "
                                 f"simulate() runs this scenario with its own controller")
        M = self.num_envs = int(num_envs)
        self.scenario = s
        self.action_mode = action
        self.render_mode = render_mode
        act, ob, self.force_limit = env_spaces(s, action)
        self.single_action_space, self.single_observation_space = act, ob
        self.action_space = batch_space(act, M)
        self.observation_space = batch_space(ob, M)
        p = s.platform
        self.dt = 1.0 / p.rates.control_rate_hz
        self.n_balls = s.initial.n_balls
        self.n_coils = p.coils.n_coils
        self.surface = Bowl(p.surface).centre(p.ball.radius_m)
        one = compile(s, agent=action)
        self.n_ticks = int(one.n_ticks[0])
        # M copies of the member; each member's draws follow its own seed (reset)
        self.model = replace(one, scenarios=(s,) * M, **{
            f.name: np.ascontiguousarray(np.repeat(getattr(one, f.name), M, axis=0))
            for f in fields(one) if isinstance(getattr(one, f.name), np.ndarray)})
        self._fresh = self.model.initial_state()
        self.state = self.model.initial_state()
        B, A = self.n_balls, act.shape[0]
        z = np.zeros
        self._env = (z((M, len(ENV)), dtype=np.int64), z((M, 1)), z((M, B, 2)), z((M, A)),
                     z((M, ob.shape[0])), z((M, B, 3)), z((M, B, 3)))
        self._limits = (float(ob.high[0]), float(ob.high[2 * B]))
        self.reward_fn = TaskReward(s, self.n_ticks)
        self._seeds = [int(s.seed)] * M
        self._drawn: list[int | None] = [int(s.seed)] * M  # the seed of each member's draws
        self._autoreset = np.zeros(M, dtype=np.bool_)
        self._started = False
        self._view: dict[str, Any] = {}

    # -- the kernel ------------------------------------------------------------------

    def _run(self, mode: np.ndarray) -> None:
        reset = np.flatnonzero(mode == _RESET)
        for i in reset:
            self._restart(int(i))
        kernel = _step_members if self.num_envs > 1 else _step_members_serial
        kernel(mode, self.model.kind, self.model.arrays, self.state.arrays, self._env,
               self._limits)
        err = self._env[0][:, ENV.error]
        if np.any(err):
            i = int(np.flatnonzero(err)[0])
            part = "camera model's timing" if err[i] == 1 else "compiled control step"
            raise RuntimeError(f"member {i} left the {part} at tick "
                               f"{int(self._env[0][i, ENV.tick])} (estimator.kind = "
                               f"{self.scenario.estimator.kind!r}: only the predictor's "
                               f"reset after a lost ball is compiled)")

    def _restart(self, i: int) -> None:
        # the member's state as compile() made it, and its draws for its seed
        for f in fields(self.state):
            getattr(self.state, f.name)[i] = getattr(self._fresh, f.name)[i]
        seed = self._seeds[i]
        if self._drawn[i] != seed:
            _, draws = member_draws(self.scenario.replace(seed=seed), self.n_ticks * self.dt)
            self.model.noise[i, :draws.shape[0]] = draws  # the env owns its model's draws
            self._drawn[i] = seed

    # -- Gymnasium API ----------------------------------------------------------------

    def reset(self, *, seed: int | Sequence[int | None] | None = None,
              options: dict | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset the members (all, or those of ``options["reset_mask"]``).

        Parameters
        ----------
        seed : int or sequence, optional
            An int seeds member i with ``seed + i``; a sequence gives one seed
            (or None) per member.  A member reset with None keeps the seed it
            had (first: the scenario's), as ``PlatformEnv.reset()`` does.
        options : dict, optional
            ``{"reset_mask": mask}`` (bool (N,)) resets only those members, as
            SyncVectorEnv does.

        Returns
        -------
        obs : ndarray, (N, n_obs)
            Per member: measurement (x, y) [m] per ball, its age [s], previous
            action (zeros).
        info : dict
            ``t_s`` [s], ``true_positions_m`` (N, B, 3) [m],
            ``true_velocities_m_s`` (N, B, 3) [m/s], ``collisions``; each with
            its ``_key`` mask.
        """
        M = self.num_envs
        if seed is None:
            seeds: list[int | None] = [None] * M
        elif isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
            seeds = [int(seed) + i for i in range(M)]
        else:
            seeds = list(seed)
            if len(seeds) != M:
                raise ParameterError(f"seed: a list must have num_envs = {M} entries, "
                                     f"got {len(seeds)}")
        mask = np.ones(M, dtype=np.bool_)
        if options is not None and "reset_mask" in options:
            mask = np.asarray(options["reset_mask"])
            if mask.shape != (M,) or mask.dtype != np.bool_ or not mask.any():
                raise ParameterError(f"options['reset_mask'] must be a bool array of shape "
                                     f"({M},) with a True entry, got {options['reset_mask']!r}")
        for i in np.flatnonzero(mask):
            if seeds[i] is not None:
                self._seeds[i] = int(seeds[i])
        if isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
            super().reset(seed=int(seed))  # the vector env's own np_random
        self._run(np.where(mask, _RESET, _KEEP).astype(np.int64))
        self._autoreset[mask] = False
        self._started = True
        return self._env[4].copy(), self._info(mask, stepped=np.zeros(M, np.bool_),
                                               terminated=np.zeros(M, np.bool_))

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                 np.ndarray, dict[str, Any]]:
        """One control tick (1/270 s) of every member; members whose episode ended are reset.

        Parameters
        ----------
        actions : array_like, (N, 2 B) or (N, K)
            Desired forces [N] or coil activations [-]; NaN and +-inf -> 0,
            then clipped to the action space.

        Returns
        -------
        obs, rewards, terminated, truncated, info
            Batched as SyncVectorEnv returns them: (N, n_obs) float64, (N,)
            float64 [s], (N,) bool, (N,) bool; ``info`` as :meth:`reset`'s plus
            ``activations`` (N, K) (what the coils got: zeros when the
            supervisor switched them off) of the stepped members and ``event``
            (the plant's event name) of the terminated ones.
        """
        if not self._started:
            raise gym.error.ResetNeeded("call reset() before step()")
        M = self.num_envs
        sa = self.single_action_space
        a = np.asarray(actions, dtype=np.float64)
        if a.size != M * sa.shape[0]:
            raise ParameterError(f"actions must have shape ({M}, {sa.shape[0]}), "
                                 f"got {a.shape}")
        a = np.nan_to_num(a.reshape(M, sa.shape[0]), nan=0.0, posinf=0.0, neginf=0.0)
        np.clip(a, sa.low, sa.high, out=self.state.ctrl_in)
        reset = self._autoreset.copy()
        self._run(np.where(reset, _RESET, _STEP).astype(np.int64))
        env_i = self._env[0]
        stepped = ~reset
        terminated = (env_i[:, ENV.event] != 0) & stepped
        truncated = ~terminated & stepped & (env_i[:, ENV.tick] >= self.n_ticks)
        rewards = np.where(stepped, self.reward_fn(env_i[:, ENV.tick], self._env[5],
                                                   self._env[6], env_i[:, ENV.new_impacts]),
                           0.0)
        self._autoreset = terminated | truncated
        info = self._info(np.ones(M, np.bool_), stepped, terminated)
        return self._env[4].copy(), rewards, terminated, truncated, info

    def _info(self, present: np.ndarray, stepped: np.ndarray, terminated: np.ndarray
              ) -> dict[str, Any]:
        """The members' truth, batched as SyncVectorEnv batches infos (``_key`` masks)."""
        env_i, cen, vel = self._env[0], self._env[5], self._env[6]
        M, K = self.num_envs, self.n_coils
        keep = present[:, None, None]
        info: dict[str, Any] = {
            "t_s": np.where(present, env_i[:, ENV.tick] * self.dt, 0.0),
            "_t_s": present.copy(),
            "true_positions_m": np.where(keep, cen, 0.0), "_true_positions_m": present.copy(),
            "true_velocities_m_s": np.where(keep, vel, 0.0),
            "_true_velocities_m_s": present.copy(),
            "collisions": np.where(present, env_i[:, ENV.collisions], 0),
            "_collisions": present.copy()}
        if stepped.any():
            info["activations"] = np.where(stepped[:, None], self.state.wsout[:, :K], 0.0)
            info["_activations"] = stepped.copy()
        if terminated.any():
            ev = np.full(M, None, dtype=object)
            for i in np.flatnonzero(terminated):
                ev[i] = EVENTS[int(env_i[i, ENV.event])]
            info["event"] = ev
            info["_event"] = terminated.copy()
        return info

    def render(self) -> np.ndarray | None:
        """The first member's overhead camera view (H, W, 3) uint8 (None without render_mode)."""
        if self.render_mode != "rgb_array" or not self._started:
            return None
        return render_view(self.scenario, self._env[5][0], int(self._env[0][0, ENV.tick]),
                           self._view)

    def close_extras(self, **kwargs: Any) -> None:
        """Nothing to release (the members are arrays)."""


def render_view(scenario: Scenario, centres: np.ndarray, tick: int, cache: dict) -> np.ndarray:
    """The overhead camera's view (H, W, 3) uint8 of balls at ``centres`` (B, 3) [m].

    ``cache`` keeps the renderer between calls; the image noise is seeded by ``tick``.
    """
    if "renderer" not in cache:
        from magman.vision.pinhole import PinholeCamera  # heavy: OpenCV, only to render
        from magman.vision.render import Renderer, default_looks

        p = scenario.platform
        cache["renderer"] = Renderer(PinholeCamera.overhead(), p.surface)
        cache["looks"] = default_looks(scenario.initial.n_balls, p.ball.radius_m)
    rb = scenario.platform.ball.radius_m
    world = np.column_stack([centres[:, :2], centres[:, 2] + rb])
    return cache["renderer"].render(world, cache["looks"], seed=tick).image


def make_task_vector_env(task: str, num_envs: int = 1, **kwargs: Any) -> VectorEnv:
    """Vector entry point of the registered ids: the compiled members.

    With ``max_episode_steps`` (Gymnasium's per-env TimeLimit wrapper),
    Gymnasium's SyncVectorEnv of the task's wrapped ``PlatformEnv``.
    """
    from magman.envs import ENV_IDS  # the package registers this module's entry points

    scen = {"natural_oscillation": "natural_oscillation", "tracking": "reference_tracking",
            "two_ball_sync": "two_ball_sync"}[task]
    if "max_episode_steps" in kwargs:
        env_id = {v: k for k, v in ENV_IDS.items()}[task]
        return gym.vector.SyncVectorEnv([lambda: gym.make(env_id, **kwargs)] * int(num_envs))
    kwargs.setdefault("scenario", scen)
    return BatchedPlatformVectorEnv(num_envs, **kwargs)


def warm_up_vector_env() -> float:
    """Compile (or load) the env kernel (one signature serves both action modes); wall time [s]."""
    import time

    t0 = time.perf_counter()
    env = BatchedPlatformVectorEnv(2, "natural_oscillation", duration_s=0.05)
    env.reset(seed=0)
    for _ in range(8):  # past the first delivered frame: every branch of the kernel runs
        env.step(np.zeros((2, 2)))
    return time.perf_counter() - t0
