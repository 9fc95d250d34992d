"""State estimation between camera frames (Sec 5.4).

All estimators run at the control rate (270 Hz), receive the camera's delayed
measurements in coil diameters and the force the feedback linearisation
believes it applied, and return the state estimate per ball in SI units,
``[x, y, vx, vy]`` (m, m/s).  One base class, one class per strategy:

* :class:`HeldMeasurement` -- no model: the last measurement, velocity by
  differences of frames;
* :class:`LinearObserver` -- the prediction observer of Eq. 5.5 on the
  double-integrator model of Eq. 5.1, gain by pole placement (Eq. 5.7);
* :class:`ResetEstimator` -- the periodically reset model of Eq. 5.8;
* :class:`DelayCompensatingPredictor` -- beyond the thesis (which left the
  camera delay uncompensated, Sec 5.4.3): a Kalman filter on the delayed time
  axis (each frame corrects the estimate at its *capture* instant) followed by
  a prediction over the delay with the stored inputs, using a model that also
  knows friction and the slopes' gravity.

Call contract: ``update(tick, measurement, applied_force)`` once per control
tick k = 0, 1, ...; ``applied_force`` (B, 2) [N] is the model force of the
activations that were held during tick k-1 (zeros at k = 0); ``measurement``
is what the camera delivered at tick k, or None.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numba as nb
import numpy as np

from magman.camera import Measurement
from magman.params import ParameterError, check_positive
from magman.registry import Registry
from magman.surface import SurfaceOfRevolution, surface_local


def double_integrator(dt: float, inertance: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold discretisation of one axis of Eq. 5.1 (Eq. 5.4).

    Returns
    -------
    phi : ndarray (2, 2)
        [[1, dt], [0, 1]].
    gamma : ndarray (2,)
        [dt^2/2, dt] / inertance  [m/N, m/(N s)].
    """
    return np.array([[1.0, dt], [0.0, 1.0]]), np.array([0.5 * dt * dt, dt]) / inertance


def observer_gain(poles: tuple[complex, complex], dt: float, pitch_m: float) -> np.ndarray:
    """Output-injection gain L (2,) placing the eigenvalues of Phi - L C (Eq. 5.6).

    Parameters
    ----------
    poles : pair of complex
        Desired observer eigenvalues (a conjugate pair or two reals), inside the unit circle.
    dt : float
        Observer period [s].
    pitch_m : float
        Coil diameter d_c [m]; the output is C x = x / d_c (Eq. 5.2), so L is in
        [m per coil diameter, m/s per coil diameter].
    """
    p = np.asarray(poles, dtype=complex)
    if p.shape != (2,) or np.any(np.abs(p) >= 1.0):
        raise ParameterError(f"observer poles must be two values inside the unit circle, "
                             f"got {poles!r}")
    phi, _ = double_integrator(dt, 1.0)
    c = np.array([[1.0 / pitch_m, 0.0]])
    import scipy.signal  # here, not at import: 0.3 s that most runs do not need

    res = scipy.signal.place_poles(phi.T, c.T, p)
    return np.real(res.gain_matrix).ravel()


def observer_eigenvalues(gain: np.ndarray, dt: float, pitch_m: float) -> np.ndarray:
    """Eigenvalues of Phi - L C for a gain L (2,) (sorted by imaginary part)."""
    phi, _ = double_integrator(dt, 1.0)
    c = np.array([[1.0 / pitch_m, 0.0]])
    ev = np.linalg.eigvals(phi - np.outer(gain, c))
    return ev[np.argsort(ev.imag)]


