"""A vector environment on the batched loop: N members of one scenario in one compiled call.

:class:`BatchedPlatformVectorEnv` is ``gymnasium.make_vec(ID, num_envs=N)`` for
the registered ids (see :mod:`magman.envs`).  Member ``i`` is the
:class:`magman.envs.platform.PlatformEnv` of the scenario, seeded ``seed + i``
as Gymnasium's :class:`~gymnasium.vector.SyncVectorEnv` seeds its members, and
every ``step`` advances all members by one control tick (1/270 s) in ONE call
of a numba kernel spread over the cores (``numba.prange`` over pairs of
members).

Each member computes what its own ``PlatformEnv`` computes, with the same
compiled functions and the same IEEE operations in the same order: the camera
model (:func:`magman.member_steps.camera_tick`, the noise pre-drawn with the member's
own generator in the order the camera model draws it), the delay-compensating
predictor (:func:`magman.member_steps.predictor_update`), the exact allocation at the
estimate (:func:`magman.allocation.allocate_kernel`), the activation map and the
allocation-free plant step (:func:`magman.dynamics.simplified.simplified_advance_into`).
Observations, ``terminated`` and ``truncated`` are therefore bit-identical to
the sync vector env's; the reward is computed vectorised over the members with
the numpy expressions of :class:`magman.envs.platform.TaskReward` (see
:data:`REWARD_RTOL` for its bound; ``tests/test_envs_vector.py`` checks both).

With ``action="activation"`` the estimator is not run: nothing the agent or
``info`` sees depends on it there (the observation is the measurement, its
age and the action; the coils get the action), so skipping it changes no
output.

Autoreset follows Gymnasium's ``AutoresetMode.NEXT_STEP`` as SyncVectorEnv
does: the ``step`` after a member's episode ended resets that member (its
action ignored; reward 0, both flags False, its ``info`` the reset's).  A
member reset without a seed restarts with the seed it had (its episode
repeats), as ``PlatformEnv.reset()`` does.  ``info`` holds the truth of every
member as SyncVectorEnv batches ``PlatformEnv``'s info (each key with its
``_key`` mask).

Supported structure: the simplified plant, ``sensor.mode = "model"``, no
``[faults]``, ``estimator.kind = "predictor"``.  Others raise
:class:`magman.params.ParameterError`; ``gym.make_vec(..., vectorization_mode=
"sync")`` serves them (and the registered vector entry point falls back to it).
``render()`` returns the first member's camera view.

Memory: the camera noise of a whole episode is drawn at reset, N x (duration
x f_cam + 3) x B x 2 doubles (1000 members of the 20 s demo: 14 MB).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numba as nb
import numpy as np

try:
    import gymnasium as gym
    from gymnasium.vector import AutoresetMode, VectorEnv
    from gymnasium.vector.utils import batch_space
except ImportError as exc:  # pragma: no cover - the optional extra
    raise ImportError("magman.envs needs gymnasium: pip install 'magman[rl]'") from exc

from magman.allocation import allocate_kernel
from magman.coilfield import activations_to_weights_kernel
from magman.compiled import FP, FS_TABLE, IP, IS, IS_TABLE, layout, plant_side_reason
from magman.dynamics import EVENTS
from magman.dynamics.simplified import ADVANCE_WORK_SLOTS, simplified_advance_into
from magman.envs.platform import COLLISION_PENALTY, PlatformEnv
from magman.member_steps import camera_tick, drop_due, predictor_update
from magman.metrics import Y_BAND_M
from magman.params import ParameterError
from magman.scenario import Scenario, builtin_scenario
from magman.surface import profile_eval, surface_local

__all__ = ["REWARD_RTOL", "BatchedPlatformVectorEnv", "unsupported_reason"]

# -- the env's own state columns, after the batched loop's ------------------------------
ISE = layout("ISEnv", IS_TABLE + (
    ("tick", "-", "control ticks of the episode so far"),
    ("n_due", "-", "frames delivered at this tick, not yet given to the estimator"),
    ("collisions", "-", "ball-ball impacts in the episode"),
    ("error", "-", "nonzero: the member left the camera model's nominal timing"),
))
"""Columns of the env's integer state: :data:`magman.compiled.IS` and its own."""
FSE = layout("FSEnv", FS_TABLE + (
    ("t", "s", "the member's time"),
    ("last_meas_capture", "s", "capture time of the newest measurement"),
))
"""Columns of the env's float state: :data:`magman.compiled.FS` and its own."""

