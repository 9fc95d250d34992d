"""Feedback linearisation: coil activations for desired in-plane forces (Sec 5.1, 1.4).

The force on ball b is linear in the coil *weights* w_k = f^2(u_k i_max)/f^2(i_max)
(:mod:`magman.coilfield`): F_b = G_b(x_b) w with G_b of shape (2, K) [N].  Stacking
the B balls gives G (2B, K) and F (2B,), and the allocation is the box-constrained
ridge least-squares problem

    minimise   J(w) = ||G w - F||^2 + lam ||w||^2        [N^2]
    subject to 0 <= w_k <= ub_k,

with ub_k = 0 for coils whose axis is horizontally closer than the exclusion
radius to any ball centre (Sec 5.6: r_c; Sec 5.7: r_c/5 with several balls) and
ub_k = 1 otherwise.  lam > 0 makes J strictly convex, so there is exactly one
minimiser, and the thesis's two goals (small force error, small activation) are
the two terms.  The activations follow from u_k = f^-1(...) of w_k, monotone on
[0, 1].

Exact solver
------------
A primal active-set method (Nocedal & Wright, Alg. 16.3) on the box.  Each coil is
*free*, *at its lower bound* or *at its upper bound*.  On a free set S with the
upper set U fixed at ub, the equality-constrained minimiser is, by the push-through
(Woodbury) identity,

    w_S = (G_S^T G_S + lam I)^-1 G_S^T r = G_S^T y,
    (lam I_m + G_S G_S^T) y = r,      r = F - G_U ub_U,      m = 2B,

so every iteration factors only an (m x m) matrix (2 x 2 for one ball).  The
vector y is the dual variable: the residual is G w - F = -lam y and the gradient
of J/2 on a fixed coil is lam (w_k - G_k . y).  KKT therefore reads

    w_k = clip(G_k . y, 0, ub_k)  for every k,

i.e. a fixed coil at 0 is optimal iff G_k . y <= 0 and one at ub_k iff
G_k . y >= ub_k.  Iterates stay feasible and J decreases monotonically; blocked
steps add one bound, a full step followed by a violated sign condition frees the
most violating coil.  The sign tests allow the rounding error of the Cholesky
solve (a few eps |G_k| |M| |y|), so noise cannot free and re-fix a degenerate coil
forever.  Termination: strictly convex + monotone descent means a working set is
never repeated after a full step; in floating point the iterations are also
capped, and an attempt that hits the cap is followed by the same exact method from
the plain cold start w = 0.  If that also hits the cap the last feasible iterate
is returned with ``converged = False`` (never observed at the default cap of
100: the most seen is 43, over 24 000 random problems with 1-4 balls, forces up
to 1e6 times out of reach and random warm starts).

Starts.  Cold: the unconstrained ridge solution clipped into the box (one extra
(m x m) solve; usually 1-3 iterations).  Warm: the previous solution and its
working set, clipped to the new box.

The controller runs at 270 Hz with slowly moving inputs; the previous solution's
working set is then usually the new one, and the solve is one (m x m)
factorisation plus the KKT check.

Units: positions in metres, forces in newtons, lam in N^2 per unit weight^2,
J in N^2, weights and activations dimensionless.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numba as nb
import numpy as np

from magman.allocation_dual import NEWTON_MIN_COILS, newton_start
from magman.allocation_system import EXCL, FREE, LOW, UP, box_start, columns_dot, dual_solve
from magman.coilfield import FieldModel, gain_kernel, weights_to_activations_kernel
from magman.loop_params import DEFAULT_REGULARIZATION as DEFAULT_REGULARIZATION
from magman.loop_params import REGULARIZATION_MAX as REGULARIZATION_MAX
from magman.loop_params import REGULARIZATION_MIN as REGULARIZATION_MIN
from magman.loop_params import AllocationParams
from magman.params import CoilArrayParams, ParameterError, check_positive
from magman.unmanaged import unmanaged

# Kernel result flags.
FLAG_OK = 0
FLAG_NOT_CONVERGED = 1
FLAG_BAD_INPUT = 2
FLAG_NONFINITE = 3

_EPS = float(np.finfo(float).eps)


@dataclass(frozen=True)
class AllocationResult:
    """Outcome of one allocation.

    Attributes
    ----------
    activations : ndarray, shape (K,)
        Coil activations u in [0, 1], never NaN.
    weights : ndarray, shape (K,)
        Coil weights w = f^2(u i_max)/f^2(i_max) in [0, 1].
    force_n : ndarray, shape (B, 2)
        In-plane force the weights produce under the model [N].
    residual_n : ndarray, shape (B,)
        |F_des - F_achieved| per ball [N]; large when a force is out of reach.
    cost : float
        J(w) = ||G w - F||^2 + lam ||w||^2 [N^2].
    iterations : int
        Active-set iterations used (warm attempt plus any cold restart).
    valid : bool
        False when the inputs were non-finite (all coils off then).
    converged : bool
        True when the KKT conditions hold (False only if the cap was hit twice).
    """

    activations: np.ndarray
    weights: np.ndarray
    force_n: np.ndarray
    residual_n: np.ndarray
    cost: float
    iterations: int
    valid: bool
    converged: bool = field(default=True)

    def to_dict(self) -> dict:
        """Plain-Python copy (lists and scalars), e.g. for JSON."""
        return {
            "activations": self.activations.tolist(),
            "weights": self.weights.tolist(),
            "force_n": self.force_n.tolist(),
            "residual_n": self.residual_n.tolist(),
            "cost": float(self.cost),
            "iterations": int(self.iterations),
            "valid": bool(self.valid),
            "converged": bool(self.converged),
        }


# -- compiled core ----------------------------------------------------------------------

@nb.njit(cache=True, inline="always")
def _active_set(G: np.ndarray, F: np.ndarray, lam: float, ub: np.ndarray, status: np.ndarray,
                w: np.ndarray, max_iter: int, work: tuple) -> tuple[int, bool]:
    """Primal active-set iterations from a feasible (w, status); returns (iterations, converged).

    ``work`` = (M, r, y, wstar, gnorm), scratch; ``gnorm[k]`` must hold |G_k|_2.
    On return w is feasible, and if converged it satisfies KKT up to rounding.
    """
    M, r, y, wstar, gnorm = work
    m = G.shape[0]
    K = G.shape[1]
    # Sign tests accept |lam (G_k . y - bound)| below the Cholesky error bound
    # c eps |G_k| (|M| |y| + |r|) so that rounding noise cannot free and re-fix a
    # degenerate coil forever.
    c_tol = 8.0 * (m + 2) * _EPS
    it = 0
    while it < max_iter:
        it += 1
        scale = dual_solve(G, F, lam, ub, status, M, r, y)
        # every coil's G_k . y at once (the free ones' step, the fixed ones' multipliers)
        columns_dot(G, y, wstar)
        alpha = 1.0
        block = -1
        block_to = LOW
        for k in range(K):
            if status[k] != FREE:
                continue
            p = wstar[k] - w[k]
            if p < 0.0:
                t = w[k] / (-p)
                if t < alpha:
                    alpha = t
                    block = k
                    block_to = LOW
            elif p > 0.0:
                t = (ub[k] - w[k]) / p
                if t < alpha:
                    alpha = t
                    block = k
                    block_to = UP
        if block >= 0:
            # Blocked: move to the first bound hit and fix that coil there.
            for k in range(K):
                if status[k] == FREE:
                    wk = w[k] + alpha * (wstar[k] - w[k])
                    w[k] = min(max(wk, 0.0), ub[k])
            status[block] = block_to
            w[block] = 0.0 if block_to == LOW else ub[block]
            continue
        for k in range(K):
            if status[k] == FREE:
                w[k] = wstar[k]
        # Full step: w minimises J on this working set; check the bound multipliers.
        worst = -1
        worst_v = 0.0
        for k in range(K):
            s = status[k]
            if s != LOW and s != UP:
                continue
            v = wstar[k]
            viol = v if s == LOW else ub[k] - v
            # viol > worst_v >= 0 first: most fixed coils fail it, and skip the division
            if viol > worst_v and viol - c_tol * gnorm[k] * scale / lam > 0.0:
                worst_v = viol
                worst = k
        if worst < 0:
            return it, True
        status[worst] = FREE
    return it, False


@nb.njit(cache=True)
def _cold_start(ub: np.ndarray, status: np.ndarray, w: np.ndarray) -> None:
    for k in range(ub.size):
        w[k] = 0.0
        status[k] = EXCL if ub[k] <= 0.0 else LOW


@nb.njit(cache=True)
def _projected_start(G: np.ndarray, F: np.ndarray, lam: float, ub: np.ndarray,
                     status: np.ndarray, w: np.ndarray, M: np.ndarray, r: np.ndarray,
                     y: np.ndarray) -> None:
    # Cheap cold guess: the unconstrained ridge solution G^T y0, y0 = (lam I + G G^T)^-1 F,
    # clipped into the box (feasible; its clipped coils form the initial working set).
    K = ub.size
    for k in range(K):
        status[k] = EXCL if ub[k] <= 0.0 else FREE
    dual_solve(G, F, lam, ub, status, M, r, y)
    box_start(G, y, ub, status, w)


@nb.njit(cache=True)
def _warm_start(ub: np.ndarray, status: np.ndarray, w: np.ndarray) -> None:
    # Keep the previous working set where it is still consistent with the new box.
    for k in range(ub.size):
        s = status[k]
        if ub[k] <= 0.0:
            status[k] = EXCL
            w[k] = 0.0
        elif s == EXCL or s == LOW or not (w[k] >= 0.0):
            status[k] = LOW
            w[k] = 0.0
        elif s == UP or w[k] >= ub[k]:
            status[k] = UP
            w[k] = ub[k]
        else:
            status[k] = FREE


@nb.njit(cache=True, inline="always")
def _solve_exact(G: np.ndarray, F: np.ndarray, lam: float, ub: np.ndarray, status: np.ndarray,
                 w: np.ndarray, max_iter: int, warm: bool, work: tuple) -> tuple[int, bool]:
    """Warm attempt (if ``warm``), then cold restart on hitting the cap.

    ``work`` = (M, r, y, wstar, gnorm), scratch (:func:`_active_set`).
    """
    M, r, y, wstar, gnorm = work
    K = G.shape[1]
    m = G.shape[0]
    # |G_k| summed from 0.0 in row order, row by row: contiguous across the coils
    for k in range(K):
        gnorm[k] = 0.0
    for i in range(m):
        for k in range(K):
            gnorm[k] += G[i, k] * G[i, k]
    for k in range(K):
        gnorm[k] = math.sqrt(gnorm[k])
    total = 0
    ok = False
    # Two attempts through one call of _active_set (inlined once): the first from
    # the warm or the cold guess, the fallback from the plain cold start w = 0
    # (large arrays: from the dual Newton working set).
    for attempt in range(2):
        if attempt == 0 and warm:
            _warm_start(ub, status, w)
        elif attempt == 0 and K >= NEWTON_MIN_COILS:  # large arrays: magman.allocation_dual
            newton_start(G, F, lam, ub, status, w, max_iter)
        elif attempt == 0:
            _projected_start(G, F, lam, ub, status, w, M, r, y)
        elif K >= NEWTON_MIN_COILS and warm:
            newton_start(G, F, lam, ub, status, w, max_iter)
        else:
            _cold_start(ub, status, w)
        it, ok = _active_set(G, F, lam, ub, status, w, max_iter, work)
        total += it
        if ok:
            break
    return total, ok


@nb.njit(cache=True)
def _cost(G: np.ndarray, F: np.ndarray, lam: float, w: np.ndarray, e: np.ndarray) -> float:
    """J(w) = ||G w - F||^2 + lam ||w||^2, with e = G w - F written out."""
    m = G.shape[0]
    K = G.shape[1]
    c = 0.0
    for i in range(m):
        v = -F[i]
        for k in range(K):
            v += G[i, k] * w[k]
        e[i] = v
        c += v * v
    for k in range(K):
        c += lam * w[k] * w[k]
    return c


@nb.njit(cache=True)
def allocate_kernel(pos: np.ndarray, forces: np.ndarray, field: tuple, params: tuple,
                    warm: bool, ws: tuple) -> tuple[float, int, int]:
    """Whole allocation for B balls into preallocated buffers; returns (cost, iterations, flag).

    ``field`` = (coil_xy (K, 2) [m], strength [N m^5], depth [m]) of the
    allocation's model; ``params`` = (lam regularisation [-], r_excl exclusion
    radius [m], max_iter, q, c3 the activation map's coefficients, tiny [N]);
    ``warm``: start from the previous solution held in ``ws``; ``ws`` = (G, F,
    ub, status, w, M, r, y, wstar, gnorm, e, out), the buffers of
    ``_Workspace`` in that order (``Allocator.solve``; the batched loops hold
    one set per member).

    pos (B, 2|3) [m], forces (B, 2) [N].  ``out`` (2K + 3B,) receives the
    activations u, the weights w, the achieved forces (B x 2, row-major) [N] and
    the residuals (B,) [N], so the caller copies one array.  Non-finite input,
    a centre at or below the coil points' plane (h <= -d, where the force of a
    coil point is singular: outside the model), or non-finite intermediate
    results (absurd but finite input) switch every coil off.  Target components
    below ``tiny`` [N] count as zero (see :class:`Allocator`).
    """
    # The caller holds the arrays for the call: unmanaged (magman.unmanaged), their
    # views here and in the solver inlined here (_solve_exact, _active_set, each
    # called once) cost no reference counting, and the helpers get null counts: 30 %
    # less time per allocation of the demo (the same operations on the same numbers).
    pos, forces, field, ws = unmanaged((pos, forces, field, ws))
    coil_xy, strength, depth = field
    lam, r_excl, max_iter, q, c3, tiny = params
    G, F, ub, status, w, M, r, y, wstar, gnorm, e, out = ws
    B = pos.shape[0]
    K = coil_xy.shape[0]
    finite = True
    for b in range(B):
        for j in range(pos.shape[1]):
            if not math.isfinite(pos[b, j]):
                finite = False
        for j in range(2):
            if not math.isfinite(forces[b, j]):
                finite = False
        if pos.shape[1] > 2 and not depth + pos[b, 2] > 0.0:
            finite = False  # at or below the coil points (NaN h is caught above)
    flag = FLAG_OK
    cost = 0.0
    iters = 0
    if finite:
        r2x = r_excl * r_excl
        for k in range(K):
            ub[k] = 1.0
        for b in range(B):
            x = pos[b, 0]
            yb = pos[b, 1]
            h = pos[b, 2] if pos.shape[1] > 2 else 0.0
            gain_kernel(x, yb, h, coil_xy, strength, depth, G[2 * b:2 * b + 2])
            F[2 * b] = forces[b, 0] if abs(forces[b, 0]) >= tiny else 0.0
            F[2 * b + 1] = forces[b, 1] if abs(forces[b, 1]) >= tiny else 0.0
            for k in range(K):
                dx = coil_xy[k, 0] - x
                dy = coil_xy[k, 1] - yb
                if dx * dx + dy * dy < r2x:
                    ub[k] = 0.0
        iters, ok = _solve_exact(G, F, lam, ub, status, w, max_iter, warm,
                                 (M, r, y, wstar, gnorm))
        if not ok:
            flag = FLAG_NOT_CONVERGED
        for k in range(K):
            w[k] = min(max(w[k], 0.0), ub[k])  # no-op for feasible iterates (NaN stays)
        cost = _cost(G, F, lam, w, e)
        good = math.isfinite(cost)
        for k in range(K):
            if not math.isfinite(w[k]):
                good = False
        if not good:
            flag = FLAG_NONFINITE
    else:
        flag = FLAG_BAD_INPUT
    if flag >= FLAG_BAD_INPUT:
        # Lost ball or overflow: all coils off and forget the warm start.
        for k in range(K):
            w[k] = 0.0
            status[k] = LOW
        for i in range(2 * K + 2 * B):
            out[i] = 0.0
        for b in range(B):
            out[2 * K + 2 * B + b] = math.inf  # undefined; inf rather than NaN
        return math.inf, iters, flag
    weights_to_activations_kernel(w, q, c3, out[:K])
    for k in range(K):
        out[K + k] = w[k]
    for b in range(B):
        ax = F[2 * b] + e[2 * b]
        ay = F[2 * b + 1] + e[2 * b + 1]
        out[2 * K + 2 * b] = ax
        out[2 * K + 2 * b + 1] = ay
        # against the requested force (F holds it, but tiny components zeroed)
        ex = ax - forces[b, 0]
        ey = ay - forces[b, 1]
        out[2 * K + 2 * B + b] = math.hypot(ex, ey)
    return cost, iters, flag


# -- Python API -------------------------------------------------------------------------

class _Workspace:
    """Buffers for B balls, reused across solves (the hot path allocates nothing)."""

    def __init__(self, n_balls: int, n_coils: int) -> None:
        m = 2 * n_balls
        self.G = np.zeros((m, n_coils))
        self.F = np.zeros(m)
        self.ub = np.ones(n_coils)
        self.status = np.zeros(n_coils, dtype=np.int64)
        self.w = np.zeros(n_coils)
        self.M = np.zeros((m, m))
        self.r = np.zeros(m)
        self.y = np.zeros(m)
        self.wstar = np.zeros(n_coils)
        self.gnorm = np.zeros(n_coils)
        self.e = np.zeros(m)
        self.out = np.zeros(2 * n_coils + 3 * n_balls)
        self.has_solution = False
        # the kernel's ``ws`` argument (allocate_kernel), built once
        self.arrays = (self.G, self.F, self.ub, self.status, self.w, self.M, self.r, self.y,
                       self.wstar, self.gnorm, self.e, self.out)


class Allocator:
    """Feedback linearisation for one platform and ball kind (Sec 5.1).

    Keeps per-ball-count buffers and the warm start, so one instance serves one
    control loop (not thread-safe).

    Parameters
    ----------
    model : FieldModel
        Coil field of the ball kind (``field_model(coils, ball)``; the small
        ball's force_scale is inside it).
    coils : CoilArrayParams
        The array; its f(i)^2 coefficients map weights to activations.
    params : AllocationParams
        Ridge weight, exclusion radius, iteration cap.
    """

    def __init__(self, model: FieldModel, coils: CoilArrayParams,
                 params: AllocationParams = AllocationParams()) -> None:
        if not isinstance(model, FieldModel):
            raise ParameterError(f"model must be a FieldModel, got {type(model).__name__}")
        if not isinstance(coils, CoilArrayParams):
            raise ParameterError(f"coils must be CoilArrayParams, got {type(coils).__name__}")
        if not isinstance(params, AllocationParams):
            raise ParameterError(
                f"params must be AllocationParams, got {type(params).__name__}")
        if model.n_coils != coils.n_coils:
            raise ParameterError(
                f"model has {model.n_coils} coils but coils.n_coils = {coils.n_coils}")
        check_positive("model.strength", model.strength, allow_zero=True)
        check_positive("model.depth_m", model.depth_m)
        self.model = model
        self.coils = coils
        self.params = params
        self._coil_xy = np.ascontiguousarray(model.coil_xy, dtype=float)
        self._q = coils.f_quad * coils.i_max_a**2
        self._c3 = coils.f_cubic * coils.i_max_a**3
        # Targets below the rounding floor of the forces the coils make (16 eps
        # times one coil's peak pull, ~2.5e-15 N) cannot be told from zero; as
        # targets they drive y ~ F/lam into the subnormal range (|F| < 1e-164 N),
        # where the sign tests see only rounding noise and never settle.
        self._tiny = 16.0 * _EPS * model.peak_force_n()
        self._ws: dict[int, _Workspace] = {}

    @property
    def n_coils(self) -> int:
        """Number of coils K."""
        return self._coil_xy.shape[0]

    def reset(self) -> None:
        """Forget the warm start (the next solve starts cold)."""
        for ws in self._ws.values():
            ws.has_solution = False

    def solve(self, positions: np.ndarray, forces: np.ndarray,
              warm_start: bool = True) -> AllocationResult:
        """Coil activations that best produce ``forces`` on balls at ``positions``.

        Parameters
        ----------
        positions : array_like, shape (B, 2) or (B, 3)
            Ball centres (x, y[, h]) [m]; h is the height above the flat-region
            centre height (0 on the flat part).  A 1-D (2,) or (3,) is one ball.
        forces : array_like, shape (B, 2)
            Desired in-plane forces [N]; (2,) for one ball.
        warm_start : bool
            Start from the previous solution's active set (same B).

        Returns
        -------
        AllocationResult
            Non-finite positions or forces, or a centre at or below the coil
            points (h <= -d, e.g. a ball "at" a coil: the point-dipole force is
            singular there), give all coils off and ``valid=False`` (no
            exception: a lost ball must switch the coils off).  Force components
            below 16 eps times one coil's peak pull (~2.5e-15 N) count as zero.
        """
        try:
            p = np.asarray(positions, dtype=np.float64)
            f = np.asarray(forces, dtype=np.float64)
        except (TypeError, ValueError):
            raise ParameterError("positions and forces must be numeric arrays") from None
        if p.ndim == 1:
            p = p[None, :]
        if f.ndim == 1:
            f = f[None, :]
        if p.ndim != 2 or p.shape[1] not in (2, 3) or p.shape[0] < 1:
            raise ParameterError(
                f"positions must have shape (B, 2) or (B, 3) with B >= 1, got {p.shape}")
        if f.shape != (p.shape[0], 2):
            raise ParameterError(
                f"forces must have shape ({p.shape[0]}, 2) to match positions, got {f.shape}")
        if not p.flags.c_contiguous:
            p = np.ascontiguousarray(p)
        if not f.flags.c_contiguous:
            f = np.ascontiguousarray(f)
        n_balls = p.shape[0]
        ws = self._ws.get(n_balls)
        if ws is None:
            ws = self._ws[n_balls] = _Workspace(n_balls, self.n_coils)
        warm = bool(warm_start) and ws.has_solution
        prm = self.params
        cost, iters, flag = allocate_kernel(
            p, f, (self._coil_xy, self.model.strength, self.model.depth_m),
            (prm.regularization, prm.exclusion_radius_m, prm.max_iterations, self._q, self._c3,
             self._tiny), warm, ws.arrays)
        valid = flag < FLAG_BAD_INPUT
        ws.has_solution = valid
        k = self.n_coils
        buf = ws.out.copy()  # one copy; the result's arrays are views of it
        return AllocationResult(buf[:k], buf[k:2 * k], buf[2 * k:2 * k + 2 * n_balls].reshape(
            n_balls, 2), buf[2 * k + 2 * n_balls:], float(cost), int(iters), valid,
            flag == FLAG_OK)

    def gain_matrix(self, positions: np.ndarray) -> np.ndarray:
        """G (2B, K) [N] at ``positions`` (as :func:`magman.coilfield.gain_matrix`)."""
        from magman.coilfield import gain_matrix
        return gain_matrix(self.model, positions)

    def upper_bounds(self, positions: np.ndarray) -> np.ndarray:
        """ub (K,): 0 for coils within the exclusion radius of any ball, else 1."""
        p = np.atleast_2d(np.asarray(positions, dtype=float))
        d2 = ((self._coil_xy[None, :, :] - p[:, None, :2]) ** 2).sum(axis=-1)
        r = self.params.exclusion_radius_m
        return np.where((d2 < r * r).any(axis=0), 0.0, 1.0)


def solve_box_ridge(G: np.ndarray, F: np.ndarray, lam: float, upper: np.ndarray,
                    w0: np.ndarray | None = None,
                    max_iterations: int = 100) -> tuple[np.ndarray, float, int]:
    """Exact minimiser of ||G w - F||^2 + lam ||w||^2 subject to 0 <= w <= upper.

    Parameters
    ----------
    G : array_like, shape (m, K)
        Gain matrix [N per unit weight].
    F : array_like, shape (m,)
        Target [N].
    lam : float
        Ridge weight > 0 [N^2].
    upper : array_like, shape (K,)
        Upper bounds >= 0 (0 fixes a variable at 0).
    w0 : array_like, shape (K,), optional
        Warm start: its active set (entries at 0 or at ``upper``) seeds the method.
    max_iterations : int
        Cap per attempt (warm, then cold restart).

    Returns
    -------
    w : ndarray, shape (K,)
    cost : float
        J(w) [N^2].
    iterations : int

    Raises
    ------
    ParameterError
        Bad shapes, non-finite data, lam <= 0 or negative bounds.
    RuntimeError
        No convergence within the cap, even after the cold restart.
    """
    Ga = np.ascontiguousarray(G, dtype=np.float64)
    Fa = np.ascontiguousarray(F, dtype=np.float64).ravel()
    ub = np.ascontiguousarray(upper, dtype=np.float64).ravel()
    lam = check_positive("lam", lam)
    if Ga.ndim != 2 or Ga.shape[0] < 1 or Ga.shape[1] < 1:
        raise ParameterError(f"G must be a non-empty 2-D array, got shape {Ga.shape}")
    m, K = Ga.shape
    if Fa.shape != (m,):
        raise ParameterError(f"F must have shape ({m},), got {np.shape(F)}")
    if ub.shape != (K,):
        raise ParameterError(f"upper must have shape ({K},), got {np.shape(upper)}")
    for name, a in (("G", Ga), ("F", Fa), ("upper", ub)):
        if not np.all(np.isfinite(a)):
            raise ParameterError(f"{name} contains NaN or inf")
    if np.any(ub < 0):
        raise ParameterError(f"upper must be >= 0, got min {ub.min()!r}")
    status = np.zeros(K, dtype=np.int64)
    warm = w0 is not None
    if warm:
        w = np.ascontiguousarray(w0, dtype=np.float64).ravel().copy()
        if w.shape != (K,) or not np.all(np.isfinite(w)):
            raise ParameterError(f"w0 must be a finite array of shape ({K},)")
        w = np.clip(w, 0.0, ub)
        status[:] = np.where(w <= 0.0, LOW, np.where(w >= ub, UP, FREE))
    else:
        w = np.zeros(K)
    M = np.empty((m, m))
    r = np.empty(m)
    y = np.empty(m)
    wstar = np.empty(K)
    gnorm = np.empty(K)
    e = np.empty(m)
    iters, ok = _solve_exact(Ga, Fa, lam, ub, status, w, int(max_iterations), warm,
                             (M, r, y, wstar, gnorm))
    if not ok:
        raise RuntimeError(
            f"active set did not converge within max_iterations = {max_iterations}")
    return w, float(_cost(Ga, Fa, lam, w, e)), int(iters)