@nb.njit(cache=True)
def model_steps_kernel(pos: np.ndarray, vel: np.ndarray, forces: np.ndarray, dt: float,
                       inertance: float, friction_b: float, use_slopes: bool, kind: int,
                       p: np.ndarray, k_grav: float) -> None:
    """Advance pos/vel (B, 2) in place through ``forces`` (n, B, 2), one tick each.

    Each tick holds the force: exact for the double integrator of Eq. 5.1; the
    friction and slope terms are evaluated at the tick's start.
    """
    for k in range(forces.shape[0]):
        for b in range(pos.shape[0]):
            ax = (forces[k, b, 0] - friction_b * vel[b, 0]) / inertance
            ay = (forces[k, b, 1] - friction_b * vel[b, 1]) / inertance
            if use_slopes:
                _, hx, hy, _, _, _ = surface_local(kind, p, pos[b, 0], pos[b, 1])
                # Simplified model on z = h: gravity's share along the slope; the
                # curvature terms are second order in the small speeds on the slopes.
                q = k_grav / (1.0 + hx * hx + hy * hy)
                ax -= q * hx
                ay -= q * hy
            pos[b, 0] += dt * vel[b, 0] + 0.5 * dt * dt * ax
            pos[b, 1] += dt * vel[b, 1] + 0.5 * dt * dt * ay
            vel[b, 0] += dt * ax
            vel[b, 1] += dt * ay


@dataclass(frozen=True, eq=False)
class EstimatorModel:
    """The motion model the estimators believe in (controller side, SI units).

    Attributes
    ----------
    dt : float
        Control period [s].
    pitch_m : float
        Coil diameter d_c [m] (measurement units).
    inertance_kg : float
        7/5 m [kg].
    friction_b : float
        Viscous friction the model assumes [kg/s] (0: the thesis's Eq. 5.1).
    surface : SurfaceOfRevolution or None
        Centre surface whose slope gravity the model includes (None: flat, Eq. 5.1).
    mass_kg, gravity_m_s2 : float
        For the slope gravity.
    """

    dt: float
    pitch_m: float
    inertance_kg: float
    friction_b: float = 0.0
    surface: SurfaceOfRevolution | None = None
    mass_kg: float = 0.0
    gravity_m_s2: float = 9.81

    def steps(self, pos: np.ndarray, vel: np.ndarray, forces: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray]:
        """Advance balls at pos/vel (B, 2) through held forces (n, B, 2) [N], one tick each."""
        pos = np.array(pos, dtype=float)
        vel = np.array(vel, dtype=float)
        s = self.surface
        model_steps_kernel(pos, vel, np.ascontiguousarray(forces, dtype=float), self.dt,
                           self.inertance_kg, self.friction_b, s is not None,
                           0 if s is None else s.kind, _NO_PARAMS if s is None else s.params,
                           self.mass_kg * self.gravity_m_s2 / self.inertance_kg)
        return pos, vel

    def step(self, pos: np.ndarray, vel: np.ndarray, force: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray]:
        """One control period with the force (B, 2) held."""
        return self.steps(pos, vel, np.asarray(force, dtype=float)[None])


_NO_PARAMS = np.zeros(0)


class Estimator(ABC):
    """A state estimator at the control rate (see the module docstring for the contract)."""

    name = "abstract"

    def __init__(self, model: EstimatorModel) -> None:
        self.model = model
        self.n_balls = 0

    @abstractmethod
    def reset(self, positions: np.ndarray, velocities: np.ndarray | None = None) -> None:
        """Start from positions (B, 2) [m] (and velocities, default zero)."""

    @abstractmethod
    def update(self, tick: int, measurement: Measurement | None,
               applied_force: np.ndarray) -> np.ndarray:
        """Advance to control tick ``tick``; return the estimate (B, 4) [x, y, vx, vy]."""

    def _measured(self, measurement: Measurement) -> np.ndarray:
        return np.asarray(measurement.positions_dc, dtype=float) * self.model.pitch_m


class HeldMeasurement(Estimator):
    """No model: the newest measurement, velocity from the last two frames."""

    name = "none"

    def reset(self, positions: np.ndarray, velocities: np.ndarray | None = None) -> None:
        """Start at ``positions`` (B, 2) [m]."""
        self.pos = np.array(positions, dtype=float)
        self.vel = np.zeros_like(self.pos) if velocities is None else np.array(velocities)
        self.last_tick: int | None = None

    def update(self, tick: int, measurement: Measurement | None,
               applied_force: np.ndarray) -> np.ndarray:
        """Return the held measurement and the frame-difference velocity."""
        if measurement is not None:
            y = self._measured(measurement)
            ok = np.all(np.isfinite(y), axis=1)
            if self.last_tick is not None:
                dt = (measurement.capture_tick - self.last_tick) * self.model.dt
                if dt > 0:
                    self.vel[ok] = (y[ok] - self.pos[ok]) / dt
            self.pos[ok] = y[ok]
            self.last_tick = measurement.capture_tick
        return np.hstack([self.pos, self.vel])


