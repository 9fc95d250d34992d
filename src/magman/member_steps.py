"""Compiled steps of one member, shared by the batched loops.

The camera model, the delay-compensating predictor and the simplified plant of
member ``m`` of a compiled model (:mod:`magman.compiled`): each a numba
function of the model's arrays, the member's state and the member index,
called by the batched closed loop (:mod:`magman.batch`) and the batched
vector env (:mod:`magman.envs.vector`).  Each performs what its Python object
performs (:class:`magman.camera.CameraModel` with
:class:`magman.sources.ModelSource`,
:class:`magman.estimation.DelayCompensatingPredictor`,
:func:`magman.dynamics.simplified.simplified_advance_into`) with the same IEEE
operations in the same order.

The arguments are tuples of arrays (numba passes them as one argument):

* ``model`` = ``(fp, ip, sp, coils, axes, noise)``, see :attr:`magman.compiled.Model.arrays`;
* ``cam`` = ``(pend_t, pend_y)``: the camera queue, capture and delivery
  times [s] (M, Q, 2) and the frames [m] (M, Q, B, 2);
* ``pred`` = ``(e_pos, e_vel, z_pos, z_vel, pcov, seg_t, seg_f, scr_f, scr_dt,
  scr_f2, applied)``: the predictor's estimate and corrected state [m, m/s]
  (M, B, 2), covariance (M, 2, 2), held force segments (times [s] (M, S, 2),
  forces [N] (M, S, B, 2)), scratch, and the force applied since the last
  update [N] (M, B, 2);
* ``plant`` = ``(xs, impacts, pwork, wpl)``: the plant state (M, B, 4), impact
  counts (M, 1), the plant's work (M, :func:`plant_work_size`), the coil weights
  (M, K).

``s`` and ``g`` are member m's rows of the integer and float state
(:data:`magman.compiled.IS`, :data:`magman.compiled.FS`).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np
from numba.extending import register_jitable

from magman import camera_timing
from magman.coilfield import active_coils
from magman.dynamics.simplified import ADVANCE_WORK_SLOTS, simplified_advance_into
from magman.estimator_kernels import predictor_kernel
from magman.layouts import ENDED, FP, FS, IP, IS
from magman.unmanaged import unmanaged

if (FP.gy, FP.gz) != (FP.gx + 1, FP.gx + 2):  # pragma: no cover - a layout edit
    raise ImportError("magman.layouts.FP must hold gx, gy, gz consecutively (advance_one)")

__all__ = ["advance_one", "camera_tick", "drop_due", "plant_work_size", "plant_work_views",
           "predictor_reset", "predictor_update"]

# The camera's timing rules compiled from their one source, the plain functions of
# magman.camera_timing that CameraModel and ModelSource call (see that module for why
# the objects do not call these dispatchers).
_frame_instant = nb.njit(cache=True)(camera_timing.frame_instant)
_frame_due = nb.njit(cache=True)(camera_timing.frame_due)
_frames_after = nb.njit(cache=True)(camera_timing.frames_after)
_delivered = nb.njit(cache=True)(camera_timing.delivered)


@nb.njit(cache=True, inline="always")
def _inject(t: float, f: np.ndarray, draws: np.ndarray, y: np.ndarray) -> bool:
    """FaultInjector.apply to the frame y (B, 2) [m] captured at t: False if it is lost.

    ``draws`` (B + 3, 2) is the frame's row of the model's noise: the balls'
    noise, then what :meth:`magman.faults.FaultInjector.predraw` drew for it.
    """
    B = y.shape[0]
    removed, returned = f[FP.fault_removed], f[FP.fault_returned]
    if not (removed < 0 or t < removed or 0 <= returned <= t):  # FaultConfig.ball_present
        for b in range(B):
            y[b, 0] = math.nan
            y[b, 1] = math.nan
    code = draws[B, 0]
    ball = int(draws[B, 1])
    if code != 0.0 and math.isfinite(y[ball, 0]) and math.isfinite(y[ball, 1]):
        if code == 1.0:
            y[ball, 0] = y[ball, 0] + draws[B + 1, 0]
            y[ball, 1] = y[ball, 1] + draws[B + 1, 1]
        elif code == 2.0:
            y[ball, 0] = 1e30
            y[ball, 1] = 1e30
        else:
            y[ball, 0] = math.nan
            y[ball, 1] = math.nan
    return draws[B + 2, 0] == 0.0


@nb.njit(cache=True)
def camera_tick(m: int, t: float, model: tuple, s: np.ndarray, x: np.ndarray, cam: tuple
                ) -> int:
    """CameraModel + ModelSource.poll of member m at t: capture if due, count what is due.

    With ``ip[m, IP.has_faults]`` the captured frame goes through the injected
    faults first (:class:`magman.faults.FaultInjector`: the ball removed, outlier
    and lost frames, as pre-drawn in ``noise[m, :, B:]``).

    The due frames are pend_*[m, :n] (oldest capture first); returns n, or -1
    when the member leaves the nominal path (queue full, out-of-order delivery).
    ``x`` is the member's plant state (B, 4).
    """
    # The caller holds the arrays for the call: unmanaged, their views cost no
    # reference counting (magman.unmanaged; the same arithmetic).
    model, s, x, cam = unmanaged((model, s, x, cam))
    fp, ip, sp, coils, axes, noise = model
    pend_t, pend_y = cam
    f = fp[m]
    B = x.shape[0]
    period = f[FP.cam_period]
    # the compiled camera starts at t0 = 0: 0.0 + n T and t - 0.0 are exactly n T and t
    if _frame_due(t, _frame_instant(0.0, s[IS.frames], period), period):
        q = s[IS.n_pending]
        if q >= pend_t.shape[1]:
            return -1
        pend_t[m, q, 0] = t
        pend_t[m, q, 1] = t + f[FP.cam_delay]
        c = s[IS.captured]
        for b in range(B):
            if ip[m, IP.has_noise]:
                pend_y[m, q, b, 0] = x[b, 0] + noise[m, c, b, 0]
                pend_y[m, q, b, 1] = x[b, 1] + noise[m, c, b, 1]
            else:
                pend_y[m, q, b, 0] = x[b, 0]
                pend_y[m, q, b, 1] = x[b, 1]
        if not ip[m, IP.has_faults] or _inject(t, f, noise[m, c], pend_y[m, q]):
            s[IS.n_pending] = q + 1
        s[IS.captured] = c + 1
        s[IS.frames] = _frames_after(t, 0.0, s[IS.frames], period)
    n_due = 0
    while n_due < s[IS.n_pending] and _delivered(pend_t[m, n_due, 1], t, period):
        n_due += 1
    for j in range(n_due, s[IS.n_pending]):
        if _delivered(pend_t[m, j, 1], t, period):  # out of capture order: not nominal
            return -1
    return n_due


@nb.njit(cache=True, inline="always")
def drop_due(m: int, n_due: int, s: np.ndarray, cam: tuple) -> None:
    """Remove member m's n_due delivered frames from the head of its camera queue."""
    pend_t, pend_y = cam
    npd = s[IS.n_pending]
    for j in range(n_due, npd):
        pend_t[m, j - n_due, 0] = pend_t[m, j, 0]
        pend_t[m, j - n_due, 1] = pend_t[m, j, 1]
        for b in range(pend_y.shape[2]):
            pend_y[m, j - n_due, b, 0] = pend_y[m, j, b, 0]
            pend_y[m, j - n_due, b, 1] = pend_y[m, j, b, 1]
    s[IS.n_pending] = npd - n_due