REWARD_RTOL = 1e-12
"""Bound on |reward - PlatformEnv's reward| relative to the reward's scale [-].

The reward of a tick is dt times a sum of at most 2 B terms (B balls), each a
product or quotient of at most three rounded operands.  Computed over the
members' axis, numpy may group the ball sums and the row dot products
differently from the one-member expressions (pairwise or vector loops), so the
two values differ by at most about (2 B + 3) u times dt times the sum of the
terms' magnitudes (the standard bound for a reordered sum; u = 2^-53 ~ 1.1e-16).
With B <= 2 that is 7 u ~ 8e-16 of the scale; 1e-12 leaves three orders of
margin for the few extra roundings of the row norms, and any change of the
reward larger than 1e-12 of its scale fails.  The scale is dt * (sum of
|speed terms| + sum of (distance / 5 mm)^2) + 10 * impacts, see
:meth:`BatchedPlatformVectorEnv.reward_scale`.  (Observed on the shipped ids:
the two are equal bit for bit.)"""


def unsupported_reason(scenario: Scenario) -> str | None:
    """Why ``scenario`` cannot run in the batched vector env (None: it can).

    Names the scenario key and its value (the agent is the controller, so only
    the plant, camera and estimator matter: :func:`magman.compiled.plant_side_reason`).
    """
    return plant_side_reason(scenario)


# -- the compiled step ------------------------------------------------------------------

@nb.njit(cache=True)
def _sense(m: int, t: float, kind: int, model: tuple, state: tuple, camera: bool) -> None:
    """PlatformEnv._sense of member m at t: truth, camera poll, newest measurement."""
    sp = model[2]
    ist, fst, plant, cam, pred, alloc, env = state
    last_meas, prev_a, obs, cen, vel, u, new_imp, event = env
    pend_t, pend_y = cam
    p = sp[m]
    s = ist[m]
    g = fst[m]
    x = plant[0][m]
    B = x.shape[0]
    for b in range(B):  # SimplifiedModel.kinematics (_observe_kernel)
        h, hx, hy, _, _, _ = surface_local(kind, p, x[b, 0], x[b, 1])
        cen[m, b, 0] = x[b, 0]
        cen[m, b, 1] = x[b, 1]
        cen[m, b, 2] = h
        vel[m, b, 0] = x[b, 2]
        vel[m, b, 1] = x[b, 3]
        vel[m, b, 2] = hx * x[b, 2] + hy * x[b, 3]
    if not camera:  # a terminated tick delivers nothing
        s[ISE.n_due] = 0
        return
    n_due = camera_tick(m, t, model, s, x, cam)
    if n_due < 0:  # queue overflow / out-of-order delivery: impossible at a fixed delay
        s[ISE.error] = 1
        n_due = 0
    s[ISE.n_due] = n_due
    for j in range(n_due):
        c = pend_t[m, j, 0]
        any_ok = False
        for b in range(B):
            if math.isfinite(pend_y[m, j, b, 0]) and math.isfinite(pend_y[m, j, b, 1]):
                any_ok = True
        if any_ok and c >= g[FSE.last_meas_capture]:
            for b in range(B):
                if math.isfinite(pend_y[m, j, b, 0]) and math.isfinite(pend_y[m, j, b, 1]):
                    last_meas[m, b, 0] = pend_y[m, j, b, 0]
                    last_meas[m, b, 1] = pend_y[m, j, b, 1]
            g[FSE.last_meas_capture] = c


@nb.njit(cache=True)
def _observe(m: int, t: float, g: np.ndarray, last_meas: np.ndarray, prev_a: np.ndarray,
             lim: float, age_max: float, obs: np.ndarray) -> None:
    """PlatformEnv._obs: clipped measurement, its age [s], the previous action."""
    B = last_meas.shape[1]
    for b in range(B):
        obs[m, 2 * b] = min(max(last_meas[m, b, 0], -lim), lim)
        obs[m, 2 * b + 1] = min(max(last_meas[m, b, 1], -lim), lim)
    obs[m, 2 * B] = min(max(t - g[FSE.last_meas_capture], 0.0), age_max)
    for i in range(prev_a.shape[1]):
        obs[m, 2 * B + 1 + i] = prev_a[m, i]


_STEP, _RESET, _KEEP = 0, 1, 2
"""What the kernel does with a member: a step with its action, a reset, nothing."""