class LinearObserver(Estimator):
    """Prediction observer of Eq. 5.5: x(k+1) = Phi x(k) + Gamma tau(k) + L (y(k) - C x(k)).

    Parameters
    ----------
    model : EstimatorModel
        Usually the thesis's: no friction, no slopes.
    gain : ndarray (2,)
        L per axis [m/d_c, m/(s d_c)]; default: poles 0.9 +- 0.05i (Eq. 5.7).
    """

    name = "observer"

    def __init__(self, model: EstimatorModel, gain: np.ndarray | None = None) -> None:
        super().__init__(model)
        self.gain = (observer_gain((0.9 + 0.05j, 0.9 - 0.05j), model.dt, model.pitch_m)
                     if gain is None else np.asarray(gain, dtype=float))

    def reset(self, positions: np.ndarray, velocities: np.ndarray | None = None) -> None:
        """Start at ``positions`` (B, 2) [m]."""
        self.pos = np.array(positions, dtype=float)
        self.vel = np.zeros_like(self.pos) if velocities is None else np.array(velocities)
        self.y_held: np.ndarray | None = None  # the held measurement [d_c]
        self._started = False

    def update(self, tick: int, measurement: Measurement | None,
               applied_force: np.ndarray) -> np.ndarray:
        """One step of Eq. 5.5 with the measurement held during the previous tick."""
        if self._started:
            innov = np.zeros_like(self.pos)
            if self.y_held is not None:
                innov = self.y_held - self.pos / self.model.pitch_m
                innov[~np.isfinite(innov)] = 0.0
            pos, vel = self.model.step(self.pos, self.vel, applied_force)
            self.pos = pos + self.gain[0] * innov
            self.vel = vel + self.gain[1] * innov
        self._started = True
        if measurement is not None:
            y = np.asarray(measurement.positions_dc, dtype=float)
            if self.y_held is None:
                self.y_held = y.copy()
            ok = np.all(np.isfinite(y), axis=1)
            self.y_held[ok] = y[ok]
            self.y_held[~ok] = np.nan
        return np.hstack([self.pos, self.vel])


class ResetEstimator(Estimator):
    """Periodically reset model of Eq. 5.8, with a :class:`LinearObserver` for the velocity."""

    name = "reset"

    def __init__(self, model: EstimatorModel, gain: np.ndarray | None = None) -> None:
        super().__init__(model)
        self.observer = LinearObserver(model, gain)

    def reset(self, positions: np.ndarray, velocities: np.ndarray | None = None) -> None:
        """Start at ``positions`` (B, 2) [m]."""
        self.observer.reset(positions, velocities)
        self.pos = np.array(positions, dtype=float)
        self.vel = np.zeros_like(self.pos) if velocities is None else np.array(velocities)
        self._started = False

    def update(self, tick: int, measurement: Measurement | None,
               applied_force: np.ndarray) -> np.ndarray:
        """Simulate the model; on a new frame reset to (measured position, observer velocity)."""
        obs = self.observer.update(tick, measurement, applied_force)
        if self._started:
            self.pos, self.vel = self.model.step(self.pos, self.vel, applied_force)
        self._started = True
        if measurement is not None:
            y = self._measured(measurement)
            ok = np.all(np.isfinite(y), axis=1)
            self.pos[ok] = y[ok]
            self.vel[ok] = obs[ok, 2:]
        return np.hstack([self.pos, self.vel])


