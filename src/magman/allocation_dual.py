"""Working sets for large coil arrays: semismooth Newton on the allocation's dual.

The allocation (:mod:`magman.allocation`) minimises J(w) = ||G w - F||^2 +
lam ||w||^2 over the box 0 <= w <= ub with G of shape (m, K), m = 2B.  Its
KKT conditions say w = clip(G^T y, 0, ub) with lam y + G w - F = 0, i.e. y
is the minimiser of the strictly convex, piecewise quadratic function of m
variables

    psi(y) = lam/2 |y|^2 - F . y + sum_k H_k(G_k . y),
    H_k(s) = 0 (s <= 0),  s^2/2 (0 < s < ub_k),  ub_k s - ub_k^2/2 (s >= ub_k),

whose gradient is lam y + G clip(G^T y, 0, ub) - F.  Newton's method with the
generalised Hessian lam I + sum_{k free} G_k G_k^T (free: 0 < G_k . y < ub_k)
and an Armijo backtracking line search converges globally, and finitely once
the free set stops changing: a full step then solves the same m x m system as
the primal active-set method on that working set.

Why: on the 4 x 4 array the primal active-set method needs a handful of
iterations, each freeing or fixing one coil.  On 16 x 16 (K = 256) with four
balls, half of the far coils end up free with tiny weights (their G_k . y is
tiny but positive), so the primal method needs one iteration per coil: measured
85 iterations median and the cap of 100 + 100 hit on some problems.  The dual
Newton changes many coils per step and stops after a few; its working set is
handed to the primal method, which certifies it (KKT with the same rounding
tolerance) in one iteration, so the result is the same exact minimiser.

The m x m systems are solved by :func:`magman.allocation_system.chol_solve`.

Units as in :mod:`magman.allocation`: G in N per unit weight, F in N, lam in N^2.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from magman.allocation_system import EXCL, FREE, box_start, chol_solve, columns_dot, dual_solve

NEWTON_MIN_COILS = 17
"""Arrays with at least this many coils start the allocation from the dual Newton
working set (the 4 x 4 array keeps its projected start, bit-identical to before)."""


@nb.njit(cache=True)
def _psi(G: np.ndarray, F: np.ndarray, lam: float, ub: np.ndarray, y: np.ndarray,
         gty: np.ndarray) -> float:
    # the dual objective at y; gty (K,) scratch for G^T y
    m, K = G.shape
    v = 0.0
    for i in range(m):
        v += 0.5 * lam * y[i] * y[i] - F[i] * y[i]
    columns_dot(G, y, gty)
    for k in range(K):
        if ub[k] <= 0.0:
            continue
        s = gty[k]
        if s <= 0.0:
            continue
        if s < ub[k]:
            v += 0.5 * s * s
        else:
            v += ub[k] * s - 0.5 * ub[k] * ub[k]
    return v


@nb.njit(cache=True)
def dual_newton(G: np.ndarray, F: np.ndarray, lam: float, ub: np.ndarray, y: np.ndarray,
                max_iter: int) -> int:
    """Minimise psi from y (in/out, shape (m,)); returns the iterations used.

    Starts from the unconstrained ridge dual (lam I + G G^T)^-1 F when ``y`` is
    all zeros.  Stops when a full Newton step leaves the free set unchanged.
    """
    m, K = G.shape
    H = np.empty((m, m))
    g = np.empty(m)
    d = np.empty(m)
    yt = np.empty(m)
    free = np.zeros(K, dtype=np.bool_)
    gty = np.empty(K)
    zero = True
    for i in range(m):
        if y[i] != 0.0:
            zero = False
    if zero:  # ridge start: the active-set system with every allowed coil free, none at ub
        st = np.empty(K, dtype=np.int64)
        for k in range(K):
            st[k] = FREE if ub[k] > 0.0 else EXCL
        dual_solve(G, F, lam, ub, st, H, g, y)
    full = False
    it = 0
    eps = np.finfo(np.float64).eps
    while it < max_iter:
        it += 1
        changed = False
        gscale = 0.0  # sum of the magnitudes of the gradient's terms (rounding scale)
        for i in range(m):
            g[i] = lam * y[i] - F[i]
            gscale += abs(lam * y[i]) + abs(F[i])
            for j in range(m):
                H[i, j] = 0.0
            H[i, i] = lam
        columns_dot(G, y, gty)
        for k in range(K):
            fr = False
            if ub[k] > 0.0:
                s = gty[k]
                wk = min(max(s, 0.0), ub[k])
                if wk != 0.0:
                    for i in range(m):
                        g[i] += G[i, k] * wk
                        gscale += abs(G[i, k] * wk)
                fr = 0.0 < s < ub[k]
                if fr:
                    for i in range(m):
                        gi = G[i, k]
                        for j in range(i + 1):
                            H[i, j] += gi * G[j, k]
            if fr != free[k]:
                changed = True
                free[k] = fr
        if full and not changed:
            break
        gn = 0.0
        for i in range(m):
            gn += g[i] * g[i]
        # Stationary to rounding: a coil whose G_k . y sits on a kink within rounding
        # can flip between free and fixed forever without changing anything.
        if math.sqrt(gn) <= 16.0 * (K + m) * eps * gscale:
            break
        for i in range(m):
            g[i] = -g[i]
        chol_solve(H, g, d, lam)  # d = -H^-1 grad
        slope = 0.0
        for i in range(m):
            slope -= g[i] * d[i]  # grad . d < 0
        psi0 = _psi(G, F, lam, ub, y, gty)
        t = 1.0
        psi_t = psi0
        for _ in range(60):
            for i in range(m):
                yt[i] = y[i] + t * d[i]
            psi_t = _psi(G, F, lam, ub, yt, gty)
            if psi_t <= psi0 + 1e-4 * t * slope:
                break
            t *= 0.5
        if not (psi_t < psi0 - 4.0 * eps * abs(psi0)):
            # No decrease beyond rounding: y is the minimiser to the accuracy the
            # Hessian's conditioning (~|G|^2/lam) allows; keep it.
            break
        for i in range(m):
            y[i] = yt[i]
        full = t == 1.0
    return it


@nb.njit(cache=True)
def newton_start(G: np.ndarray, F: np.ndarray, lam: float, ub: np.ndarray, status: np.ndarray,
                 w: np.ndarray, max_iter: int) -> int:
    """Set (status, w) to the working set and weights of the dual Newton solution.

    The result is feasible (w = clip(G^T y, 0, ub)), as the primal active-set
    method requires of its start (:func:`~magman.allocation_system.box_start`);
    returns the Newton iterations.
    """
    y = np.zeros(G.shape[0])
    it = dual_newton(G, F, lam, ub, y, max_iter)
    box_start(G, y, ub, status, w)
    return it
