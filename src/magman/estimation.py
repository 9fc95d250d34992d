"""State estimation between camera frames (Sec 5.4).

All estimators run at the control rate (270 Hz), receive the camera's delayed
measurements (:class:`magman.measurement.Measurement`, metres, capture and
delivery times in seconds) and the force the feedback linearisation believes
it applied, and return the state estimate per ball in SI units,
``[x, y, vx, vy]`` (m, m/s).  Time is in seconds throughout, never in ticks:
a real camera does not know the control rate.  One base class, one class per strategy:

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

Call contract: ``reset(positions, velocities=None, t_s=0.0)`` states the
balls' state at time ``t_s``; then ``update(t_s, measurements, applied_force)``
once per control tick, at increasing ``t_s``: ``applied_force`` (B, 2) [N] is
the model force held since the previous call (ignored on the first call after
a reset), ``measurements`` the frames accepted since the previous call, oldest
capture first (the :class:`magman.supervisor.Supervisor` gates them).  Only
the predictor uses the *measured* age of each frame (``t_s - capture_s``); the
thesis's estimators (observer, reset) are the fixed-rate designs of Sec 5.4
and keep its uncompensated delay, by design.

Intervals that are a whole number of control periods (to 1e-9 of a period) are
stepped with exactly the control period, so that a simulation whose clock is
``k * dt`` computes what the tick-indexed loop computed.
"""

from __future__ import annotations

import functools
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TypeVar

import numba as nb
import numpy as np

from magman.measurement import Measurement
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


@nb.njit(cache=True, inline="always")
def model_steps_kernel(pos: np.ndarray, vel: np.ndarray, forces: np.ndarray, dts: np.ndarray,
                       inertance: float, friction_b: float, use_slopes: bool, kind: int,
                       p: np.ndarray, k_grav: float) -> None:
    """Advance pos/vel (B, 2) in place through ``forces`` (n, B, 2), held for ``dts`` (n,) [s].

    Each step holds the force: exact for the double integrator of Eq. 5.1; the
    friction and slope terms are evaluated at the step's start.
    """
    for k in range(forces.shape[0]):
        dt = dts[k]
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


def snap_interval(interval_s: float, dt: float) -> float:
    """``interval_s`` rounded to a whole number of periods ``dt`` if within 1e-9 dt of one.

    Clock times ``k * dt`` differ by ``(k1 - k0) * dt`` only up to rounding; the
    snapped value is exactly ``n * dt``, what a tick-counting loop would use.
    """
    n = round(interval_s / dt)
    if n >= 0 and abs(interval_s - n * dt) <= 1e-9 * dt:
        return n * dt
    return interval_s


