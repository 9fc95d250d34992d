"""The multirate closed loop (Sec 5.3, Fig. 5.1-5.2) and its result.

Timing: the camera takes a frame every T_cam (45 Hz) and delivers it one
camera period later; estimator, controller and feedback linearisation run at
the control rate (270 Hz = 6 f_cam); the plant is integrated in continuous
time between control ticks with the activations held, in steps no longer than
the physics step.  At control tick k (t_k = k T_ctrl):

1. the camera captures the true state if k is a frame tick, and delivers what
   is due;
2. the estimator advances to k with the delivered frame and the force applied
   during tick k-1;
3. the controller asks for forces; the allocation turns them into activations
   u in [0, 1] at the *estimated* positions, with the controller's coil model;
4. the plant integrates [t_k, t_k+1] with the plant's (mismatched) coil model.

The loop is the only place that wires the parts together; each of them stays a
pure component (models, estimator, controller, allocation) with no I/O.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from magman.allocation import Allocator
from magman.camera import Camera, ModelSensor, Sensor
from magman.coilfield import FieldModel, activation_to_weight, field_model
from magman.coilfield import force as coil_force
from magman.control import ControlContext, Controller
from magman.dynamics import PlantModel, PlantSpec, make_model
from magman.estimation import ESTIMATORS, Estimator, EstimatorModel, observer_gain
from magman.scenario import Scenario
from magman.surface import Bowl, SurfaceOfRevolution


@dataclass(frozen=True, eq=False)
class SimulationResult:
    """Histories of one closed-loop run, sampled at the control rate.

    Attributes
    ----------
    scenario : Scenario
        What was run.
    t : ndarray (N,)
        Control tick times [s].
    positions : ndarray (N, B, 3)
        True ball centres (x, y, h) [m] at t.
    velocities : ndarray (N, B, 3)
        True centre velocities [m/s].
    estimates : ndarray (N, B, 4)
        Estimator output [x, y, vx, vy] used by the controller at t.
    measured : ndarray (N, B, 2)
        Newest delivered camera measurement at t, in metres (NaN before the first).
    force_desired : ndarray (N, B, 2)
        Controller output [N].
    force_model : ndarray (N, B, 2)
        Force the allocation achieves under the controller's model at the estimate [N].
    force_plant : ndarray (N, B, 3)
        True coil force on each ball at t [N].
    activations : ndarray (N, K)
        Coil activations u in [0, 1] held over [t, t + T_ctrl).
    allocation_residual : ndarray (N, B)
        |F_desired - F_model| [N].
    spin : ndarray (N, B) or None
        Spin about the normal [rad/s] (rolling model).
    reference : ndarray (N, B, 2) or None
        The controller's reference positions [m], if it has one.
    collisions : int
        Ball-ball impacts in the plant.
    event : str or None
        ``"left_surface"`` etc. when the run ended early.
    event_time_s : float or None
        When it happened.
    wall_time_s : float
        Wall-clock duration of the run [s].
    """

    scenario: Scenario
    t: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    estimates: np.ndarray
    measured: np.ndarray
    force_desired: np.ndarray
    force_model: np.ndarray
    force_plant: np.ndarray
    activations: np.ndarray
    allocation_residual: np.ndarray
    spin: np.ndarray | None = None
    reference: np.ndarray | None = None
    collisions: int = 0
    event: str | None = None
    event_time_s: float | None = None
    wall_time_s: float = 0.0
    _cache: dict = field(default_factory=dict, repr=False)

    @property
    def duration_s(self) -> float:
        """Simulated time actually covered [s]."""
        return float(self.t[-1] + (self.t[1] - self.t[0] if self.t.size > 1 else 0.0))

    @property
    def realtime_factor(self) -> float:
        """Simulated seconds per wall-clock second."""
        return self.duration_s / self.wall_time_s if self.wall_time_s > 0 else float("inf")

    def metrics(self) -> Any:
        """The run's :class:`magman.metrics.Metrics` (computed once)."""
        if "metrics" not in self._cache:
            from magman.metrics import compute_metrics

            self._cache["metrics"] = compute_metrics(self)
        return self._cache["metrics"]

    def to_dict(self, series: bool = False) -> dict[str, Any]:
        """Metrics and run facts; with ``series`` also the histories as lists."""
        d: dict[str, Any] = {"scenario": self.scenario.name, "model": self.scenario.model,
                             "duration_s": self.duration_s, "event": self.event,
                             "event_time_s": self.event_time_s,
                             "wall_time_s": self.wall_time_s,
                             "realtime_factor": self.realtime_factor,
                             "metrics": self.metrics().to_dict()}
        if series:
            for name in ("t", "positions", "velocities", "estimates", "measured",
                         "force_desired", "force_model", "activations"):
                d[name] = np.asarray(getattr(self, name)).tolist()
        return d

    def plot(self, out_dir: str, prefix: str = "") -> list[str]:
        """Write the standard figures as PNG files into ``out_dir``; returns their paths."""
        from magman.plotting import plot_simulation

        return plot_simulation(self, out_dir, prefix)


