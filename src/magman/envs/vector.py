"""A vector environment on the batched loop: N members of one scenario in one compiled call.

:class:`BatchedPlatformVectorEnv` is ``gymnasium.make_vec(ID, num_envs=N)`` for
the registered ids (see :mod:`magman.envs`).  Member ``i`` is the
:class:`magman.envs.platform.PlatformEnv` of the scenario, seeded ``seed + i``
as Gymnasium's :class:`~gymnasium.vector.SyncVectorEnv` seeds its members, and
every ``step`` advances all members by one control tick (1/270 s) in ONE call
of a numba kernel spread over the cores (``numba.prange`` over pairs of
members; one-ball plants of a pair advance interleaved, as in the batched loop).

Each member computes what its own ``PlatformEnv`` computes, with the same
compiled functions and the same IEEE operations in the same order: the camera
model (:func:`magman.batch._camera_tick`, the noise pre-drawn with the member's
own generator in the order the camera model draws it), the delay-compensating
predictor (:func:`magman.batch._predictor_update`), the exact allocation at the
estimate (``magman.allocation._allocate_kernel``), the activation map and the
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

from magman.allocation import _allocate_kernel
from magman.batch import (
    _A_C3,
    _A_DEPTH,
    _A_LAM,
    _A_Q,
    _A_REXCL,
    _A_STRENGTH,
    _A_TINY,
    _B,
    _C3,
    _CATT,
    _DELAY,
    _DEPTH,
    _DT,
    _E_B,
    _E_FVAR,
    _E_INERT,
    _E_KGRAV,
    _E_R,
    _E_RVAR,
    _EVENT,
    _GX,
    _GY,
    _GZ,
    _HASNOISE,
    _HASSOL,
    _INERT,
    _MASS,
    _MAXIT,
    _MAXSEG,
    _MU,
    _NFP,
    _NFS,
    _NIP,
    _NIS,
    _NTICKS,
    _PERIOD,
    _PHYS_DT,
    _Q,
    _RB,
    _REST,
    _RHO_MAX,
    _SLOPES,
    _STRENGTH,
    _advance_pair,
    _camera_tick,
    _drop_due,
    _predictor_update,
    plant_side_reason,
)
from magman.coilfield import activations_to_weights_kernel
from magman.dynamics import EVENTS
from magman.dynamics.base import substeps
from magman.dynamics.simplified import ADVANCE_WORK_SLOTS, simplified_advance_into
from magman.envs.platform import COLLISION_PENALTY, PlatformEnv
from magman.metrics import Y_BAND_M
from magman.params import ParameterError
from magman.scenario import Scenario
from magman.surface import profile_eval, surface_local

__all__ = ["REWARD_RTOL", "BatchedPlatformVectorEnv", "unsupported_reason"]

# -- the env's own state columns, after the batched loop's ------------------------------
_TICK, _NDUE, _COLL, _ERR = range(_NIS, _NIS + 4)
_NIS_ENV = _NIS + 4
_T, _LASTC = range(_NFS, _NFS + 2)
_NFS_ENV = _NFS + 2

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
    the plant, camera and estimator matter: :func:`magman.batch.plant_side_reason`).
    """
    return plant_side_reason(scenario)


# -- the compiled step ------------------------------------------------------------------

@nb.njit(cache=True)
def _sense(m: int, t: float, kind: int, f: np.ndarray, ip: np.ndarray, p: np.ndarray,
           s: np.ndarray, g: np.ndarray, x: np.ndarray, noise: np.ndarray, pend_t: np.ndarray,
           pend_y: np.ndarray, last_meas: np.ndarray, cen: np.ndarray, vel: np.ndarray,
           camera: bool) -> None:
    """PlatformEnv._sense of member m at t: truth, camera poll, newest measurement."""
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
        s[_NDUE] = 0
        return
    n_due = _camera_tick(m, t, f, ip, s, x, noise, pend_t, pend_y)
    if n_due < 0:  # queue overflow / out-of-order delivery: impossible at a fixed delay
        s[_ERR] = 1
        n_due = 0
    s[_NDUE] = n_due
    for j in range(n_due):
        c = pend_t[m, j, 0]
        any_ok = False
        for b in range(B):
            if math.isfinite(pend_y[m, j, b, 0]) and math.isfinite(pend_y[m, j, b, 1]):
                any_ok = True
        if any_ok and c >= g[_LASTC]:
            for b in range(B):
                if math.isfinite(pend_y[m, j, b, 0]) and math.isfinite(pend_y[m, j, b, 1]):
                    last_meas[m, b, 0] = pend_y[m, j, b, 0]
                    last_meas[m, b, 1] = pend_y[m, j, b, 1]
            g[_LASTC] = c


