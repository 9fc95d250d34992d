"""Ball-ball contacts of the plant models: overlap removal and the impact impulse (SI units).

Both plant models resolve contacts after each integration step with
:func:`resolve_contacts_kernel`; it changes the centre velocities only (the
rolling model's constraint then fixes the rolling part of omega).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from magman.surface import surface_local


@nb.njit(cache=True, inline="always")
def resolve_contacts_kernel(xs: np.ndarray, kind: int, p: np.ndarray, rb: float,
                            restitution: float) -> int:
    """Separate overlapping balls and apply the impact impulse, in place; returns impacts.

    Contact model: two equal balls touch when their centres are 2 r_b apart.  An
    overlap left by a time step is removed by moving both centres apart along
    the horizontal line of centres (no interpenetration survives a step); if
    they approach, the normal relative velocity is reversed and scaled by the
    restitution e, momentum conserved: dv_i = -(1 + e)/2 (v_rel . n) n.  Each
    ball keeps rolling (the impulse acts on the inertance 7/5 m of both balls
    alike, so the equal-mass formula holds), and the ball-ball friction is
    neglected.
    """
    n = xs.shape[0]
    impacts = 0
    dmin = 2.0 * rb
    for i in range(n):
        for j in range(i + 1, n):
            dx = xs[j, 0] - xs[i, 0]
            dy = xs[j, 1] - xs[i, 1]
            dh = math.sqrt(dx * dx + dy * dy)
            if dh >= dmin:
                # Apart in the plane, so in 3D too (fl(dh^2 + dz^2) >= fl(dh^2), sqrt
                # is monotone): the test below decides the same, without the heights.
                continue
            hi = surface_local(kind, p, xs[i, 0], xs[i, 1])[0]
            hj = surface_local(kind, p, xs[j, 0], xs[j, 1])[0]
            dz = hj - hi
            d = math.sqrt(dx * dx + dy * dy + dz * dz)
            if d >= dmin:
                continue
            if dh < 1e-12:
                nx, ny = 1.0, 0.0
            else:
                nx, ny = dx / dh, dy / dh
            # horizontal separation that restores a 3D distance of 2 r_b
            need = math.sqrt(max(dmin * dmin - dz * dz, 0.0))
            push = 0.5 * (need - dh) + 1e-12
            xs[i, 0] -= push * nx
            xs[i, 1] -= push * ny
            xs[j, 0] += push * nx
            xs[j, 1] += push * ny
            vn = (xs[j, 2] - xs[i, 2]) * nx + (xs[j, 3] - xs[i, 3]) * ny
            if vn < 0.0:
                k = 0.5 * (1.0 + restitution) * vn
                xs[i, 2] += k * nx
                xs[i, 3] += k * ny
                xs[j, 2] -= k * nx
                xs[j, 3] -= k * ny
                # A collision is an impact faster than 1 mm/s; slower ones are the
                # jitter of balls resting against each other (held by attraction).
                if vn < -1e-3:
                    impacts += 1
    return impacts

