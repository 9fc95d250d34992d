"""The estimators' compiled steps: one implementation each, for the objects and the kernel.

The numba functions behind :mod:`magman.estimation`'s estimators -- the
estimator model's steps under held forces, the predictor's covariance steps,
the observer's, the reset estimator's and the held measurement's updates, and
the delay-compensating predictor's whole update -- each called by its Python
object (:class:`magman.estimation.DelayCompensatingPredictor` and the others,
on their own M = 1 arrays) and by the batched kernel (:mod:`magman.batch`,
member m).  Positions in m, velocities in m/s, forces in N, times in s.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from magman.layouts import FP, FS, IP, IS
from magman.surface import surface_local
from magman.unmanaged import unmanaged


@nb.njit(cache=True)
def model_steps_kernel(pos: np.ndarray, vel: np.ndarray, forces: np.ndarray, dts: np.ndarray,
                       inertance: float, friction_b: float, use_slopes: bool, kind: int,
                       p: np.ndarray, k_grav: float) -> None:
    """Advance pos/vel (B, 2) in place through ``forces`` (n, B, 2), held for ``dts`` (n,) [s].

    Each step holds the force: exact for the double integrator of Eq. 5.1; the
    friction and slope terms are evaluated at the step's start.
    """
    for k in range(forces.shape[0]):
        dt = dts[k]
        for b in range(pos.shape[0]):
            ax = (forces[k, b, 0] - friction_b * vel[b, 0]) / inertance
            ay = (forces[k, b, 1] - friction_b * vel[b, 1]) / inertance
            if use_slopes:
                _, hx, hy, _, _, _ = surface_local(kind, p, pos[b, 0], pos[b, 1])
                # Simplified model on z = h: gravity's share along the slope; the
                # curvature terms are second order in the small speeds on the slopes.
                q = k_grav / (1.0 + hx * hx + hy * hy)
                ax -= q * hx
                ay -= q * hy
            pos[b, 0] += dt * vel[b, 0] + 0.5 * dt * dt * ax
            pos[b, 1] += dt * vel[b, 1] + 0.5 * dt * dt * ay
            vel[b, 0] += dt * ax
            vel[b, 1] += dt * ay


@nb.njit(cache=True, inline="always")
def covariance_steps_into(p: np.ndarray, dts: np.ndarray, f2: np.ndarray, inertance: float,
                          force_var: float, rel_var: float, out: np.ndarray) -> None:
    """P <- Phi P Phi^T + Q over held pieces of durations ``dts`` [s] into ``out`` (2, 2).

    Phi = [[1, d], [0, 1]] and Q = g g^T (force_var + rel_var f2) with
    g = (d^2/2, d) / inertance, written out for the 2 x 2 case (the matrix
    products of numpy on 2 x 2 arrays cost more in call overhead than in arithmetic).
    ``out`` may be ``p`` (P is read before it is written): no array per frame.
    """
    p00, p01, p10, p11 = p[0, 0], p[0, 1], p[1, 0], p[1, 1]
    for i in range(dts.shape[0]):
        d = dts[i]
        g0 = 0.5 * d * d / inertance
        g1 = d / inertance
        s = force_var + rel_var * f2[i]
        m00 = p00 + d * p10  # (Phi P)
        m01 = p01 + d * p11
        p00 = m00 + d * m01 + g0 * g0 * s  # (Phi P) Phi^T + Q
        p01 = m01 + g0 * g1 * s
        p10 = p10 + d * p11 + g1 * g0 * s
        p11 = p11 + g1 * g1 * s
    out[0, 0], out[0, 1], out[1, 0], out[1, 1] = p00, p01, p10, p11


@nb.njit(cache=True, inline="always")
def snap_kernel(interval: float, dt: float) -> float:
    """:func:`snap_interval` in numba (``round`` is round-half-even, as ``np.rint``)."""
    n = np.rint(interval / dt)
    if n >= 0 and abs(interval - n * dt) <= 1e-9 * dt:
        return n * dt
    return interval


@nb.njit(cache=True)
def model_hold_kernel(pos: np.ndarray, vel: np.ndarray, force: np.ndarray, dts: np.ndarray,
                      interval: float, em: tuple) -> None:
    """:meth:`EstimatorModel.step`: hold ``force`` (1, B, 2) [N] for ``interval`` [s], in place.

    One control period is one step; another interval is split into whole
    periods and the remainder (:func:`split_interval`).  ``dts`` (1,) is
    scratch; ``em`` = ``(dt, inertance, friction_b, use_slopes, kind, p,
    k_grav)``: the period and the constants of :func:`model_steps_kernel`
    (:attr:`EstimatorModel.kernel_args`).
    """
    dt, inertance, friction_b, use_slopes, kind, p, k_grav = em
    if interval == dt:
        n, rest = 1, 0.0
    else:
        iv = snap_kernel(interval, dt)
        if iv <= 0:
            return
        n = int(iv // dt)
        rest = iv - n * dt
        if rest <= 1e-9 * dt:
            rest = 0.0
    dts[0] = dt
    for _ in range(n):
        model_steps_kernel(pos, vel, force, dts, inertance, friction_b, use_slopes, kind, p,
                           k_grav)
    if rest > 0:
        dts[0] = rest
        model_steps_kernel(pos, vel, force, dts, inertance, friction_b, use_slopes, kind, p,
                           k_grav)


@nb.njit(cache=True)
def held_update(pos: np.ndarray, vel: np.ndarray, last: tuple, ys: np.ndarray,
                caps: np.ndarray, n: int, dt: float) -> tuple:
    """:class:`HeldMeasurement`: the newest frame, velocity from the last two, in place.

    ``last`` = ``(has, capture_s)``: the previous frame's capture time, if any;
    frames ``ys[:n]`` (n, B, 2) [m] captured at ``caps[:n, 0]`` [s], oldest
    first.  Returns the new ``last``.
    """
    pos, vel, ys, caps = unmanaged((pos, vel, ys, caps))  # held by the caller: unmanaged
    has, last_c = last
    for k in range(n):
        c = caps[k, 0]
        d = snap_kernel(c - last_c, dt) if has else 0.0
        for b in range(pos.shape[0]):
            yx, yy = ys[k, b, 0], ys[k, b, 1]
            if not (math.isfinite(yx) and math.isfinite(yy)):
                continue
            if d > 0:
                vel[b, 0] = (yx - pos[b, 0]) / d
                vel[b, 1] = (yy - pos[b, 1]) / d
            pos[b, 0] = yx
            pos[b, 1] = yy
        has, last_c = True, c
    return has, last_c


@nb.njit(cache=True)
def observer_update(st: tuple, has_y: bool, elapsed: float, applied: np.ndarray,
                    ys: np.ndarray, n: int, em: tuple, gain: tuple) -> bool:
    """:class:`LinearObserver` (Eq. 5.5): one step with the held frame, then the new frames.

    ``st`` = ``(pos, vel, y_held, innov, dts)``: (B, 2) each [m, m/s, d_c],
    advanced in place, then scratch (B, 2) and (1,); ``has_y``: a frame is
    held; ``elapsed`` [s] since the previous call (snapped); ``applied`` (1, B,
    2) the force held over it [N]; frames ``ys[:n]``
    (n, B, 2) [m]; ``em`` as :func:`model_hold_kernel`'s; ``gain`` = ``(L_pos,
    L_vel, pitch)``.  Returns whether a frame is held.
    """
    st, applied, ys, em = unmanaged((st, applied, ys, em))  # held by the caller: unmanaged
    pos, vel, yh, innov, dts = st
    g0, g1, pitch = gain
    B = pos.shape[0]
    if elapsed > 0:
        for b in range(B):
            for j in range(2):
                v = yh[b, j] - pos[b, j] / pitch if has_y else 0.0
                innov[b, j] = v if math.isfinite(v) else 0.0
        model_hold_kernel(pos, vel, applied, dts, elapsed, em)
        for b in range(B):
            for j in range(2):
                pos[b, j] = pos[b, j] + g0 * innov[b, j]
                vel[b, j] = vel[b, j] + g1 * innov[b, j]
    for k in range(n):
        for b in range(B):
            yx, yy = ys[k, b, 0] / pitch, ys[k, b, 1] / pitch
            if math.isfinite(yx) and math.isfinite(yy):
                yh[b, 0], yh[b, 1] = yx, yy
            else:
                yh[b, 0], yh[b, 1] = np.nan, np.nan
        has_y = True
    return has_y


@nb.njit(cache=True)
def reset_update(pos: np.ndarray, vel: np.ndarray, obs_vel: np.ndarray, elapsed: float,
                 applied: np.ndarray, dts: np.ndarray, ys: np.ndarray, n: int, em: tuple
                 ) -> None:
    """:class:`ResetEstimator` (Eq. 5.8) after its observer's update: model, then reset.

    The model runs through ``elapsed`` [s] with ``applied`` (1, B, 2) [N] (``dts``
    (1,) scratch); each
    new frame ``ys[:n]`` (n, B, 2) [m] resets its balls to (measured position,
    the observer's velocity ``obs_vel`` (B, 2)).
    """
    pos, vel, obs_vel, applied, dts, ys, em = unmanaged((pos, vel, obs_vel, applied, dts, ys,
                                                         em))  # held by the caller: unmanaged
    if elapsed > 0:
        model_hold_kernel(pos, vel, applied, dts, elapsed, em)
    for k in range(n):
        for b in range(pos.shape[0]):
            yx, yy = ys[k, b, 0], ys[k, b, 1]
            if math.isfinite(yx) and math.isfinite(yy):
                pos[b, 0], pos[b, 1] = yx, yy
                vel[b, 0], vel[b, 1] = obs_vel[b, 0], obs_vel[b, 1]


@nb.njit(cache=True)
def _pieces_kernel(seg_t: np.ndarray, seg_f: np.ndarray, nseg: int, a: float, b: float,
                   dt: float, out_f: np.ndarray, out_dt: np.ndarray) -> int:
    """The held forces covering [a, b) into ``out_f``/``out_dt``; returns their number.

    ``seg_t[:nseg]`` (start, length) [s] and ``seg_f[:nseg]`` (B, 2) [N] are the
    stored segments; zero force where none is stored (a gap in the record).
    """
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
        if start > t:  # a gap in the record: nothing was applied
            gap = snap_kernel(start - t, dt)
            if gap > 0:
                for i in range(nb_):
                    out_f[n, i, 0] = 0.0
                    out_f[n, i, 1] = 0.0
                out_dt[n] = gap
                n += 1
            t = start
        stop = min(end, b)
        piece = length if (t == start and stop == end) else snap_kernel(stop - t, dt)
        if piece > 0:
            for i in range(nb_):
                out_f[n, i, 0] = seg_f[s, i, 0]
                out_f[n, i, 1] = seg_f[s, i, 1]
            out_dt[n] = piece
            n += 1
        t = stop
    if t < b and snap_kernel(b - t, dt) > 0:
        for i in range(nb_):
            out_f[n, i, 0] = 0.0
            out_f[n, i, 1] = 0.0
        out_dt[n] = snap_kernel(b - t, dt)
        n += 1
    return n


@nb.njit(cache=True)
def predictor_kernel(t: float, n_due: int, kind: int, f: np.ndarray, ipr: np.ndarray,
                     p: np.ndarray, s: np.ndarray, g: np.ndarray, cam: tuple, pred: tuple
                     ) -> None:
    """:class:`DelayCompensatingPredictor` at t [s] with the frames ``cam``, in place.

    ``f``, ``ipr``, ``s``, ``g`` are one member's rows of the compiled model's
    float/integer parameters and integer/float state (:data:`magman.layouts.FP`
    ``est_*`` and ``dt``, :data:`~magman.layouts.IP` ``max_segments`` and
    ``slopes``, :data:`~magman.layouts.IS` ``n_segments``/``has_z``,
    :data:`~magman.layouts.FS` ``z_t``/``t_last``); ``p`` the surface
    parameters, ``kind`` its kind.  ``cam`` = ``(pend_t, pend_y)``: frames
    ``pend_y[:n_due]`` (n, B, 2) [m] captured at ``pend_t[:n_due, 0]`` [s],
    oldest first.  ``pred`` = ``(e_pos, e_vel, z_pos, z_vel, pcov, seg_t,
    seg_f, scr_f, scr_dt, scr_f2, applied)``: the estimate and the corrected
    state (B, 2) [m, m/s], the covariance (2, 2), the held force segments
    ((S, 2) [s], (S, B, 2) [N]; S > the segments kept + 1), scratch (S + 2
    pieces), the force applied since the previous call (B, 2) [N].
    """
    # The caller holds the arrays for the call: unmanaged (magman.unmanaged), their
    # views here and in the model steps inlined here cost no reference counting.
    f, ipr, p, s, g, cam, pred = unmanaged((f, ipr, p, s, g, cam, pred))
    pend_t, pend_y = cam
    e_pos, e_vel, z_pos, z_vel, pcov, seg_t, seg_f, scr_f, scr_dt, scr_f2, applied = pred
    B = e_pos.shape[0]
    dt = f[FP.dt]
    t_prev = g[FS.t_last]
    elapsed = snap_kernel(t - t_prev, dt)
    g[FS.t_last] = t
    if elapsed > 0:
        ns = s[IS.n_segments]
        seg_t[ns, 0] = t_prev
        seg_t[ns, 1] = elapsed
        for b in range(B):
            seg_f[ns, b, 0] = applied[b, 0]
            seg_f[ns, b, 1] = applied[b, 1]
        s[IS.n_segments] = ns + 1
    slopes = ipr[IP.slopes] != 0
    inert, fric, kgrav = f[FP.est_inertance], f[FP.est_friction_b], f[FP.est_k_grav]
    if n_due == 0:
        if elapsed > 0:
            ns = s[IS.n_segments]
            model_hold_kernel(e_pos, e_vel, seg_f[ns - 1:ns], scr_dt[:1], elapsed,
                              (dt, inert, fric, slopes, kind, p, kgrav))
        ns = s[IS.n_segments]
        if ns > ipr[IP.max_segments]:
            # Frames older than this are refused anyway (the supervisor's
            # max_frame_age_s is far shorter): bounded memory without frames.
            drop = ns - ipr[IP.max_segments]
            for j in range(ns - drop):
                seg_t[j, 0] = seg_t[j + drop, 0]
                seg_t[j, 1] = seg_t[j + drop, 1]
                for b in range(B):
                    seg_f[j, b, 0] = seg_f[j + drop, b, 0]
                    seg_f[j, b, 1] = seg_f[j + drop, b, 1]
            s[IS.n_segments] = ns - drop
        return
    for j in range(n_due):
        # correct the state at the frame's capture instant (the Kalman step)
        c = pend_t[j, 0]
        if not s[IS.has_z]:
            for b in range(B):
                if math.isfinite(pend_y[j, b, 0]) and math.isfinite(pend_y[j, b, 1]):
                    z_pos[b, 0] = pend_y[j, b, 0]
                    z_pos[b, 1] = pend_y[j, b, 1]
            g[FS.z_t] = c
            s[IS.has_z] = 1
            continue
        if c < g[FS.z_t]:  # older than the filtered state: nothing to learn from it
            continue
        if c > g[FS.z_t]:
            n = _pieces_kernel(seg_t, seg_f, s[IS.n_segments], g[FS.z_t], c, dt, scr_f, scr_dt)
            if n > 0:
                model_steps_kernel(z_pos, z_vel, scr_f[:n], scr_dt[:n], inert, fric, slopes,
                                   kind, p, kgrav)
                for i in range(n):
                    mx = -math.inf
                    for b in range(B):
                        v2 = scr_f[i, b, 0] * scr_f[i, b, 0] + scr_f[i, b, 1] * scr_f[i, b, 1]
                        if v2 > mx or b == 0:
                            mx = v2
                    scr_f2[i] = mx
                covariance_steps_into(pcov, scr_dt[:n], scr_f2[:n], inert,
                                      f[FP.est_force_var], f[FP.est_rel_var], pcov)
        g[FS.z_t] = c
        den = pcov[0, 0] + f[FP.est_r]
        kg0 = pcov[0, 0] / den
        kg1 = pcov[1, 0] / den
        for b in range(B):
            ix = pend_y[j, b, 0] - z_pos[b, 0]
            iy = pend_y[j, b, 1] - z_pos[b, 1]
            if not (math.isfinite(pend_y[j, b, 0]) and math.isfinite(pend_y[j, b, 1])):
                ix, iy = 0.0, 0.0
            z_pos[b, 0] = z_pos[b, 0] + kg0 * ix
            z_pos[b, 1] = z_pos[b, 1] + kg0 * iy
            z_vel[b, 0] = z_vel[b, 0] + kg1 * ix
            z_vel[b, 1] = z_vel[b, 1] + kg1 * iy
        p00, p01 = pcov[0, 0], pcov[0, 1]
        pcov[0, 0] = p00 - kg0 * p00
        pcov[0, 1] = p01 - kg0 * p01
        pcov[1, 0] = pcov[1, 0] - kg1 * p00
        pcov[1, 1] = pcov[1, 1] - kg1 * p01
    # predict from the newest capture to now through the stored forces
    c = g[FS.z_t]
    for b in range(B):
        e_pos[b, 0] = z_pos[b, 0]
        e_pos[b, 1] = z_pos[b, 1]
        e_vel[b, 0] = z_vel[b, 0]
        e_vel[b, 1] = z_vel[b, 1]
    if t > c:
        n = _pieces_kernel(seg_t, seg_f, s[IS.n_segments], c, t, dt, scr_f, scr_dt)
        model_steps_kernel(e_pos, e_vel, scr_f[:n], scr_dt[:n], inert, fric, slopes, kind, p,
                           kgrav)
    # forget the forces before the newest capture (no frame can correct before it)
    ns = s[IS.n_segments]
    kept = 0
    for j in range(ns):
        if seg_t[j, 0] + seg_t[j, 1] > c:
            if kept != j:
                seg_t[kept, 0] = seg_t[j, 0]
                seg_t[kept, 1] = seg_t[j, 1]
                for b in range(B):
                    seg_f[kept, b, 0] = seg_f[j, b, 0]
                    seg_f[kept, b, 1] = seg_f[j, b, 1]
            kept += 1
    s[IS.n_segments] = kept