@nb.njit(cache=True)
def _observe(m: int, t: float, g: np.ndarray, last_meas: np.ndarray, prev_a: np.ndarray,
             lim: float, age_max: float, obs: np.ndarray) -> None:
    """PlatformEnv._obs: clipped measurement, its age [s], the previous action."""
    B = last_meas.shape[1]
    for b in range(B):
        obs[m, 2 * b] = min(max(last_meas[m, b, 0], -lim), lim)
        obs[m, 2 * b + 1] = min(max(last_meas[m, b, 1], -lim), lim)
    obs[m, 2 * B] = min(max(t - g[_LASTC], 0.0), age_max)
    for i in range(prev_a.shape[1]):
        obs[m, 2 * B + 1 + i] = prev_a[m, i]


_STEP, _RESET, _KEEP = 0, 1, 2
"""What the kernel does with a member: a step with its action, a reset, nothing."""


@nb.njit(cache=True)
def _before_plant(m: int, do_reset: bool, force_mode: bool, kind: int, fp: np.ndarray,
                  ip: np.ndarray, sp: np.ndarray, coils: np.ndarray, lim: float,
                  age_max: float, x0: np.ndarray, pos0: np.ndarray, pcov0: np.ndarray,
                  actions: np.ndarray, noise: np.ndarray, xs: np.ndarray, impacts: np.ndarray,
                  wpl: np.ndarray, ist: np.ndarray, fst: np.ndarray, pend_t: np.ndarray,
                  pend_y: np.ndarray, e_pos: np.ndarray, e_vel: np.ndarray, z_pos: np.ndarray,
                  z_vel: np.ndarray, pcov: np.ndarray, seg_t: np.ndarray, seg_f: np.ndarray,
                  scr_f: np.ndarray, scr_dt: np.ndarray, scr_f2: np.ndarray,
                  applied: np.ndarray, apos: np.ndarray, fdes: np.ndarray, wsG: np.ndarray,
                  wsF: np.ndarray, wsub: np.ndarray, wsstat: np.ndarray, wsw: np.ndarray,
                  wsM: np.ndarray, wsr: np.ndarray, wsy: np.ndarray, wsws: np.ndarray,
                  wsgn: np.ndarray, wse: np.ndarray, wsout: np.ndarray, last_meas: np.ndarray,
                  prev_a: np.ndarray, obs: np.ndarray, cen: np.ndarray, vel: np.ndarray,
                  u: np.ndarray, new_imp: np.ndarray, event: np.ndarray) -> bool:
    """PlatformEnv.reset() of member m (returns False), or its step up to the plant (True).

    The step: the estimator on the frames delivered at t, the allocation at
    its estimate (or the activations given), the coil weights into wpl[m].
    """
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
            g[j] = 0.0  # t_last = 0, z_t unset (_HASZ = 0), t = 0, last capture 0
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
        _sense(m, 0.0, kind, f, ip, p, s, g, x, noise, pend_t, pend_y, last_meas, cen, vel,
               True)
        _observe(m, 0.0, g, last_meas, prev_a, lim, age_max, obs)
        return False
    t = g[_T]
    n_due = s[_NDUE]
    if force_mode:
        if not _predictor_update(m, t, n_due, kind, f, ip, s, g, p, pend_t, pend_y, seg_t,
                                 seg_f, scr_f, scr_dt, scr_f2, z_pos, z_vel, pcov, e_pos,
                                 e_vel, applied):
            s[_ERR] = 2  # an interval that is not one control period: impossible here
        for b in range(B):
            ex, ey = e_pos[m, b, 0], e_pos[m, b, 1]
            apos[m, b, 0] = ex
            apos[m, b, 1] = ey
            apos[m, b, 2] = profile_eval(kind, p, math.hypot(ex, ey))[0]
            fdes[m, b, 0] = actions[m, 2 * b]
            fdes[m, b, 1] = actions[m, 2 * b + 1]
        _, _, flag = _allocate_kernel(
            apos[m], fdes[m], cxy_c, f[_A_STRENGTH], f[_A_DEPTH], f[_A_LAM], f[_A_REXCL],
            ip[m, _MAXIT], s[_HASSOL] != 0, f[_A_Q], f[_A_C3], f[_A_TINY], wsG[m], wsF[m],
            wsub[m], wsstat[m], wsw[m], wsM[m], wsr[m], wsy[m], wsws[m], wsgn[m], wse[m],
            wsout[m])
        s[_HASSOL] = 1 if flag < 2 else 0  # Allocator.solve: warm start only after a valid one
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
    _drop_due(m, n_due, s, pend_t, pend_y)
    s[_NDUE] = 0
    activations_to_weights_kernel(u[m], f[_Q], f[_C3], wpl[m])
    return True


