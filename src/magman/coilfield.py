"""The coils' force on steel balls (Sec 1.4), vectorised and compiled.

Each coil k pulls a ball with the force of Eq. 1.4-1.5, which is the negative
gradient of the potential

    U_k = -c f(i_k)^2 / (4 |Delta_k|^4),   Delta_k = ball centre - coil point,

with lengths in metres, c = 1.85e-9 and f(i)^2 = 11.1 i^2 - 13.6 |i|^3 (Eq. 1.3).
The coil point lies a depth d below the ball centre's height on the flat region
(d = 14.5 mm), so on the flat part |Delta|^2 = (x - x_k)^2 + (y - y_k)^2 + d^2
exactly as in Eq. 1.5.

The identified model is planar (the thesis measured it only on the flat board).
Here the *same* potential is used in 3D: on the slopes the ball centre is h
higher, |Delta|^2 gains (d + h)^2, and the vertical component -dU/dz, which
loads the surface, follows from it.  This is an extrapolation of the identified
model, not a measurement; it is smooth and conservative, which the energy tests
of the dynamics rely on.

Activations.  With u_k in [0, 1] the current is u_k i_max (Eq. 1.2).  The
force is linear in the *weight* w_k = f^2(u_k i_max) / f^2(i_max), also in
[0, 1] because f^2 rises monotonically on [0, i_max]; the feedback
linearisation (:mod:`magman.allocation`) solves for w and maps back to u.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np

from magman.params import BallParams, CoilArrayParams, ParameterError


def f_squared(current_a: np.ndarray | float, coils: CoilArrayParams) -> np.ndarray:
    """Scaling function f(i)^2 = 11.1 i^2 - 13.6 |i|^3 of Eq. 1.3 (current in A)."""
    i = np.abs(np.asarray(current_a, dtype=float))
    return coils.f_quad * i**2 - coils.f_cubic * i**3


def coil_positions(coils: CoilArrayParams) -> np.ndarray:
    """Coil axes in the platform's xy plane [m], shape (rows*cols, 2), row-major.

    The array is centred on the origin; coil k = r * cols + c sits at
    x = (c - (cols - 1)/2) pitch, y = (r - (rows - 1)/2) pitch.
    """
    c = (np.arange(coils.cols) - (coils.cols - 1) / 2.0) * coils.pitch_m
    r = (np.arange(coils.rows) - (coils.rows - 1) / 2.0) * coils.pitch_m
    xy = np.empty((coils.rows, coils.cols, 2))  # meshgrid's values, a tenth of its time
    xy[:, :, 0] = c
    xy[:, :, 1] = r[:, None]
    return xy.reshape(-1, 2)


@dataclass(frozen=True, eq=False)
class FieldModel:
    """Coil positions and the force constant of one ball kind.

    Attributes
    ----------
    coil_xy : ndarray, shape (K, 2)
        Coil axes [m].
    strength : float
        c f(i_max)^2 * force_scale [N m^5]: a coil at full activation pulls
        with strength * Delta / |Delta|^6.
    depth_m : float
        Depth d of the coil points below the ball centre's flat-region height [m].
    """

    coil_xy: np.ndarray
    strength: float
    depth_m: float

    @property
    def n_coils(self) -> int:
        """Number of coils K."""
        return self.coil_xy.shape[0]

    def peak_force_n(self) -> float:
        """Largest in-plane pull of one fully excited coil, at rho = d/sqrt(5) [N]."""
        d = self.depth_m
        rho = d / math.sqrt(5.0)
        return self.strength * rho / (rho * rho + d * d) ** 3

    def scaled(self, factor: float) -> FieldModel:
        """The same field with its strength multiplied by ``factor`` (model mismatch)."""
        return FieldModel(self.coil_xy, self.strength * factor, self.depth_m)


def field_model(coils: CoilArrayParams | None = None, ball: BallParams | None = None,
                factor: float = 1.0) -> FieldModel:
    """Build the :class:`FieldModel` of a coil array acting on a ball kind.

    Parameters
    ----------
    coils : CoilArrayParams
        The array (defaults: the reference 4 x 4 platform).
    ball : BallParams
        The ball; its ``force_scale`` and ``field_height_m`` enter.
    factor : float
        Extra factor on the coefficient (e.g. the plant's mismatch).
    """
    coils = coils or CoilArrayParams()
    ball = ball or BallParams()
    if not (math.isfinite(factor) and factor >= 0):
        raise ParameterError(f"field factor must be finite and >= 0, got {factor!r}")
    fmax = float(f_squared(coils.i_max_a, coils))
    return FieldModel(coil_positions(coils), coils.coefficient * fmax * ball.force_scale * factor,
                      ball.field_height_m)


# -- compiled kernels ---------------------------------------------------------------

@nb.njit(cache=True, inline="always")
def force_kernel(x: float, y: float, h: float, w: np.ndarray, coil_xy: np.ndarray,
                 strength: float, depth: float) -> tuple[float, float, float, float]:
    """Total coil force and potential on one ball.

    Parameters
    ----------
    x, y, h : float
        Ball centre [m]; h is its height above the flat-region centre height.
    w : ndarray, shape (K,)
        Coil weights in [0, 1].
    coil_xy, strength, depth
        As in :class:`FieldModel`.

    Returns
    -------
    fx, fy, fz, u : float
        Force [N] and potential energy [J].
    """
    fx = 0.0
    fy = 0.0
    fz = 0.0
    u = 0.0
    dz = depth + h
    for k in range(coil_xy.shape[0]):
        wk = w[k]
        if wk == 0.0:
            continue
        dx = x - coil_xy[k, 0]
        dy = y - coil_xy[k, 1]
        r2 = dx * dx + dy * dy + dz * dz
        g = strength * wk / (r2 * r2 * r2)
        fx -= g * dx
        fy -= g * dy
        fz -= g * dz
        u -= 0.25 * g * r2
    return fx, fy, fz, u


@nb.njit(cache=True, inline="always")
def active_coils(w: np.ndarray, coil_xy: np.ndarray, w_on: np.ndarray, xy_on: np.ndarray
                 ) -> int:
    """The coils of nonzero weight, in their order, into ``w_on`` (K,), ``xy_on`` (K, 2).

    Returns how many.  :func:`force_kernel` skips a coil of zero weight, so over
    these coils alone it adds the same terms in the same order (the same bits)
    without testing every coil: the plant evaluates it for every ball at every
    RK4 stage of a control period (16 times a tick), and on the 8 x 8 array some
    19 of the 64 coils are on.  A NaN weight counts as nonzero, as it does there.
    """
    n = 0
    for k in range(w.shape[0]):
        if w[k] != 0.0:
            w_on[n] = w[k]
            xy_on[n, 0] = coil_xy[k, 0]
            xy_on[n, 1] = coil_xy[k, 1]
            n += 1
    return n


@nb.njit(cache=True, inline="always")
def gain_kernel(x: float, y: float, h: float, coil_xy: np.ndarray, strength: float,
                depth: float, out: np.ndarray) -> None:
    """In-plane force per unit weight of every coil on one ball, into out[2, K] [N]."""
    dz2 = (depth + h) ** 2
    for k in range(coil_xy.shape[0]):
        dx = coil_xy[k, 0] - x
        dy = coil_xy[k, 1] - y
        r2 = dx * dx + dy * dy + dz2
        g = strength / (r2 * r2 * r2)
        out[0, k] = g * dx
        out[1, k] = g * dy


# -- numpy API ------------------------------------------------------------------------

def _positions(positions: np.ndarray) -> np.ndarray:
    p = np.asarray(positions, dtype=float)
    if p.ndim == 1:
        p = p[None, :]
    if p.shape[-1] == 2:
        p = np.concatenate([p, np.zeros(p.shape[:-1] + (1,))], axis=-1)
    if p.shape[-1] != 3 or p.ndim != 2:
        raise ParameterError(f"ball positions must have shape (B, 2) or (B, 3), got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ParameterError("ball positions contain NaN or inf")
    return p


def force(model: FieldModel, positions: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """3D coil force on each ball [N], shape (B, 3).

    Parameters
    ----------
    model : FieldModel
        Coils and strength.
    positions : array_like, shape (B, 2) or (B, 3)
        Ball centres (x, y[, h]) [m], h the height above the flat-region centre height.
    weights : array_like, shape (K,)
        Coil weights w in [0, 1] (see the module docstring).

    Centres must lie above the coil points (h > -d).
    """
    p = _above_coils(model, _positions(positions))
    w = np.ascontiguousarray(weights, dtype=float)
    out = np.empty((p.shape[0], 3))
    force_many_kernel(p, w, model.coil_xy, model.strength, model.depth_m, out)
    return out


@nb.njit(cache=True)
def force_many_kernel(p: np.ndarray, w: np.ndarray, coil_xy: np.ndarray, strength: float,
                      depth: float, out: np.ndarray) -> None:
    """:func:`force_kernel` of B balls into ``out`` (B, 3) [N], unchecked (see :func:`force`).

    ``p`` (B, 3) centres [m], ``w`` (K,) coil weights; one call instead of a Python loop
    (5 us per ball).  The caller checks what :func:`force` checks (centres above the coils).
    """
    for b in range(p.shape[0]):
        fx, fy, fz, _ = force_kernel(p[b, 0], p[b, 1], p[b, 2], w, coil_xy, strength, depth)
        out[b, 0] = fx
        out[b, 1] = fy
        out[b, 2] = fz


def potential(model: FieldModel, positions: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Coil potential energy of each ball [J], shape (B,); force = -grad of it (h > -d)."""
    p = _above_coils(model, _positions(positions))
    w = np.ascontiguousarray(weights, dtype=float)
    return np.array([force_kernel(q[0], q[1], q[2], w, model.coil_xy, model.strength,
                                  model.depth_m)[3] for q in p])


def _above_coils(model: FieldModel, p: np.ndarray) -> np.ndarray:
    # The point-dipole force is singular at a coil point: the model holds for
    # centres above the coil points' plane only (h > -d; on the bowl h >= 0).
    low = p[:, 2] <= -model.depth_m
    if np.any(low):
        b = int(np.argmax(low))
        raise ParameterError(
            f"ball {b} at h = {p[b, 2]!r} m is at or below the coil points "
            f"(h must be > -depth_m = {-model.depth_m!r} m)")
    return p


def gain_matrix(model: FieldModel, positions: np.ndarray) -> np.ndarray:
    """In-plane force per unit weight, G with F_xy = G w, shape (2B, K) [N].

    Rows 2b and 2b+1 are the x and y force on ball b; several balls are stacked
    so that one weight vector serves all of them (joint feedback linearisation).
    Centres must lie above the coil points (h > -d).
    """
    p = _above_coils(model, _positions(positions))
    g = np.empty((2 * p.shape[0], model.n_coils))
    for b in range(p.shape[0]):
        gain_kernel(p[b, 0], p[b, 1], p[b, 2], model.coil_xy, model.strength, model.depth_m,
                    g[2 * b:2 * b + 2])
    return g


# -- activation <-> weight ----------------------------------------------------------

@nb.njit(cache=True, inline="always")
def _weight_of_activation(u: float, q: float, c3: float) -> float:
    # f^2(u i_max) / f^2(i_max) with q = f_quad i_max^2, c3 = f_cubic i_max^3.
    return (q * u * u - c3 * u * u * u) / (q - c3)


@nb.njit(cache=True, inline="always")
def _newton_step(u: float, lo: float, hi: float, target: float, q: float, c3: float
                 ) -> tuple[float, float, float, bool]:
    # One safeguarded Newton step on q u^2 - c3 u^3 = target in the bracket [lo, hi]:
    # (u, lo, hi, converged) after it.
    g = q * u * u - c3 * u * u * u - target
    if g > 0.0:
        hi = u
    else:
        lo = u
    dg = 2.0 * q * u - 3.0 * c3 * u * u
    un = u - g / dg if dg > 0.0 else 0.5 * (lo + hi)
    # Converged: accept before the safeguard, which would otherwise bisect a
    # converged step that lands on the bracket (12 iterations on average, up to
    # 54, instead of 5, at most 6).
    if abs(un - u) < 1e-15 and lo <= un <= hi:
        return un, lo, hi, True
    if not (lo < un < hi):
        un = 0.5 * (lo + hi)
    return un, lo, hi, abs(un - u) < 1e-15


@nb.njit(cache=True, inline="always")
def _next_inverted(w: np.ndarray, k: int, out: np.ndarray) -> int:
    # The first coil from k whose weight needs Newton (0 < w < 1), writing the others'
    # activations on the way (not > 0, NaN included: 0; >= 1: 1); w.size if none.
    while k < w.size:
        wk = w[k]
        if not (wk > 0.0):  # also catches NaN
            out[k] = 0.0
        elif wk >= 1.0:
            out[k] = 1.0
        else:
            return k
        k += 1
    return w.size


@nb.njit(cache=True)
def weights_to_activations_kernel(w: np.ndarray, q: float, c3: float, out: np.ndarray) -> None:
    """Invert w = f^2(u i_max)/f^2(i_max) for u in [0, 1], element-wise, into ``out``.

    Safeguarded Newton on the monotone cubic, from u = sqrt(w (q - c3) / q) (a
    lower bound), at most 60 steps; any input outside [0, 1] or NaN is clamped
    first (NaN -> 0), so ``out`` is always inside [0, 1].  The coils are solved
    two at a time, their steps interleaved: each coil's steps are exactly its
    own, but the two dependency chains (each step waits for a division) overlap,
    18 % less time than one coil after the other.
    """
    den = q - c3
    K = w.size
    a = _next_inverted(w, 0, out)
    while a < K:
        b = _next_inverted(w, a + 1, out)
        ta = w[a] * den
        ua, loa, hia = math.sqrt(ta / q), 0.0, 1.0  # sqrt: q u^2 >= target
        done_a, na = False, 0
        tb, ub, lob, hib = 0.0, 0.0, 0.0, 1.0
        done_b, nb_ = b >= K, 0
        if not done_b:
            tb = w[b] * den
            ub = math.sqrt(tb / q)
        while not (done_a and done_b):
            if not done_a:
                ua, loa, hia, done_a = _newton_step(ua, loa, hia, ta, q, c3)
                na += 1
                done_a = done_a or na >= 60
            if not done_b:
                ub, lob, hib, done_b = _newton_step(ub, lob, hib, tb, q, c3)
                nb_ += 1
                done_b = done_b or nb_ >= 60
        out[a] = min(max(ua, 0.0), 1.0)
        if b >= K:
            break
        out[b] = min(max(ub, 0.0), 1.0)
        a = _next_inverted(w, b + 1, out)


@nb.njit(cache=True, inline="always")
def activations_to_weights_kernel(u: np.ndarray, q: float, c3: float, out: np.ndarray) -> None:
    """w = f^2(u i_max)/f^2(i_max) element-wise into ``out``; u clipped to [0, 1], NaN -> 0."""
    for k in range(u.size):
        uk = u[k]
        uk = min(uk, 1.0) if uk > 0.0 else 0.0
        out[k] = _weight_of_activation(uk, q, c3)


def _map_elementwise(kernel, x: np.ndarray | float, coils: CoilArrayParams) -> np.ndarray:
    # apply a compiled (values, q, c3, out) kernel of the f^2 cubic to any array shape
    arr = np.asarray(x, dtype=float)
    flat = np.ascontiguousarray(arr.ravel())
    out = np.empty_like(flat)
    kernel(flat, coils.f_quad * coils.i_max_a**2, coils.f_cubic * coils.i_max_a**3, out)
    return out.reshape(arr.shape)


def activation_to_weight(u: np.ndarray | float, coils: CoilArrayParams) -> np.ndarray:
    """Coil weight w = f^2(u i_max)/f^2(i_max) in [0, 1] of activations u (clipped to [0, 1])."""
    return _map_elementwise(activations_to_weights_kernel, u, coils)


def weight_to_activation(w: np.ndarray | float, coils: CoilArrayParams) -> np.ndarray:
    """Activation u in [0, 1] whose weight is ``w`` (inverse of :func:`activation_to_weight`)."""
    return _map_elementwise(weights_to_activations_kernel, w, coils)
