"""The exact rolling-without-slip model of a ball on the bowl, without orientation singularities.

State per ball (9 columns, SI units)::

    [x, y, vx, vy, omega_n, qw, qx, qy, qz]

``x, y`` [m] and ``vx, vy`` [m/s] are the horizontal position and velocity of
the ball's centre, which moves on the centre surface z = h(x, y) (so z and
vz = grad h . (vx, vy) follow and the surface constraint holds exactly);
``omega_n`` [rad/s] is the spin about the unit surface normal n (pointing from
the contact point to the centre); ``q`` is the unit quaternion (w, x, y, z) of
the body-to-world rotation.  The angular velocity is never stored: the rolling
constraint v = r_b omega x n fixes its tangential part, so

    omega = omega_n n + (n x v) / r_b.

Newton-Euler with the contact reaction eliminated (derivation, step by step, in
``docs/rolling_model.md``) gives, with F the applied force at the centre and
n' = dn/dt = (shape operator) v,

    (7/5) m P v' = P F + (2/5) m r_b omega_n (n x n'),     P = I - n n^T,
    n . v'       = -v . n'                                 (v stays tangent),
    omega_n'     = ((n x v) . n') / r_b,
    q'           = 1/2 (0, omega) (x) q.

The quaternion is integrated alongside but never read by the centre's
equations: it serves pictures and the painted-ball renderer.  Unlike the
thesis's ZXZ Euler angles (singular at theta = 0, pi, Sec 3.8) and its
three-parameter quaternion (division by eta = 0, Sec 3.8.1), nothing here is
singular in the orientation.

Forces (:mod:`magman.dynamics.forces`, shared with the simplified model): the
3D coil field (:func:`magman.coilfield.force_kernel`, minus the gradient of its
potential), gravity m g (tilted with the platform), viscous friction -b v,
rolling resistance -mu_r N v/|v| with N the normal reaction from the
constraint and static contact at rest, and the other balls' attraction, all
applied at the centre.

Integration: fixed-step explicit Runge-Kutta of order 8 (the 12-stage
8th-order solution of Dormand-Prince 8(5,3), Hairer-Norsett-Wanner's DOP853
tableau).  The dish's centre surface is only C1 at the flat radius R (the
curvature jumps from 0 to 1/r_e), where a step straddling the jump would drop
to first order; each step that crosses rho = R is therefore split at the
crossing, located by safeguarded Newton iteration on the step length, and every
stage of a step evaluates the smooth (analytically continued) geometry of the
side the step starts on.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from magman.dynamics.base import EVENTS, PlantModel, PlantSpec, substeps
from magman.dynamics.rolling_kernels import (
    ORDER,
    STAGES,
    STATE_DIM,
    _ball_energy,
    _pack,
    breakpoint_radius,
    rolling_advance_kernel,
    rolling_ensemble_kernel,
    rolling_rhs_kernel,
)
from magman.params import ParameterError

__all__ = ["ORDER", "STAGES", "STATE_DIM", "STEP_PER_TIME_SCALE", "MAX_STEP_S",
           "RollingModel", "EnsembleResult", "simulate_ensemble", "dynamic_time_scale",
           "error_step", "default_step", "breakpoint_radius", "rolling_rhs_kernel",
           "rolling_advance_kernel", "rolling_ensemble_kernel"]

STEP_PER_TIME_SCALE = 0.05
"""Default step as a fraction of the fastest dynamic time scale (see :func:`error_step`)."""

MAX_STEP_S = 4e-3
"""Largest default step [s], also when no force acts (plane, coils off)."""

# -- Python API ---------------------------------------------------------------------------

def dynamic_time_scale(spec: PlantSpec, w: np.ndarray | None = None) -> float:
    """Fastest time scale of the ball's motion [s]: min(sqrt(r_min/g), sqrt(d/a_coil)).

    ``r_min`` is the smallest principal radius of curvature of the centre surface
    (sampled on 256 radii up to rho_max; the cone's apex is excluded by the
    sampling), ``d`` the coils' depth below the centre and
    ``a_coil = 5/7 sum_k w_k F_peak / m`` an upper bound of the acceleration the
    coils can give the rolling ball.  Infinite for a plane without coils.
    """
    return min(_surface_time_scale(spec), _coil_time_scale(spec, _weights(spec, w)))


def _surface_time_scale(spec: PlantSpec) -> float:
    g = float(np.linalg.norm(spec.gravity))
    rmax = min(spec.surface.rho_max, 1.0)
    rho = np.linspace(rmax / 256.0, rmax, 256)
    k_mer, k_par = spec.surface.curvatures(rho)
    kappa = float(np.max(np.abs(np.concatenate([k_mer, k_par]))))
    return math.sqrt(1.0 / (kappa * g)) if kappa > 0.0 else math.inf


def _coil_time_scale(spec: PlantSpec, w: np.ndarray) -> float:
    a_coil = 5.0 / 7.0 * float(np.sum(np.abs(w))) * spec.field.peak_force_n() \
        / spec.ball.mass_kg
    return math.sqrt(spec.field.depth_m / a_coil) if a_coil > 0.0 else math.inf


def error_step(spec: PlantSpec, w: np.ndarray | None = None) -> float:
    """Step [s] whose energy error stays ~1e-12 of the energy over 60 s.

    h = STEP_PER_TIME_SCALE * :func:`dynamic_time_scale`, at most MAX_STEP_S.
    The factor 0.05 comes from the measured 8th-order error of this integrator
    on the dish (docs/rolling_model.md, Sec. 9): the worst case measured, four
    centre coils at w = 0.5 (tau = 40 ms), has a relative energy error of 2e-11
    over 5 s at h = 0.1 tau; halving h divides it by ~256.  Coils off
    (tau = 95 ms) the error is < 1e-13 even at 16 ms.
    """
    return min(MAX_STEP_S, STEP_PER_TIME_SCALE * dynamic_time_scale(spec, w))


def default_step(spec: PlantSpec, w: np.ndarray | None = None) -> float:
    """Step [s] of :meth:`RollingModel.advance`: min(physics_dt_s, :func:`error_step`)."""
    return min(spec.physics_dt_s, error_step(spec, w))


def _weights(spec: PlantSpec, w: np.ndarray | None) -> np.ndarray:
    k = spec.field.n_coils
    if w is None:
        return np.zeros(k)
    a = np.ascontiguousarray(w, dtype=float).reshape(-1)
    if a.size != k:
        raise ParameterError(f"coil weights must have {k} entries, got shape {np.shape(w)}")
    if not np.all(np.isfinite(a)):
        raise ParameterError(f"coil weights must be finite, got {a!r}")
    return a


class RollingModel(PlantModel):
    """Exact rolling without slip; state ``[x, y, vx, vy, omega_n, qw, qx, qy, qz]``.

    ``x, y`` [m], ``vx, vy`` [m/s]: horizontal centre position and velocity on the
    centre surface; ``omega_n`` [rad/s]: spin about the surface normal;
    ``q``: unit quaternion (w, x, y, z), body to world, carried for pictures only.
    Several balls attract each other (induced dipoles, :mod:`magman.dynamics.forces`)
    and collide (:mod:`magman.dynamics.contacts`), as in the simplified model;
    :func:`simulate_ensemble` integrates independent balls instead.
    """

    name = "rolling"

    def __init__(self, spec: PlantSpec) -> None:
        super().__init__(spec)
        self._packed = _pack(spec)
        self._tau_surface = _surface_time_scale(spec)

    @property
    def state_dim(self) -> int:
        """Nine columns: x, y [m], vx, vy [m/s], omega_n [rad/s], quaternion (w, x, y, z)."""
        return STATE_DIM

    def initial_state(self, positions: np.ndarray, velocities: np.ndarray,
                      spin: np.ndarray | None = None,
                      orientation: np.ndarray | None = None) -> np.ndarray:
        """State (B, 9) from horizontal positions (B, 2) [m] and velocities (B, 2) [m/s].

        ``spin`` (B,) is omega_n [rad/s] (default 0); ``orientation`` (B, 4) a
        quaternion (w, x, y, z), normalised here (default identity).
        """
        p = np.atleast_2d(np.asarray(positions, dtype=float))
        v = np.atleast_2d(np.asarray(velocities, dtype=float))
        if p.ndim != 2 or v.ndim != 2 or p.shape[1] < 2 or v.shape[1] < 2 \
                or p.shape[0] != v.shape[0]:
            raise ParameterError(
                f"positions and velocities must have shape (B, 2), got {p.shape} and {v.shape}")
        nb_ = p.shape[0]
        try:
            wn = np.zeros(nb_) if spin is None else np.broadcast_to(
                np.asarray(spin, dtype=float), (nb_,))
            q = np.tile([1.0, 0.0, 0.0, 0.0], (nb_, 1)) if orientation is None else np.array(
                np.broadcast_to(np.asarray(orientation, dtype=float), (nb_, 4)))
        except ValueError:
            raise ParameterError(
                f"spin must have shape ({nb_},) and orientation ({nb_}, 4), got "
                f"{np.shape(spin)} and {np.shape(orientation)}") from None
        if orientation is not None:
            norm = np.linalg.norm(q, axis=1)
            if not np.all(np.isfinite(norm)) or np.any(norm < 1e-12):
                raise ParameterError(
                    f"orientation quaternions must be finite and non-zero, got norms {norm}")
            q = q / norm[:, None]
        x = np.column_stack([p[:, :2], v[:, :2], wn, q])
        return self.check_state(x)

    def rhs(self, t: float, x: np.ndarray, w: np.ndarray) -> np.ndarray:
        """dx/dt (B, 9) at coil weights ``w`` (K,); time-invariant, pure."""
        x = np.ascontiguousarray(self.check_state(x))
        kind, p, cxy, par = self._packed
        return rolling_rhs_kernel(x, _weights(self.spec, w), kind, p, cxy, par)

    def advance(self, x: np.ndarray, w: np.ndarray, t: float, dt: float
                ) -> tuple[np.ndarray, str | None]:
        """RK8 from t to t + dt [s] in equal steps <= :meth:`step`, weights held.

        Returns (state, event) with event None, ``"left_surface"`` or
        ``"non_finite_state"``; the state is always finite (the last good one).
        """
        xs = np.array(self.check_state(x), dtype=float, order="C")
        if not (math.isfinite(dt) and dt >= 0.0):
            raise ParameterError(f"dt must be finite and >= 0, got {dt!r}")
        if dt == 0.0:
            return xs, None
        kind, p, cxy, par = self._packed
        ww = _weights(self.spec, w)
        code = rolling_advance_kernel(xs, ww, float(dt), self.step(ww), kind, p, cxy, par,
                                      self.impacts)
        return xs, EVENTS[code]

    def step(self, w: np.ndarray | None = None) -> float:
        """Largest step [s] :meth:`advance` takes at weights ``w``: min(physics_dt_s,
        :func:`error_step`)."""
        tau = min(self._tau_surface, _coil_time_scale(self.spec, _weights(self.spec, w)))
        return min(self.spec.physics_dt_s, MAX_STEP_S, STEP_PER_TIME_SCALE * tau)

    def positions(self, x: np.ndarray) -> np.ndarray:
        """Centres (x, y, h) [m], shape (B, 3)."""
        x = np.atleast_2d(x)
        h = self.spec.surface.height(x[:, 0], x[:, 1])
        return np.column_stack([x[:, 0], x[:, 1], h])

    def velocities(self, x: np.ndarray) -> np.ndarray:
        """Centre velocities (vx, vy, vz) [m/s] with vz = grad h . (vx, vy), shape (B, 3)."""
        x = np.atleast_2d(x)
        g = self.spec.surface.gradient(x[:, 0], x[:, 1])
        vz = g[:, 0] * x[:, 2] + g[:, 1] * x[:, 3]
        return np.column_stack([x[:, 2], x[:, 3], vz])

    def spin(self, x: np.ndarray) -> np.ndarray:
        """Spin omega_n about the surface normal [rad/s], shape (B,)."""
        return np.atleast_2d(x)[:, 4].copy()

    def orientation(self, x: np.ndarray) -> np.ndarray:
        """Unit quaternions (w, x, y, z), body to world, shape (B, 4)."""
        return np.atleast_2d(x)[:, 5:9].copy()

    def angular_velocity(self, x: np.ndarray) -> np.ndarray:
        """World-frame angular velocity omega = omega_n n + (n x v)/r_b [rad/s], shape (B, 3)."""
        x = np.atleast_2d(x)
        n = self.spec.surface.normal(x[:, 0], x[:, 1])
        v = self.velocities(x)
        return x[:, 4:5] * n + np.cross(n, v) / self.spec.ball.radius_m

    def axial_momentum(self, x: np.ndarray) -> np.ndarray:
        """L = rho v_phi = x vy - y vx [m^2/s], the z angular momentum per unit mass, (B,)."""
        x = np.atleast_2d(x)
        return x[:, 0] * x[:, 3] - x[:, 1] * x[:, 2]

    def energy(self, x: np.ndarray, w: np.ndarray) -> np.ndarray:
        """(7/10) m |v|^2 + (1/5) m r_b^2 omega_n^2 - m g.r + U_coils(w) per ball [J], (B,)."""
        x = np.ascontiguousarray(self.check_state(x))
        kind, p, cxy, par = self._packed
        ww = _weights(self.spec, w)
        return np.array([_ball_energy(x[i], ww, kind, p, cxy, par) for i in range(x.shape[0])])


@dataclass(frozen=True, eq=False)
class EnsembleResult:
    """Many independent balls integrated at once by :func:`simulate_ensemble`.

    Attributes
    ----------
    t : ndarray, shape (S,)
        Sample times [s].
    states : ndarray, shape (S, N, 9)
        Rolling-model states at the sample times; a ball that left the surface
        stays at its last state on it.
    events : tuple of (str or None)
        Per ball: None, ``"left_surface"`` or ``"non_finite_state"``.
    t_event : ndarray, shape (N,)
        Time of the last state before the event [s] (NaN if none).
    energy0 : ndarray, shape (N,)
        Initial total energy [J].
    max_energy_error : ndarray, shape (N,)
        max over all steps of |E(t) - E(0)| [J] (meaningful without friction).
    step_s : float
        Integration step [s].
    """

    t: np.ndarray
    states: np.ndarray
    events: tuple
    t_event: np.ndarray
    energy0: np.ndarray
    max_energy_error: np.ndarray
    step_s: float

    @property
    def rel_energy_drift(self) -> np.ndarray:
        """max |E(t) - E(0)| / |E(0)| per ball [-] (inf where E(0) = 0)."""
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(self.energy0 != 0.0, self.max_energy_error / np.abs(self.energy0),
                            np.inf)

    def to_dict(self) -> dict:
        """Summary in SI units (not the sampled states)."""
        drift = self.rel_energy_drift
        return {"n_balls": int(self.states.shape[1]), "t_end_s": float(self.t[-1]),
                "step_s": self.step_s, "n_samples": int(self.t.size),
                "n_left_surface": sum(e == "left_surface" for e in self.events),
                "n_non_finite": sum(e == "non_finite_state" for e in self.events),
                "max_rel_energy_drift": float(np.max(drift)) if drift.size else 0.0,
                "max_energy_error_j": float(np.max(self.max_energy_error))
                if drift.size else 0.0}

    def plot(self, ax: Any = None, max_balls: int = 20) -> Any:
        """Top view of the sampled centre paths [mm] of up to ``max_balls`` balls.

        Draws into ``ax`` or, by default, into a new :class:`matplotlib.figure.Figure`
        (no pyplot, the backend untouched); returns the axes (``ax.figure`` to save).
        """
        if ax is None:
            from matplotlib.figure import Figure

            ax = Figure(figsize=(5, 5)).subplots()
        for i in range(min(max_balls, self.states.shape[1])):
            ax.plot(self.states[:, i, 0] * 1e3, self.states[:, i, 1] * 1e3, lw=0.7)
        ax.set_aspect("equal")
        ax.set_xlabel("x [mm]")
        ax.set_ylabel("y [mm]")
        return ax


def simulate_ensemble(spec: PlantSpec, x0: np.ndarray, t_end: float, dt: float | None = None,
                      w: np.ndarray | None = None, sample_dt: float | None = None
                      ) -> EnsembleResult:
    """Integrate N independent balls of the rolling model from ``x0`` (N, 9) to ``t_end`` [s].

    Parameters
    ----------
    spec : PlantSpec
        The plant (the balls do not interact).
    x0 : ndarray, shape (N, 9)
        Initial states (see :meth:`RollingModel.initial_state`).
    t_end : float
        Duration [s], > 0.
    dt : float, optional
        Step [s]; default :func:`error_step` (the ensemble is not a control
        loop, so ``spec.physics_dt_s`` does not bound it).  ``t_end`` is covered
        by equal steps no longer than it.
    w : ndarray, shape (K,), optional
        Constant coil weights (default all off).
    sample_dt : float, optional
        Sampling interval of the returned states [s] (rounded to whole steps);
        default: only the initial and the final state.
    """
    model = RollingModel(spec)
    x = np.ascontiguousarray(model.check_state(x0))
    t_end = float(t_end)
    if not (math.isfinite(t_end) and t_end > 0):
        raise ParameterError(f"t_end must be finite and > 0, got {t_end!r}")
    ww = _weights(spec, w)
    h = error_step(spec, ww) if dt is None else float(dt)
    if not (math.isfinite(h) and h > 0):
        raise ParameterError(f"dt must be finite and > 0, got {dt!r}")
    n_steps = int(substeps(t_end, h))
    step = t_end / n_steps
    if sample_dt is None:
        every = n_steps
    else:
        if not (math.isfinite(sample_dt) and sample_dt > 0):
            raise ParameterError(f"sample_dt must be finite and > 0, got {sample_dt!r}")
        every = max(1, int(round(sample_dt / step)))
    n_samples = n_steps // every + 1
    n = x.shape[0]
    samples = np.empty((n_samples, n, STATE_DIM))
    codes = np.zeros(n, dtype=np.int64)
    t_event = np.empty(n)
    e0 = np.empty(n)
    max_de = np.empty(n)
    rolling_ensemble_kernel(x, ww, (n_steps, step, every), model._packed,
                            samples, codes, t_event, e0, max_de)
    return EnsembleResult(t=np.arange(n_samples) * every * step, states=samples,
                          events=tuple(EVENTS[int(c)] for c in codes), t_event=t_event,
                          energy0=e0, max_energy_error=max_de, step_s=step)
