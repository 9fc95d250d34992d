"""The multirate closed loop (Sec 5.3, Fig. 5.1-5.2) and its result.

Timing: the camera takes a frame every T_cam (45 Hz) and delivers it one
camera period (plus the modelled processing delay) later; estimator,
controller and feedback linearisation run at the control rate (270 Hz =
6 f_cam); the plant is integrated in continuous time between control ticks
with the activations held, in steps no longer than the physics step.  At
control tick k (t_k = k T_ctrl, the simulated clock; the wall clock is never
read by anything that decides):

1. the source (:class:`magman.sources.model.ModelSource`: the plant through
   the camera model and the fault injector) returns the measurements due;
2. the control step (:class:`magman.step.ControlStep`, the same object the
   real-time runtime and replay drive) gates them, advances the estimator to
   t_k compensating each measurement's age, asks the controller for forces and
   allocates activations u in [0, 1] at the *estimated* positions, with the
   controller's coil model; the supervisor turns the command into all-off on a
   fault;
3. the coil link (:class:`magman.faults.SimulatedLink` when driver stalls are
   injected) hands the activations to the plant, which integrates
   [t_k, t_k+1] with its own (mismatched) coil model.

The loop is the only place that wires the parts together; each of them stays a
pure component with no I/O.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from magman import loop_cache
from magman.camera import CameraModel, ModelSensor, Sensor
from magman.coilfield import (
    _force_many_kernel,
    activation_to_weight,
    activations_to_weights_kernel,
)
from magman.coilfield import force as coil_force
from magman.dynamics import PlantModel, PlantSpec, make_model
from magman.faults import FaultInjector, SimulatedLink, fault_metrics
from magman.loop_params import WARM_UP_TICKS
from magman.measurement import Command
from magman.params import ParameterError
from magman.scenario import Scenario
from magman.sources.model import ModelSource, Truth
from magman.step import build_estimator, controller_field, make_control_step

__all__ = ["ENGINES", "SimulationResult", "compiled_reason", "simulate", "build_estimator",
           "build_sensor", "build_source", "controller_field"]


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
        Wall-clock time of the closed loop after start-up [s]: the control
        ticks from :data:`magman.warmup.WARM_UP_TICKS` on (all ticks in a run
        shorter than twice that), without building the loop, the first
        ticks (where each compiled kernel is first loaded in a process) and
        the records computed after the loop.  Reported, never used by the loop.
    timed_s : float or None
        Simulated time those ticks cover [s] (None: all of ``duration_s``).
    startup_wall_time_s : float
        Wall-clock time before the timed ticks [s]: building the loop's parts
        and the start-up ticks.
    ticks : int
        Control ticks run (also when the histories were not kept).
    supervisor_counts : dict
        How often each supervisor reaction happened (outliers, stale frames, ...).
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
    timed_s: float | None = None
    startup_wall_time_s: float = 0.0
    ticks: int = 0
    supervisor_counts: dict = field(default_factory=dict)
    _cache: dict = field(default_factory=dict, repr=False)

    @property
    def duration_s(self) -> float:
        """Simulated time actually covered [s]."""
        return float(self.t[-1] + (self.t[1] - self.t[0] if self.t.size > 1 else 0.0))

    @property
    def realtime_factor(self) -> float:
        """Simulated seconds per wall-clock second of the loop after start-up.

        ``timed_s / wall_time_s``: the ticks after the start-up ticks, so that a
        process's first run (which loads the compiled kernels in its first
        ticks) and a later one measure the same thing.
        """
        timed = self.duration_s if self.timed_s is None else self.timed_s
        return timed / self.wall_time_s if self.wall_time_s > 0 else float("inf")

    def metrics(self) -> Any:
        """The run's :class:`magman.metrics.Metrics` (computed once)."""
        if "metrics" not in self._cache:
            from magman.metrics import compute_metrics

            self._cache["metrics"] = compute_metrics(self)
        return self._cache["metrics"]

    def fault_metrics(self) -> dict[str, Any]:
        """Reactions to the scenario's injected faults (:func:`magman.faults.fault_metrics`)."""
        return fault_metrics(self.t, self.activations, self.estimates, self.scenario.faults)

    def to_dict(self, series: bool = False) -> dict[str, Any]:
        """Metrics and run facts; with ``series`` also the histories as lists."""
        d: dict[str, Any] = {"scenario": self.scenario.name, "model": self.scenario.model,
                             "duration_s": self.duration_s, "event": self.event,
                             "event_time_s": self.event_time_s,
                             "wall_time_s": self.wall_time_s,
                             "realtime_factor": self.realtime_factor,
                             "metrics": self.metrics().to_dict()}
        if self.scenario.faults.active:
            d["metrics"].update(self.fault_metrics())
            d["metrics"]["supervisor_counts"] = dict(self.supervisor_counts)
        if series:
            for name in ("t", "positions", "velocities", "estimates", "measured",
                         "force_desired", "force_model", "activations"):
                d[name] = np.asarray(getattr(self, name)).tolist()
        return d

    def plot(self, out_dir: str, prefix: str = "") -> list[str]:
        """Write the standard figures as PNG files into ``out_dir``; returns their paths."""
        from magman.plotting import plot_simulation

        return plot_simulation(self, out_dir, prefix)