@nb.njit(cache=True)
def _before_plant(m: int, do_reset: bool, force_mode: bool, kind: int, model: tuple,
                  envc: tuple, actions: np.ndarray, state: tuple) -> bool:
    """PlatformEnv.reset() of member m (returns False), or its step up to the plant (True).

    The step: the estimator on the frames delivered at t, the allocation at
    its estimate (or the activations given), the coil weights into wpl[m].
    ``envc`` = (lim, age_max, x0, pos0, pcov0), the env's constants.
    """
    fp, ip, sp, coils, axes, noise = model
    lim, age_max, x0, pos0, pcov0 = envc
    ist, fst, plant, cam, pred, alloc, env = state
    xs, impacts, pwork, wpl = plant
    e_pos, e_vel, z_pos, z_vel, pcov, seg_t, seg_f, scr_f, scr_dt, scr_f2, applied = pred
    apos, fdes, wsG, wsF, wsub, wsstat, wsw, wsM, wsr, wsy, wsws, wsgn, wse, wsout = alloc
    last_meas, prev_a, obs, cen, vel, u, new_imp, event = env
    f = fp[m]
    p = sp[m]
    s = ist[m]
    g = fst[m]
    x = xs[m]
    B = x.shape[0]
    cxy_c = coils[m, 1]
    K = cxy_c.shape[0]
    new_imp[m] = 0
    event[m] = 0
    if do_reset:
        # a fresh plant, source, estimator and allocator (PlatformEnv.reset)
        for j in range(s.shape[0]):
            s[j] = 0
        for j in range(g.shape[0]):
            g[j] = 0.0  # t_last = 0, z_t unset (IS.has_z = 0), t = 0, last capture 0
        impacts[m, 0] = 0
        for b in range(B):
            for j in range(x.shape[1]):
                x[b, j] = x0[b, j]
            for j in range(2):
                e_pos[m, b, j] = pos0[b, j]
                z_pos[m, b, j] = pos0[b, j]
                e_vel[m, b, j] = 0.0
                z_vel[m, b, j] = 0.0
                applied[m, b, j] = 0.0
                last_meas[m, b, j] = pos0[b, j]
        for i in range(2):
            for j in range(2):
                pcov[m, i, j] = pcov0[i, j]
        for i in range(prev_a.shape[1]):
            prev_a[m, i] = 0.0
        wsG[m, :, :] = 0.0
        wsF[m, :] = 0.0
        wsub[m, :] = 1.0
        wsstat[m, :] = 0
        wsw[m, :] = 0.0
        wsM[m, :, :] = 0.0
        wsr[m, :] = 0.0
        wsy[m, :] = 0.0
        wsws[m, :] = 0.0
        wsgn[m, :] = 0.0
        wse[m, :] = 0.0
        wsout[m, :] = 0.0
        _sense(m, 0.0, kind, model, state, True)
        _observe(m, 0.0, g, last_meas, prev_a, lim, age_max, obs)
        return False
    t = g[FSE.t]
    n_due = s[ISE.n_due]
    if force_mode:
        if not predictor_update(m, t, n_due, kind, model, s, g, cam, pred):
            s[ISE.error] = 2  # an interval that is not one control period: impossible here
        for b in range(B):
            ex, ey = e_pos[m, b, 0], e_pos[m, b, 1]
            apos[m, b, 0] = ex
            apos[m, b, 1] = ey
            apos[m, b, 2] = profile_eval(kind, p, math.hypot(ex, ey))[0]
            fdes[m, b, 0] = actions[m, 2 * b]
            fdes[m, b, 1] = actions[m, 2 * b + 1]
        _, _, flag = allocate_kernel(
            apos[m], fdes[m], (cxy_c, f[FP.alloc_strength], f[FP.alloc_depth]),
            (f[FP.alloc_lambda], f[FP.alloc_exclusion], ip[m, IP.max_iterations],
             f[FP.alloc_q], f[FP.alloc_c3], f[FP.alloc_tiny]), s[IS.has_solution] != 0,
            (wsG[m], wsF[m], wsub[m], wsstat[m], wsw[m], wsM[m], wsr[m], wsy[m], wsws[m],
             wsgn[m], wse[m], wsout[m]))
        # Allocator.solve: warm start only after a valid one
        s[IS.has_solution] = 1 if flag < 2 else 0
        out = wsout[m]
        for i in range(K):
            u[m, i] = min(max(out[i], 0.0), 1.0)
        for b in range(B):
            applied[m, b, 0] = out[2 * K + 2 * b]
            applied[m, b, 1] = out[2 * K + 2 * b + 1]
    else:
        for i in range(K):
            u[m, i] = actions[m, i]
    # the delivered frames leave the source's queue
    drop_due(m, n_due, s, cam)
    s[ISE.n_due] = 0
    activations_to_weights_kernel(u[m], f[FP.act_q], f[FP.act_c3], wpl[m])
    return True


