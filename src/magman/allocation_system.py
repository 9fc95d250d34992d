"""The allocation's linear system on a working set: y = (lam I + G_S G_S^T)^-1 (F - G_U ub_U).

The active-set method of :mod:`magman.allocation` and the dual Newton of
:mod:`magman.allocation_dual` both solve, for the coils of a working set, the
m x m system (m = 2B) of the free coils' Gram matrix: it is summed here
(:func:`dual_solve`), factored by Cholesky and solved (:func:`chol_solve`).  The
sums of one to three balls are written out with M in registers, each giving the
general path's bits (:func:`dual_solve_rows`; tested).  Units as in
:mod:`magman.allocation`: G in N per unit weight, F in N, lam in N^2.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from magman.unmanaged import unmanaged

# Coil status codes of the active-set method.
EXCL = -1  # ub_k == 0: fixed at 0, not a variable
LOW = 0  # at the lower bound 0
UP = 1  # at the upper bound ub_k
FREE = 2  # free

__all__ = ["EXCL", "FREE", "LOW", "UP", "box_start", "chol_solve", "columns_dot",
           "dual_solve", "dual_solve_rows"]


@nb.njit(cache=True)
def chol_solve(H: np.ndarray, b: np.ndarray, x: np.ndarray, lam: float) -> None:
    """x = H^-1 b for SPD H (lower triangle used, overwritten by its Cholesky factor).

    A pivot that rounding made non-positive is replaced by sqrt(lam) (>= lam in exact
    arithmetic).  Shared by the active-set solver (:func:`dual_solve`) and the dual Newton
    (:mod:`magman.allocation_dual`).
    """
    H, b, x = unmanaged((H, b, x))  # the caller holds them: no reference counts
    m = H.shape[0]
    for j in range(m):
        d = H[j, j]
        for p in range(j):
            d -= H[j, p] * H[j, p]
        d = math.sqrt(d) if d > 0.0 else math.sqrt(lam)
        H[j, j] = d
        for i in range(j + 1, m):
            v = H[i, j]
            for p in range(j):
                v -= H[i, p] * H[j, p]
            H[i, j] = v / d
    for i in range(m):
        v = b[i]
        for p in range(i):
            v -= H[i, p] * x[p]
        x[i] = v / H[i, i]
    for i in range(m - 1, -1, -1):
        v = x[i]
        for p in range(i + 1, m):
            v -= H[p, i] * x[p]
        x[i] = v / H[i, i]


@nb.njit(cache=True, inline="always")
def columns_dot(G: np.ndarray, y: np.ndarray, v: np.ndarray) -> None:
    """v[k] = G[:, k] . y for every column k: the coils' dual values G^T y.

    Each v[k] is summed from 0.0 in row order, row by row over all the columns:
    contiguous and vectorised across the coils, where one column at a time
    strides through G.  Every solver here takes G^T y from it (the same bits).
    """
    G, y, v = unmanaged((G, y, v))  # the caller holds them: no reference counts
    K = G.shape[1]
    if G.shape[0] == 2:
        y0, y1 = y[0], y[1]
        for k in range(K):
            v[k] = (0.0 + G[0, k] * y0) + G[1, k] * y1
        return
    for k in range(K):
        v[k] = 0.0
    for i in range(G.shape[0]):
        yi = y[i]
        for k in range(K):
            v[k] += G[i, k] * yi


@nb.njit(cache=True)
def box_start(G: np.ndarray, y: np.ndarray, ub: np.ndarray, status: np.ndarray,
              w: np.ndarray) -> None:
    """A feasible start from a dual point y: w = clip(G^T y, 0, ub) and its working set.

    A coil with ub_k <= 0 is EXCL at 0; one clipped at 0 (or whose G_k . y is NaN)
    LOW, one clipped at ub_k UP, the others FREE at G_k . y.  Both cold starts of
    the active set take their guess through it: the ridge solution's y
    (:mod:`magman.allocation`) and the dual Newton's (:mod:`magman.allocation_dual`).
    """
    columns_dot(G, y, w)  # G^T y, clipped in place
    for k in range(ub.size):
        v = w[k]
        if ub[k] <= 0.0:
            status[k] = EXCL
            w[k] = 0.0
        elif not (v > 0.0):
            status[k] = LOW
            w[k] = 0.0
        elif v >= ub[k]:
            status[k] = UP
            w[k] = ub[k]
        else:
            status[k] = FREE
            w[k] = v


@nb.njit(cache=True, inline="always")
def _dual_solve_2(G: np.ndarray, F: np.ndarray, lam: float, ub: np.ndarray, status: np.ndarray,
                  r: np.ndarray, y: np.ndarray) -> float:
    # dual_solve for one ball (m = 2) with M in registers: the operations of
    # dual_solve_rows and chol_solve in their order (the same bits; tested), without
    # the loops over m and the call (the C core writes this case out likewise).
    G, F, ub, status, r, y = unmanaged((G, F, ub, status, r, y))  # no reference counts
    K = G.shape[1]
    r0 = F[0]
    r1 = F[1]
    m00 = lam
    m10 = 0.0
    m11 = lam
    for k in range(K):
        s = status[k]
        if s == UP:
            r0 -= G[0, k] * ub[k]
            r1 -= G[1, k] * ub[k]
        elif s == FREE:
            g0 = G[0, k]
            g1 = G[1, k]
            m00 += g0 * g0
            m10 += g1 * g0
            m11 += g1 * g1
    # (0.0 + a square and 1.0 * x are exact: the general loops' sums, term by term)
    mf = math.sqrt(m00 * m00 + 2.0 * m10 * m10 + m11 * m11)
    l00 = math.sqrt(m00) if m00 > 0.0 else math.sqrt(lam)
    l10 = m10 / l00
    d = m11 - l10 * l10
    l11 = math.sqrt(d) if d > 0.0 else math.sqrt(lam)
    z0 = r0 / l00
    y1 = (r1 - l10 * z0) / l11 / l11
    y0 = (z0 - l10 * y1) / l00
    r[0], r[1] = r0, r1
    y[0], y[1] = y0, y1
    return mf * math.sqrt(y0 * y0 + y1 * y1) + math.sqrt(r0 * r0 + r1 * r1)


@nb.njit(cache=True)
def dual_solve(G: np.ndarray, F: np.ndarray, lam: float, ub: np.ndarray, status: np.ndarray,
               M: np.ndarray, r: np.ndarray, y: np.ndarray) -> float:
    """y = (lam I + G_S G_S^T)^-1 (F - G_U ub_U) by Cholesky; returns |M|_F |y| + |r|.

    The returned scale bounds the absolute error of G_k . y times lam (backward
    stability of Cholesky), which sets the tolerance of the sign tests.  One ball
    (two rows): :func:`_dual_solve_2`, the same operations with M in registers
    (16 % less time per allocation of the demo); two and three balls: M and r summed
    in registers (:func:`_gram_4`, :func:`_gram_6`; about half the time of the
    general sums on the 8 x 8 bowl's three balls); more: :func:`dual_solve_rows`.
    All of them give the general path's bits (tested).
    """
    m = G.shape[0]
    if m == 2:
        return _dual_solve_2(G, F, lam, ub, status, r, y)
    if m == 4:
        _gram_4(G, F, lam, ub, status, M, r)
    elif m == 6:
        _gram_6(G, F, lam, ub, status, M, r)
    else:
        _gram_rows(G, F, lam, ub, status, M, r)
    return _solve_gram(M, r, y, lam)


@nb.njit(cache=True, inline="always")
def dual_solve_rows(G: np.ndarray, F: np.ndarray, lam: float, ub: np.ndarray,
                    status: np.ndarray, M: np.ndarray, r: np.ndarray, y: np.ndarray) -> float:
    # dual_solve for any number of rows, M (m, m) summed and factored in place
    _gram_rows(G, F, lam, ub, status, M, r)
    return _solve_gram(M, r, y, lam)


@nb.njit(cache=True, inline="always")
def _gram_rows(G: np.ndarray, F: np.ndarray, lam: float, ub: np.ndarray, status: np.ndarray,
               M: np.ndarray, r: np.ndarray) -> None:
    # M = lam I + G_S G_S^T (lower triangle) and r = F - G_U ub_U, column by column
    G, F, ub, status, M, r = unmanaged((G, F, ub, status, M, r))  # no reference counts
    m = G.shape[0]
    K = G.shape[1]
    for i in range(m):
        r[i] = F[i]
        for j in range(m):
            M[i, j] = 0.0
        M[i, i] = lam
    for k in range(K):
        s = status[k]
        if s == UP:
            for i in range(m):
                r[i] -= G[i, k] * ub[k]
        elif s == FREE:
            for i in range(m):
                gi = G[i, k]
                for j in range(i + 1):
                    M[i, j] += gi * G[j, k]


@nb.njit(cache=True, inline="always")
def _gram_4(G: np.ndarray, F: np.ndarray, lam: float, ub: np.ndarray, status: np.ndarray,
            M: np.ndarray, r: np.ndarray) -> None:
    # _gram_rows for two balls with the 10 sums of M and the 4 of r in registers: each
    # entry gets the same terms in the same order (the upper triangle, which nothing
    # reads, is left alone).  Kept in M, every entry would be loaded and stored once a
    # column, since the compiler cannot rule out that M and G overlap.
    G, F, ub, status, M, r = unmanaged((G, F, ub, status, M, r))  # no reference counts
    r0, r1, r2, r3 = F[0], F[1], F[2], F[3]
    m00 = m11 = m22 = m33 = lam
    m10 = m20 = m21 = m30 = m31 = m32 = 0.0
    for k in range(G.shape[1]):
        s = status[k]
        if s == UP:
            u = ub[k]
            r0, r1, r2, r3 = r0 - G[0, k] * u, r1 - G[1, k] * u, r2 - G[2, k] * u, r3 - G[3, k] * u
        elif s == FREE:
            g0, g1, g2, g3 = G[0, k], G[1, k], G[2, k], G[3, k]
            m00, m10, m11 = m00 + g0 * g0, m10 + g1 * g0, m11 + g1 * g1
            m20, m21, m22 = m20 + g2 * g0, m21 + g2 * g1, m22 + g2 * g2
            m30, m31, m32, m33 = m30 + g3 * g0, m31 + g3 * g1, m32 + g3 * g2, m33 + g3 * g3
    r[0], r[1], r[2], r[3] = r0, r1, r2, r3
    M[0, 0] = m00
    M[1, 0], M[1, 1] = m10, m11
    M[2, 0], M[2, 1], M[2, 2] = m20, m21, m22
    M[3, 0], M[3, 1], M[3, 2], M[3, 3] = m30, m31, m32, m33


@nb.njit(cache=True, inline="always")
def _gram_6(G: np.ndarray, F: np.ndarray, lam: float, ub: np.ndarray, status: np.ndarray,
            M: np.ndarray, r: np.ndarray) -> None:
    # _gram_rows for three balls, the 21 sums of M and the 6 of r in registers (as _gram_4)
    G, F, ub, status, M, r = unmanaged((G, F, ub, status, M, r))  # no reference counts
    r0, r1, r2, r3, r4, r5 = F[0], F[1], F[2], F[3], F[4], F[5]
    m00 = m11 = m22 = m33 = m44 = m55 = lam
    m10 = m20 = m21 = m30 = m31 = m32 = m40 = m41 = m42 = m43 = 0.0
    m50 = m51 = m52 = m53 = m54 = 0.0
    for k in range(G.shape[1]):
        s = status[k]
        if s == UP:
            u = ub[k]
            r0, r1, r2 = r0 - G[0, k] * u, r1 - G[1, k] * u, r2 - G[2, k] * u
            r3, r4, r5 = r3 - G[3, k] * u, r4 - G[4, k] * u, r5 - G[5, k] * u
        elif s == FREE:
            g0, g1, g2, g3, g4, g5 = G[0, k], G[1, k], G[2, k], G[3, k], G[4, k], G[5, k]
            m00, m10, m11 = m00 + g0 * g0, m10 + g1 * g0, m11 + g1 * g1
            m20, m21, m22 = m20 + g2 * g0, m21 + g2 * g1, m22 + g2 * g2
            m30, m31, m32, m33 = m30 + g3 * g0, m31 + g3 * g1, m32 + g3 * g2, m33 + g3 * g3
            m40, m41, m42 = m40 + g4 * g0, m41 + g4 * g1, m42 + g4 * g2
            m43, m44 = m43 + g4 * g3, m44 + g4 * g4
            m50, m51, m52 = m50 + g5 * g0, m51 + g5 * g1, m52 + g5 * g2
            m53, m54, m55 = m53 + g5 * g3, m54 + g5 * g4, m55 + g5 * g5
    r[0], r[1], r[2], r[3], r[4], r[5] = r0, r1, r2, r3, r4, r5
    M[0, 0] = m00
    M[1, 0], M[1, 1] = m10, m11
    M[2, 0], M[2, 1], M[2, 2] = m20, m21, m22
    M[3, 0], M[3, 1], M[3, 2], M[3, 3] = m30, m31, m32, m33
    M[4, 0], M[4, 1], M[4, 2], M[4, 3], M[4, 4] = m40, m41, m42, m43, m44
    M[5, 0], M[5, 1], M[5, 2], M[5, 3], M[5, 4], M[5, 5] = m50, m51, m52, m53, m54, m55


@nb.njit(cache=True, inline="always")
def _solve_gram(M: np.ndarray, r: np.ndarray, y: np.ndarray, lam: float) -> float:
    # y = M^-1 r (M's lower triangle, factored in place); returns |M|_F |y| + |r|
    M, r, y = unmanaged((M, r, y))  # no reference counts
    m = M.shape[0]
    mf = 0.0
    for i in range(m):
        for j in range(i + 1):
            mf += (2.0 if i != j else 1.0) * M[i, j] * M[i, j]
    mf = math.sqrt(mf)
    # Cholesky M = L L^T in place (M is SPD: lam > 0), then both substitutions.
    chol_solve(M, r, y, lam)
    ny = 0.0
    nr = 0.0
    for i in range(m):
        ny += y[i] * y[i]
        nr += r[i] * r[i]
    return mf * math.sqrt(ny) + math.sqrt(nr)