def build_sensor(scenario: Scenario, rng: np.random.Generator) -> Sensor:
    """The scenario's sensor: the camera model, or rendering + detection."""
    if scenario.sensor.mode == "model":
        return ModelSensor(scenario.platform.camera.noise_std_m, rng)
    from magman.vision.loop import RenderedSensor  # heavy: OpenCV, renderer

    return RenderedSensor.from_scenario(scenario, rng)


def build_source(scenario: Scenario, rng: np.random.Generator, truth: Truth) -> ModelSource:
    """The plant seen through the scenario's camera model and fault injector."""
    p = scenario.platform
    delay = scenario.sensor.processing_delay_s if scenario.sensor.add_processing_delay else 0.0
    camera = CameraModel(p.camera, build_sensor(scenario, rng), delay,
                         source=f"model:{scenario.sensor.mode}")
    faults = FaultInjector(scenario.faults, scenario.seed, p.camera.period_s) \
        if scenario.faults.active else None
    return ModelSource(camera, truth, faults)


TickHook = Callable[[int, float, np.ndarray, Command, np.ndarray], None]
"""Called every tick with (k, t [s], true centres (B, 3), command, activations at the coils)."""


ENGINES = ("auto", "compiled", "objects")
"""How :func:`simulate` runs a loop: ``"compiled"`` in the batched loop's kernel with one
member (:mod:`magman.batch`), ``"objects"`` tick by tick through the Python objects the
runtime drives (:class:`magman.step.ControlStep`), ``"auto"`` compiled where it can."""


def compiled_reason(scenario: Scenario, plant_model: Any = None, recorder: Any = None,
                    on_tick: Any = None, controls: Any = None) -> str | None:
    """Why :func:`simulate` cannot run ``scenario`` compiled (None: it can).

    The compiled loop runs whole chunks of ticks without returning to Python, so
    it takes no per-tick hooks (recorder, ``on_tick``, another plant object) and
    only controls that can do no more than stop (``stop_only``, read between
    chunks); and the scenario must have the batched structure.
    """
    if plant_model is not None:
        return "plant_model is given (the compiled loop has its own plant)"
    if recorder is not None or on_tick is not None:
        return "a recorder or on_tick hook needs every tick in Python"
    if controls is not None and not getattr(controls, "stop_only", False):
        return "controls that can switch the coils off are read every tick in Python"
    from magman.batch import unsupported_reason  # batch builds on this module

    return unsupported_reason(scenario)