@nb.njit(cache=True)
def predictor_update(m: int, t: float, n_due: int, kind: int, model: tuple, s: np.ndarray,
                     g: np.ndarray, cam: tuple, pred: tuple) -> bool:
    """DelayCompensatingPredictor.update of member m at t with the frames pend_*[m, :n_due].

    :func:`magman.estimator_kernels.predictor_kernel` (the one implementation) on member
    m's rows and arrays.  ``applied`` (M, B, 2) is the model force held since the
    previous call [N]; the estimate is left in e_pos/e_vel.  ``kind`` is the
    surface kind.  Always True (any interval is the object's).
    """
    # The caller holds the arrays for the call: unmanaged, their views cost no
    # reference counting (magman.unmanaged; the same arithmetic).
    model, s, g, cam, pred = unmanaged((model, s, g, cam, pred))
    fp, ip, sp, coils, axes, noise = model
    pend_t, pend_y = cam
    e_pos, e_vel, z_pos, z_vel, pcov, seg_t, seg_f, scr_f, scr_dt, scr_f2, applied = pred
    predictor_kernel(t, n_due, kind, fp[m], ip[m], sp[m], s, g, (pend_t[m], pend_y[m]),
                     (e_pos[m], e_vel[m], z_pos[m], z_vel[m], pcov[m], seg_t[m], seg_f[m],
                      scr_f[m], scr_dt[m], scr_f2[m], applied[m]))
    return True