@nb.njit(cache=True)
def _plant(m: int, kind: int, model: tuple, plant: tuple, ist: np.ndarray, new_imp: np.ndarray
           ) -> int:
    """SimplifiedModel.advance of member m over one control tick; the event code."""
    fp, ip, sp, coils, axes, noise = model
    xs, impacts, pwork, wpl = plant
    f = fp[m]
    gvec = np.empty(3)
    gvec[0], gvec[1], gvec[2] = f[FP.gx], f[FP.gy], f[FP.gz]
    before = impacts[m, 0]
    code = simplified_advance_into(
        xs[m], wpl[m], (f[FP.dt], f[FP.physics_dt], f[FP.rho_max]), kind, sp[m],
        (coils[m, 0], f[FP.strength], f[FP.depth], f[FP.mass], f[FP.inertance], gvec,
         f[FP.friction_b], f[FP.rolling_resistance]),
        (f[FP.attraction], f[FP.ball_radius], f[FP.restitution]), impacts[m], pwork[m])
    new_imp[m] = impacts[m, 0] - before
    ist[m, ISE.collisions] += new_imp[m]
    return code


@nb.njit(cache=True)
def _after_plant(m: int, code: int, kind: int, model: tuple, envc: tuple, actions: np.ndarray,
                 state: tuple) -> None:
    """The rest of PlatformEnv.step: the clock, the camera (unless terminated), the observation."""
    fp = model[0]
    lim, age_max = envc[0], envc[1]
    ist, fst = state[0], state[1]
    last_meas, prev_a, obs, cen, vel, u, new_imp, event = state[6]
    s = ist[m]
    g = fst[m]
    k = s[ISE.tick] + 1
    s[ISE.tick] = k
    t = k * fp[m, FP.dt]
    g[FSE.t] = t
    for i in range(prev_a.shape[1]):
        prev_a[m, i] = actions[m, i]
    event[m] = code
    _sense(m, t, kind, model, state, code == 0)
    _observe(m, t, g, last_meas, prev_a, lim, age_max, obs)