def simulate(scenario: Scenario, progress: Callable[[float], None] | None = None,
             plant_model: PlantModel | None = None, recorder: Any = None,
             keep_history: bool = True, on_tick: TickHook | None = None,
             controls: Any = None, engine: str = "auto") -> SimulationResult:
    """Run the multirate closed loop of a scenario.

    The same run two ways, bit for bit (``tests/test_batch.py``): compiled, in
    the batched loop's kernel with one member, where the scenario has the
    batched structure and nothing needs each tick in Python
    (:func:`compiled_reason`) and the kernel is in the cache
    (:mod:`magman.loop_cache`: until then ``"auto"`` does not wait two minutes
    for it); otherwise, and whenever the compiled run leaves the loop's nominal
    path (an outlier frame, a lost ball, a failed allocation), tick by tick
    through the control-step objects.

    Parameters
    ----------
    scenario : Scenario
        The experiment.
    progress : callable, optional
        Called with the completed fraction (0..1) about 50 times.
    plant_model : PlantModel, optional
        Use this plant instead of ``make_model(scenario.model, ...)``.
    recorder : magman.recording.Recorder, optional
        Receives every tick's measurements, driver status, command and truth.
    keep_history : bool
        Keep the histories (False: constant memory for long runs; the result
        then holds no ticks, use ``on_tick`` or the recorder).
    on_tick : callable, optional
        See :data:`TickHook`.
    controls : object, optional
        An operator's controls (the live view's buttons), read before every tick:
        ``all_off`` (bool) switches every coil off through the supervisor from
        that tick on, ``stop`` (bool) ends the run (event ``"stopped"``).  Compiled
        runs take only controls with ``stop_only = True`` (they read ``stop``
        between chunks of ticks, about 1/50 of the run).
    engine : {"auto", "compiled", "objects"}
        See :data:`ENGINES`; ``"compiled"`` compiles the kernel if it is not
        cached yet, and raises ParameterError naming what the run lacks for it.

    Returns
    -------
    SimulationResult
    """
    if engine not in ENGINES:
        raise ParameterError(f"engine = {engine!r}: expected one of {', '.join(ENGINES)}")
    if engine != "objects":
        why = compiled_reason(scenario, plant_model, recorder, on_tick, controls)
        if why is None and (engine == "compiled" or loop_cache.ready()):
            from magman.batch import simulate_compiled

            result = simulate_compiled(scenario, progress, keep_history, controls)
            if engine == "compiled":  # "auto" got here because it was marked already
                loop_cache.mark_ready()
            if result is not None:
                return result
        elif why is not None and engine == "compiled":
            raise ParameterError(f"engine = 'compiled': {why}")
    return _simulate_objects(scenario, progress, plant_model, recorder, keep_history, on_tick,
                             controls)


