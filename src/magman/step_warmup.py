"""The control step's warm-up: every path it can take, once, before the first real tick.

Before the devices are opened, :func:`warm_up` drives the step of :mod:`magman.runtime`
through every path it can take (:func:`warm_up_inputs`) at times off the control
grid, as a wall clock wakes, so that numba has compiled (or loaded) every argument
type and Python has imported every module and filled every cache: no real tick
does first-call work.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
from typing import Any

import numpy as np

from magman.drivers.base import DriverStatus
from magman.measurement import Measurement
from magman.supervisor import MotionLimits, SupervisorConfig

WARM_UP_JITTER = (0.0, 0.0, 0.31, 1e-3, 0.6, 0.05, 2e-4, 0.9)
"""Offsets of the warm-up's ticks from the control grid [periods], in turn (two on it).

A wall clock wakes off the grid, and an interval that is not a whole number of
control periods takes other code in the estimators (and other numba argument
types) than one that is; the warm-up has both, and ticks several periods late."""

WarmUpInput = tuple[float, list[Measurement], DriverStatus, str | None]
"""One warm-up tick: (t_s, measurements, driver status, stage fault or None)."""

STAGE_FAULTS = ("estimator_nan", "controller_nan", "allocation_nan", "operator_off")
"""What :func:`warm_up` makes go wrong inside the step (no input can cause the first
three: the gate refuses non-finite positions), one tick each."""


def warm_up_inputs(scenario: Any) -> list[WarmUpInput]:
    """A synthetic run that takes the control step through every path it has.

    Balls at rest at the scenario's initial positions, seen by a camera at its
    rate and latency, ticks off the control grid (:data:`WARM_UP_JITTER`), in
    phases (each long enough for the scenario's ``[supervisor]`` timeouts):

    1. the first tick's backlog (frames late, out of order, none acknowledged yet),
       then tracking with coils on: one frame per camera period, two at once,
       ticks several periods late;
    2. bad frames between good ones: an outlier, a duplicate, an out-of-order
       frame, one captured in the future, a NaN capture time, NaN, infinite and
       off-bowl (finite, absurd) positions;
    3. a re-lock: ``reacquire_frames + 1`` consistent frames far from the estimate
       (the estimator is reset there);
    4. no frames: coasting, a late tick, the ball lost and all coils off, then a
       frame too old on arrival;
    5. re-acquisition (``reacquire_frames`` frames) and the controller's restart;
    6. frames without ball 0 until it is lost (the others seen), re-acquisition;
    7. the driver: not ok, an acknowledgement older than ``driver_timeout_s``, none yet;
    8. the stages' faults (:data:`STAGE_FAULTS`), one tick each, for :func:`warm_up`.

    Returns
    -------
    list of (t_s, measurements, driver_status, stage_fault)
        Times [s] on the clock the step was reset at (0), increasing.
    """
    p = scenario.platform
    dt = 1.0 / p.rates.control_rate_hz
    per_frame = max(1, int(round(1.0 / (p.camera.rate_hz * dt))))  # ticks per frame
    cfg = getattr(scenario, "supervisor", None) or SupervisorConfig()
    age = min(p.camera.latency_s, 0.5 * cfg.max_frame_age_s)  # accepted frames' age [s]
    home = np.array(scenario.initial.arrays()[0], dtype=float).reshape(-1, 2)
    rho = np.hypot(home[:, 0], home[:, 1])
    unit = np.where(rho[:, None] > 1e-9, home / np.maximum(rho, 1e-9)[:, None], [1.0, 0.0])
    # far: across the centre at 0.6 of the bowl's radius -- beyond any gate of the
    # estimate (>= 0.6 rho_max away), on the bowl
    far = -0.6 * MotionLimits.from_scenario(scenario).bowl_radius_m * unit
    lost_ticks = int(math.ceil(cfg.lost_timeout_s / dt)) + 2 * per_frame
    gap_ticks = int(math.ceil(1.5 * cfg.max_frame_age_s / dt)) + per_frame
    out: list[WarmUpInput] = []
    ok = DriverStatus(ok=True, last_ack_age_s=0.5 * dt)
    st = {"k": 0, "fid": 0, "cap": -math.inf, "where": home}

    def tick(frames: list[Measurement] = (), status: DriverStatus = ok,
             fault: str | None = None, late: int = 0) -> float:
        st["k"] += 1 + late
        k = st["k"]
        t = k * dt + WARM_UP_JITTER[k % len(WARM_UP_JITTER)] * dt
        out.append((t, list(frames), status, fault))
        return t

    def now() -> float:  # the next tick's time
        k = st["k"] + 1
        return k * dt + WARM_UP_JITTER[k % len(WARM_UP_JITTER)] * dt

    def frame(pos: np.ndarray | None = None, capture: float | None = None,
              fid: int | None = None) -> Measurement:
        t = now()
        c = t - age if capture is None else capture
        if fid is None:
            st["fid"] += 1
            fid = st["fid"]
        if capture is None:  # the newest capture the gate took (an outlier's too)
            st["cap"] = c
        return Measurement(c, min(t, c + age) if math.isfinite(c) else t,
                           np.array(st["where"] if pos is None else pos, dtype=float),
                           "warm-up", fid)

    def slot(frames: list[Measurement] | None = None, **kw: Any) -> None:
        """One camera period: a frame (or ``frames``) at its first tick, none after."""
        tick([frame()] if frames is None else frames, **kw)
        for _ in range(per_frame - 1):
            tick()

    # 1. backlog of the first tick (captured before the loop's time zero), tracking
    backlog = [frame(capture=-0.3), frame(capture=-0.25 - cfg.max_frame_age_s),
               frame(capture=-0.2)]
    tick(backlog[::-1] + [frame()], status=DriverStatus(ok=True))  # no ack yet (NaN age)
    for _ in range(per_frame - 1):
        tick()
    for _ in range(4):
        slot()
    tick([frame(capture=now() - age - 0.5 * dt), frame()])  # two frames in one tick
    tick(late=3)  # a late tick between frames
    tick([frame()], late=2)  # and one with a frame
    for _ in range(3):
        slot()
    # 2. bad frames, each followed by a good one (the ball is never lost)
    nan_row = home.copy()
    nan_row[0] = np.nan
    inf_row = home.copy()
    inf_row[0] = np.inf
    off_bowl = home.copy()
    off_bowl[0] = 1e30
    bad = [lambda: [frame(far)],  # outlier
           lambda: [frame(nan_row)], lambda: [frame(inf_row)], lambda: [frame(off_bowl)],
           lambda: [frame(capture=math.nan)],  # no capture time
           lambda: [frame(capture=now() + dt)],  # from the future
           lambda: [frame(capture=st["cap"], fid=st["fid"])],  # duplicate
           lambda: [frame(capture=st["cap"] - 0.5 * dt)]]  # out of order
    for make in bad:
        slot(make())
        slot()
    # 3. re-lock: consistent frames far from the estimate reset it there
    st["where"] = far
    for _ in range(cfg.reacquire_frames + 3):
        slot()
    # 4. no frames: coast, a late tick, lost, all off; then a frame too old on arrival
    # (newer than the last one taken: older ones are stale before they are late)
    tick(late=3)
    for _ in range(max(lost_ticks, gap_ticks)):
        tick()
    slot([frame(capture=now() - 1.25 * cfg.max_frame_age_s)])
    # 5. re-acquire at home, the controller restarts
    st["where"] = home
    for _ in range(cfg.reacquire_frames + 4):
        slot()
    # 6. ball 0 unseen while the others are: lost, then re-acquired
    for _ in range(lost_ticks // per_frame + 1):
        slot([frame(nan_row)])
    for _ in range(cfg.reacquire_frames + 4):
        slot()
    # 7. the driver: failing, silent, not yet acknowledged, healthy again
    for status in (DriverStatus(ok=False, message="warm-up"), DriverStatus(ok=False),
                   DriverStatus(ok=True, last_ack_age_s=2.0 * cfg.driver_timeout_s),
                   DriverStatus(ok=True), ok, ok):
        tick([frame()], status=status)
    for _ in range(2):
        slot()
    # 8. the stages' own faults, each followed by recovery
    for fault in STAGE_FAULTS:
        tick([frame()], fault=fault)
        for _ in range(2 * per_frame - 1):
            tick([frame()] if st["k"] % per_frame == 0 else [])
    return out


def warm_up(step: Any, scenario: Any) -> int:
    """Drive ``step`` through :func:`warm_up_inputs`, then reset it; returns the ticks run.

    After this no path of the step does first-call work (numba compilation or
    cache loading for a new argument type, a lazy import, a cache filled)
    inside a real tick.  The stage faults (:data:`STAGE_FAULTS`) are made by
    wrapping the stage of a :class:`magman.step.ControlStep` for one tick (its
    output NaN, or the operator's all-off); another backend (the firmware's)
    gets the inputs alone.  The reset at the end leaves the step as a new one
    (tested: a warmed-up step computes what a fresh step computes).
    """
    inputs = warm_up_inputs(scenario)
    try:
        for t, meas, status, fault in inputs:
            with _stage_fault(step, fault):
                step.step(t, meas, driver_status=status)
    finally:
        step.reset()
    return len(inputs)


def _nan_like(result: Any) -> Any:
    """A stage's output with its numbers NaN (an allocation result: its activations)."""
    if hasattr(result, "activations"):  # AllocationResult
        return dataclasses.replace(result, activations=np.full_like(result.activations,
                                                                     np.nan))
    return np.full_like(np.asarray(result, dtype=float), np.nan)


@contextlib.contextmanager
def _stage_fault(step: Any, fault: str | None) -> Any:
    """For the block: one stage of ``step`` misbehaves as ``fault`` names (None: nothing)."""
    stages = {"estimator_nan": ("estimator", "update"), "controller_nan": ("controller", "compute"),
              "allocation_nan": ("allocator", "solve")}
    if fault == "operator_off":
        sup = getattr(step, "supervisor", None)
        if not hasattr(sup, "operator_off"):
            yield
            return
        sup.operator_off = True
        try:
            yield
        finally:
            sup.operator_off = False
        return
    obj = getattr(step, stages[fault][0], None) if fault in stages else None
    name = stages[fault][1] if fault in stages else ""
    method = getattr(obj, name, None)
    if method is None:
        yield
        return

    def faulty(*args: Any, **kwargs: Any) -> Any:
        return _nan_like(method(*args, **kwargs))

    setattr(obj, name, faulty)  # the instance's attribute shadows the class's method
    try:
        yield
    finally:
        delattr(obj, name)
