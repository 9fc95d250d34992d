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

import numpy as np

from magman.estimator_kernels import (
    held_update,
    model_hold_kernel,
    model_steps_kernel,
    observer_update,
    predictor_kernel,
    reset_update,
)
from magman.layouts import FP, FS, IP, IS
from magman.measurement import Measurement
from magman.params import ParameterError, check_positive
from magman.registry import Registry
from magman.surface import SurfaceOfRevolution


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


def frames(measurements: Sequence[Measurement], n_balls: int) -> tuple[np.ndarray, np.ndarray]:
    """The frames (n, B, 2) [m] and their capture times (n, 1) [s], for the compiled updates."""
    if not measurements:
        return np.zeros((0, n_balls, 2)), np.zeros((0, 1))
    return np.array([m.positions_m for m in measurements], dtype=float).reshape(-1, n_balls, 2), \
        np.array([[m.capture_s] for m in measurements], dtype=float)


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

    @functools.cached_property
    def kernel_args(self) -> tuple:
        """``em`` of the compiled steps: dt, then :func:`model_steps_kernel`'s constants."""
        return (self.dt,) + self._kernel_consts

    def step(self, pos: np.ndarray, vel: np.ndarray, force: np.ndarray,
             interval_s: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Hold the force (B, 2) for ``interval_s`` [s] (default one control period)."""
        pos = np.array(pos, dtype=float)
        vel = np.array(vel, dtype=float)
        f = np.ascontiguousarray(np.broadcast_to(np.asarray(force, dtype=float), pos.shape))
        model_hold_kernel(pos, vel, f[None], np.empty(1),
                          self.dt if interval_s is None else float(interval_s), self.kernel_args)
        return pos, vel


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
        """Return the held measurement and the frame-difference velocity (:func:`held_update`)."""
        self.t_last = t_s
        ys, caps = frames(measurements, self.pos.shape[0])
        last = (self.last_capture is not None,
                0.0 if self.last_capture is None else float(self.last_capture))
        has, c = held_update(self.pos, self.vel, last, ys, caps, ys.shape[0], self.model.dt)
        self.last_capture = c if has else None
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
        self._y_held = np.zeros_like(self.pos)  # the held measurement [d_c]
        self._has_y = False
        self.t_last = t_s

    @property
    def y_held(self) -> np.ndarray | None:
        """The held measurement [d_c] (NaN for a ball the newest frame missed), or None."""
        return self._y_held if self._has_y else None

    def _update(self, elapsed: float, ys: np.ndarray, applied_force: np.ndarray) -> None:
        f = np.ascontiguousarray(np.broadcast_to(np.asarray(applied_force, dtype=float),
                                                 self.pos.shape))
        self._has_y = observer_update((self.pos, self.vel, self._y_held, np.empty_like(self.pos),
                                       np.empty(1)), self._has_y, elapsed, f[None], ys,
                                      ys.shape[0], self.model.kernel_args,
                                      (float(self.gain[0]), float(self.gain[1]),
                                       self.model.pitch_m))

    def update(self, t_s: float, measurements: Sequence[Measurement],
               applied_force: np.ndarray) -> np.ndarray:
        """One step of Eq. 5.5 with the measurement held during the previous tick."""
        elapsed = self._elapsed(t_s)
        self._update(elapsed, frames(measurements, self.pos.shape[0])[0], applied_force)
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
        ys = frames(measurements, self.pos.shape[0])[0]
        self.observer._update(self.observer._elapsed(t_s), ys, applied_force)
        f = np.ascontiguousarray(np.broadcast_to(np.asarray(applied_force, dtype=float),
                                                 self.pos.shape))
        reset_update(self.pos, self.vel, self.observer.vel, self._elapsed(t_s), f[None],
                     np.empty(1), ys, ys.shape[0], self.model.kernel_args)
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
        m = self.model
        inert, fric, slopes, kind, params, k_grav = m._kernel_consts
        self._kind, self._params = int(kind), np.ascontiguousarray(params, dtype=float)
        # this estimator's rows of the compiled model's layouts (predictor_kernel)
        self._f = np.zeros(len(FP))
        self._f[[FP.dt, FP.est_inertance, FP.est_friction_b, FP.est_k_grav, FP.est_r,
                 FP.est_force_var, FP.est_rel_var]] = \
            (m.dt, inert, fric, k_grav, self.r, self.force_var, self.rel_var)
        self._ip = np.zeros(len(IP), dtype=np.int64)
        self._ip[IP.max_segments], self._ip[IP.slopes] = self.max_segments, int(bool(slopes))
        self._s = np.zeros(len(IS), dtype=np.int64)
        self._g = np.zeros(len(FS))
        self._g[FS.t_last] = t_s
        self.pos = np.array(positions, dtype=float)
        self.vel = np.zeros_like(self.pos) if velocities is None else \
            np.array(velocities, dtype=float)
        self.z_pos = self.pos.copy()
        self.z_vel = self.vel.copy()
        self.p = np.diag([self.r, 0.5**2])  # shared by every ball and axis
        self._applied = np.zeros_like(self.pos)
        self._room(self.max_segments + 2)

    def _room(self, n_seg: int) -> None:
        # room for n_seg force segments, the held ones kept (held over [start, start + length))
        old_t, old_f = getattr(self, "_seg_t", None), getattr(self, "_seg_f", None)
        B = self.pos.shape[0]
        self._seg_t, self._seg_f = np.zeros((n_seg, 2)), np.zeros((n_seg, B, 2))
        if old_t is not None and old_t.shape[0] <= n_seg and old_f.shape[1] == B:
            self._seg_t[:old_t.shape[0]], self._seg_f[:old_t.shape[0]] = old_t, old_f
        self._scr = (np.zeros((n_seg + 2, B, 2)), np.zeros(n_seg + 2), np.zeros(n_seg + 2))

    @property
    def t_last(self) -> float:
        """Time of the previous update [s]."""
        return float(self._g[FS.t_last])

    @property
    def z_t(self) -> float | None:
        """Time of the filtered state (a capture instant) [s], None before the first frame."""
        return float(self._g[FS.z_t]) if self._s[IS.has_z] else None

    @property
    def segments(self) -> list[tuple[float, float, np.ndarray]]:
        """The forces held since the newest capture: (start [s], length [s], force (B, 2) [N])."""
        return [(float(self._seg_t[i, 0]), float(self._seg_t[i, 1]), self._seg_f[i].copy())
                for i in range(int(self._s[IS.n_segments]))]

    def update(self, t_s: float, measurements: Sequence[Measurement],
               applied_force: np.ndarray) -> np.ndarray:
        """Store the last force; on frames, correct at their capture times and predict to now.

        The arithmetic is :func:`predictor_kernel`, the one the compiled loops call.
        """
        if self._s[IS.n_segments] + 1 >= self._seg_t.shape[0]:
            self._room(2 * self._seg_t.shape[0])
        self._applied[:] = applied_force
        ys, caps = frames(measurements, self.pos.shape[0])
        predictor_kernel(float(t_s), ys.shape[0], self._kind, self._f, self._ip, self._params,
                         self._s, self._g, (caps, ys),
                         (self.pos, self.vel, self.z_pos, self.z_vel, self.p, self._seg_t,
                          self._seg_f) + self._scr + (self._applied,))
        return np.concatenate((self.pos, self.vel), axis=1)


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