def _simulate_objects(scenario: Scenario, progress: Callable[[float], None] | None,
                      plant_model: PlantModel | None, recorder: Any, keep_history: bool,
                      on_tick: TickHook | None, controls: Any) -> SimulationResult:
    """:func:`simulate` tick by tick through the control-step objects."""
    build0 = time.perf_counter()  # reported only; nothing in the loop depends on it
    p = scenario.platform
    rng = np.random.default_rng(scenario.seed)
    spec = PlantSpec.from_platform(p)
    plant = plant_model or make_model(scenario.model, spec)
    dt = 1.0 / p.rates.control_rate_hz
    n_ticks = int(round(scenario.duration_s / dt))
    pos0, vel0, spin0 = scenario.initial.arrays()
    n_balls = pos0.shape[0]
    k_coils = p.coils.n_coils
    x = plant.initial_state(pos0, vel0, spin=spin0)

    step = make_control_step(scenario)
    state: dict[str, Any] = {}
    has_orient = hasattr(plant, "orientation")

    def truth() -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        return state["c"], state["v"], plant.orientation(state["x"]) if has_orient else None

    source = build_source(scenario, rng, truth)
    link = SimulatedLink(scenario.faults, k_coils) if scenario.faults.driver_stall_windows_s \
        else None

    n_hist = n_ticks if keep_history else 0
    hist_pos = np.full((n_hist, n_balls, 3), np.nan)
    hist_vel = np.full((n_hist, n_balls, 3), np.nan)
    hist_est = np.full((n_hist, n_balls, 4), np.nan)
    hist_meas = np.full((n_hist, n_balls, 2), np.nan)
    hist_fdes = np.zeros((n_hist, n_balls, 2))
    hist_fmod = np.zeros((n_hist, n_balls, 2))
    hist_fpl = np.zeros((n_hist, n_balls, 3))
    hist_u = np.zeros((n_hist, k_coils))
    hist_uc = np.zeros((n_hist, k_coils)) if link is not None else hist_u
    has_spin = hasattr(plant, "spin")
    hist_spin = np.zeros((n_hist, n_balls)) if has_spin else None
    has_ref = step.controller.reference_positions(0.0) is not None
    hist_ref = np.full((n_hist, n_balls, 2), np.nan) if has_ref else None

    held = np.full((n_balls, 2), np.nan)
    event, event_time = None, None
    report_every = max(1, n_ticks // 50)
    # activation_to_weight's constants, hoisted out of the tick (the same kernel)
    q_w, c3_w = p.coils.f_quad * p.coils.i_max_a**2, p.coils.f_cubic * p.coils.i_max_a**3
    # Timing (reported only): the first ticks call each compiled kernel for the
    # first time (loaded from numba's cache, once per process), so the clock
    # starts after them.
    n_startup = WARM_UP_TICKS if n_ticks >= 2 * WARM_UP_TICKS else 0
    loop0 = wall0 = time.perf_counter()
    n_done = 0
    for k in range(n_ticks):
        if k == n_startup:
            wall0 = time.perf_counter()
        t = k * dt
        centres, vels = plant.kinematics(x)
        state["c"], state["v"], state["x"] = centres, vels, x
        delivered = source.poll(t)
        if delivered:
            held = delivered[-1].positions_m
        status = link.status(t) if link is not None else None
        if controls is not None:
            if controls.stop:
                event, event_time = "stopped", t
                break
            if hasattr(step.supervisor, "operator_off"):
                step.supervisor.operator_off = bool(controls.all_off)
        cmd = step.step(t, delivered, driver_status=status)
        if controls is not None and controls.all_off and not cmd.all_off:
            cmd = dataclasses.replace(cmd, activations=np.zeros_like(cmd.activations),
                                      all_off=True, faults=(*cmd.faults, "operator_off"))
        u = link.transmit(t, cmd.activations) if link is not None else cmd.activations
        if type(u) is np.ndarray and u.ndim == 1 and u.dtype == np.float64 and \
                u.flags.c_contiguous:
            w = np.empty_like(u)
            activations_to_weights_kernel(u, q_w, c3_w, w)
        else:
            w = activation_to_weight(u, p.coils)
        if recorder is not None:
            recorder.tick(k, t, delivered, status, cmd, centres, vels)
        if on_tick is not None:
            on_tick(k, t, centres, cmd, u)
        if keep_history:
            hist_pos[k], hist_vel[k], hist_est[k], hist_meas[k] = centres, vels, cmd.estimate, held
            hist_fdes[k], hist_fmod[k], hist_u[k] = cmd.force_desired, cmd.force_model, \
                cmd.activations
            if link is not None:
                hist_uc[k] = u
            if hist_spin is not None:
                hist_spin[k] = plant.spin(x)
            if hist_ref is not None:
                hist_ref[k] = cmd.reference
        n_done = k + 1

        x, ev = plant.advance(x, w, t, dt)
        if ev is not None:
            event, event_time = ev, t + dt
            break
        if progress is not None and k % report_every == 0:
            progress(k / n_ticks)
    loop_end = time.perf_counter()
    if n_done > n_startup:
        wall, timed_ticks = loop_end - wall0, n_done - n_startup
    else:  # ended during start-up: the whole loop is timed
        wall0, wall, timed_ticks = loop0, loop_end - loop0, n_done
    sl = slice(0, min(n_done, n_hist))
    # The true coil force at every tick, from the recorded positions and the activations
    # the coils held (kept out of the loop: it is a record, not part of the control).
    weights = activation_to_weight(hist_uc[sl], p.coils)
    fm = spec.field
    kept = hist_pos[sl]
    if np.isfinite(kept).all() and (kept[..., 2] > -fm.depth_m).all():
        # what coil_force checks, once for all ticks; then its kernel tick by tick
        for k in range(weights.shape[0]):
            _force_many_kernel(hist_pos[k], weights[k], fm.coil_xy, fm.strength, fm.depth_m,
                               hist_fpl[k])
    else:  # coil_force raises, naming the tick's ball
        for k in range(weights.shape[0]):
            hist_fpl[k] = coil_force(fm, hist_pos[k], weights[k])
    if progress is not None:
        progress(1.0)
    n_kept = weights.shape[0]
    residual = np.linalg.norm(hist_fdes[sl] - hist_fmod[sl], axis=2)
    return SimulationResult(
        scenario=scenario, t=np.arange(n_kept) * dt, positions=hist_pos[sl],
        velocities=hist_vel[sl], estimates=hist_est[sl], measured=hist_meas[sl],
        force_desired=hist_fdes[sl], force_model=hist_fmod[sl], force_plant=hist_fpl[sl],
        activations=hist_u[sl], allocation_residual=residual,
        spin=None if hist_spin is None else hist_spin[sl],
        reference=None if hist_ref is None else hist_ref[sl],
        collisions=int(plant.impacts[0]), event=event,
        event_time_s=event_time, wall_time_s=wall, timed_s=timed_ticks * dt,
        startup_wall_time_s=wall0 - build0, ticks=n_done,
        supervisor_counts=dict(step.supervisor.counts))
