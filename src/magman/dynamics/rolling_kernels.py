"""The compiled kernels of the exact rolling model (:mod:`magman.dynamics.rolling`).

The right-hand side of the rolling-without-slip equations on each smooth piece
of the centre surface, the 8th-order Runge-Kutta step (DOP853's 12-stage
8th-order solution), the splitting of a step where it crosses the flat
region's edge rho = R, the location of a stop (rolling resistance jumps where
v passes zero), and the two drivers: lockstep balls that interact
(:func:`rolling_advance_kernel`) and independent balls in parallel
(:func:`rolling_ensemble_kernel`).  The equations and the integration scheme
are derived in :mod:`magman.dynamics.rolling` and ``docs/rolling_model.md``;
every kernel reads the plant from the tuple ``packed`` = (kind, p, coil_xy,
par) of :func:`_pack` (SI units).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from magman.coilfield import force_kernel
from magman.dynamics.base import PlantSpec, substeps
from magman.dynamics.contacts import resolve_contacts_kernel
from magman.dynamics.forces import applied_force, pair_forces_kernel, rolling_resistance
from magman.surface import (
    FLAT_ARC,
    FLAT_PARABOLA,
    FLAT_PARABOLA_OFFSET,
    arc_profile,
    offset_parabola,
    parabola_profile,
    surface_local,
)

STATE_DIM = 9
"""Columns per ball: x, y, vx, vy, omega_n, qw, qx, qy, qz."""

ORDER = 8
"""Order of the fixed-step integrator."""

STAGES = 12
"""Right-hand-side evaluations per step."""

# Butcher tableau of the 8th-order solution of DOP853 (Hairer, Norsett & Wanner,
# "Solving ODEs I", 2nd ed.; the same values as scipy.integrate's DOP853).
_RK_C = np.array([
    0.0, 0.05260015195876773, 0.0789002279381516, 0.1183503419072274, 0.2816496580927726,
    0.3333333333333333, 0.25, 0.3076923076923077, 0.6512820512820513, 0.6, 0.8571428571428571,
    1.0])
_RK_B = np.array([
    0.054293734116568765, 0.0, 0.0, 0.0, 0.0, 4.450312892752409, 1.8915178993145003,
    -5.801203960010585, 0.3111643669578199, -0.1521609496625161, 0.20136540080403034,
    0.04471061572777259])
_RK_A = np.zeros((12, 12))
_RK_A[1, :1] = [0.05260015195876773]
_RK_A[2, :2] = [0.0197250569845379, 0.0591751709536137]
_RK_A[3, :3] = [0.02958758547680685, 0.0, 0.08876275643042054]
_RK_A[4, :4] = [0.2413651341592667, 0.0, -0.8845494793282861, 0.924834003261792]
_RK_A[5, :5] = [0.037037037037037035, 0.0, 0.0, 0.17082860872947386, 0.12546768756682242]
_RK_A[6, :6] = [0.037109375, 0.0, 0.0, 0.17025221101954405, 0.06021653898045596, -0.017578125]
_RK_A[7, :7] = [0.03709200011850479, 0.0, 0.0, 0.17038392571223998, 0.10726203044637328,
                -0.015319437748624402, 0.008273789163814023]
_RK_A[8, :8] = [0.6241109587160757, 0.0, 0.0, -3.3608926294469414, -0.868219346841726,
                27.59209969944671, 20.154067550477894, -43.48988418106996]
_RK_A[9, :9] = [0.47766253643826434, 0.0, 0.0, -2.4881146199716677, -0.590290826836843,
                21.230051448181193, 15.279233632882423, -33.28821096898486,
                -0.020331201708508627]
_RK_A[10, :10] = [-0.9371424300859873, 0.0, 0.0, 5.186372428844064, 1.0914373489967295,
                  -8.149787010746927, -18.52006565999696, 22.739487099350505, 2.4936055526796523,
                  -3.0467644718982196]
_RK_A[11, :11] = [2.273310147516538, 0.0, 0.0, -10.53449546673725, -2.0008720582248625,
                  -17.9589318631188, 27.94888452941996, -2.8589982771350235, -8.87285693353063,
                  12.360567175794303, 0.6433927460157636]

# Indices into the packed parameter vector of the compiled kernels (see _pack).
(_P_M, _P_RB, _P_B, _P_MU, _P_GX, _P_GY, _P_GZ, _P_STR, _P_DEP, _P_BRK, _P_RMAX, _P_ATT,
 _P_REST) = range(13)
_N_PAR = 13


def _pack(spec: PlantSpec) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
    """(kind, profile params, coil positions, packed scalars) for the compiled kernels."""
    s = spec
    g = s.gravity
    brk = breakpoint_radius(s.surface.kind, s.surface.params)
    par = np.array([s.ball.mass_kg, s.ball.radius_m, s.plant.friction_b,
                    s.plant.rolling_resistance, g[0], g[1], g[2], s.field.strength,
                    s.field.depth_m, brk, s.surface.rho_max,
                    s.plant.attraction_coefficient(s.ball.radius_m), s.plant.restitution],
                   dtype=float)
    assert par.size == _N_PAR
    return s.surface.kind, s.surface.params, s.field.coil_xy, par


# A located crossing of rho = R is accepted when |rho - R| is below this [m]:
# a few ulps of R ~ 0.05 m, far below any physical length, and reachable by
# Newton's iteration in double precision.
_CROSS_TOL_M = 1e-15
_MAX_CROSSINGS = 8  # per step; a ball cannot cross a circle more often in <= 1 ms


# -- geometry ---------------------------------------------------------------------------

def breakpoint_radius(kind: int, params: np.ndarray) -> float:
    """Radius [m] where a profile kind's curvature jumps (flat region's edge), or -1."""
    if kind in (FLAT_ARC, FLAT_PARABOLA, FLAT_PARABOLA_OFFSET):
        return float(params[0])
    return -1.0


@nb.njit(cache=True)
def _outer_profile(kind: int, p: np.ndarray, rho: float) -> tuple[float, float, float]:
    # The side's profile (h, h', h'') analytically continued inside rho <= R, where
    # profile_eval returns the flat part; the same kernels as magman.surface.profile_eval.
    u = rho - p[0]
    if kind == FLAT_ARC:
        return arc_profile(u, p[1])
    if kind == FLAT_PARABOLA:
        return parabola_profile(u, p[1])
    return offset_parabola(rho, p[0], p[1], p[2])


@nb.njit(cache=True)
def _piece_local(kind: int, p: np.ndarray, x: float, y: float, piece: int, r_break: float
                 ) -> tuple[float, float, float, float, float, float]:
    # Height, gradient, Hessian of the centre surface *piece* (0 = flat, 1 = side)
    # at (x, y).  On the piece's own side this is surface_local itself; across
    # the breakpoint it is the piece's smooth continuation, so that every stage
    # of a step sees one smooth surface.
    if r_break < 0.0:
        return surface_local(kind, p, x, y)
    rho = math.sqrt(x * x + y * y)
    if (rho > r_break) == (piece == 1):
        return surface_local(kind, p, x, y)
    if piece == 0:
        return 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    if rho < 1e-12:  # far from any breakpoint (R > 0): never reached by a step
        return surface_local(kind, p, x, y)
    h, d1, d2 = _outer_profile(kind, p, rho)
    ex = x / rho
    ey = y / rho
    t = d1 / rho
    return (h, d1 * ex, d1 * ey, d2 * ex * ex + t * ey * ey, (d2 - t) * ex * ey,
            d2 * ey * ey + t * ex * ex)


# -- right-hand side ----------------------------------------------------------------------

@nb.njit(cache=True)
def _ball_rhs(s: np.ndarray, w: np.ndarray, piece: int, kind: int, p: np.ndarray,
              coil_xy: np.ndarray, par: np.ndarray, extra: np.ndarray, out: np.ndarray) -> None:
    # d/dt of one ball's 9-column state (derivation: docs/rolling_model.md, Sec. 4-5).
    x, y, vx, vy, wn = s[0], s[1], s[2], s[3], s[4]
    m = par[_P_M]
    rb = par[_P_RB]
    h, hx, hy, hxx, hxy, hyy = _piece_local(kind, p, x, y, piece, par[_P_BRK])
    iq2 = 1.0 / (1.0 + hx * hx + hy * hy)
    iq = math.sqrt(iq2)
    nx = -hx * iq
    ny = -hy * iq
    nz = iq
    vz = hx * vx + hy * vy
    # d(grad h)/dt = H v_xy; c = v_xy^T H v_xy; n' = (-H v_xy, 0)/q - n (g.H v_xy)/q^2.
    gdx = hxx * vx + hxy * vy
    gdy = hxy * vx + hyy * vy
    c = vx * gdx + vy * gdy
    gg = (hx * gdx + hy * gdy) * iq2
    ndx = -gdx * iq - nx * gg
    ndy = -gdy * iq - ny * gg
    ndz = -nz * gg
    # extra: forces from the other balls (attraction), held over the step
    fx, fy, fz = applied_force((x, y, h), (vx, vy, vz), w, coil_xy, par[_P_STR], par[_P_DEP],
                               m, (par[_P_GX], par[_P_GY], par[_P_GZ]), par[_P_B], extra)
    fn = fx * nx + fy * ny + fz * nz
    ftx = fx - fn * nx
    fty = fy - fn * ny
    ftz = fz - fn * nz
    mu = par[_P_MU]
    held = False
    if mu > 0.0:
        rx, ry, rz, held = rolling_resistance((fx, fy, fz), (vx, vy, vz), (nx, ny, nz), c * iq,
                                              m, mu)
        ftx += rx
        fty += ry
        ftz += rz
    # n x n' (its z part is not needed: only vx', vy' are integrated) and n x v
    cx = ny * ndz - nz * ndy
    cy = nz * ndx - nx * ndz
    ux = ny * vz - nz * vy
    uy = nz * vx - nx * vz
    uz = nx * vy - ny * vx
    k1 = 5.0 / (7.0 * m)
    k2 = (2.0 / 7.0) * rb * wn
    an = c * iq  # normal acceleration n . v' = -v . n' = v_xy^T H v_xy / q
    out[0] = vx
    out[1] = vy
    if held:  # static contact: the centre stays at rest (the ball may spin about n)
        out[2] = 0.0
        out[3] = 0.0
    else:
        out[2] = k1 * ftx + k2 * cx + an * nx
        out[3] = k1 * fty + k2 * cy + an * ny
    out[4] = (ux * ndx + uy * ndy + uz * ndz) / rb
    # omega = omega_n n + (n x v)/r_b;  q' = 1/2 (0, omega) (x) q
    inv = 1.0 / rb
    ox = wn * nx + ux * inv
    oy = wn * ny + uy * inv
    oz = wn * nz + uz * inv
    qw, qx, qy, qz = s[5], s[6], s[7], s[8]
    out[5] = -0.5 * (ox * qx + oy * qy + oz * qz)
    out[6] = 0.5 * (qw * ox + oy * qz - oz * qy)
    out[7] = 0.5 * (qw * oy + oz * qx - ox * qz)
    out[8] = 0.5 * (qw * oz + ox * qy - oy * qx)


@nb.njit(cache=True)
def _ball_energy(s: np.ndarray, w: np.ndarray, kind: int, p: np.ndarray, coil_xy: np.ndarray,
                 par: np.ndarray) -> float:
    # (7/10) m |v|^2 + (1/5) m r_b^2 omega_n^2 - m g.r + U_coils  [J]
    x, y, vx, vy, wn = s[0], s[1], s[2], s[3], s[4]
    m = par[_P_M]
    rb = par[_P_RB]
    h, hx, hy, _, _, _ = surface_local(kind, p, x, y)
    vz = hx * vx + hy * vy
    u = force_kernel(x, y, h, w, coil_xy, par[_P_STR], par[_P_DEP])[3]
    kin = 0.7 * m * (vx * vx + vy * vy + vz * vz) + 0.2 * m * rb * rb * wn * wn
    grav = -m * (par[_P_GX] * x + par[_P_GY] * y + par[_P_GZ] * h)
    return kin + grav + u


@nb.njit(cache=True)
def rolling_rhs_kernel(xs: np.ndarray, w: np.ndarray, kind: int, p: np.ndarray,
                       coil_xy: np.ndarray, par: np.ndarray) -> np.ndarray:
    """Right-hand side for all balls, shape (B, 9), on the true (piecewise) surface."""
    out = np.empty_like(xs)
    brk = par[_P_BRK]
    extra = pair_forces_kernel(xs, kind, p, par[_P_ATT])
    for i in range(xs.shape[0]):
        piece = 1 if math.sqrt(xs[i, 0] ** 2 + xs[i, 1] ** 2) > brk else 0
        _ball_rhs(xs[i], w, piece, kind, p, coil_xy, par, extra[i], out[i])
    return out


# -- integrator ---------------------------------------------------------------------------

@nb.njit(cache=True)
def _rk_step(y0: np.ndarray, h: float, piece: int, w: np.ndarray, packed: tuple,
             extra: np.ndarray, k: np.ndarray, yt: np.ndarray, y1: np.ndarray, rev: np.ndarray
             ) -> None:
    # One explicit RK8 step of length h from y0 into y1; k (12, 9), yt (9,) scratch;
    # packed = (kind, p, coil_xy, par) of _pack.  With rolling resistance, rev[0] is
    # set when a stage or the result reverses the start velocity (the resistance has
    # jumped inside the step).
    kind, p, coil_xy, par = packed
    watch = par[_P_MU] > 0.0 and (y0[2] != 0.0 or y0[3] != 0.0)
    _ball_rhs(y0, w, piece, kind, p, coil_xy, par, extra, k[0])
    for st in range(1, STAGES):
        for j in range(STATE_DIM):
            acc = 0.0
            for r in range(st):
                acc += _RK_A[st, r] * k[r, j]
            yt[j] = y0[j] + h * acc
        if watch and yt[2] * y0[2] + yt[3] * y0[3] <= 0.0:
            rev[0] = True
        _ball_rhs(yt, w, piece, kind, p, coil_xy, par, extra, k[st])
    for j in range(STATE_DIM):
        acc = 0.0
        for st in range(STAGES):
            acc += _RK_B[st] * k[st, j]
        y1[j] = y0[j] + h * acc
    if watch and y1[2] * y0[2] + y1[3] * y0[3] <= 0.0:
        rev[0] = True


@nb.njit(cache=True)
def _side(y: np.ndarray, r_break: float) -> int:
    return 1 if math.sqrt(y[0] * y[0] + y[1] * y[1]) > r_break else 0


@nb.njit(cache=True)
def _start_piece(y: np.ndarray, r_break: float) -> int:
    # Side of the breakpoint a ball starts on; right at it (e.g. just after a
    # located crossing), the side it is moving into.
    if r_break < 0.0:
        return 0
    rho = math.sqrt(y[0] * y[0] + y[1] * y[1])
    if abs(rho - r_break) <= 1e3 * _CROSS_TOL_M:
        return 1 if y[0] * y[2] + y[1] * y[3] > 0.0 else 0
    return 1 if rho > r_break else 0


@nb.njit(cache=True)
def _ball_step(y: np.ndarray, h: float, piece: int, w: np.ndarray, packed: tuple,
               extra: np.ndarray, work: tuple) -> int:
    # Advance one ball by h in place, splitting the step where it crosses rho = R;
    # returns the piece the ball ends on.  packed: see _rk_step; work = (k, yt, y1,
    # y2, rev) scratch (rev: see _rk_step).
    k, yt, y1, y2, rev = work
    r_break = packed[3][_P_BRK]
    remaining = h
    for _ in range(_MAX_CROSSINGS):
        _rk_step(y, remaining, piece, w, packed, extra, k, yt, y1, rev)
        if r_break < 0.0 or _side(y1, r_break) == piece or not math.isfinite(y1[0] + y1[1]):
            y[:] = y1
            return piece
        # The step crosses rho = R: find tau in [0, remaining] with rho(y(tau)) = R by
        # Newton's method on the step length (d rho/d tau = radial speed), kept in a
        # bracket and falling back to bisection.
        g0 = math.sqrt(y[0] * y[0] + y[1] * y[1]) - r_break
        g1 = math.sqrt(y1[0] * y1[0] + y1[1] * y1[1]) - r_break
        lo = 0.0
        hi = remaining
        tau = remaining * g0 / (g0 - g1) if g0 != g1 else 0.5 * remaining
        t_done = tau
        for _it in range(60):
            _rk_step(y, tau, piece, w, packed, extra, k, yt, y2, rev)
            t_done = tau
            rho = math.sqrt(y2[0] * y2[0] + y2[1] * y2[1])
            g = rho - r_break
            if abs(g) <= _CROSS_TOL_M:
                break
            if (g > 0.0) == (g0 > 0.0):
                lo = tau
            else:
                hi = tau
            rdot = (y2[0] * y2[2] + y2[1] * y2[3]) / rho
            tn = tau - g / rdot if rdot != 0.0 else -1.0
            if not (lo < tn < hi):
                tn = 0.5 * (lo + hi)
            if abs(tn - tau) <= 1e-16 * h:
                break
            tau = tn
        y[:] = y2
        remaining -= t_done
        piece = 1 - piece
        if remaining <= 0.0:
            return piece
    # Pathological grazing (more crossings than physically possible in one step):
    # accept the last trial step.
    y[:] = y1
    return _side(y1, r_break)


@nb.njit(cache=True)
def _ball_advance(y: np.ndarray, h: float, piece: int, w: np.ndarray, packed: tuple,
                  extra: np.ndarray, work: tuple) -> int:
    """One ball's step of h [s] in place (:func:`_ball_step`), with stops located.

    The rolling resistance -mu_r N v/|v| jumps where v passes zero; an RK step
    whose stages straddle the jump is wrong to first order (a stopping ball
    jitters and gains energy).  Such a step is redone: the stop is located by
    bisection on the step length (the longest step none of whose stages
    reverses v), v is set to exactly 0 there, which only removes kinetic
    energy, and the rest of the step starts from rest, where
    :func:`magman.dynamics.forces.rolling_resistance` holds the ball (static
    contact) or lets it roll off along the tangential force.  A reversal that
    leaves more speed than mu_r |g| h at the located point (about what rolling
    resistance removes in one step) is a sharp turn, not a stop: the plain step
    is kept.  ``packed`` = (kind, p, coil_xy, par) of :func:`_pack`, ``work`` =
    (k, yt, y1, y2, rev) scratch.  Returns the piece the ball ends on.
    """
    par = packed[3]
    rev = work[4]
    if par[_P_MU] <= 0.0 or (y[2] == 0.0 and y[3] == 0.0):
        return _ball_step(y, h, piece, w, packed, extra, work)
    y0 = y.copy()
    rev[0] = False
    end_piece = _ball_step(y, h, piece, w, packed, extra, work)
    if not rev[0]:
        return end_piece
    lo = 0.0
    hi = h
    ylo = y0.copy()
    lo_piece = piece
    trial = np.empty(STATE_DIM)
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        trial[:] = y0
        rev[0] = False
        tp = _ball_step(trial, mid, piece, w, packed, extra, work)
        if rev[0]:
            hi = mid
        else:
            lo = mid
            ylo[:] = trial
            lo_piece = tp
        if hi - lo <= 1e-12 * h:
            break
    g = math.sqrt(par[_P_GX] ** 2 + par[_P_GY] ** 2 + par[_P_GZ] ** 2)
    if math.sqrt(ylo[2] * ylo[2] + ylo[3] * ylo[3]) > par[_P_MU] * g * h:
        return end_piece
    y[:] = ylo
    y[2] = 0.0
    y[3] = 0.0
    rev[0] = False
    return _ball_step(y, h - lo, lo_piece, w, packed, extra, work)


@nb.njit(cache=True)
def _normalise_quaternion(y: np.ndarray) -> None:
    s = math.sqrt(y[5] * y[5] + y[6] * y[6] + y[7] * y[7] + y[8] * y[8])
    if s > 0.0:
        for j in range(5, 9):
            y[j] /= s


@nb.njit(cache=True)
def _finite(y: np.ndarray) -> bool:
    for j in range(STATE_DIM):
        if not math.isfinite(y[j]):
            return False
    return True


@nb.njit(cache=True)
def rolling_advance_kernel(xs: np.ndarray, w: np.ndarray, dt: float, max_dt: float,
                           kind: int, p: np.ndarray, coil_xy: np.ndarray, par: np.ndarray,
                           impacts: np.ndarray) -> int:
    """Integrate all balls over ``dt`` [s] in equal steps <= ``max_dt``, in place.

    All balls move in lockstep; if one leaves the surface (rho >= rho_max) or a
    value turns non-finite, every ball is left at the last step before that and
    the event code (1 or 2, see :data:`magman.dynamics.base.EVENTS`) is returned.
    With several balls, their mutual attraction is evaluated at the start of
    each step and held over it (first-order splitting of a weak, slowly varying
    coupling), and contacts are resolved after each step with the simplified
    models' impulse rule (:func:`magman.dynamics.contacts.resolve_contacts_kernel`:
    it changes the centre velocity; the rolling constraint then fixes the
    rolling part of omega, and the spin omega_n is unchanged); ``impacts[0]``
    counts the collisions.
    """
    nb_ = xs.shape[0]
    n = substeps(dt, max_dt)
    step = dt / n
    r_break = par[_P_BRK]
    rmax2 = par[_P_RMAX] * par[_P_RMAX]
    pieces = np.empty(nb_, dtype=np.int64)
    for i in range(nb_):
        pieces[i] = _start_piece(xs[i], r_break)
    x0 = xs.copy()
    k = np.empty((STAGES, STATE_DIM))
    yt = np.empty(STATE_DIM)
    y1 = np.empty(STATE_DIM)
    y2 = np.empty(STATE_DIM)
    extra = np.zeros((nb_, 3))
    rev = np.zeros(1, dtype=np.bool_)
    packed = (kind, p, coil_xy, par)
    work = (k, yt, y1, y2, rev)
    for _ in range(n):
        if nb_ > 1:
            extra = pair_forces_kernel(xs, kind, p, par[_P_ATT])
        for i in range(nb_):
            pieces[i] = _ball_advance(xs[i], step, pieces[i], w, packed, extra[i], work)
            _normalise_quaternion(xs[i])
        if nb_ > 1:
            impacts[0] += resolve_contacts_kernel(xs, kind, p, par[_P_RB], par[_P_REST])
            for i in range(nb_):
                pieces[i] = _start_piece(xs[i], r_break)
        for i in range(nb_):
            if not _finite(xs[i]):
                xs[:, :] = x0
                return 2
        for i in range(nb_):
            if xs[i, 0] * xs[i, 0] + xs[i, 1] * xs[i, 1] >= rmax2:
                xs[:, :] = x0
                return 1
        x0[:, :] = xs
    return 0


@nb.njit(cache=True, parallel=True)
def rolling_ensemble_kernel(x0: np.ndarray, w: np.ndarray, steps: tuple, packed: tuple,
                            samples: np.ndarray, codes: np.ndarray, t_event: np.ndarray,
                            e0: np.ndarray, max_de: np.ndarray) -> None:
    """Integrate N independent balls for ``n_steps`` steps of ``step`` [s], in parallel.

    ``steps`` = (n_steps, step, sample_every); ``packed`` = (kind, p, coil_xy,
    par) of :func:`_pack`.  Writes the state every ``sample_every`` steps into
    ``samples`` (S, N, 9), the event code per ball and the time of its last good
    state (a ball that leaves the surface or turns non-finite stays frozen
    there), the initial energy and the largest |E(t) - E(0)| over all steps [J].
    """
    # A parallel loop takes arrays, not tuples of them (as magman.batch._run_chunk):
    # the outputs are separate arguments and the loop body rebuilds `packed` from its
    # leaves.  Written inside the loop through arrays unpacked from a tuple argument,
    # outputs silently stay unwritten (numba 0.6x parfors).
    n_steps, step, sample_every = steps
    kind, p, coil_xy, par = packed
    n = x0.shape[0]
    r_break = par[_P_BRK]
    rmax2 = par[_P_RMAX] * par[_P_RMAX]
    for i in nb.prange(n):
        y = x0[i].copy()
        yp = y.copy()
        k = np.empty((STAGES, STATE_DIM))
        yt = np.empty(STATE_DIM)
        y1 = np.empty(STATE_DIM)
        y2 = np.empty(STATE_DIM)
        piece = _start_piece(y, r_break)
        no_extra = np.zeros(3)  # ensemble members are independent balls
        rev = np.zeros(1, dtype=np.bool_)
        work = (k, yt, y1, y2, rev)
        pk = (kind, p, coil_xy, par)
        en0 = _ball_energy(y, w, kind, p, coil_xy, par)
        e0[i] = en0
        worst = 0.0
        code = 0
        samples[0, i, :] = y
        t_event[i] = math.nan
        last = 0
        for s in range(n_steps):
            yp[:] = y
            piece = _ball_advance(y, step, piece, w, pk, no_extra, work)
            _normalise_quaternion(y)
            if not _finite(y):
                code = 2
            elif y[0] * y[0] + y[1] * y[1] >= rmax2:
                code = 1
            if code != 0:
                y[:] = yp
                t_event[i] = s * step
                break
            de = abs(_ball_energy(y, w, kind, p, coil_xy, par) - en0)
            if de > worst:
                worst = de
            if (s + 1) % sample_every == 0:
                last = (s + 1) // sample_every
                samples[last, i, :] = y
        for j in range(last + 1, samples.shape[0]):
            samples[j, i, :] = y
        codes[i] = code
        max_de[i] = worst