def controller_field(scenario: Scenario) -> FieldModel:
    """The coil model the controller side believes in (nominal coefficient)."""
    p = scenario.platform
    return field_model(p.coils, p.ball)


def build_estimator(scenario: Scenario, surface_centre: SurfaceOfRevolution) -> Estimator:
    """The scenario's estimator, reset to the initial positions."""
    p = scenario.platform
    dt = 1.0 / p.rates.control_rate_hz
    cfg = scenario.estimator
    model = EstimatorModel(
        dt=dt, pitch_m=p.coils.pitch_m, inertance_kg=p.ball.inertance_kg,
        friction_b=p.plant.friction_b if cfg.uses("model_friction") else 0.0,
        surface=surface_centre if cfg.uses("model_slopes") else None,
        mass_kg=p.ball.mass_kg, gravity_m_s2=p.plant.gravity_m_s2)
    cls = ESTIMATORS[cfg.kind]
    if cfg.kind == "predictor":
        std = cfg.measurement_std_m or p.camera.noise_std_m
        est = cls(model, measurement_std_m=std, force_std_n=cfg.force_std_n,
                  force_rel_std=cfg.force_rel_std)
    elif cfg.kind in ("observer", "reset"):
        gain = np.asarray(cfg.gain) if cfg.gain else observer_gain(
            (complex(cfg.poles[0], cfg.poles[1]), complex(cfg.poles[0], -cfg.poles[1])), dt,
            p.coils.pitch_m)
        est = cls(model, gain)
    else:
        est = cls(model)
    pos, vel, _ = scenario.initial.arrays()
    est.reset(pos)
    return est


def build_sensor(scenario: Scenario, rng: np.random.Generator) -> Sensor:
    """The scenario's sensor: the camera model, or rendering + detection."""
    if scenario.sensor.mode == "model":
        return ModelSensor(scenario.platform.camera.noise_std_m, rng)
    from magman.vision.loop import RenderedSensor  # heavy: OpenCV, renderer

    return RenderedSensor.from_scenario(scenario, rng)