class DelayCompensatingPredictor(Estimator):
    """Kalman filter at each frame's capture instant plus prediction over the camera delay.

    Each frame corrects the estimate of the state *when it was taken*; the
    current state is then predicted forward through the forces applied since,
    which the estimator stores.  With the camera's one-period delay this removes
    the 22 ms lag that the thesis's estimators keep.

    Parameters
    ----------
    model : EstimatorModel
        Model with friction and slopes (recommended).
    measurement_std_m : float
        Camera noise per axis [m] (R of the filter); floored at 0.05 mm.
    force_std_n : float
        Standard deviation of the unmodelled force per control tick [N] (Q):
        the tilt, friction and linearisation errors.
    force_rel_std : float
        Relative standard deviation of the coil force model [-] (the coil
        coefficient is uncertain by some 10-20 %): the process noise of a tick
        grows with the force applied in it, so that the filter trusts the
        measurements more while the coils push hard.
    """

    name = "predictor"

    def __init__(self, model: EstimatorModel, measurement_std_m: float = 3e-4,
                 force_std_n: float = 0.02, force_rel_std: float = 0.2) -> None:
        super().__init__(model)
        self.r = max(check_positive("measurement_std_m", measurement_std_m, True), 5e-5) ** 2
        self.force_var = check_positive("force_std_n", force_std_n) ** 2
        self.rel_var = check_positive("force_rel_std", force_rel_std, True) ** 2
        dt = model.dt
        # White acceleration noise held over each control tick: Q = g g^T s_a^2.
        g = np.array([0.5 * dt * dt, dt]) / model.inertance_kg
        self.q_unit = np.outer(g, g)
        self.phi_tick = np.array([[1.0, dt], [0.0, 1.0]])

    def reset(self, positions: np.ndarray, velocities: np.ndarray | None = None) -> None:
        """Start at ``positions`` (B, 2) [m] with a wide prior on the velocity."""
        self.pos = np.array(positions, dtype=float)
        self.vel = np.zeros_like(self.pos) if velocities is None else np.array(velocities)
        self.z_pos = self.pos.copy()
        self.z_vel = self.vel.copy()
        self.z_tick: int | None = None
        self.p = np.diag([self.r, 0.5**2])  # shared by every ball and axis
        self.forces: dict[int, np.ndarray] = {}

    def _propagate(self, pos: np.ndarray, vel: np.ndarray, start: int, stop: int
                   ) -> tuple[np.ndarray, np.ndarray]:
        if stop <= start:
            return pos.copy(), vel.copy()
        zero = np.zeros_like(pos)
        forces = np.stack([self.forces.get(k, zero) for k in range(start, stop)])
        return self.model.steps(pos, vel, forces)

    def update(self, tick: int, measurement: Measurement | None,
               applied_force: np.ndarray) -> np.ndarray:
        """Store the last force; on a frame, correct at its capture tick and predict to now."""
        if tick > 0:
            self.forces[tick - 1] = np.array(applied_force, dtype=float)
        if measurement is None:
            if tick > 0:
                self.pos, self.vel = self.model.step(self.pos, self.vel, self.forces[tick - 1])
            return np.hstack([self.pos, self.vel])
        c = measurement.capture_tick
        y = self._measured(measurement)
        ok = np.all(np.isfinite(y), axis=1)
        if self.z_tick is None:
            self.z_pos[ok] = y[ok]
            self.z_tick = c
        else:
            self.z_pos, self.z_vel = self._propagate(self.z_pos, self.z_vel, self.z_tick, c)
            zero = np.zeros(1)
            for k in range(self.z_tick, c):
                f2 = float(np.max(np.sum(self.forces.get(k, zero) ** 2, axis=-1)))
                q = self.q_unit * (self.force_var + self.rel_var * f2)
                self.p = self.phi_tick @ self.p @ self.phi_tick.T + q
            self.z_tick = c
            k_gain = self.p[:, 0] / (self.p[0, 0] + self.r)
            innov = y - self.z_pos
            innov[~ok] = 0.0
            self.z_pos = self.z_pos + k_gain[0] * innov
            self.z_vel = self.z_vel + k_gain[1] * innov
            self.p = self.p - np.outer(k_gain, self.p[0, :])
        self.pos, self.vel = self._propagate(self.z_pos, self.z_vel, c, tick)
        for k in [k for k in self.forces if k < c]:
            del self.forces[k]
        return np.hstack([self.pos, self.vel])


ESTIMATORS = Registry("estimator", "magman.estimators", {
    "none": HeldMeasurement, "observer": LinearObserver, "reset": ResetEstimator,
    "predictor": DelayCompensatingPredictor})
"""Estimator classes by scenario name: built-ins, registered, entry points."""
