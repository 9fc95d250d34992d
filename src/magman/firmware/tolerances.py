"""Float32 error bounds of the C core against the Python reference (float64).

Every test vector is an input of the C code, the output the Python reference
computes for it, and a tolerance derived here from float32 rounding and the
conditioning of that very problem (never tuned): the gain kernel
(:func:`gain_tolerance`), the inverse f^2 map (:func:`activation_tolerance`),
the allocation (:func:`allocation_tolerance`) and the whole step's estimate and
force (:func:`step_error_bounds`, with the estimators' memory
:func:`estimator_memory`).  ``u32 = 2^-24`` is float32's unit roundoff.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

U32 = 2.0**-24
"""Unit roundoff of float32 [-]."""


def _inverse_weight(w: np.ndarray, coils: Any) -> np.ndarray:
    from magman.coilfield import weight_to_activation

    return weight_to_activation(np.clip(w, 0.0, 1.0), coils)


def activation_tolerance(w: np.ndarray, dw: np.ndarray, coils: Any) -> np.ndarray:
    """Tolerance on u = f^-1(w) for weights known to +-dw.

    The interval [f^-1(w - dw), f^-1(w + dw)] (f^-1 is monotone), plus 4 u32
    for the C Newton iteration, which stops at one float32 ulp of 1 (2 u32) and
    rounds once more.  Near w = 0, where u ~ sqrt(w), a small dw is a large du:
    the interval captures that exactly.
    """
    u = _inverse_weight(w, coils)
    hi = _inverse_weight(w + dw, coils)
    lo = _inverse_weight(w - dw, coils)
    return np.maximum(hi - u, u - lo) + 4 * U32


def gain_tolerance(coil_xy: np.ndarray, pos: np.ndarray, strength: float, depth: float
                   ) -> np.ndarray:
    """Bound on |G_c - G| (2, K) of the float32 gain kernel at one position.

    Inputs are rounded to float32: |d(dx)| <= u (|x_k| + |x| + |dx|) (two
    roundings and the difference).  G_x = s dx / r2^3 with r2 = dx^2 + dy^2 + dz^2:
    first order, |dG_x| <= (s / r2^3) (|d dx| + 6 |dx| (|dx| |d dx| + |dy| |d dy|
    + |dz| |d dz|) / r2) plus the kernel's own 9 roundings (r2: 5, r2^3: 2,
    division and product: 2) on |G_x|, 9 u |G_x|; a factor 2 covers the second
    order terms.
    """
    x, y, h = (float(v) for v in pos)
    dz = depth + h
    dx = coil_xy[:, 0] - x
    dy = coil_xy[:, 1] - y
    r2 = dx * dx + dy * dy + dz * dz
    g = strength / r2**3
    ddx = U32 * (np.abs(coil_xy[:, 0]) + abs(x) + np.abs(dx))
    ddy = U32 * (np.abs(coil_xy[:, 1]) + abs(y) + np.abs(dy))
    ddz = U32 * (depth + abs(h) + abs(dz))
    rad = (np.abs(dx) * ddx + np.abs(dy) * ddy + abs(dz) * ddz) / r2
    tx = g * (ddx + 6 * np.abs(dx) * rad) + 9 * U32 * g * np.abs(dx)
    ty = g * (ddy + 6 * np.abs(dy) * rad) + 9 * U32 * g * np.abs(dy)
    return 2.0 * np.stack([tx, ty])


def allocation_tolerance(G: np.ndarray, F: np.ndarray, w: np.ndarray, ub: np.ndarray,
                         lam: float, dG: np.ndarray, dF: float) -> np.ndarray:
    """Bound on |w_c - w| (K,) of the allocation, from the conditioning of its solution.

    On the free set S (0 < w_k < ub_k) the minimiser is
    w_S = H^-1 G_S^T r = G_S^T M^-1 r, H = G_S^T G_S + lam I, M = lam I + G_S G_S^T,
    r = F - G_U ub_U.  Perturbing G by dG (|dG| elementwise, Frobenius norms
    below) and F by dF (per component; |dr| <= sqrt(m) dF + |dG_U ub_U|) gives,
    to first order, with |S| <= m (H has the problem's conditioning)
    |dw| <= |H^-1| (|G_S| |dr| + |dG_S| |e| + 2 |G_S| |dG_S| |w|), e = G w - F,
    and with |S| > m (H is singular up to lam, M is not)
    |dw| <= |dG_S| |M^-1| |r| + |G_S| |M^-1| (2 |G_S| |dG_S| |M^-1| |r| + |dr|);
    the float32 solve adds c u32 cond times the solution's scale, c = K + m + 2
    roundings in each accumulated sum.  Coils fixed at a bound whose multiplier
    is within 5 % of switching are counted into S (the solution map is
    Lipschitz across a change of the working set, with the larger set's
    constant).  A factor 2 covers the second-order terms.  Excluded coils
    (ub = 0) are exactly 0 in both.
    """
    m, K = G.shape
    e = G @ w - F
    v = G.T @ (-e / lam)  # the bound multipliers' dual values G_k . y
    free = (w > 0) & (w < ub)
    near = (ub > 0) & ~free & (np.abs(np.where(w <= 0, v, ub - v)) <=
                               0.05 * np.maximum(np.abs(v), 1e-12))
    S = free | near
    tol = np.zeros(K)
    if not np.any(S):
        return tol
    Gs = G[:, S]
    dGs = dG[:, S]
    ns = int(S.sum())
    ngs = float(np.linalg.norm(Gs, 2))
    ndgs = float(np.linalg.norm(dGs))
    nw = float(np.linalg.norm(w))
    up = (w >= ub) & (ub > 0) & ~S
    r = F - G[:, up] @ ub[up]
    dr = math.sqrt(m) * dF + float(np.linalg.norm(dG[:, up] @ ub[up]))
    c = K + m + 2
    if ns <= m:  # primal: H has the problem's own conditioning
        H = Gs.T @ Gs + lam * np.eye(ns)
        ev = np.linalg.eigvalsh(H)
        hinv = 1.0 / float(ev[0])
        bound = hinv * (ngs * dr + ndgs * float(np.linalg.norm(e)) + 2 * ngs * ndgs * nw) + \
            c * U32 * float(ev[-1]) * hinv * nw
    else:  # dual: M = lam I + G_S G_S^T (m x m) is full rank here
        M = lam * np.eye(m) + Gs @ Gs.T
        ev = np.linalg.eigvalsh(M)
        minv = 1.0 / float(ev[0])
        nr = float(np.linalg.norm(r))
        bound = ndgs * minv * nr + ngs * minv * (2 * ngs * ndgs * minv * nr + dr) + \
            c * U32 * float(ev[-1]) * minv * ngs * minv * nr
    tol[S] = 2.0 * bound
    return tol


def _memory(a: np.ndarray, t_scale: float) -> float:
    """sum_k ||A^k|| in the scaled state (x, T v) (units made commensurate by T)."""
    d = np.diag([1.0, t_scale])
    a_s = d @ a @ np.linalg.inv(d)
    total, ak = 0.0, np.eye(2)
    for _ in range(20000):
        n = float(np.linalg.norm(ak, 2))
        total += n
        if n < 1e-12:
            break
        ak = a_s @ ak
    return total


def estimator_memory(scenario: Any, estimator: Any) -> tuple[float, int]:
    """(sum of ||A^k||, ticks per step of A): how much earlier roundings add up.

    The estimation error of every linear estimator here evolves as
    e_{k+1} = A e_k + (rounding of step k); so |e| <= sum_k ||A^k|| max|rounding|.
    Observer (Eq. 5.5): A = Phi - L C per tick.  Predictor: per camera frame,
    A = (I - K C) Phi^n (n ticks per frame) with the steady-state Kalman gain K
    (the covariance recursion iterated to convergence at zero force).  Reset
    estimator: its velocity is the observer's.  Norms in the state (x, T_c v).
    """
    from magman.estimation import DelayCompensatingPredictor, LinearObserver

    p = scenario.platform
    dt = 1.0 / p.rates.control_rate_hz
    n = p.control_per_camera
    phi = np.array([[1.0, dt], [0.0, 1.0]])
    t_c = 1.0 / p.camera.rate_hz
    if isinstance(estimator, DelayCompensatingPredictor):
        pm = np.diag([estimator.r, 0.25])
        q = estimator.q_unit * estimator.force_var
        for _ in range(2000):
            for _ in range(n):
                pm = phi @ pm @ phi.T + q
            k = pm[:, 0] / (pm[0, 0] + estimator.r)
            pm = pm - np.outer(k, pm[0, :])
        a = (np.eye(2) - np.outer(k, [1.0, 0.0])) @ np.linalg.matrix_power(phi, n)
        return _memory(a, t_c), n
    obs = estimator if isinstance(estimator, LinearObserver) else estimator.observer
    a = phi - np.outer(obs.gain, [1.0 / p.coils.pitch_m, 0.0])
    return _memory(a, t_c), 1


def step_error_bounds(scenario: Any, estimator: Any, rho_max: float, v_max: float
                      ) -> tuple[float, float, float]:
    """(dx [m], dv [m/s], dF [N]): float32 error bounds of the C step's estimate and force.

    Rounding per tick and coordinate: x += dt v + dt^2 a / 2 and the
    correction round 6 times relative to |x| <= rho_max (the bowl), and
    v += dt a (+ correction) 4 times relative to |v| <= v_max; in the scaled
    state (x, T_c v) one tick contributes r = u32 (6 rho_max + 4 T_c v_max).
    The estimator adds them up with its memory S = sum ||A^k||
    (:func:`estimator_memory`, per step of A of n ticks: n r per step), and the
    prediction across the camera delay (<= 2 frames = 12 ticks) adds 12 r:
    |(dx, T_c dv)| <= (S n + 12) r.  Force: the PID's sensitivity to the
    position error, (K_P + K_D N / (1 + N dt) + K_I dt) / d_c per metre and
    axis (both PIDs for the tracking), times the mass scale, plus 10 u32 of
    the force limit for the PID's own roundings.
    """
    p = scenario.platform
    dt = 1.0 / p.rates.control_rate_hz
    t_c = 1.0 / p.camera.rate_hz
    mem, n = estimator_memory(scenario, estimator)
    r = U32 * (6.0 * rho_max + 4.0 * t_c * v_max)
    e = (mem * n + 12.0) * r
    dx, dv = e, e / t_c
    cfg = scenario.controller
    gains = [g for g in (getattr(cfg, "pid_x", None), getattr(cfg, "pid_y", None),
                         getattr(cfg, "pid", None)) if g is not None]
    sens = sum(g.kp + g.kd * g.n / (1.0 + g.n * dt) + g.ki * dt for g in gains)
    scale = p.ball.mass_kg / 0.110
    lim = max(g.force_limit_n for g in gains)
    df = scale * (sens / p.coils.pitch_m * dx + 10 * U32 * lim)
    return dx, dv, df
