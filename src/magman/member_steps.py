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
  counts (M, 1), the integrator's work (M, slots, B, 4), the coil weights (M, K).

``s`` and ``g`` are member m's rows of the integer and float state
(:data:`magman.compiled.IS`, :data:`magman.compiled.FS`).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from magman.compiled import ENDED, FP, FS, IP, IS
from magman.dynamics.simplified import ball_rhs, simplified_advance_into
from magman.estimation import covariance_steps_kernel, model_steps_kernel

__all__ = ["advance_one", "advance_pair", "camera_tick", "drop_due", "predictor_update"]


@nb.njit(cache=True, inline="always")
def _snap(interval: float, dt: float) -> float:
    # magman.estimation.snap_interval (round() is round-half-even, as np.rint)
    n = np.rint(interval / dt)
    if n >= 0 and abs(interval - n * dt) <= 1e-9 * dt:
        return n * dt
    return interval


@nb.njit(cache=True, inline="always")
def _pieces(seg_t: np.ndarray, seg_f: np.ndarray, nseg: int, a: float, b: float, dt: float,
            out_f: np.ndarray, out_dt: np.ndarray) -> int:
    """DelayCompensatingPredictor._pieces into scratch; returns the number of pieces."""
    n = 0
    nb_ = seg_f.shape[1]
    t = a
    for s in range(nseg):
        start = seg_t[s, 0]
        length = seg_t[s, 1]
        end = start + length
        if end <= t:
            continue
        if start >= b:
            break
        if start > t:
            gap = _snap(start - t, dt)
            if gap > 0:
                for i in range(nb_):
                    out_f[n, i, 0] = 0.0
                    out_f[n, i, 1] = 0.0
                out_dt[n] = gap
                n += 1
            t = start
        stop = min(end, b)
        piece = length if (t == start and stop == end) else _snap(stop - t, dt)
        if piece > 0:
            for i in range(nb_):
                out_f[n, i, 0] = seg_f[s, i, 0]
                out_f[n, i, 1] = seg_f[s, i, 1]
            out_dt[n] = piece
            n += 1
        t = stop
    if t < b and _snap(b - t, dt) > 0:
        for i in range(nb_):
            out_f[n, i, 0] = 0.0
            out_f[n, i, 1] = 0.0
        out_dt[n] = _snap(b - t, dt)
        n += 1
    return n