@nb.njit(parallel=True, cache=True)
def _step_members(mode: np.ndarray, force_mode: bool, kind: int, model: tuple, envc: tuple,
                  actions: np.ndarray, state: tuple) -> None:  # pragma: no cover - compiled
    # members in pairs on the cores, each pair's plants one after the other
    # A parallel loop takes arrays, not tuples of them: the leaves go in, each
    # pair rebuilds the same tuples.
    fp, ip, sp, coils, axes, noise = model
    lim, age_max, x0, pos0, pcov0 = envc
    ist, fst, plant, cam, pred, alloc, env = state
    xs, impacts, pwork, wpl = plant
    pend_t, pend_y = cam
    e_pos, e_vel, z_pos, z_vel, pcov, seg_t, seg_f, scr_f, scr_dt, scr_f2, applied = pred
    apos, fdes, wsG, wsF, wsub, wsstat, wsw, wsM, wsr, wsy, wsws, wsgn, wse, wsout = alloc
    last_meas, prev_a, obs, cen, vel, u, new_imp, event = env
    M = xs.shape[0]
    for i in nb.prange((M + 1) // 2):
        mdl = (fp, ip, sp, coils, axes, noise)
        ec = (lim, age_max, x0, pos0, pcov0)
        pl = (xs, impacts, pwork, wpl)
        st = (ist, fst, pl, (pend_t, pend_y),
              (e_pos, e_vel, z_pos, z_vel, pcov, seg_t, seg_f, scr_f, scr_dt, scr_f2, applied),
              (apos, fdes, wsG, wsF, wsub, wsstat, wsw, wsM, wsr, wsy, wsws, wsgn, wse, wsout),
              (last_meas, prev_a, obs, cen, vel, u, new_imp, event))
        ma, mb = 2 * i, 2 * i + 1
        ra = rb = False
        if mode[ma] != _KEEP:
            ra = _before_plant(ma, mode[ma] == _RESET, force_mode, kind, mdl, ec, actions, st)
        if mb < M and mode[mb] != _KEEP:
            rb = _before_plant(mb, mode[mb] == _RESET, force_mode, kind, mdl, ec, actions, st)
        ca = _plant(ma, kind, mdl, pl, ist, new_imp) if ra else 0
        cb = _plant(mb, kind, mdl, pl, ist, new_imp) if rb else 0
        if ra:
            _after_plant(ma, ca, kind, mdl, ec, actions, st)
        if rb:
            _after_plant(mb, cb, kind, mdl, ec, actions, st)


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
        # The member's own env: validates the options and builds every object
        # whose parameters the kernel reads (the very ones PlatformEnv steps with).
        tpl = PlatformEnv(scenario, action=action, render_mode=render_mode,
                          duration_s=duration_s)
        why = unsupported_reason(tpl.scenario)
        if why is not None:
            raise ParameterError(f"{why}; gymnasium.make_vec(..., vectorization_mode='sync') "
                                 f"runs any scenario")
        tpl.reset()
        self._tpl = tpl
        self.num_envs = int(num_envs)
        self.scenario = tpl.scenario
        self.action_mode = action
        self.render_mode = render_mode
        self.single_observation_space = tpl.observation_space
        self.single_action_space = tpl.action_space
        self.observation_space = batch_space(tpl.observation_space, self.num_envs)
        self.action_space = batch_space(tpl.action_space, self.num_envs)
        self.dt = tpl.dt
        self.n_ticks = tpl.n_ticks
        self.n_balls = tpl.n_balls
        self.n_coils = tpl.n_coils
        self._build_params(tpl)
        self._build_state()
        self._seeds = [int(tpl.scenario.seed)] * self.num_envs
        self._noise_seeds: list[int | None] = [None] * self.num_envs
        self._autoreset = np.zeros(self.num_envs, dtype=np.bool_)
        self._started = False

    # -- parameters (read from the objects PlatformEnv steps with) -------------------------

    def _build_params(self, tpl: PlatformEnv) -> None:
        s = tpl.scenario
        p = s.platform
        plant, est, al, cam = tpl.plant, tpl.estimator, tpl.allocator, tpl.source.camera
        spec = tpl.plant_spec
        kind, sparams, cxy, st, dep, mass, inert, gv, b, mu, ca = plant._args()
        e_inert, e_b, slopes, e_kind, e_params, k_grav = est.model._kernel_consts
        surf = tpl.surface  # the allocation's heights at the estimate
        sparams = np.asarray(sparams, dtype=float)
        same = surf.kind == kind and np.array_equal(np.asarray(surf.params, float), sparams)
        if slopes:
            same = same and e_kind == kind and np.array_equal(np.asarray(e_params, float),
                                                              sparams)
        if not same:  # pragma: no cover - all three are Bowl(...).centre(r_ball)
            raise ParameterError("the batched vector env needs the plant, estimator and "
                                 "allocation on one surface")
        fp = np.zeros(len(FP))
        vals = dict(
            dt=tpl.dt, rho_max=spec.surface.rho_max, strength=st, depth=dep, mass=mass,
            inertance=inert, friction_b=b, rolling_resistance=mu, attraction=ca,
            ball_radius=spec.ball.radius_m, restitution=spec.plant.restitution,
            physics_dt=spec.physics_dt_s, act_q=p.coils.f_quad * p.coils.i_max_a**2,
            act_c3=p.coils.f_cubic * p.coils.i_max_a**3, cam_period=cam.period_s,
            cam_delay=cam.delay_s, est_inertance=e_inert, est_friction_b=e_b,
            est_k_grav=k_grav, est_r=est.r, est_force_var=est.force_var,
            est_rel_var=est.rel_var, alloc_strength=al.model.strength,
            alloc_depth=al.model.depth_m, alloc_lambda=al.params.regularization,
            alloc_exclusion=al.params.exclusion_radius_m, alloc_q=al._q, alloc_c3=al._c3,
            alloc_tiny=al._tiny)  # the supervisor's and controller's columns stay 0: unused
        for name, v in vals.items():
            fp[getattr(FP, name)] = v
        fp[FP.gx], fp[FP.gy], fp[FP.gz] = np.asarray(gv, dtype=float)
        M = self.num_envs
        # every member's row (the batched loop's layout; the members share them here)
        self._fp = np.ascontiguousarray(np.tile(fp, (M, 1)))
        ip = np.zeros(len(IP), dtype=np.int64)
        ip[IP.n_ticks], ip[IP.max_iterations], ip[IP.max_segments] = \
            tpl.n_ticks, al.params.max_iterations, est.max_segments
        self._std = float(cam.sensor.noise_std_m)
        ip[IP.has_noise], ip[IP.slopes] = int(self._std > 0), int(bool(slopes))
        self._ip = np.ascontiguousarray(np.tile(ip, (M, 1)))
        self._kind = int(kind)
        self._sp = np.ascontiguousarray(np.tile(sparams, (M, 1)))
        coils = np.stack([np.asarray(cxy, dtype=float), np.asarray(al._coil_xy, dtype=float)])
        self._coils = np.ascontiguousarray(np.broadcast_to(coils, (M,) + coils.shape))
        pos0, vel0, spin0 = s.initial.arrays()
        self._pos0 = np.ascontiguousarray(np.asarray(pos0, dtype=float)[:, :2])
        self._x0 = np.ascontiguousarray(plant.initial_state(pos0, vel0, spin=spin0))
        self._pcov0 = np.ascontiguousarray(est.p, dtype=float)  # diag(r, 0.5^2) after reset
        self._lim = float(tpl.observation_space.high[0])
        self._age_max = float(tpl.observation_space.high[2 * tpl.n_balls])
        self._n_frames = int(tpl.n_ticks * tpl.dt / cam.period_s) + 3
        self._n_pend = int(math.ceil(cam.delay_s / cam.period_s)) + 3
        self._n_seg = int(est.max_segments) + 2
        # the reward (TaskReward's constants; the tracking reference per tick index)
        rf = tpl.reward_fn
        self._reward_fn = rf
        self._ref = None
        if rf.kind == "tracking":
            self._ref = np.stack([_reference(rf, k * tpl.dt) for k in range(tpl.n_ticks + 1)])

    def _build_state(self) -> None:
        M, B, K = self.num_envs, self.n_balls, self.n_coils
        m2 = 2 * B
        A = self.single_action_space.shape[0]
        z = np.zeros
        self._st = dict(
            xs=z((M,) + self._x0.shape), impacts=z((M, 1), dtype=np.int64),
            pwork=z((M, ADVANCE_WORK_SLOTS, B, 4)), wpl=z((M, K)),
            ist=z((M, len(ISE)), dtype=np.int64), fst=z((M, len(FSE))),
            pend_t=z((M, self._n_pend, 2)), pend_y=z((M, self._n_pend, B, 2)),
            e_pos=z((M, B, 2)), e_vel=z((M, B, 2)), z_pos=z((M, B, 2)), z_vel=z((M, B, 2)),
            pcov=z((M, 2, 2)), seg_t=z((M, self._n_seg, 2)), seg_f=z((M, self._n_seg, B, 2)),
            scr_f=z((M, self._n_seg + 2, B, 2)), scr_dt=z((M, self._n_seg + 2)),
            scr_f2=z((M, self._n_seg + 2)), applied=z((M, B, 2)), apos=z((M, B, 3)),
            fdes=z((M, B, 2)), wsG=z((M, m2, K)), wsF=z((M, m2)), wsub=np.ones((M, K)),
            wsstat=z((M, K), dtype=np.int64), wsw=z((M, K)), wsM=z((M, m2, m2)),
            wsr=z((M, m2)), wsy=z((M, m2)), wsws=z((M, K)), wsgn=z((M, K)), wse=z((M, m2)),
            wsout=z((M, 2 * K + 3 * B)), last_meas=z((M, B, 2)), prev_a=z((M, A)),
            obs=z((M, self.single_observation_space.shape[0])), cen=z((M, B, 3)),
            vel=z((M, B, 3)), u=z((M, K)), new_imp=z(M, dtype=np.int64),
            event=z(M, dtype=np.int64))
        self._noise = z((M, self._n_frames, B, 2))
        self._actions = z((M, A))
        st = self._st
        # the kernels' tuples (magman.member_steps): the batched loop's model (no
        # controller axes: the agent is the controller) and state groups, and the env's
        self._model = (self._fp, self._ip, self._sp, self._coils, z((M, B, 4)), self._noise)
        self._envc = (self._lim, self._age_max, self._x0, self._pos0, self._pcov0)
        self._state = (
            st["ist"], st["fst"], (st["xs"], st["impacts"], st["pwork"], st["wpl"]),
            (st["pend_t"], st["pend_y"]),
            tuple(st[k] for k in ("e_pos", "e_vel", "z_pos", "z_vel", "pcov", "seg_t", "seg_f",
                                  "scr_f", "scr_dt", "scr_f2", "applied")),
            tuple(st[k] for k in ("apos", "fdes", "wsG", "wsF", "wsub", "wsstat", "wsw", "wsM",
                                  "wsr", "wsy", "wsws", "wsgn", "wse", "wsout")),
            tuple(st[k] for k in ("last_meas", "prev_a", "obs", "cen", "vel", "u", "new_imp",
                                  "event")))

    def _draw_noise(self, members: np.ndarray) -> None:
        # The camera model's noise, drawn with the member's own generator in the
        # order ModelSensor draws it (one (B, 2) block per frame): one call of
        # the same stream.  Only when the member's seed changed.
        for i in np.flatnonzero(members):
            seed = self._seeds[i]
            if self._noise_seeds[i] == seed:
                continue
            if self._std > 0:
                rng = np.random.default_rng(seed)
                self._noise[i] = rng.normal(0.0, self._std, size=self._noise.shape[1:])
            self._noise_seeds[i] = seed

    # -- the kernel ------------------------------------------------------------------

    def _run(self, mode: np.ndarray) -> None:
        a = self._st
        _step_members(mode, self.action_mode == "force", self._kind, self._model, self._envc,
                      self._actions, self._state)
        err = a["ist"][:, ISE.error]
        if np.any(err):  # pragma: no cover - the camera's fixed delay rules it out
            raise RuntimeError(f"member {int(np.flatnonzero(err)[0])} left the camera "
                               f"model's nominal timing (code {int(err.max())})")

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
        self._draw_noise(mask)
        mode = np.where(mask, _RESET, _KEEP).astype(np.int64)
        self._run(mode)
        self._autoreset[mask] = False
        self._started = True
        return self._st["obs"].copy(), self._info(mask, stepped=np.zeros(M, np.bool_),
                                                  terminated=np.zeros(M, np.bool_))

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                 np.ndarray, dict[str, Any]]:
        """One control tick (1/270 s) of every member; members whose episode ended are reset.

        Parameters
        ----------
        actions : array_like, (N, 2 B) or (N, K)
            Desired forces [N] or coil activations [-]; NaN and +-inf -> 0,
            then clipped to the action space (as ``PlatformEnv``).

        Returns
        -------
        obs, rewards, terminated, truncated, info
            Batched as SyncVectorEnv returns them: (N, n_obs) float64, (N,)
            float64 [s], (N,) bool, (N,) bool; ``info`` as :meth:`reset`'s plus
            ``activations`` (N, K) of the stepped members and ``event`` (the
            plant's event name) of the terminated ones.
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
        np.clip(a, sa.low, sa.high, out=self._actions)
        reset = self._autoreset.copy()
        mode = np.where(reset, _RESET, _STEP).astype(np.int64)
        self._run(mode)
        st = self._st
        stepped = ~reset
        terminated = (st["event"] != 0) & stepped
        truncated = ~terminated & stepped & (st["ist"][:, ISE.tick] >= self.n_ticks)
        rewards = np.where(stepped, self._rewards(), 0.0)
        self._autoreset = terminated | truncated
        info = self._info(np.ones(M, np.bool_), stepped, terminated)
        return st["obs"].copy(), rewards, terminated, truncated, info

    def _rewards(self) -> np.ndarray:
        """TaskReward over the members' axis (each member's t = its tick index * dt)."""
        rf, st, dt = self._reward_fn, self._st, self.dt
        xy, v = st["cen"][:, :, :2], st["vel"][:, :, :2]
        if rf.kind == "tracking":
            ref = self._ref[np.minimum(st["ist"][:, ISE.tick], self.n_ticks)]
            return -dt * np.sum((np.linalg.norm(xy - ref, axis=2) / Y_BAND_M) ** 2, axis=1)
        across = np.einsum("mij,ij->mi", xy, rf.perp)
        along_v = np.abs(np.einsum("mij,ij->mi", v, rf.axis))
        inside = np.linalg.norm(xy, axis=2) < rf.flat
        r = np.sum(np.where(inside, np.minimum(along_v / rf.v_target, 1.0), 0.0), axis=1)
        r -= np.sum((across / Y_BAND_M) ** 2, axis=1)
        out = dt * r
        if rf.collisions:
            out -= COLLISION_PENALTY * st["new_imp"]
        return out

    def reward_scale(self) -> np.ndarray:
        """Scale of each member's last reward (sum of its terms' magnitudes) [s], (N,).

        The bound of :data:`REWARD_RTOL` is relative to it.
        """
        rf, st, dt = self._reward_fn, self._st, self.dt
        xy, v = st["cen"][:, :, :2], st["vel"][:, :, :2]
        if rf.kind == "tracking":
            ref = self._ref[np.minimum(st["ist"][:, ISE.tick], self.n_ticks)]
            return dt * np.sum((np.linalg.norm(xy - ref, axis=2) / Y_BAND_M) ** 2, axis=1)
        across = np.einsum("mij,ij->mi", xy, rf.perp)
        along_v = np.abs(np.einsum("mij,ij->mi", v, rf.axis))
        out = dt * np.sum(np.minimum(along_v / rf.v_target, 1.0) + (across / Y_BAND_M) ** 2,
                          axis=1)
        if rf.collisions:
            out = out + COLLISION_PENALTY * st["new_imp"]
        return out

    def _info(self, present: np.ndarray, stepped: np.ndarray, terminated: np.ndarray
              ) -> dict[str, Any]:
        """PlatformEnv's info batched as SyncVectorEnv batches it (``_key`` masks)."""
        st = self._st
        M = self.num_envs
        keep = present[:, None, None]
        info: dict[str, Any] = {
            "t_s": np.where(present, st["fst"][:, FSE.t], 0.0), "_t_s": present.copy(),
            "true_positions_m": np.where(keep, st["cen"], 0.0),
            "_true_positions_m": present.copy(),
            "true_velocities_m_s": np.where(keep, st["vel"], 0.0),
            "_true_velocities_m_s": present.copy(),
            "collisions": np.where(present, st["ist"][:, ISE.collisions], 0),
            "_collisions": present.copy()}
        if stepped.any():
            info["activations"] = np.where(stepped[:, None], st["u"], 0.0)
            info["_activations"] = stepped.copy()
        if terminated.any():
            ev = np.full(M, None, dtype=object)
            for i in np.flatnonzero(terminated):
                ev[i] = EVENTS[int(st["event"][i])]
            info["event"] = ev
            info["_event"] = terminated.copy()
        return info

    def render(self) -> np.ndarray | None:
        """The first member's overhead camera view (H, W, 3) uint8 (None without render_mode)."""
        if self.render_mode != "rgb_array" or not self._started:
            return None
        tpl = self._tpl
        tpl._state = {"c": self._st["cen"][0].copy()}
        tpl.k = int(self._st["ist"][0, ISE.tick])
        return tpl.render()

    def close_extras(self, **kwargs: Any) -> None:
        """Nothing to release (the members are arrays)."""


