"""The simplified ball model (Sec 3.9), extended to the slopes.

State per ball: ``[x, y, vx, vy]`` (m, m/s), the horizontal position and
velocity of the ball's centre, which moves on z = h(x, y), the centre surface.

The ball's rotation enters only through the generalised inertance I = 7/5 m
applied to the whole centre velocity (v_x, v_y, v_z = grad h . v): kinetic
energy T = 1/2 I (|q'|^2 + (grad h . q')^2), q = (x, y).  Lagrange's equation
with the generalised force Q = J^T F, J = [I_2; grad h^T], gives

    I (I_2 + g g^T) q'' = Q - I g (q'^T H q'),      g = grad h, H = Hess h,

solved with Sherman-Morrison: (I_2 + g g^T)^-1 = I_2 - g g^T / (1 + |g|^2).
On the flat part this is I q'' = F_xy, i.e. a = 5/7 F/m, the thesis's Eq. 3.44.
The spin about the normal, which the exact model carries, is taken as zero.

F is the sum of gravity (tilted with the platform), the 3D coil force of
:mod:`magman.coilfield`, viscous friction -b v and rolling resistance
-mu_r N v/|v| with N the normal force, all from :mod:`magman.dynamics.forces`.
N comes from Newton's law along the surface normal:
N = m (q'^T H q') / sqrt(1 + |g|^2) - F . n.  A ball at rest stays while
|F_t| <= mu_r N (static contact); the integrator locates the stop within a step.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from magman.coilfield import potential
from magman.dynamics.base import EVENTS, PlantModel, substeps
from magman.dynamics.contacts import resolve_contacts_kernel
from magman.dynamics.forces import (
    applied_force,
    pair_forces_into,
    pair_forces_kernel,
    rolling_resistance,
)
from magman.surface import surface_local
from magman.unmanaged import unmanaged


@nb.njit(cache=True, inline="always")
def ball_deriv(x: float, y: float, vx: float, vy: float, w: np.ndarray, kind: int,
               p: np.ndarray, bc: tuple, extra: tuple | np.ndarray
               ) -> tuple[float, float, float, float]:
    """dx/dt of one ball at the state (x, y [m], vx, vy [m/s]), the others' force held.

    ``w`` (K,) coil weights; ``kind``, ``p`` the centre surface; ``bc`` = (coil_xy
    (K, 2) [m], strength [N m^5], depth [m], m [kg], inertance [kg], gvec (3,)
    [m/s^2], b [kg/s], mu_r [-]), the ball's constants; ``extra`` (3,) the other
    balls' force [N] (an array or a tuple of floats).  Returns (dx, dy, dvx, dvy).
    The state and the result are scalars so that the one-ball integrator keeps
    them in registers (:func:`_one_ball_advance`).
    """
    coil_xy, strength, depth, m, inertance, gvec, b, mu_r = bc
    h, hx, hy, hxx, hxy, hyy = surface_local(kind, p, x, y)
    vz = hx * vx + hy * vy
    fx, fy, fz = applied_force((x, y, h), (vx, vy, vz), w, coil_xy, strength, depth, m,
                               (gvec[0], gvec[1], gvec[2]), b, extra)
    c = vx * vx * hxx + 2.0 * vx * vy * hxy + vy * vy * hyy
    if mu_r > 0.0:
        iq = 1.0 / math.sqrt(1.0 + hx * hx + hy * hy)
        rx, ry, rz, held = rolling_resistance((fx, fy, fz), (vx, vy, vz),
                                              (-hx * iq, -hy * iq, iq), c * iq, m, mu_r)
        if held:  # static contact: the ball stays at rest
            return 0.0, 0.0, 0.0, 0.0
        fx += rx
        fy += ry
        fz += rz
    qx = (fx + fz * hx) / inertance - hx * c
    qy = (fy + fz * hy) / inertance - hy * c
    gg = 1.0 / (1.0 + hx * hx + hy * hy)
    dot = hx * qx + hy * qy
    return vx, vy, qx - hx * dot * gg, qy - hy * dot * gg


@nb.njit(cache=True, inline="always")
def ball_rhs(xs: np.ndarray, w: np.ndarray, kind: int, p: np.ndarray, bc: tuple,
             extra: np.ndarray, out: np.ndarray) -> None:
    """dx/dt (4,) of one ball at state ``xs`` (4,) into ``out`` (:func:`ball_deriv`)."""
    out[0], out[1], out[2], out[3] = ball_deriv(xs[0], xs[1], xs[2], xs[3], w, kind, p, bc,
                                                extra)


@nb.njit(cache=True)
def _observe_kernel(xs: np.ndarray, kind: int, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    pos = np.empty((xs.shape[0], 3))
    vel = np.empty((xs.shape[0], 3))
    for i in range(xs.shape[0]):
        h, hx, hy, _, _, _ = surface_local(kind, p, xs[i, 0], xs[i, 1])
        pos[i, 0], pos[i, 1], pos[i, 2] = xs[i, 0], xs[i, 1], h
        vel[i, 0], vel[i, 1], vel[i, 2] = xs[i, 2], xs[i, 3], hx * xs[i, 2] + hy * xs[i, 3]
    return pos, vel


@nb.njit(cache=True, error_model="numpy", inline="always")
def simplified_rhs_into(xs: np.ndarray, w: np.ndarray, kind: int, p: np.ndarray, bc: tuple,
                        c_att: float, extra: np.ndarray, out: np.ndarray) -> None:
    """Right-hand side for all balls into ``out`` (B, 4); ``extra`` (B, 4) is scratch.

    ``bc`` as :func:`ball_rhs`; ``c_att`` the attraction coefficient [N m^4].
    """
    pair_forces_into(xs, kind, p, c_att, extra)
    for i in range(xs.shape[0]):
        ball_rhs(xs[i], w, kind, p, bc, extra[i], out[i])


@nb.njit(cache=True)
def simplified_rhs_kernel(xs: np.ndarray, w: np.ndarray, kind: int, p: np.ndarray, bc: tuple,
                          c_att: float) -> np.ndarray:
    """Right-hand side for all balls, shape (B, 4) (:func:`simplified_rhs_into`)."""
    out = np.empty_like(xs)
    simplified_rhs_into(xs, w, kind, p, bc, c_att, np.empty((xs.shape[0], 4)), out)
    return out


@nb.njit(cache=True)
def _reverses(y: np.ndarray, v0x: float, v0y: float) -> bool:
    # Whether a (stage) state's velocity points against v0 (or is zero): the
    # rolling resistance -mu_r N v/|v| has jumped between them.
    return y[2] * v0x + y[3] * v0y <= 0.0


@nb.njit(cache=True)
def _ball_rk4(y: np.ndarray, h: float, w: np.ndarray, kind: int, p: np.ndarray, bc: tuple,
              extra: np.ndarray, out: np.ndarray) -> bool:
    # One RK4 step of one ball, the other balls' force ``extra`` held; returns
    # whether a stage or the result reverses the start velocity.
    # The four stages through one call site: the right-hand side (inlined) is
    # compiled once, not four times.  ss[0] holds y, ss[1:] the stage states.
    ks = np.empty((4, 4))
    ss = np.empty((4, 4))
    ss[0, :] = y
    for st in range(4):
        ball_rhs(ss[st], w, kind, p, bc, extra, ks[st])
        if st < 3:
            c = h if st == 2 else 0.5 * h
            for j in range(4):
                ss[st + 1, j] = y[j] + c * ks[st, j]
    for j in range(4):
        out[j] = y[j] + h / 6.0 * (ks[0, j] + 2.0 * ks[1, j] + 2.0 * ks[2, j] + ks[3, j])
    s2, s3, s4 = ss[1], ss[2], ss[3]
    return (_reverses(s2, y[2], y[3]) or _reverses(s3, y[2], y[3])
            or _reverses(s4, y[2], y[3]) or _reverses(out, y[2], y[3]))


@nb.njit(cache=True)
def _stop_within_step(y0: np.ndarray, y1: np.ndarray, h: float, w: np.ndarray, kind: int,
                      p: np.ndarray, bc: tuple, extra: np.ndarray) -> None:
    """Redo a step in which rolling resistance reverses the ball (y0 -> y1), in place in y1.

    The resistance -mu_r N v/|v| jumps where v passes zero, and an RK step
    whose stages straddle the jump is wrong to first order: a stopping ball
    can even settle at a speed the stages' alternating friction cancels (the
    jitter and energy gain of a ball that stops).  The stop is located by
    bisection on the step length, the longest step none of whose stages
    reverses v; there v is set to exactly 0, which only removes kinetic
    energy, and the rest of the step starts from rest, where
    :func:`magman.dynamics.forces.rolling_resistance` holds the ball (static
    contact) or lets it roll off along the tangential force.  A reversal that
    leaves more speed than mu_r |g| h at the located point (about what rolling
    resistance removes in one step) is a sharp turn, not a stop: the plain
    step is kept.  ``bc`` as :func:`ball_rhs`.
    """
    gvec, mu_r = bc[5], bc[7]
    lo = 0.0
    hi = h
    ylo = y0.copy()
    yt = np.empty(4)
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if _ball_rk4(y0, mid, w, kind, p, bc, extra, yt):
            hi = mid
        else:
            lo = mid
            ylo[:] = yt
        if hi - lo <= 1e-12 * h:
            break
    g = math.sqrt(gvec[0] * gvec[0] + gvec[1] * gvec[1] + gvec[2] * gvec[2])
    if math.sqrt(ylo[2] * ylo[2] + ylo[3] * ylo[3]) > mu_r * g * h:
        return
    ylo[2] = 0.0
    ylo[3] = 0.0
    _ball_rk4(ylo, h - lo, w, kind, p, bc, extra, y1)


ADVANCE_WORK_SLOTS = 10
"""Leading size of the scratch array of :func:`simplified_advance_into` (slots x B x 4)."""


@nb.njit(cache=True, error_model="numpy")
def _one_ball_advance(x: np.ndarray, w: np.ndarray, steps: tuple, kind: int, p: np.ndarray,
                      bc: tuple) -> int:
    # simplified_advance_into for one ball without rolling resistance: no pair
    # forces, no contacts, no stop location -- the same operations in the same order,
    # on a state held in scalars (registers) instead of the scratch rows (numba
    # reference-counted the rows' views at every stage): 30 % less time.  The
    # arrays are made unmanaged here, in the function of the loop, even when the
    # caller's already are: LLVM then sees the null meminfos and drops the counting
    # calls of the inlined stages (10 % less time than unmanaged arguments alone).
    # ``steps`` = (substep [s], substeps, rho_max [m]).  error_model="numpy": no zero
    # test before each division; none of the divisors can be 0 (r^2 >= depth^2 > 0,
    # 1 + |grad h|^2 >= 1, the inertance > 0, surface_local guards rho), and the
    # quotients are the same IEEE divisions.
    x, w, p = unmanaged((x, w, p))
    bc = unmanaged(bc)
    step, n, rho_max = steps
    none = (0.0, 0.0, 0.0)  # the other balls' force: none
    a0, a1, a2, a3 = x[0], x[1], x[2], x[3]
    half = 0.5 * step
    sixth = step / 6.0
    code = 0
    k10 = k11 = k12 = k13 = k20 = k21 = k22 = k23 = k30 = k31 = k32 = k33 = 0.0
    for _ in range(n):
        # The four stages through one call site, so that ball_deriv (inlined) is
        # compiled once, not four times; the same operations in the same order as
        # a + half k1, a + half k2, a + step k3 and a + step/6 (k1 + 2 k2 + 2 k3 + k4).
        b0, b1, b2, b3 = a0, a1, a2, a3
        for st in range(4):
            d0, d1, d2, d3 = ball_deriv(b0, b1, b2, b3, w, kind, p, bc, none)
            if st == 0:
                k10, k11, k12, k13 = d0, d1, d2, d3
            elif st == 1:
                k20, k21, k22, k23 = d0, d1, d2, d3
            elif st == 2:
                k30, k31, k32, k33 = d0, d1, d2, d3
            else:
                break
            c = step if st == 2 else half
            b0, b1, b2, b3 = a0 + c * d0, a1 + c * d1, a2 + c * d2, a3 + c * d3
        n0 = a0 + sixth * (k10 + 2.0 * k20 + 2.0 * k30 + d0)
        n1 = a1 + sixth * (k11 + 2.0 * k21 + 2.0 * k31 + d1)
        n2 = a2 + sixth * (k12 + 2.0 * k22 + 2.0 * k32 + d2)
        n3 = a3 + sixth * (k13 + 2.0 * k23 + 2.0 * k33 + d3)
        if not (math.isfinite(n0) and math.isfinite(n1) and math.isfinite(n2)
                and math.isfinite(n3)):
            code = 2  # the state stays at the step's start
            break
        if n0 * n0 + n1 * n1 >= rho_max * rho_max:
            code = 1  # lost: the state stays at the step's start
            break
        a0, a1, a2, a3 = n0, n1, n2, n3
    x[0], x[1], x[2], x[3] = a0, a1, a2, a3
    return code


@nb.njit(cache=True)
def one_ball_advance_kernel(xs: np.ndarray, w: np.ndarray, steps: tuple, kind: int,
                            p: np.ndarray, bc: tuple) -> int:
    """:func:`simplified_advance_into` of one ball (B = 1) without rolling resistance.

    The same arguments but ``contact``, ``impacts`` and ``work`` (one ball has no
    contacts nor stops); the same bits.  The objects' loop calls it directly, so that
    a first one-ball run compiles this path alone, not the general one's.
    """
    dt, max_dt, rho_max = steps
    n = substeps(dt, max_dt)
    return _one_ball_advance(xs[0], w, (dt / n, n, rho_max), kind, p, bc)


@nb.njit(cache=True, error_model="numpy")
def simplified_advance_into(xs: np.ndarray, w: np.ndarray, steps: tuple, kind: int,
                            p: np.ndarray, bc: tuple, contact: tuple, impacts: np.ndarray,
                            work: np.ndarray) -> int:
    """Classical RK4 over ``dt`` in steps <= ``max_dt``, in place; returns an event code.

    ``steps`` = (dt [s], max_dt [s], rho_max [m]: a ball beyond it is lost);
    ``bc`` the ball's constants as :func:`ball_rhs`; ``contact`` = (c_att
    [N m^4], rb ball radius [m], restitution [-]).

    ``work`` (:data:`ADVANCE_WORK_SLOTS`, B, 4) is scratch, so that the step
    allocates nothing (the batched loop runs it for a thousand members a tick).
    A step in which rolling resistance stops a ball is redone for that ball
    (:func:`_stop_within_step`, the other balls' attraction held).  Ball-ball
    contacts are resolved after every step; ``impacts[0]`` counts them.
    """
    dt, max_dt, rho_max = steps
    c_att, rb, restitution = contact
    mu_r = bc[7]
    # The caller holds these arrays for the call: the RK4 stages' views of them then
    # cost no atomic reference counting (magman.unmanaged; the same arithmetic).
    xs, w, p, impacts, work = unmanaged((xs, w, p, impacts, work))
    bc = unmanaged(bc)
    nb_ = xs.shape[0]
    if nb_ == 1 and mu_r == 0.0:
        return one_ball_advance_kernel(xs, w, steps, kind, p, bc)
    n = substeps(dt, max_dt)
    step = dt / n
    x0, k1, k2, k3, k4 = work[0], work[1], work[2], work[3], work[4]
    s2, s3, s4, xn, extra = work[5], work[6], work[7], work[8], work[9]
    x0[:, :] = xs
    half = 0.5 * step
    sixth = step / 6.0
    for _ in range(n):
        # The same operations in the same order as the array expressions
        # xs + 0.5 * step * k1, ..., xs + step / 6.0 * (k1 + 2 k2 + 2 k3 + k4).  The
        # four stages go through one call site, so that the right-hand side (inlined:
        # 12-22 % faster for two and three balls than a call) is compiled once, not
        # four times; stage 0 reads x0, which holds xs at the start of every step.
        for st in range(4):
            simplified_rhs_into(work[4 + st if st > 0 else 0], w, kind, p, bc, c_att, extra,
                                work[1 + st])
            if st < 3:
                c = step if st == 2 else half
                ks = work[1 + st]
                nxt = work[5 + st]
                for i in range(nb_):
                    for j in range(4):
                        nxt[i, j] = xs[i, j] + c * ks[i, j]
        for i in range(nb_):
            for j in range(4):
                xn[i, j] = xs[i, j] + sixth * (k1[i, j] + 2.0 * k2[i, j] + 2.0 * k3[i, j]
                                               + k4[i, j])
        for i in range(nb_):
            for j in range(4):
                if not math.isfinite(xn[i, j]):
                    xs[:, :] = x0
                    return 2
        if mu_r > 0.0:
            held_extra = np.zeros((0, 3))
            for i in range(nb_):
                v0x, v0y = xs[i, 2], xs[i, 3]
                if (v0x != 0.0 or v0y != 0.0) and (
                        _reverses(s2[i], v0x, v0y) or _reverses(s3[i], v0x, v0y)
                        or _reverses(s4[i], v0x, v0y) or _reverses(xn[i], v0x, v0y)):
                    if held_extra.shape[0] == 0:
                        held_extra = pair_forces_kernel(xs, kind, p, c_att)
                    _stop_within_step(xs[i], xn[i], step, w, kind, p, bc, held_extra[i])
        if nb_ > 1:
            impacts[0] += resolve_contacts_kernel(xn, kind, p, rb, restitution)
        for i in range(nb_):
            if xn[i, 0] * xn[i, 0] + xn[i, 1] * xn[i, 1] >= rho_max * rho_max:
                return 1
        for i in range(nb_):  # loops, not slice copies: numba's array copy is a call
            for j in range(4):
                xs[i, j] = xn[i, j]
                x0[i, j] = xn[i, j]
    return 0


@nb.njit(cache=True)
def simplified_advance_kernel(xs: np.ndarray, w: np.ndarray, steps: tuple, kind: int,
                              p: np.ndarray, bc: tuple, contact: tuple, impacts: np.ndarray
                              ) -> int:
    """:func:`simplified_advance_into` with its scratch allocated here."""
    work = np.empty((ADVANCE_WORK_SLOTS, xs.shape[0], 4))
    return simplified_advance_into(xs, w, steps, kind, p, bc, contact, impacts, work)


class SimplifiedModel(PlantModel):
    """The simplified model (generalised inertance, zero spin); state ``[x, y, vx, vy]``."""

    name = "simplified"

    @property
    def state_dim(self) -> int:
        """Four columns: x, y [m], vx, vy [m/s]."""
        return 4

    def _args(self) -> tuple:
        # Built once per spec (the gravity vector alone is an array per call): the
        # closed loop asks for them every tick.
        cache = self.__dict__.get("_args_cache")
        if cache is not None and cache[0] is self.spec:
            return cache[1]
        args = self._build_args()
        self.__dict__["_args_cache"] = (self.spec, args)
        return args

    def _advance_args(self) -> tuple:
        # _args() with advance's extra constants, in the kernel's order
        cache = self.__dict__.get("_advance_cache")
        if cache is not None and cache[0] is self.spec:
            return cache[1]
        s = self.spec
        kind, p, cxy, st, d, m, inert, g, b, mu, ca = self._args()
        args = (s.physics_dt_s, s.surface.rho_max, kind, p, (cxy, st, d, m, inert, g, b, mu),
                (ca, s.ball.radius_m, s.plant.restitution))
        self.__dict__["_advance_cache"] = (self.spec, args)
        return args

    def _build_args(self) -> tuple:
        s = self.spec
        return (s.surface.kind, s.surface.params, s.field.coil_xy, s.field.strength,
                s.field.depth_m, s.ball.mass_kg, s.ball.inertance_kg, s.gravity,
                s.plant.friction_b, s.plant.rolling_resistance,
                s.plant.attraction_coefficient(s.ball.radius_m))

    def initial_state(self, positions: np.ndarray, velocities: np.ndarray,
                      spin: np.ndarray | None = None,
                      orientation: np.ndarray | None = None) -> np.ndarray:
        """State from horizontal positions (B, 2) [m] and velocities (B, 2) [m/s]."""
        p = np.atleast_2d(np.asarray(positions, dtype=float))
        v = np.atleast_2d(np.asarray(velocities, dtype=float))
        return self.check_state(np.concatenate([p[:, :2], v[:, :2]], axis=1))

    def rhs(self, t: float, x: np.ndarray, w: np.ndarray) -> np.ndarray:
        """dx/dt (B, 4) at coil weights ``w`` (K,); time-invariant."""
        x = self.check_state(x)
        kind, p, cxy, st, d, m, inert, g, b, mu, ca = self._args()
        return simplified_rhs_kernel(x, np.ascontiguousarray(w, dtype=float), kind, p,
                                     (cxy, st, d, m, inert, g, b, mu), ca)

    def advance(self, x: np.ndarray, w: np.ndarray, t: float, dt: float
                ) -> tuple[np.ndarray, str | None]:
        """RK4 from t to t + dt in steps <= physics_dt_s with weights held.

        Ball-ball impacts during the interval are added to ``self.impacts[0]``.
        """
        xs = np.array(x, dtype=float, order="C")
        max_dt, rho_max, kind, p, bc, contact = self._advance_args()
        if xs.shape[0] == 1 and bc[7] == 0.0:
            code = one_ball_advance_kernel(xs, np.ascontiguousarray(w, dtype=float),
                                           (dt, max_dt, rho_max), kind, p, bc)
            return xs, EVENTS[code]
        code = simplified_advance_kernel(xs, np.ascontiguousarray(w, dtype=float),
                                         (dt, max_dt, rho_max), kind, p, bc, contact,
                                         self.impacts)
        return xs, EVENTS[code]

    def positions(self, x: np.ndarray) -> np.ndarray:
        """Centres (x, y, h) [m]."""
        s = self.spec.surface
        return _observe_kernel(np.ascontiguousarray(np.atleast_2d(x), dtype=float), s.kind,
                               s.params)[0]

    def kinematics(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Centres (x, y, h) [m] and velocities [m/s] in one compiled pass."""
        s = self.spec.surface
        if not (type(x) is np.ndarray and x.ndim == 2 and x.dtype == np.float64
                and x.flags.c_contiguous):  # the loop's own states need no conversion
            x = np.ascontiguousarray(np.atleast_2d(x), dtype=float)
        return _observe_kernel(x, s.kind, s.params)

    def velocities(self, x: np.ndarray) -> np.ndarray:
        """Centre velocities (vx, vy, vz) [m/s] with vz = grad h . (vx, vy)."""
        s = self.spec.surface
        return _observe_kernel(np.ascontiguousarray(np.atleast_2d(x), dtype=float), s.kind,
                               s.params)[1]

    def energy(self, x: np.ndarray, w: np.ndarray) -> np.ndarray:
        """1/2 I |v|^2 - m g.r + U_coils per ball [J]."""
        pos = self.positions(x)
        v = self.velocities(x)
        s = self.spec
        kin = 0.5 * s.ball.inertance_kg * np.sum(v**2, axis=1)
        grav = -s.ball.mass_kg * pos @ s.gravity
        return kin + grav + potential(s.field, pos, w)
