"""The forces on a ball's centre, assembled once for both plant models (SI units).

Every plant model applies the same forces at the ball's centre, which moves on
the centre surface z = h(x, y) with unit normal n (from the contact point to
the centre):

* :func:`applied_force` -- the 3D coil force of :mod:`magman.coilfield`,
  gravity m g (tilted with the platform), viscous friction -b v and the forces
  from the other balls;
* :func:`rolling_resistance` -- -mu_r N v/|v| while the ball rolls, with N the
  normal reaction from Newton's law along n, and the static contact of a ball
  at rest: it stays while |F_t| <= mu_r N (F_t the tangential applied force);
* :func:`pair_forces_kernel` -- the balls' mutual induced-dipole attraction.

The models differ only in how these forces move the ball (generalised
inertance or Newton-Euler with the rolling constraint).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from magman.coilfield import force_kernel
from magman.surface import surface_local


@nb.njit(cache=True, inline="always")
def applied_force(pos: tuple[float, float, float], vel: tuple[float, float, float],
                  w: np.ndarray, coil_xy: np.ndarray, strength: float, depth: float, m: float,
                  g: tuple[float, float, float], b: float, extra: np.ndarray
                  ) -> tuple[float, float, float]:
    """Coil force + gravity + viscous friction + ``extra`` on a ball at ``pos`` [N].

    ``pos`` = (x, y, h) is the centre [m], ``vel`` = (vx, vy, vz) its velocity
    [m/s], ``w`` the coil weights, ``g`` = (gx, gy, gz) gravity [m/s^2], ``b``
    the viscous coefficient [N s/m], ``extra`` (3,) the forces from the other
    balls [N].
    """
    x, y, h = pos
    vx, vy, vz = vel
    gx, gy, gz = g
    fx, fy, fz, _ = force_kernel(x, y, h, w, coil_xy, strength, depth)
    fx += m * gx - b * vx + extra[0]
    fy += m * gy - b * vy + extra[1]
    fz += m * gz - b * vz + extra[2]
    return fx, fy, fz


@nb.njit(cache=True)
def rolling_resistance(f: tuple[float, float, float], v: tuple[float, float, float],
                       n: tuple[float, float, float], c_n: float, m: float, mu: float
                       ) -> tuple[float, float, float, bool]:
    """Rolling resistance on a ball pressed on the surface: (rx, ry, rz, held).

    Parameters
    ----------
    f : (float, float, float)
        Applied force (fx, fy, fz) at the centre [N] (:func:`applied_force`).
    v : (float, float, float)
        Centre velocity (vx, vy, vz) [m/s] (tangent to the surface).
    n : (float, float, float)
        Unit surface normal (nx, ny, nz).
    c_n : float
        Normal acceleration n . v' = -v . n' of the centre [m/s^2]
        (v_xy^T Hess(h) v_xy / sqrt(1 + |grad h|^2)).
    m : float
        Ball mass [kg].
    mu : float
        Rolling-resistance coefficient mu_r [-].

    Returns
    -------
    rx, ry, rz : float
        The resistance force [N], tangent to the surface.
    held : bool
        True when the ball is at rest (v = 0 exactly) and static contact holds
        it: |F_t| <= mu_r N.  The caller then sets the centre's acceleration to
        zero (the resistance is -F_t, whatever the inertance).

    Notes
    -----
    N = m c_n - F . n is the normal reaction (Newton's law along n); no
    resistance when the ball is not pressed (N <= 0).  Rolling, the force is
    -mu_r N v/|v|.  At rest it is the static reaction: -F_t while
    |F_t| <= mu_r N (held), else -mu_r N F_t/|F_t| (the ball starts to roll
    along F_t).  The integrators bring a stopping ball to v = 0 exactly (they
    locate the stop within the step), so that a held ball stays put.
    """
    fx, fy, fz = f
    vx, vy, vz = v
    nx, ny, nz = n
    fn = fx * nx + fy * ny + fz * nz
    normal = m * c_n - fn
    if not normal > 0.0 or mu <= 0.0:
        return 0.0, 0.0, 0.0, False
    speed = math.sqrt(vx * vx + vy * vy + vz * vz)
    if speed > 0.0:
        k = mu * normal / speed
        return -k * vx, -k * vy, -k * vz, False
    tx = fx - fn * nx
    ty = fy - fn * ny
    tz = fz - fn * nz
    ft = math.sqrt(tx * tx + ty * ty + tz * tz)
    limit = mu * normal
    if ft <= limit:
        return -tx, -ty, -tz, True
    k = limit / ft
    return -k * tx, -k * ty, -k * tz, False


@nb.njit(cache=True, inline="always")
def pair_forces_into(xs: np.ndarray, kind: int, p: np.ndarray, c_att: float, out: np.ndarray
                     ) -> None:
    """Induced-dipole attraction c / d^4 between every pair of balls into ``out`` (B, 4) [N].

    Centres are (x, y, h(x, y)); the force acts along the 3D line of centres.
    The distance is floored at 1 mm so that no input produces an infinite force.
    Columns 0-2 receive the force; column 3 is scratch: each ball's height h [m],
    computed once per ball rather than once per pair.  Allocates nothing (the
    batched loop calls it every stage).
    """
    n = xs.shape[0]
    for i in range(n):
        out[i, 0] = 0.0
        out[i, 1] = 0.0
        out[i, 2] = 0.0
    if c_att == 0.0 or n < 2:
        return
    for i in range(n):
        out[i, 3] = surface_local(kind, p, xs[i, 0], xs[i, 1])[0]
    for i in range(n):
        hi = out[i, 3]
        for j in range(i + 1, n):
            dx = xs[j, 0] - xs[i, 0]
            dy = xs[j, 1] - xs[i, 1]
            dz = out[j, 3] - hi
            d = max(math.sqrt(dx * dx + dy * dy + dz * dz), 1e-3)
            f = c_att / (d * d * d * d * d)  # |F| / d, to scale the unit vector
            out[i, 0] += f * dx
            out[i, 1] += f * dy
            out[i, 2] += f * dz
            out[j, 0] -= f * dx
            out[j, 1] -= f * dy
            out[j, 2] -= f * dz


@nb.njit(cache=True)
def pair_forces_kernel(xs: np.ndarray, kind: int, p: np.ndarray, c_att: float) -> np.ndarray:
    """:func:`pair_forces_into` into a new array; the forces (B, 3) [N], a view of it."""
    out = np.empty((xs.shape[0], 4))
    pair_forces_into(xs, kind, p, c_att, out)
    return out[:, :3]