def _reference(rf: Any, t: float) -> np.ndarray:
    """TaskReward's tracking reference (B, 2) [m] at t [s] (the same expressions)."""
    ref = rf.controller.reference_positions(t)
    if ref is None:
        along = np.array([rf.controller.reference(t - ph)[0] for ph in rf.controller.phase])
        ref = along[:, None] * rf.axis
    return ref


def make_task_vector_env(task: str, num_envs: int = 1, **kwargs: Any) -> VectorEnv:
    """Vector entry point of the registered ids: batched where the structure allows.

    The batched env for the supported structure (see the module docstring),
    otherwise (or with ``max_episode_steps``, a per-env wrapper) Gymnasium's
    SyncVectorEnv of the task's ``PlatformEnv``.
    """
    from magman.envs import ENV_IDS  # the package registers this module's entry points

    scen = {"natural_oscillation": "natural_oscillation", "tracking": "reference_tracking",
            "two_ball_sync": "two_ball_sync"}[task]
    scenario = kwargs.get("scenario", scen)
    s = builtin_scenario(scenario) if isinstance(scenario, str) else scenario
    # max_episode_steps (Gymnasium's TimeLimit wrapper) is a per-env wrapper: sync
    if isinstance(s, Scenario) and unsupported_reason(s) is None \
            and "max_episode_steps" not in kwargs:
        kwargs.setdefault("scenario", scen)
        return BatchedPlatformVectorEnv(num_envs, **kwargs)
    env_id = {v: k for k, v in ENV_IDS.items()}[task]
    return gym.vector.SyncVectorEnv([lambda: gym.make(env_id, **kwargs)] * int(num_envs))


def warm_up_vector_env() -> float:
    """Compile (or load) the env kernel (one signature serves both action modes); wall time [s]."""
    import time

    t0 = time.perf_counter()
    env = BatchedPlatformVectorEnv(2, "natural_oscillation", duration_s=0.05)
    env.reset(seed=0)
    for _ in range(8):  # past the first delivered frame: every branch of the kernel runs
        env.step(np.zeros((2, 2)))
    return time.perf_counter() - t0
