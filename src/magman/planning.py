"""Reachable trajectories: what the coils can give, paths, time laws, exit speeds.

Reachable forces.  At a ball position the coils produce F = G(p) w with
w in [0, 1]^K (:mod:`magman.coilfield`), a zonotope.  Its support function is
h(d) = sum_k max(0, G_k . d): the largest force along the unit direction d.
The radius of the largest disc around 0 inside it, r(p) = min_d h(d), is a
direction-free force budget; a trajectory is *reachable with margin gamma* if
the force it needs never exceeds gamma r(p) (gamma < 1 leaves room for the
feedback and for the model's error).

Time law.  Along a path of curvature kappa(s) on the flat region, a ball of
inertance I with viscous friction b needs F_n = I kappa v^2 normal and
F_t = I a_t + b v tangential.  With the budget F(s) the speed limit without
tangential acceleration solves I^2 kappa^2 v^4 + b^2 v^2 = F^2; forward and
backward passes then bound the tangential acceleration by what remains of the
budget (the classical time-optimal path parametrisation on a grid), here on a
closed path, repeated until periodic.

Exit speed.  The speed a ball needs at a release point to climb the slope to a
given height is found by shooting with the simplified plant model (coils off,
the nominal friction), and Brent's method on the speed.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numba as nb
import numpy as np

from magman.coilfield import FieldModel, gain_matrix
from magman.dynamics import PlantSpec, make_model
from magman.params import BallParams, ParameterError, PlantParams, check_positive
from magman.surface import SurfaceOfRevolution


def force_budget(model: FieldModel, positions: np.ndarray, exclusion_radius_m: float = 0.0125,
                 n_directions: int = 72) -> np.ndarray:
    """Radius r(p) [N] of the largest disc of forces the coils can produce at each position.

    Parameters
    ----------
    model : FieldModel
        Coil model (the controller's).
    positions : ndarray (N, 2) or (N, 3)
        Ball centres [m].
    exclusion_radius_m : float
        Coils closer than this are not used (as in the allocation).
    n_directions : int
        Directions sampled on the circle; the sampled minimum over-estimates the
        true one by at most a factor 1/cos(pi/n) (0.1 % at 72).
    """
    p = np.atleast_2d(np.asarray(positions, dtype=float))
    ang = np.linspace(0.0, 2 * np.pi, n_directions, endpoint=False)
    dirs = np.column_stack([np.cos(ang), np.sin(ang)])
    out = np.empty(p.shape[0])
    for i, q in enumerate(p):
        g = gain_matrix(model, q[None])  # (2, K)
        near = np.hypot(model.coil_xy[:, 0] - q[0], model.coil_xy[:, 1] - q[1])
        g = g[:, near >= exclusion_radius_m]
        out[i] = np.min(np.sum(np.maximum(dirs @ g, 0.0), axis=1)) * math.cos(np.pi /
                                                                               n_directions)
    return out


@dataclass(frozen=True, eq=False)
class Path:
    """A closed planar path sampled densely by arc length.

    Attributes
    ----------
    points : ndarray (N, 2)
        Samples [m], the last one equal to the first.
    """

    points: np.ndarray
    name: str = "path"

    @property
    def s(self) -> np.ndarray:
        """Cumulative arc length at the samples [m]."""
        seg = np.linalg.norm(np.diff(self.points, axis=0), axis=1)
        return np.concatenate([[0.0], np.cumsum(seg)])

    def curvature(self) -> np.ndarray:
        """Signed curvature at the samples [1/m] (central differences on a closed path)."""
        p = self.points[:-1]
        d1 = (np.roll(p, -1, 0) - np.roll(p, 1, 0)) / 2.0
        d2 = np.roll(p, -1, 0) - 2 * p + np.roll(p, 1, 0)
        k = (d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) / np.linalg.norm(d1, axis=1) ** 3
        return np.append(k, k[0])


def circle_path(radius_m: float, centre: tuple[float, float] = (0.0, 0.0),
                n: int = 720) -> Path:
    """A counter-clockwise circle starting at angle 0."""
    r = check_positive("radius_m", radius_m)
    a = np.linspace(0.0, 2 * np.pi, n + 1)
    return Path(np.column_stack([centre[0] + r * np.cos(a), centre[1] + r * np.sin(a)]),
                f"circle r={r * 1e3:g} mm")


def figure_eight_path(size_m: float, n: int = 1440) -> Path:
    """A lemniscate of Gerono x = a sin(t), y = a sin(t) cos(t), through the centre."""
    a = check_positive("size_m", size_m)
    t = np.linspace(0.0, 2 * np.pi, n + 1)
    return Path(np.column_stack([a * np.sin(t), a * np.sin(t) * np.cos(t)]),
                f"figure-eight a={a * 1e3:g} mm")


@nb.njit(cache=True, inline="always")
def trajectory_sample(times: np.ndarray, samples: np.ndarray, t: float, out: np.ndarray) -> None:
    """A periodic trajectory at time t [s], linear between its samples.

    ``times`` (N,) the sample times [s] (``times[-1]`` the period), ``samples``
    (6 N,) each sample's (x, y, vx, vy, ax, ay) [SI] (:attr:`Trajectory.samples`);
    ``out`` (6,) receives the interpolated (x, y, vx, vy, ax, ay).
    """
    n = times.shape[0]
    tau = t % times[n - 1]
    i = np.searchsorted(times, tau, side="right") - 1
    i = min(max(i, 0), n - 2)
    f = (tau - times[i]) / (times[i + 1] - times[i])
    for j in range(6):
        a = samples[6 * i + j]
        out[j] = a + f * (samples[6 * i + 6 + j] - a)


@dataclass(frozen=True, eq=False)
class Trajectory:
    """A periodic time law along a path: position, velocity, acceleration at any time.

    Attributes
    ----------
    t : ndarray (N,)
        Times of the samples [s], t[0] = 0, t[-1] = period.
    positions, velocities, accelerations : ndarray (N, 2)
        SI units.
    force_needed : ndarray (N,)
        |I a + b v| along the trajectory [N].
    budget : ndarray (N,)
        The coils' force budget r(p) there [N].
    """

    t: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    accelerations: np.ndarray
    force_needed: np.ndarray
    budget: np.ndarray

    @property
    def period_s(self) -> float:
        """Duration of one lap [s]."""
        return float(self.t[-1])

    @functools.cached_property
    def samples(self) -> np.ndarray:
        """Position, velocity, acceleration of every sample, (6 N,) row by row [SI]."""
        return np.ascontiguousarray(np.concatenate(
            [self.positions, self.velocities, self.accelerations], axis=1).ravel(), dtype=float)

    @functools.cached_property
    def _times(self) -> np.ndarray:
        return np.ascontiguousarray(self.t, dtype=float)

    def __call__(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(position, velocity, acceleration) at time t [s], periodic (trajectory_sample)."""
        out = np.empty(6)
        trajectory_sample(self._times, self.samples, float(t), out)
        return out[0:2], out[2:4], out[4:6]

    def to_dict(self) -> dict[str, float]:
        """Summary figures."""
        speed = np.linalg.norm(self.velocities, axis=1)
        return {"period_s": self.period_s, "max_speed_m_s": float(speed.max()),
                "min_speed_m_s": float(speed.min()),
                "max_force_fraction": float(np.max(self.force_needed / self.budget))}


def time_parametrise(path: Path, model: FieldModel, ball: BallParams, friction_b: float,
                     margin: float = 0.35, v_cap_m_s: float = 0.25,
                     exclusion_radius_m: float = 0.0125) -> Trajectory:
    """Fastest periodic time law along ``path`` needing at most ``margin`` r(p).

    Parameters
    ----------
    path : Path
        Closed path on the flat region.
    model : FieldModel
        The controller's coil model.
    ball : BallParams
        The ball (inertance 7/5 m).
    friction_b : float
        Viscous friction assumed [kg/s].
    margin : float
        Fraction gamma of the force budget the feedforward may use, in (0, 1).
    v_cap_m_s : float
        Speed never exceeded [m/s].
    """
    if not 0.0 < margin < 1.0:
        raise ParameterError(f"margin must be in (0, 1), got {margin!r}")
    check_positive("v_cap_m_s", v_cap_m_s)
    inert = ball.inertance_kg
    b = friction_b
    s = path.s
    kappa = np.abs(path.curvature())
    budget = margin * force_budget(model, path.points, exclusion_radius_m)
    if np.any(budget <= 0):
        raise ParameterError("the path leaves the region where the coils can push in every "
                             "direction (force budget 0)")
    # pointwise limit: I^2 k^2 v^4 + b^2 v^2 <= F^2
    k2 = (inert * kappa) ** 2
    with np.errstate(divide="ignore", invalid="ignore"):
        v2 = np.where(k2 > 1e-12, (-b * b + np.sqrt(b**4 + 4 * k2 * budget**2)) / (2 * k2),
                      (budget / max(b, 1e-12)) ** 2)
    v_lim = np.minimum(np.sqrt(v2), v_cap_m_s)
    ds = np.diff(s)

    def a_room(i: int, v: float, sign: float) -> float:
        fn = inert * kappa[i] * v * v
        rest = max(budget[i] ** 2 - fn * fn, 0.0)
        return (math.sqrt(rest) - sign * b * v) / inert

    v = v_lim.copy()
    n = s.size
    for _ in range(4):  # the closed path: repeat the passes until periodic
        v[0] = v[-1] = min(v[0], v[-1])
        for i in range(n - 1):  # forward: acceleration limit
            v[i + 1] = min(v[i + 1], math.sqrt(v[i] ** 2 + 2 * max(a_room(i, v[i], 1), 0) * ds[i]))
        v[0] = v[-1] = min(v[0], v[-1])
        for i in range(n - 1, 0, -1):  # backward: deceleration limit
            v[i - 1] = min(v[i - 1], math.sqrt(v[i] ** 2 + 2 * max(a_room(i, v[i], -1), 0)
                                               * ds[i - 1]))
    v = np.maximum(v, 1e-4)
    dt = 2 * ds / (v[:-1] + v[1:])
    t = np.concatenate([[0.0], np.cumsum(dt)])
    tangent = np.gradient(path.points, s, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    vel = tangent * v[:, None]
    per = t[-1]
    # periodic central differences in time for the acceleration
    vp = np.vstack([vel[-2], vel, vel[1]])
    tp = np.concatenate([[t[-2] - per], t, [t[1] + per]])
    acc = (vp[2:] - vp[:-2]) / (tp[2:] - tp[:-2])[:, None]
    need = np.linalg.norm(inert * acc + b * vel, axis=1)
    return Trajectory(t, path.points.copy(), vel, acc, need, budget / margin)


def exit_speed_for_height(height_m: float, surface: SurfaceOfRevolution, ball: BallParams,
                          plant: PlantParams, field: FieldModel, direction_deg: float,
                          release_radius_m: float, physics_dt_s: float = 5e-4) -> float:
    """Speed [m/s] at the release point that lets the ball's centre climb to ``height_m``.

    The ball leaves the release point (at ``release_radius_m`` along the
    direction, on the flat region) moving outward with the coils off; the
    simplified model with the given friction predicts its highest point.  Brent's
    method finds the speed whose peak height is ``height_m`` (above the flat
    region's centre height).
    """
    check_positive("height_m", height_m)
    top = float(surface.height_rho(surface.rho_max))
    if height_m >= 0.95 * top:
        raise ParameterError(f"height_m = {height_m} m is out of reach: the ball's centre "
                             f"rises at most {top:.4f} m before the edge")
    e = np.array([math.cos(math.radians(direction_deg)), math.sin(math.radians(direction_deg))])
    # nominal plant: no tilt (unknown to the planner), the controller's friction
    nominal = PlantParams(friction_b=plant.friction_b, rolling_resistance=plant.rolling_resistance)
    spec = PlantSpec(ball, surface, field, nominal, physics_dt_s)
    model = make_model("simplified", spec)
    w = np.zeros(field.n_coils)

    def peak(v: float) -> float:
        x = model.initial_state([release_radius_m * e], [v * e])
        best = 0.0
        for _ in range(4000):
            x, ev = model.advance(x, w, 0.0, 2e-3)
            h = float(model.positions(x)[0, 2])
            best = max(best, h)
            if ev is not None or x[0, 2:] @ e < 0:
                break
        return best - height_m

    v_lo = math.sqrt(2 * ball.mass_kg * 9.81 * height_m / ball.inertance_kg)
    v_hi = v_lo * 1.2 + 0.05
    while peak(v_hi) < 0:
        v_hi *= 1.2
    import scipy.optimize  # here, not at import: most runs do not need it

    return float(scipy.optimize.brentq(peak, v_lo * 0.9, v_hi, xtol=1e-6))