@nb.njit(cache=True)
def predictor_reset(m: int, t: float, est: np.ndarray, r: float, s: np.ndarray,
                    g: np.ndarray, pred: tuple) -> None:
    """DelayCompensatingPredictor.reset of member m at t to ``est`` (B, 4) [m, m/s].

    What the control step does when the supervisor re-acquires a ball or an
    estimate is not finite (:meth:`magman.step.ControlStep._reset_estimate`): no
    corrected state, the initial covariance diag(r, 0.5^2) (r: the measurement
    variance [m^2]), no force segments.
    """
    e_pos, e_vel, z_pos, z_vel, pcov, seg_t, seg_f, scr_f, scr_dt, scr_f2, applied = pred
    for b in range(est.shape[0]):
        e_pos[m, b, 0] = est[b, 0]
        e_pos[m, b, 1] = est[b, 1]
        e_vel[m, b, 0] = est[b, 2]
        e_vel[m, b, 1] = est[b, 3]
        z_pos[m, b, 0] = est[b, 0]
        z_pos[m, b, 1] = est[b, 1]
        z_vel[m, b, 0] = est[b, 2]
        z_vel[m, b, 1] = est[b, 3]
    pcov[m, 0, 0] = r
    pcov[m, 0, 1] = 0.0
    pcov[m, 1, 0] = 0.0
    pcov[m, 1, 1] = 0.5**2
    s[IS.has_z] = 0
    s[IS.n_segments] = 0
    g[FS.t_last] = t


@register_jitable  # plain Python, and callable from compiled code (identify.shooting)
def plant_work_size(n_balls: int, n_coils: int) -> int:
    """Length of a member's row of ``pwork``: the integrator's work, then the coils on.

    :data:`~magman.dynamics.simplified.ADVANCE_WORK_SLOTS` x B x 4 for
    :func:`~magman.dynamics.simplified.simplified_advance_into`, then K weights and
    K x 2 positions [m] of the coils that are on (:func:`magman.coilfield.active_coils`).
    """
    return ADVANCE_WORK_SLOTS * n_balls * 4 + 3 * n_coils


@nb.njit(cache=True, inline="always")
def plant_work_views(row: np.ndarray, n_balls: int, n_coils: int) -> tuple:
    """A member's ``pwork`` row (:func:`plant_work_size`) as its three parts.

    Returns the integrator's work (ADVANCE_WORK_SLOTS, B, 4), then the weights
    (K,) and positions (K, 2) [m] that :func:`magman.coilfield.active_coils`
    lists the coils that are on into: views, no copies.
    """
    nw = plant_work_size(n_balls, 0)  # the integrator's part: the layout spelled once
    return (row[:nw].reshape((ADVANCE_WORK_SLOTS, n_balls, 4)), row[nw:nw + n_coils],
            row[nw + n_coils:nw + 3 * n_coils].reshape((n_coils, 2)))


@nb.njit(cache=True)
def advance_one(m: int, kind: int, model: tuple, plant: tuple, ist: np.ndarray) -> None:
    """The plant of member m over one control period (simplified_advance_into).

    An event (the ball lost, a non-finite state) ends the member: status ENDED.
    """
    # The caller holds the arrays for the call: unmanaged, their views cost no
    # reference counting (magman.unmanaged; the same arithmetic).
    model, plant, ist = unmanaged((model, plant, ist))
    fp, ip, sp, coils, axes, noise = model
    xs, impacts, pwork, wpl = plant
    f = fp[m]
    gvec = f[FP.gx:FP.gx + 3]  # (gx, gy, gz): a view, no allocation per tick
    work, w_on, xy_on = plant_work_views(pwork[m], xs.shape[1], wpl.shape[1])
    # the plant over the coils that are on: the same force sums, without the coils off
    n_on = active_coils(wpl[m], coils[m, 0], w_on, xy_on)
    code = simplified_advance_into(
        xs[m], w_on[:n_on], (f[FP.dt], f[FP.physics_dt], f[FP.rho_max]), kind, sp[m],
        (xy_on[:n_on], f[FP.strength], f[FP.depth], f[FP.mass], f[FP.inertance], gvec,
         f[FP.friction_b], f[FP.rolling_resistance]),
        (f[FP.attraction], f[FP.ball_radius], f[FP.restitution]), impacts[m], work)
    if code != 0:
        ist[m, IS.status] = ENDED
        ist[m, IS.event] = code