def simulate(scenario: Scenario, progress: Callable[[float], None] | None = None,
             plant_model: PlantModel | None = None) -> SimulationResult:
    """Run the multirate closed loop of a scenario.

    Parameters
    ----------
    scenario : Scenario
        The experiment.
    progress : callable, optional
        Called with the completed fraction (0..1) about 50 times.
    plant_model : PlantModel, optional
        Use this plant instead of ``make_model(scenario.model, ...)``.

    Returns
    -------
    SimulationResult
    """
    p = scenario.platform
    rng = np.random.default_rng(scenario.seed)
    spec = PlantSpec.from_platform(p)
    plant = plant_model or make_model(scenario.model, spec)
    n_per_frame = p.control_per_camera
    dt = 1.0 / p.rates.control_rate_hz
    n_ticks = int(round(scenario.duration_s / dt))
    pos0, vel0, spin0 = scenario.initial.arrays()
    n_balls = pos0.shape[0]
    k_coils = p.coils.n_coils
    x = plant.initial_state(pos0, vel0, spin=spin0)

    surface_c = Bowl(p.surface).centre(p.ball.radius_m)
    ctx = ControlContext(dt=dt, pitch_m=p.coils.pitch_m, ball=p.ball, surface=surface_c,
                         flat_radius_m=p.surface.flat_radius_m, n_balls=n_balls,
                         gravity_m_s2=p.plant.gravity_m_s2, field=controller_field(scenario),
                         friction_b=p.plant.friction_b,
                         exclusion_radius_m=scenario.allocation.exclusion_radius_m)
    controller: Controller = scenario.controller_class(scenario.controller, ctx)
    estimator = build_estimator(scenario, surface_c)
    allocator = Allocator(controller_field(scenario), p.coils, scenario.allocation)
    camera = Camera(p.camera, n_per_frame, p.coils.pitch_m, build_sensor(scenario, rng),
                    scenario.sensor.add_processing_delay)

    hist_pos = np.full((n_ticks, n_balls, 3), np.nan)
    hist_vel = np.full((n_ticks, n_balls, 3), np.nan)
    hist_est = np.full((n_ticks, n_balls, 4), np.nan)
    hist_meas = np.full((n_ticks, n_balls, 2), np.nan)
    hist_fdes = np.zeros((n_ticks, n_balls, 2))
    hist_fmod = np.zeros((n_ticks, n_balls, 2))
    hist_fpl = np.zeros((n_ticks, n_balls, 3))
    hist_u = np.zeros((n_ticks, k_coils))
    hist_res = np.zeros((n_ticks, n_balls))
    has_spin = hasattr(plant, "spin")
    hist_spin = np.zeros((n_ticks, n_balls)) if has_spin else None
    has_ref = controller.reference_positions(0.0) is not None
    hist_ref = np.full((n_ticks, n_balls, 2), np.nan) if has_ref else None

    applied = np.zeros((n_balls, 2))
    held = np.full((n_balls, 2), np.nan)
    event, event_time = None, None
    report_every = max(1, n_ticks // 50)
    wall0 = time.perf_counter()
    n_done = 0
    for k in range(n_ticks):
        t = k * dt
        centres, vels = plant.kinematics(x)
        if camera.is_frame_tick(k):
            camera.capture(k, centres, vels, plant.orientation(x) if hasattr(
                plant, "orientation") else None)
        meas = camera.deliver(k)
        if meas is not None:
            held = meas.positions_dc * p.coils.pitch_m
        est = estimator.update(k, meas, applied)
        f_des = controller.compute(t, est)
        est_h = surface_c.height(est[:, 0], est[:, 1])
        alloc = allocator.solve(np.column_stack([est[:, :2], est_h]), f_des)
        u = alloc.activations
        w = activation_to_weight(u, p.coils)
        applied = alloc.force_n

        hist_pos[k], hist_vel[k], hist_est[k], hist_meas[k] = centres, vels, est, held
        hist_fdes[k], hist_fmod[k], hist_u[k] = f_des, alloc.force_n, u
        hist_res[k] = alloc.residual_n
        if hist_spin is not None:
            hist_spin[k] = plant.spin(x)
        if hist_ref is not None:
            hist_ref[k] = controller.reference_positions(t)
        n_done = k + 1

        x, ev = plant.advance(x, w, t, dt)
        if ev is not None:
            event, event_time = ev, t + dt
            break
        if progress is not None and k % report_every == 0:
            progress(k / n_ticks)
    sl = slice(0, n_done)
    # The true coil force at every tick, from the recorded positions and activations
    # (kept out of the loop: it is a record, not part of the control).
    weights = activation_to_weight(hist_u[sl], p.coils)
    for k in range(n_done):
        hist_fpl[k] = coil_force(spec.field, hist_pos[k], weights[k])
    wall = time.perf_counter() - wall0
    if progress is not None:
        progress(1.0)
    return SimulationResult(
        scenario=scenario, t=np.arange(n_done) * dt, positions=hist_pos[sl],
        velocities=hist_vel[sl], estimates=hist_est[sl], measured=hist_meas[sl],
        force_desired=hist_fdes[sl], force_model=hist_fmod[sl], force_plant=hist_fpl[sl],
        activations=hist_u[sl], allocation_residual=hist_res[sl],
        spin=None if hist_spin is None else hist_spin[sl],
        reference=None if hist_ref is None else hist_ref[sl],
        collisions=int(plant.impacts[0]), event=event,
        event_time_s=event_time, wall_time_s=wall)