@nb.njit(cache=True)
def camera_tick(m: int, t: float, model: tuple, s: np.ndarray, x: np.ndarray, cam: tuple
                ) -> int:
    """CameraModel + ModelSource.poll of member m at t: capture if due, count what is due.

    The due frames are pend_*[m, :n] (oldest capture first); returns n, or -1
    when the member leaves the nominal path (queue full, out-of-order delivery).
    ``x`` is the member's plant state (B, 4).
    """
    fp, ip, sp, coils, axes, noise = model
    pend_t, pend_y = cam
    f = fp[m]
    B = x.shape[0]
    period = f[FP.cam_period]
    ptol = 1e-9 * period
    if t >= s[IS.frames] * period - ptol:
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
        s[IS.n_pending] = q + 1
        s[IS.captured] = c + 1
        s[IS.frames] = max(s[IS.frames] + 1, int(math.floor(t / period + 1e-9)) + 1)
    n_due = 0
    while n_due < s[IS.n_pending] and pend_t[m, n_due, 1] <= t + ptol:
        n_due += 1
    for j in range(n_due, s[IS.n_pending]):
        if pend_t[m, j, 1] <= t + ptol:  # delivered out of capture order: not nominal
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

    ``applied`` (M, B, 2) is the model force held since the previous call [N];
    the estimate is left in e_pos/e_vel.  False: not the nominal path (an
    interval that is not one control period).  ``kind`` is the surface kind.
    """
    fp, ip, sp, coils, axes, noise = model
    pend_t, pend_y = cam
    e_pos, e_vel, z_pos, z_vel, pcov, seg_t, seg_f, scr_f, scr_dt, scr_f2, applied = pred
    f = fp[m]
    p = sp[m]
    B = e_pos.shape[1]
    dt = f[FP.dt]
    t_prev = g[FS.t_last]
    elapsed = _snap(t - t_prev, dt)
    g[FS.t_last] = t
    if elapsed > 0:
        if elapsed != dt:
            return False
        ns = s[IS.n_segments]
        seg_t[m, ns, 0] = t_prev
        seg_t[m, ns, 1] = elapsed
        for b in range(B):
            seg_f[m, ns, b, 0] = applied[m, b, 0]
            seg_f[m, ns, b, 1] = applied[m, b, 1]
        s[IS.n_segments] = ns + 1
    slopes = ip[m, IP.slopes] != 0
    if n_due == 0:
        if elapsed > 0:
            ns = s[IS.n_segments]
            scr_dt[m, 0] = dt
            model_steps_kernel(e_pos[m], e_vel[m], seg_f[m, ns - 1:ns], scr_dt[m, :1],
                               f[FP.est_inertance], f[FP.est_friction_b], slopes, kind, p,
                               f[FP.est_k_grav])
        ns = s[IS.n_segments]
        if ns > ip[m, IP.max_segments]:
            drop = ns - ip[m, IP.max_segments]
            for j in range(ns - drop):
                seg_t[m, j, 0] = seg_t[m, j + drop, 0]
                seg_t[m, j, 1] = seg_t[m, j + drop, 1]
                for b in range(B):
                    seg_f[m, j, b, 0] = seg_f[m, j + drop, b, 0]
                    seg_f[m, j, b, 1] = seg_f[m, j + drop, b, 1]
            s[IS.n_segments] = ns - drop
    else:
        for j in range(n_due):
            c = pend_t[m, j, 0]
            if not s[IS.has_z]:
                for b in range(B):
                    z_pos[m, b, 0] = pend_y[m, j, b, 0]
                    z_pos[m, b, 1] = pend_y[m, j, b, 1]
                g[FS.z_t] = c
                s[IS.has_z] = 1
                continue
            if c < g[FS.z_t]:
                continue
            if c > g[FS.z_t]:
                n = _pieces(seg_t[m], seg_f[m], s[IS.n_segments], g[FS.z_t], c, dt, scr_f[m],
                            scr_dt[m])
                if n > 0:
                    model_steps_kernel(z_pos[m], z_vel[m], scr_f[m, :n], scr_dt[m, :n],
                                       f[FP.est_inertance], f[FP.est_friction_b], slopes, kind, p,
                                       f[FP.est_k_grav])
                    for i in range(n):
                        mx = -math.inf
                        for b in range(B):
                            v2 = scr_f[m, i, b, 0] * scr_f[m, i, b, 0] + \
                                scr_f[m, i, b, 1] * scr_f[m, i, b, 1]
                            if v2 > mx or b == 0:
                                mx = v2
                        scr_f2[m, i] = mx
                    pn = covariance_steps_kernel(pcov[m], scr_dt[m, :n], scr_f2[m, :n],
                                                 f[FP.est_inertance], f[FP.est_force_var],
                                                 f[FP.est_rel_var])
                    pcov[m, :, :] = pn
            g[FS.z_t] = c
            den = pcov[m, 0, 0] + f[FP.est_r]
            kg0 = pcov[m, 0, 0] / den
            kg1 = pcov[m, 1, 0] / den
            for b in range(B):
                ix = pend_y[m, j, b, 0] - z_pos[m, b, 0]
                iy = pend_y[m, j, b, 1] - z_pos[m, b, 1]
                z_pos[m, b, 0] = z_pos[m, b, 0] + kg0 * ix
                z_pos[m, b, 1] = z_pos[m, b, 1] + kg0 * iy
                z_vel[m, b, 0] = z_vel[m, b, 0] + kg1 * ix
                z_vel[m, b, 1] = z_vel[m, b, 1] + kg1 * iy
            p00, p01 = pcov[m, 0, 0], pcov[m, 0, 1]
            pcov[m, 0, 0] = p00 - kg0 * p00
            pcov[m, 0, 1] = p01 - kg0 * p01
            pcov[m, 1, 0] = pcov[m, 1, 0] - kg1 * p00
            pcov[m, 1, 1] = pcov[m, 1, 1] - kg1 * p01
        c = g[FS.z_t]
        for b in range(B):
            e_pos[m, b, 0] = z_pos[m, b, 0]
            e_pos[m, b, 1] = z_pos[m, b, 1]
            e_vel[m, b, 0] = z_vel[m, b, 0]
            e_vel[m, b, 1] = z_vel[m, b, 1]
        if t > c:
            n = _pieces(seg_t[m], seg_f[m], s[IS.n_segments], c, t, dt, scr_f[m], scr_dt[m])
            model_steps_kernel(e_pos[m], e_vel[m], scr_f[m, :n], scr_dt[m, :n],
                               f[FP.est_inertance], f[FP.est_friction_b], slopes, kind, p,
                               f[FP.est_k_grav])
        # forget the forces before the newest capture
        ns = s[IS.n_segments]
        kept = 0
        for j in range(ns):
            if seg_t[m, j, 0] + seg_t[m, j, 1] > c:
                if kept != j:
                    seg_t[m, kept, 0] = seg_t[m, j, 0]
                    seg_t[m, kept, 1] = seg_t[m, j, 1]
                    for b in range(B):
                        seg_f[m, kept, b, 0] = seg_f[m, j, b, 0]
                        seg_f[m, kept, b, 1] = seg_f[m, j, b, 1]
                kept += 1
        s[IS.n_segments] = kept
    return True


@nb.njit(cache=True)
def advance_one(m: int, kind: int, model: tuple, plant: tuple, ist: np.ndarray) -> None:
    """The plant of member m over one control period (simplified_advance_into).

    An event (the ball lost, a non-finite state) ends the member: status ENDED.
    """
    fp, ip, sp, coils, axes, noise = model
    xs, impacts, pwork, wpl = plant
    f = fp[m]
    gvec = np.empty(3)
    gvec[0], gvec[1], gvec[2] = f[FP.gx], f[FP.gy], f[FP.gz]
    code = simplified_advance_into(
        xs[m], wpl[m], (f[FP.dt], f[FP.physics_dt], f[FP.rho_max]), kind, sp[m],
        (coils[m, 0], f[FP.strength], f[FP.depth], f[FP.mass], f[FP.inertance], gvec,
         f[FP.friction_b], f[FP.rolling_resistance]),
        (f[FP.attraction], f[FP.ball_radius], f[FP.restitution]), impacts[m], pwork[m])
    if code != 0:
        ist[m, IS.status] = ENDED
        ist[m, IS.event] = code


@nb.njit(cache=True)
def advance_pair(ma: int, mb: int, kind: int, model: tuple, plant: tuple, ist: np.ndarray,
                 n: int) -> None:
    """The plants of two one-ball members without rolling resistance, stage by stage.

    The same operations per member as :func:`simplified_advance_into` (one ball:
    no pair forces, no contacts; mu_r = 0: no stop location), interleaved so
    that the processor overlaps the two members' dependency chains (about a
    quarter faster than one after the other).  ``n`` substeps per control period.
    """
    fp, ip, sp, coils, axes, noise = model
    xs, impacts, pwork, wpl = plant
    fa, fb = fp[ma], fp[mb]
    pa, pb = sp[ma], sp[mb]
    ca, cb = coils[ma, 0], coils[mb, 0]
    wa, wb = wpl[ma], wpl[mb]
    xa, xb = xs[ma, 0], xs[mb, 0]
    wka, wkb = pwork[ma], pwork[mb]
    ga = np.empty(3)
    gb = np.empty(3)
    ga[0], ga[1], ga[2] = fa[FP.gx], fa[FP.gy], fa[FP.gz]
    gb[0], gb[1], gb[2] = fb[FP.gx], fb[FP.gy], fb[FP.gz]
    x0a, k1a, k2a, k3a, k4a, sta, xna = wka[0, 0], wka[1, 0], wka[2, 0], wka[3, 0], \
        wka[4, 0], wka[5, 0], wka[8, 0]
    x0b, k1b, k2b, k3b, k4b, stb, xnb = wkb[0, 0], wkb[1, 0], wkb[2, 0], wkb[3, 0], \
        wkb[4, 0], wkb[5, 0], wkb[8, 0]
    ea, eb = wka[9, 0], wkb[9, 0]  # the other balls' force: none
    for j in range(4):
        ea[j] = 0.0
        eb[j] = 0.0
        x0a[j] = xa[j]
        x0b[j] = xb[j]
    bca = (ca, fa[FP.strength], fa[FP.depth], fa[FP.mass], fa[FP.inertance], ga,
           fa[FP.friction_b], fa[FP.rolling_resistance])
    bcb = (cb, fb[FP.strength], fb[FP.depth], fb[FP.mass], fb[FP.inertance], gb,
           fb[FP.friction_b], fb[FP.rolling_resistance])
    step_a = fa[FP.dt] / n
    step_b = fb[FP.dt] / n
    half_a, half_b = 0.5 * step_a, 0.5 * step_b
    sixth_a, sixth_b = step_a / 6.0, step_b / 6.0
    run_a, run_b = True, True
    for _ in range(n):
        if run_a:
            ball_rhs(xa, wa, kind, pa, bca, ea, k1a)
        if run_b:
            ball_rhs(xb, wb, kind, pb, bcb, eb, k1b)
        for j in range(4):
            sta[j] = xa[j] + half_a * k1a[j]
            stb[j] = xb[j] + half_b * k1b[j]
        if run_a:
            ball_rhs(sta, wa, kind, pa, bca, ea, k2a)
        if run_b:
            ball_rhs(stb, wb, kind, pb, bcb, eb, k2b)
        for j in range(4):
            sta[j] = xa[j] + half_a * k2a[j]
            stb[j] = xb[j] + half_b * k2b[j]
        if run_a:
            ball_rhs(sta, wa, kind, pa, bca, ea, k3a)
        if run_b:
            ball_rhs(stb, wb, kind, pb, bcb, eb, k3b)
        for j in range(4):
            sta[j] = xa[j] + step_a * k3a[j]
            stb[j] = xb[j] + step_b * k3b[j]
        if run_a:
            ball_rhs(sta, wa, kind, pa, bca, ea, k4a)
        if run_b:
            ball_rhs(stb, wb, kind, pb, bcb, eb, k4b)
        for j in range(4):
            xna[j] = xa[j] + sixth_a * (k1a[j] + 2.0 * k2a[j] + 2.0 * k3a[j] + k4a[j])
            xnb[j] = xb[j] + sixth_b * (k1b[j] + 2.0 * k2b[j] + 2.0 * k3b[j] + k4b[j])
        if run_a:
            run_a = _finish_substep(ma, xa, x0a, xna, fa[FP.rho_max], ist)
        if run_b:
            run_b = _finish_substep(mb, xb, x0b, xnb, fb[FP.rho_max], ist)
        if not (run_a or run_b):
            return


@nb.njit(cache=True, inline="always")
def _finish_substep(m: int, x: np.ndarray, x0: np.ndarray, xn: np.ndarray, rho_max: float,
                    ist: np.ndarray) -> bool:
    # the end of one substep of simplified_advance_into for one ball (mu_r = 0)
    for j in range(4):
        if not math.isfinite(xn[j]):
            for i in range(4):
                x[i] = x0[i]
            ist[m, IS.status] = ENDED
            ist[m, IS.event] = 2
            return False
    if xn[0] * xn[0] + xn[1] * xn[1] >= rho_max * rho_max:
        ist[m, IS.status] = ENDED
        ist[m, IS.event] = 1
        return False
    for j in range(4):
        x[j] = xn[j]
        x0[j] = xn[j]
    return True