@nb.njit(cache=True)
def _plant(m: int, kind: int, fp: np.ndarray, sp: np.ndarray, coils: np.ndarray,
           xs: np.ndarray, impacts: np.ndarray, pwork: np.ndarray, wpl: np.ndarray,
           ist: np.ndarray, new_imp: np.ndarray) -> int:
    """SimplifiedModel.advance of member m over one control tick; the event code."""
    f = fp[m]
    gvec = np.empty(3)
    gvec[0], gvec[1], gvec[2] = f[_GX], f[_GY], f[_GZ]
    before = impacts[m, 0]
    code = simplified_advance_into(xs[m], wpl[m], f[_DT], f[_PHYS_DT], kind, sp[m],
                                   f[_RHO_MAX], coils[m, 0], f[_STRENGTH], f[_DEPTH],
                                   f[_MASS], f[_INERT], gvec, f[_B], f[_MU], f[_CATT],
                                   f[_RB], f[_REST], impacts[m], pwork[m])
    new_imp[m] = impacts[m, 0] - before
    ist[m, _COLL] += new_imp[m]
    return code


@nb.njit(cache=True)
def _after_plant(m: int, code: int, kind: int, fp: np.ndarray, ip: np.ndarray,
                 sp: np.ndarray, lim: float, age_max: float, actions: np.ndarray,
                 noise: np.ndarray, xs: np.ndarray, ist: np.ndarray, fst: np.ndarray,
                 pend_t: np.ndarray, pend_y: np.ndarray, last_meas: np.ndarray,
                 prev_a: np.ndarray, obs: np.ndarray, cen: np.ndarray, vel: np.ndarray,
                 event: np.ndarray) -> None:
    """The rest of PlatformEnv.step: the clock, the camera (unless terminated), the observation."""
    s = ist[m]
    g = fst[m]
    k = s[_TICK] + 1
    s[_TICK] = k
    t = k * fp[m, _DT]
    g[_T] = t
    for i in range(prev_a.shape[1]):
        prev_a[m, i] = actions[m, i]
    event[m] = code
    _sense(m, t, kind, fp[m], ip, sp[m], s, g, xs[m], noise, pend_t, pend_y, last_meas, cen,
           vel, code == 0)
    _observe(m, t, g, last_meas, prev_a, lim, age_max, obs)