def split_interval(interval_s: float, dt: float) -> np.ndarray:
    """Steps covering ``interval_s`` [s]: whole control periods ``dt``, then the remainder."""
    iv = snap_interval(interval_s, dt)
    if iv <= 0:
        return np.zeros(0)
    n = int(iv // dt)
    rest = iv - n * dt
    if rest <= 1e-9 * dt:
        rest = 0.0
    steps = np.full(n + (1 if rest > 0 else 0), dt)
    if rest > 0:
        steps[-1] = rest
    return steps


@nb.njit(cache=True)
def covariance_steps_kernel(p: np.ndarray, dts: np.ndarray, f2: np.ndarray, inertance: float,
                            force_var: float, rel_var: float) -> np.ndarray:
    """P <- Phi P Phi^T + Q over held pieces of durations ``dts`` [s] (the predictor's Q).

    Phi = [[1, d], [0, 1]] and Q = g g^T (force_var + rel_var f2) with
    g = (d^2/2, d) / inertance, written out for the 2 x 2 case (the matrix
    products of numpy on 2 x 2 arrays cost more in call overhead than in arithmetic).
    """
    p00, p01, p10, p11 = p[0, 0], p[0, 1], p[1, 0], p[1, 1]
    for i in range(dts.shape[0]):
        d = dts[i]
        g0 = 0.5 * d * d / inertance
        g1 = d / inertance
        s = force_var + rel_var * f2[i]
        m00 = p00 + d * p10  # (Phi P)
        m01 = p01 + d * p11
        p00 = m00 + d * m01 + g0 * g0 * s  # (Phi P) Phi^T + Q
        p01 = m01 + g0 * g1 * s
        p10 = p10 + d * p11 + g1 * g0 * s
        p11 = p11 + g1 * g1 * s
    out = np.empty((2, 2))
    out[0, 0], out[0, 1], out[1, 0], out[1, 1] = p00, p01, p10, p11
    return out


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

    @functools.cached_property
    def _one_period(self) -> np.ndarray:
        return np.full(1, self.dt)

    @functools.cached_property
    def _kernel_consts(self) -> tuple:
        # the model's constant arguments of model_steps_kernel, built once
        s = self.surface
        return (self.inertance_kg, self.friction_b, s is not None, 0 if s is None else s.kind,
                _NO_PARAMS if s is None else s.params,
                self.mass_kg * self.gravity_m_s2 / self.inertance_kg)

    def steps(self, pos: np.ndarray, vel: np.ndarray, forces: np.ndarray,
              dts: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Advance balls at pos/vel (B, 2) through held forces (n, B, 2) [N].

        Each force is held for ``dts[i]`` [s] (default: one control period each).
        """
        pos = np.array(pos, dtype=float)
        vel = np.array(vel, dtype=float)
        forces = np.ascontiguousarray(forces, dtype=float)
        if dts is None:
            dts = self._one_period if forces.shape[0] == 1 else np.full(forces.shape[0], self.dt)
        else:
            dts = np.ascontiguousarray(dts, dtype=float)
        model_steps_kernel(pos, vel, forces, dts, *self._kernel_consts)
        return pos, vel

    def step(self, pos: np.ndarray, vel: np.ndarray, force: np.ndarray,
             interval_s: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Hold the force (B, 2) for ``interval_s`` [s] (default one control period)."""
        if interval_s is None or interval_s == self.dt:
            return self.steps(pos, vel, np.asarray(force, dtype=float)[None])
        steps = split_interval(interval_s, self.dt)
        f = np.broadcast_to(np.asarray(force, dtype=float), (steps.size,) + np.shape(force))
        return self.steps(pos, vel, f, steps)


_NO_PARAMS = np.zeros(0)


class Estimator(ABC):
    """A state estimator at the control rate (see the module docstring for the contract)."""

    name = "abstract"

    def __init__(self, model: EstimatorModel) -> None:
        self.model = model
        self.n_balls = 0

    @abstractmethod
    def reset(self, positions: np.ndarray, velocities: np.ndarray | None = None,
              t_s: float = 0.0) -> None:
        """Start from positions (B, 2) [m] (and velocities, default zero) at time ``t_s``."""

    @abstractmethod
    def update(self, t_s: float, measurements: Sequence[Measurement],
               applied_force: np.ndarray) -> np.ndarray:
        """Advance to time ``t_s`` [s]; return the estimate (B, 4) [x, y, vx, vy]."""

    def _elapsed(self, t_s: float) -> float:
        """Time since the previous call (snapped to whole periods), and remember ``t_s``."""
        dt = snap_interval(t_s - self.t_last, self.model.dt)
        self.t_last = t_s
        return dt

    def estimate(self) -> np.ndarray:
        """The current estimate (B, 4) without advancing."""
        return np.concatenate((self.pos, self.vel), axis=1)


class HeldMeasurement(Estimator):
    """No model: the newest measurement, velocity from the last two frames."""

    name = "none"

    def reset(self, positions: np.ndarray, velocities: np.ndarray | None = None,
              t_s: float = 0.0) -> None:
        """Start at ``positions`` (B, 2) [m]."""
        self.pos = np.array(positions, dtype=float)
        self.vel = np.zeros_like(self.pos) if velocities is None else np.array(velocities)
        self.last_capture: float | None = None
        self.t_last = t_s

    def update(self, t_s: float, measurements: Sequence[Measurement],
               applied_force: np.ndarray) -> np.ndarray:
        """Return the held measurement and the frame-difference velocity."""
        self.t_last = t_s
        for m in measurements:
            y = np.asarray(m.positions_m, dtype=float)
            ok = np.all(np.isfinite(y), axis=1)
            if self.last_capture is not None:
                dt = snap_interval(m.capture_s - self.last_capture, self.model.dt)
                if dt > 0:
                    self.vel[ok] = (y[ok] - self.pos[ok]) / dt
            self.pos[ok] = y[ok]
            self.last_capture = m.capture_s
        return np.concatenate((self.pos, self.vel), axis=1)


class LinearObserver(Estimator):
    """Prediction observer of Eq. 5.5: x(k+1) = Phi x(k) + Gamma tau(k) + L (y(k) - C x(k)).

    The output injection uses the newest frame, held between frames, as the
    thesis did; the gain is designed for the control period, and a step of
    another length (a late tick in the runtime) propagates the model over that
    length with the same injection.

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

    def reset(self, positions: np.ndarray, velocities: np.ndarray | None = None,
              t_s: float = 0.0) -> None:
        """Start at ``positions`` (B, 2) [m]."""
        self.pos = np.array(positions, dtype=float)
        self.vel = np.zeros_like(self.pos) if velocities is None else np.array(velocities)
        self.y_held: np.ndarray | None = None  # the held measurement [d_c]
        self.t_last = t_s

    def update(self, t_s: float, measurements: Sequence[Measurement],
               applied_force: np.ndarray) -> np.ndarray:
        """One step of Eq. 5.5 with the measurement held during the previous tick."""
        elapsed = self._elapsed(t_s)
        if elapsed > 0:
            innov = np.zeros_like(self.pos)
            if self.y_held is not None:
                innov = self.y_held - self.pos / self.model.pitch_m
                innov[~np.isfinite(innov)] = 0.0
            pos, vel = self.model.step(self.pos, self.vel, applied_force, elapsed)
            self.pos = pos + self.gain[0] * innov
            self.vel = vel + self.gain[1] * innov
        for m in measurements:
            y = np.asarray(m.positions_m, dtype=float) / self.model.pitch_m
            if self.y_held is None:
                self.y_held = y.copy()
            ok = np.all(np.isfinite(y), axis=1)
            self.y_held[ok] = y[ok]
            self.y_held[~ok] = np.nan
        return np.concatenate((self.pos, self.vel), axis=1)


class ResetEstimator(Estimator):
    """Periodically reset model of Eq. 5.8, with a :class:`LinearObserver` for the velocity."""

    name = "reset"

    def __init__(self, model: EstimatorModel, gain: np.ndarray | None = None) -> None:
        super().__init__(model)
        self.observer = LinearObserver(model, gain)

    def reset(self, positions: np.ndarray, velocities: np.ndarray | None = None,
              t_s: float = 0.0) -> None:
        """Start at ``positions`` (B, 2) [m]."""
        self.observer.reset(positions, velocities, t_s)
        self.pos = np.array(positions, dtype=float)
        self.vel = np.zeros_like(self.pos) if velocities is None else np.array(velocities)
        self.t_last = t_s

    def update(self, t_s: float, measurements: Sequence[Measurement],
               applied_force: np.ndarray) -> np.ndarray:
        """Simulate the model; on a new frame reset to (measured position, observer velocity)."""
        obs = self.observer.update(t_s, measurements, applied_force)
        elapsed = self._elapsed(t_s)
        if elapsed > 0:
            self.pos, self.vel = self.model.step(self.pos, self.vel, applied_force, elapsed)
        for m in measurements:
            y = np.asarray(m.positions_m, dtype=float)
            ok = np.all(np.isfinite(y), axis=1)
            self.pos[ok] = y[ok]
            self.vel[ok] = obs[ok, 2:]
        return np.concatenate((self.pos, self.vel), axis=1)


class DelayCompensatingPredictor(Estimator):
    """Kalman filter at each frame's capture instant plus prediction over its measured age.

    Each frame corrects the estimate of the state *when it was taken*
    (``capture_s``); the current state is then predicted forward through the
    forces applied since, which the estimator stores with their times.  The
    prediction covers the frame's measured age, whatever it is (the camera
    model's whole periods, a real camera's jittering latency), not an assumed
    one frame; with the camera's one-period delay this removes the 22 ms lag
    that the thesis's estimators keep.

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
        self.phi_tick, self.q_unit = self._transition(model.dt)
        self.max_segments = int(np.ceil(1.0 / model.dt))  # one second of forces

    def _transition(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        # White acceleration noise held over the step: Q = g g^T s_a^2.
        g = np.array([0.5 * dt * dt, dt]) / self.model.inertance_kg
        return np.array([[1.0, dt], [0.0, 1.0]]), np.outer(g, g)

    def reset(self, positions: np.ndarray, velocities: np.ndarray | None = None,
              t_s: float = 0.0) -> None:
        """Start at ``positions`` (B, 2) [m] with a wide prior on the velocity."""
        self.pos = np.array(positions, dtype=float)
        self.vel = np.zeros_like(self.pos) if velocities is None else np.array(velocities)
        self.z_pos = self.pos.copy()
        self.z_vel = self.vel.copy()
        self.z_t: float | None = None  # time of the filtered state (a capture instant)
        self.p = np.diag([self.r, 0.5**2])  # shared by every ball and axis
        # Forces held over [start, start + length): (start_s, length_s, force (B, 2)).
        self.segments: list[tuple[float, float, np.ndarray]] = []
        self.t_last = t_s

    def _pieces(self, a: float, b: float) -> tuple[np.ndarray, np.ndarray]:
        """Forces (n, B, 2) and durations (n,) covering [a, b) (zero force where none stored)."""
        forces, dts = [], []
        zero = np.zeros_like(self.pos)
        t = a
        dt = self.model.dt
        for start, length, f in self.segments:
            end = start + length
            if end <= t:
                continue
            if start >= b:
                break
            if start > t:  # a gap in the record: nothing was applied
                gap = snap_interval(start - t, dt)
                if gap > 0:
                    forces.append(zero)
                    dts.append(gap)
                t = start
            stop = min(end, b)
            piece = length if (t == start and stop == end) else snap_interval(stop - t, dt)
            if piece > 0:
                forces.append(f)
                dts.append(piece)
            t = stop
        if t < b and snap_interval(b - t, dt) > 0:
            forces.append(zero)
            dts.append(snap_interval(b - t, dt))
        # np.array of equal-shape float arrays is np.stack's result in one C call
        return (np.array(forces, dtype=float) if forces else np.zeros((0,) + zero.shape)), \
            np.array(dts)

    def _propagate(self, pos: np.ndarray, vel: np.ndarray, a: float, b: float
                   ) -> tuple[np.ndarray, np.ndarray]:
        if b <= a:
            return pos.copy(), vel.copy()
        forces, dts = self._pieces(a, b)
        return self.model.steps(pos, vel, forces, dts)

    def update(self, t_s: float, measurements: Sequence[Measurement],
               applied_force: np.ndarray) -> np.ndarray:
        """Store the last force; on frames, correct at their capture times and predict to now."""
        t_prev = self.t_last
        elapsed = self._elapsed(t_s)
        if elapsed > 0:
            self.segments.append((t_prev, elapsed, np.array(applied_force, dtype=float)))
        if not measurements:
            if elapsed > 0:
                self.pos, self.vel = self.model.step(self.pos, self.vel,
                                                     self.segments[-1][2], elapsed)
            if len(self.segments) > self.max_segments:
                # Frames older than this are refused anyway (the supervisor's
                # max_frame_age_s is far shorter): bounded memory without frames.
                del self.segments[: len(self.segments) - self.max_segments]
            return np.concatenate((self.pos, self.vel), axis=1)
        for m in measurements:
            self._correct(m)
        c = self.z_t
        self.pos, self.vel = self._propagate(self.z_pos, self.z_vel, c, t_s)
        # forget the forces before the newest capture (no frame can correct before it)
        self.segments = [s for s in self.segments if s[0] + s[1] > c]
        return np.concatenate((self.pos, self.vel), axis=1)

    def _correct(self, m: Measurement) -> None:
        c = float(m.capture_s)
        y = np.asarray(m.positions_m, dtype=float)
        ok = np.all(np.isfinite(y), axis=1)
        if self.z_t is None:
            self.z_pos[ok] = y[ok]
            self.z_t = c
            return
        if c < self.z_t:  # older than the filtered state: nothing to learn from it
            return
        forces, dts = self._pieces(self.z_t, c) if c > self.z_t else (np.zeros(0), np.zeros(0))
        if forces.size:
            self.z_pos, self.z_vel = self.model.steps(self.z_pos, self.z_vel, forces, dts)
            f2 = np.max(forces[..., 0] ** 2 + forces[..., 1] ** 2, axis=-1)
            self.p = covariance_steps_kernel(self.p, dts, f2, self.model.inertance_kg,
                                             self.force_var, self.rel_var)
        self.z_t = c
        k_gain = self.p[:, 0] / (self.p[0, 0] + self.r)
        innov = y - self.z_pos
        innov[~ok] = 0.0
        self.z_pos = self.z_pos + k_gain[0] * innov
        self.z_vel = self.z_vel + k_gain[1] * innov
        self.p = self.p - k_gain[:, None] * self.p[0, :]  # np.outer's product, one call


ESTIMATORS = Registry("estimator", "magman.estimators", {
    "none": HeldMeasurement, "observer": LinearObserver, "reset": ResetEstimator,
    "predictor": DelayCompensatingPredictor}, base=Estimator)
"""Estimator classes by scenario name: built-ins, registered, entry points."""


_E = TypeVar("_E", bound=type)


def register_estimator(cls: _E, name: str | None = None) -> _E:
    """Make an :class:`~magman.estimation.Estimator` subclass available to scenarios.

    Usable as a decorator.  ``name`` defaults to ``cls.name``, the value of
    ``[estimator] kind`` that selects it; the loop constructs it as ``cls(model)``.
    """
    return ESTIMATORS.register(cls, name)