@nb.njit(parallel=True, cache=True)
def _step_members(mode, force_mode, pairable, n_sub, kind, fp, ip, sp, coils, lim, age_max,
                  x0, pos0, pcov0, actions, noise, xs, impacts, pwork, wpl, ist, fst, pend_t,
                  pend_y, e_pos, e_vel, z_pos, z_vel, pcov, seg_t, seg_f, scr_f, scr_dt,
                  scr_f2, applied, apos, fdes, wsG, wsF, wsub, wsstat, wsw, wsM, wsr, wsy,
                  wsws, wsgn, wse, wsout, last_meas, prev_a, obs, cen, vel, u, new_imp,
                  event) -> None:  # pragma: no cover - compiled
    # members in pairs on the cores: one-ball members without rolling resistance
    # advance their plants interleaved (magman.batch._advance_pair, the same
    # operations as simplified_advance_into), others one after the other
    M = xs.shape[0]
    for i in nb.prange((M + 1) // 2):
        ma, mb = 2 * i, 2 * i + 1
        ra = rb = False
        if mode[ma] != _KEEP:
            ra = _before_plant(ma, mode[ma] == _RESET, force_mode, kind, fp, ip, sp, coils,
                               lim, age_max, x0, pos0, pcov0, actions, noise, xs, impacts,
                               wpl, ist, fst, pend_t, pend_y, e_pos, e_vel, z_pos, z_vel,
                               pcov, seg_t, seg_f, scr_f, scr_dt, scr_f2, applied, apos, fdes,
                               wsG, wsF, wsub, wsstat, wsw, wsM, wsr, wsy, wsws, wsgn, wse,
                               wsout, last_meas, prev_a, obs, cen, vel, u, new_imp, event)
        if mb < M and mode[mb] != _KEEP:
            rb = _before_plant(mb, mode[mb] == _RESET, force_mode, kind, fp, ip, sp, coils,
                               lim, age_max, x0, pos0, pcov0, actions, noise, xs, impacts,
                               wpl, ist, fst, pend_t, pend_y, e_pos, e_vel, z_pos, z_vel,
                               pcov, seg_t, seg_f, scr_f, scr_dt, scr_f2, applied, apos, fdes,
                               wsG, wsF, wsub, wsstat, wsw, wsM, wsr, wsy, wsws, wsgn, wse,
                               wsout, last_meas, prev_a, obs, cen, vel, u, new_imp, event)
        if ra and rb and pairable:
            ist[ma, _EVENT] = 0  # _advance_pair sets the event code of a member that ends
            ist[mb, _EVENT] = 0
            _advance_pair(ma, mb, kind, fp, sp, coils, xs, wpl, pwork, ist, n_sub)
            ca, cb = ist[ma, _EVENT], ist[mb, _EVENT]
        else:
            ca = _plant(ma, kind, fp, sp, coils, xs, impacts, pwork, wpl, ist, new_imp) \
                if ra else 0
            cb = _plant(mb, kind, fp, sp, coils, xs, impacts, pwork, wpl, ist, new_imp) \
                if rb else 0
        if ra:
            _after_plant(ma, ca, kind, fp, ip, sp, lim, age_max, actions, noise, xs, ist, fst,
                         pend_t, pend_y, last_meas, prev_a, obs, cen, vel, event)
        if rb:
            _after_plant(mb, cb, kind, fp, ip, sp, lim, age_max, actions, noise, xs, ist, fst,
                         pend_t, pend_y, last_meas, prev_a, obs, cen, vel, event)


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
        fp = np.zeros(_NFP)
        vals = {
            _DT: tpl.dt, _RHO_MAX: spec.surface.rho_max, _STRENGTH: st, _DEPTH: dep,
            _MASS: mass, _INERT: inert, _B: b, _MU: mu, _CATT: ca, _RB: spec.ball.radius_m,
            _REST: spec.plant.restitution, _PHYS_DT: spec.physics_dt_s,
            _Q: p.coils.f_quad * p.coils.i_max_a**2, _C3: p.coils.f_cubic * p.coils.i_max_a**3,
            _PERIOD: cam.period_s, _DELAY: cam.delay_s,
            _E_INERT: e_inert, _E_B: e_b, _E_KGRAV: k_grav, _E_R: est.r,
            _E_FVAR: est.force_var, _E_RVAR: est.rel_var,
            _A_STRENGTH: al.model.strength, _A_DEPTH: al.model.depth_m,
            _A_LAM: al.params.regularization, _A_REXCL: al.params.exclusion_radius_m,
            _A_Q: al._q, _A_C3: al._c3, _A_TINY: al._tiny}
        for i, v in vals.items():
            fp[i] = v
        fp[_GX], fp[_GY], fp[_GZ] = np.asarray(gv, dtype=float)
        M = self.num_envs
        # every member's row (the batched loop's layout; the members share them here)
        self._fp = np.ascontiguousarray(np.tile(fp, (M, 1)))
        ip = np.zeros(_NIP, dtype=np.int64)
        ip[_NTICKS], ip[_MAXIT], ip[_MAXSEG] = tpl.n_ticks, al.params.max_iterations, \
            est.max_segments
        self._std = float(cam.sensor.noise_std_m)
        ip[_HASNOISE], ip[_SLOPES] = int(self._std > 0), int(bool(slopes))
        self._ip = np.ascontiguousarray(np.tile(ip, (M, 1)))
        self._kind = int(kind)
        self._sp = np.ascontiguousarray(np.tile(sparams, (M, 1)))
        coils = np.stack([np.asarray(cxy, dtype=float), np.asarray(al._coil_xy, dtype=float)])
        self._coils = np.ascontiguousarray(np.broadcast_to(coils, (M,) + coils.shape))
        # plants of one ball without rolling resistance advance two members interleaved
        self._pairable = tpl.n_balls == 1 and mu == 0.0
        self._n_sub = substeps(tpl.dt, spec.physics_dt_s)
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
            ist=z((M, _NIS_ENV), dtype=np.int64), fst=z((M, _NFS_ENV)),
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
        _step_members(mode, self.action_mode == "force", self._pairable, self._n_sub,
                      self._kind, self._fp, self._ip, self._sp, self._coils, self._lim,
                      self._age_max, self._x0, self._pos0, self._pcov0, self._actions,
                      self._noise, a["xs"], a["impacts"], a["pwork"], a["wpl"], a["ist"],
                      a["fst"], a["pend_t"], a["pend_y"], a["e_pos"], a["e_vel"], a["z_pos"],
                      a["z_vel"], a["pcov"], a["seg_t"], a["seg_f"], a["scr_f"], a["scr_dt"],
                      a["scr_f2"], a["applied"], a["apos"], a["fdes"], a["wsG"], a["wsF"],
                      a["wsub"], a["wsstat"], a["wsw"], a["wsM"], a["wsr"], a["wsy"],
                      a["wsws"], a["wsgn"], a["wse"], a["wsout"], a["last_meas"],
                      a["prev_a"], a["obs"], a["cen"], a["vel"], a["u"], a["new_imp"],
                      a["event"])
        err = a["ist"][:, _ERR]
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
        truncated = ~terminated & stepped & (st["ist"][:, _TICK] >= self.n_ticks)
        rewards = np.where(stepped, self._rewards(), 0.0)
        self._autoreset = terminated | truncated
        info = self._info(np.ones(M, np.bool_), stepped, terminated)
        return st["obs"].copy(), rewards, terminated, truncated, info

    def _rewards(self) -> np.ndarray:
        """TaskReward over the members' axis (each member's t = its tick index * dt)."""
        rf, st, dt = self._reward_fn, self._st, self.dt
        xy, v = st["cen"][:, :, :2], st["vel"][:, :, :2]
        if rf.kind == "tracking":
            ref = self._ref[np.minimum(st["ist"][:, _TICK], self.n_ticks)]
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
            ref = self._ref[np.minimum(st["ist"][:, _TICK], self.n_ticks)]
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
            "t_s": np.where(present, st["fst"][:, _T], 0.0), "_t_s": present.copy(),
            "true_positions_m": np.where(keep, st["cen"], 0.0),
            "_true_positions_m": present.copy(),
            "true_velocities_m_s": np.where(keep, st["vel"], 0.0),
            "_true_velocities_m_s": present.copy(),
            "collisions": np.where(present, st["ist"][:, _COLL], 0),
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
        tpl.k = int(self._st["ist"][0, _TICK])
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
    from magman.envs import ENV_IDS
    from magman.scenario import builtin_scenario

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
