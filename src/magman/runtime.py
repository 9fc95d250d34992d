"""The real-time runtime: the control step at 270 Hz on absolute deadlines, wall-clock time.

The same control step as :func:`magman.simulation.simulate`, with a
:class:`WallClock` instead of simulated ticks, a :class:`~magman.sources.Source`
(its own thread) instead of the camera model, and a
:class:`~magman.drivers.Driver` instead of the plant's input.

Timing of tick k (release r_k = t_0 + k T):

1. sleep until r_k - ``spin_s``, then spin on ``time.perf_counter`` to r_k
   (a sleep alone wakes 50-100 us late, more on a loaded machine);
2. drain the source (measurements carry capture and delivery times on the
   loop's clock), run the step, send the command; stamps: woken, polled,
   stepped, sent;
3. the tick *missed its deadline* if the command went out after the next
   release r_{k+1} (implicit deadline = period).  A late loop never bunches
   ticks to catch up: it skips to the first release still in the future and
   counts the skipped ones as missed.

Latency figures: ``step_latency`` = sent - woken (poll + step + send),
``wake_latency`` = woken - release.  Frame age at a tick = tick time minus the
capture time of the newest measurement delivered so far.

A tick whose step latency exceeds the device's watchdog
(:data:`magman.protocol.WATCHDOG_S`, 50 ms) while a coil was on is a *watchdog
overrun* (a real module would have switched off mid-tick): counted
(``watchdog_overruns``), the first named in the report, and ``magman run``
exits with code 1 (an event).

No tick does first-call work: :func:`warm_up` (:mod:`magman.step_warmup`) drives
the step through every path it can take before the devices are opened.
Whatever ends the run -- the duration, SIGINT, SIGTERM, an exception in the
step, the source or the driver -- the driver's ``all_off`` runs before the
runtime returns or raises (a SIGKILL leaves the device's 50 ms watchdog).

For deadlines on a loaded machine the loop thread asks for SCHED_FIFO, locks
the process's memory (:func:`lock_memory`: no page it touched is swapped out)
and freezes the objects alive at start out of the garbage collector
(``gc.freeze``: a collection never walks the imported libraries inside a
tick), each where permitted; the report says what was granted
(``sched_fifo_granted``, ``memory_locked``).
"""

from __future__ import annotations

import contextlib
import dataclasses
import gc
import math
import os
import signal
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from magman import protocol
from magman._version import __version__
from magman.drivers import open_driver
from magman.drivers.base import Driver, DriverStatus
from magman.measurement import Command, Measurement
from magman.metrics import compute_metrics
from magman.realtime import lock_memory, pin_to_cpu, realtime_priority, unlock_memory
from magman.sources import open_source
from magman.sources.base import Source
from magman.step_warmup import STAGE_FAULTS as STAGE_FAULTS
from magman.step_warmup import WARM_UP_JITTER as WARM_UP_JITTER
from magman.step_warmup import WarmUpInput as WarmUpInput
from magman.step_warmup import warm_up as warm_up
from magman.step_warmup import warm_up_inputs as warm_up_inputs

TickHook = Callable[[int, float, list, Any, Command, dict], None]
"""Called after every tick with (index, t [s], measurements, driver status, command, stamps)."""

SWITCH_INTERVAL_S = 2e-4
"""Interpreter-lock switch interval during a run [s]."""

FIRST_TICKS = 300
"""The start-up window of the report's ``first_300_ticks_max_step_latency_s`` [ticks]."""


def rebase(m: Measurement, t0: float) -> Measurement:
    """``m`` with its times moved from ``time.perf_counter`` to a clock started at ``t0``."""
    return dataclasses.replace(m, capture_s=m.capture_s - t0, delivery_s=m.delivery_s - t0)


class WallClock:
    """Absolute deadlines on ``time.perf_counter``: sleep, then spin the last ``spin_s``.

    Parameters
    ----------
    period_s : float
        Tick period [s].
    spin_s : float
        Busy-wait before each deadline [s].
    """

    def __init__(self, period_s: float, spin_s: float = 2e-4) -> None:
        self.period_s = float(period_s)
        self.spin_s = float(spin_s)
        self.t0 = time.perf_counter()

    def now(self) -> float:
        """Seconds since the clock started."""
        return time.perf_counter() - self.t0

    def wait_until(self, t_s: float) -> float:
        """Return at (not before) clock time ``t_s``; returns the time woken."""
        target = self.t0 + t_s
        rest = target - time.perf_counter() - self.spin_s
        if rest > 0:
            time.sleep(rest)
        while True:
            now = time.perf_counter()
            if now >= target:
                return now - self.t0


class TickLog:
    """Per-tick stamps and values in fixed chunks: no copy in the loop, bounded memory.

    Rows go into preallocated chunks of ``chunk`` ticks (a new chunk is one
    ``np.empty`` per field, microseconds); beyond ``max_rows`` the oldest chunk
    is dropped, so a run without a duration keeps its last hour (at 270 Hz).

    Parameters
    ----------
    n_coils, n_balls : int
        Sizes of the per-tick arrays.
    chunk : int
        Ticks per chunk.
    max_rows : int
        Ticks kept at most.
    """

    SCALARS = ("release", "woken", "polled", "stepped", "sent", "captured", "delivered",
               "n_meas", "all_off")

    def __init__(self, n_coils: int, n_balls: int, chunk: int = 1 << 14,
                 max_rows: int = 270 * 3600) -> None:
        self.n_coils, self.n_balls = int(n_coils), int(n_balls)
        self.chunk = int(chunk)
        self.max_chunks = max(2, -(-int(max_rows) // self.chunk))
        self.shapes = {**{k: () for k in self.SCALARS}, "activations": (self.n_coils,),
                       "estimate": (self.n_balls, 4), "measured": (self.n_balls, 2),
                       "force_desired": (self.n_balls, 2), "force_model": (self.n_balls, 2)}
        self._chunks: list[dict[str, np.ndarray]] = []
        self._used = self.chunk  # rows used in the last chunk
        self.dropped = 0
        self._new_chunk()
        for a in self._chunks[0].values():  # its pages now, not in the first ticks
            a.fill(np.nan)

    def _new_chunk(self) -> None:
        self._chunks.append({k: np.empty((self.chunk, *sh)) for k, sh in self.shapes.items()})
        if len(self._chunks) > self.max_chunks:
            self._chunks.pop(0)
            self.dropped += self.chunk
        self._used = 0

    def row(self) -> tuple[dict[str, np.ndarray], int]:
        """(arrays of the current chunk, row index in it) for a new tick."""
        if self._used == self.chunk:
            self._new_chunk()
        self._used += 1
        return self._chunks[-1], self._used - 1

    @property
    def n(self) -> int:
        """Rows kept."""
        return (len(self._chunks) - 1) * self.chunk + self._used

    def __getitem__(self, name: str) -> np.ndarray:
        parts = [c[name] for c in self._chunks[:-1]] + [self._chunks[-1][name][: self._used]]
        return np.concatenate(parts) if len(parts) > 1 else parts[0]


@dataclass
class RunOutcome:
    """What a run did: the tick log, counts, and why it stopped."""

    log: TickLog
    period_s: float
    ticks: int = 0
    missed: int = 0
    skipped: int = 0
    measurements: int = 0
    stopped_by: str = "duration"
    error: BaseException | None = None
    scheduler: str = ""
    sched_fifo: bool = False
    memory_locked: bool = False
    memory_lock: str = "not asked (realtime off)"
    wall_s: float = 0.0
    fault_ticks: dict[str, int] = field(default_factory=dict)
    watchdog_s: float = protocol.WATCHDOG_S
    watchdog_overruns: int = 0
    overrun_first_s: float | None = None
    overrun_max_s: float = 0.0
    first_ticks_max_latency_s: float = 0.0


class Runtime:
    """Runs a control step against a source and a driver in wall-clock time.

    Parameters
    ----------
    step : object
        ``step(t_s, measurements) -> Command``, ``reset()`` (a ControlStep).
    source : Source
        Configured (open) measurement source.
    driver : Driver
        Configured (open) coil driver.
    rate_hz : float
        Control rate.
    n_balls, n_coils : int
        Sizes of the records.
    clock : WallClock, optional
        The loop's clock; it is restarted (time zero) when :meth:`run` starts.
        Sources stamp their measurements on ``time.perf_counter``; the loop
        moves them to its own time base.
    realtime : bool
        Ask for SCHED_FIFO, lock the memory (:func:`lock_memory`) and freeze the GC.
    feed_status : bool
        Pass the driver's status to the step every tick (the supervisor
        switches off on a silent driver).
    watchdog_s : float
        The device's watchdog [s] (:data:`magman.protocol.WATCHDOG_S`): a tick
        whose step latency exceeds it while a coil is on is a watchdog overrun.
    """

    def __init__(self, step: Any, source: Source, driver: Driver, rate_hz: float,
                 n_balls: int, n_coils: int, clock: WallClock | None = None,
                 realtime: bool = True, feed_status: bool = True,
                 watchdog_s: float = protocol.WATCHDOG_S) -> None:
        self.feed_status = feed_status
        self.watchdog_s = float(watchdog_s)
        self.step = step
        self.source = source
        self.driver = driver
        self.period = 1.0 / float(rate_hz)
        self.clock = clock or WallClock(self.period)
        self.n_balls, self.n_coils = int(n_balls), int(n_coils)
        self.realtime = realtime
        self._stop_reason: str | None = None

    def request_stop(self, reason: str = "stopped") -> None:
        """Ask the loop to end after the current tick (thread- and signal-safe)."""
        self._stop_reason = reason

    def _on_signal(self, signum: int, frame: Any) -> None:
        self.request_stop(signal.Signals(signum).name)

    def run(self, duration_s: float | None = None,
            on_tick: TickHook | None = None) -> RunOutcome:
        """Run until ``duration_s`` (None: until a signal or :meth:`request_stop`).

        The loop's time starts at zero, where the step is reset with the
        scenario's initial positions (what :func:`magman.recording.replay`
        assumes); the first tick is two periods later.  The coils are switched
        off before this returns or raises.
        """
        log = TickLog(self.n_coils, self.n_balls)
        out = RunOutcome(log, self.period, watchdog_s=self.watchdog_s)
        main = threading.current_thread() is threading.main_thread()
        old = {}
        if main:
            old = {s: signal.signal(s, self._on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        gc_was = gc.isenabled()
        switch = sys.getswitchinterval()
        affinity = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
        try:
            if self.realtime:
                out.scheduler = realtime_priority(10)
                out.sched_fifo = out.scheduler.startswith("SCHED_FIFO")
                pinned = pin_to_cpu("last")
                if pinned:
                    out.scheduler += f", {pinned}"
                gc.collect()
                gc.freeze()
                out.memory_locked, out.memory_lock = lock_memory()
            # Another thread (recorder, source) holds the interpreter lock for at most
            # this long when the loop wakes (default 5 ms: more than a period).
            sys.setswitchinterval(SWITCH_INTERVAL_S)
            self.clock.t0 = time.perf_counter()
            self.step.reset(0.0)
            self._loop(out, duration_s, on_tick)
        except BaseException as exc:  # the coils go off first; the caller sees the error
            out.error = exc
            out.stopped_by = f"error: {type(exc).__name__}"
        finally:
            _safe_all_off(self.driver)
            sys.setswitchinterval(switch)
            for s, h in old.items():
                signal.signal(s, h)
            if self.realtime:
                if out.memory_locked:
                    unlock_memory()
                gc.unfreeze()
                if gc_was:
                    gc.enable()
                with contextlib.suppress(OSError):
                    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
                if affinity is not None:
                    with contextlib.suppress(OSError):
                        os.sched_setaffinity(0, affinity)
        return out

    def _loop(self, out: RunOutcome, duration_s: float | None,
              on_tick: TickHook | None) -> None:
        clock, period, log = self.clock, self.period, out.log
        n_ticks = math.inf if duration_s is None else int(round(duration_s / period))
        t_start = clock.now() + 2 * period  # a little lead for the first deadline
        k = 0
        captured, delivered = math.nan, math.nan
        held = np.full((self.n_balls, 2), np.nan)
        watchdog = self.watchdog_s
        coils_on = False  # the command in force (the devices start all off)
        wall0 = time.perf_counter()
        while k < n_ticks and self._stop_reason is None:
            release = t_start + k * period
            woken = clock.wait_until(release)
            meas = [rebase(m, clock.t0) for m in self.source.poll(woken)]
            polled = clock.now()
            if meas:
                newest = max(meas, key=lambda m: m.capture_s)
                if not captured == captured or newest.capture_s > captured:
                    captured, delivered = newest.capture_s, newest.delivery_s
                    held = newest.positions_m
                out.measurements += len(meas)
            status = self.driver.status() if self.feed_status else None
            if status is not None and status.fatal and self._stop_reason is None:
                self._stop_reason = "driver fault"  # latched in the driver: ALL_OFF from now
            cmd = self.step.step(woken, meas, driver_status=status)
            stepped = clock.now()
            if cmd.all_off:  # flagged ALL_OFF, never zero codes meaning "off"
                self.driver.all_off()
            else:
                self.driver.send(cmd.activations)
            sent = clock.now()
            latency = sent - woken
            if latency > watchdog and coils_on:  # a real module switched off meanwhile
                out.watchdog_overruns += 1
                if out.overrun_first_s is None:
                    out.overrun_first_s = woken
                out.overrun_max_s = max(out.overrun_max_s, latency)
            if out.ticks < FIRST_TICKS and latency > out.first_ticks_max_latency_s:
                out.first_ticks_max_latency_s = latency
            coils_on = bool(cmd.activations.any())
            a, i = log.row()
            a["release"][i], a["woken"][i], a["polled"][i] = release, woken, polled
            a["stepped"][i], a["sent"][i] = stepped, sent
            a["captured"][i], a["delivered"][i], a["n_meas"][i] = captured, delivered, len(meas)
            a["all_off"][i] = float(cmd.all_off)
            if cmd.faults:
                for f in cmd.faults:
                    out.fault_ticks[f] = out.fault_ticks.get(f, 0) + 1
            a["activations"][i] = cmd.activations
            a["estimate"][i] = cmd.estimate
            a["measured"][i] = held
            a["force_desired"][i] = cmd.force_desired
            a["force_model"][i] = cmd.force_model
            out.ticks += 1
            if on_tick is not None:
                on_tick(i, woken, meas, status, cmd, {
                    "release_s": release, "woken_s": woken, "polled_s": polled,
                    "stepped_s": stepped, "sent_s": sent})
            k += 1
            nxt = t_start + k * period
            if sent > nxt:
                out.missed += 1
                late = clock.now()
                if late > nxt:  # skip to the first release in the future, never bunch
                    skip = int(math.floor((late - nxt) / period)) + 1
                    if n_ticks != math.inf:
                        skip = min(skip, n_ticks - k)  # none counted past the end
                    k += skip
                    out.skipped += skip
        if self._stop_reason is not None:
            out.stopped_by = self._stop_reason
        out.wall_s = time.perf_counter() - wall0


def _safe_all_off(driver: Driver) -> None:
    """``driver.all_off()``, twice for a lossy link; never raises."""
    for _ in range(2):
        with contextlib.suppress(Exception):
            driver.all_off()


# -- the run's figures ----------------------------------------------------------------------

def timing_figures(out: RunOutcome) -> dict[str, Any]:
    """Deadline, latency and frame-age figures of a run (SI)."""
    log = out.log
    n = out.ticks
    total = n + out.skipped
    step_lat = log["sent"] - log["woken"]
    wake = log["woken"] - log["release"]
    age = log["woken"] - log["captured"]
    age = age[np.isfinite(age)]

    def pct(a: np.ndarray, q: float) -> float | None:
        return float(np.percentile(a, q)) if a.size else None

    after = step_lat[max(0, FIRST_TICKS - log.dropped):]  # the rows kept past the start-up
    on = np.any(log["activations"] > 0, axis=1) if n else np.zeros(0, bool)
    gaps = np.diff(log["sent"])[on[:-1]] if n > 1 else np.zeros(0)
    d = {"ticks": n, "ticks_skipped": out.skipped,
         "deadline_miss_frac": (out.missed + out.skipped) / total if total else None,
         "deadline_misses": out.missed,
         "step_latency_p50_s": pct(step_lat, 50), "step_latency_p99_s": pct(step_lat, 99),
         "step_latency_max_s": pct(step_lat, 100),
         f"first_{FIRST_TICKS}_ticks_max_step_latency_s": out.first_ticks_max_latency_s
         if n else None,
         f"after_first_{FIRST_TICKS}_ticks_max_step_latency_s": pct(after, 100),
         "watchdog_s": out.watchdog_s, "watchdog_overruns": out.watchdog_overruns,
         "watchdog_overrun_first_s": out.overrun_first_s,
         "watchdog_overrun_max_latency_s": out.overrun_max_s if out.watchdog_overruns
         else None,
         "max_command_gap_coils_on_s": float(gaps.max()) if gaps.size else None,
         "step_compute_p50_s": pct(log["stepped"] - log["polled"], 50),
         "step_compute_p99_s": pct(log["stepped"] - log["polled"], 99),
         "send_p99_s": pct(log["sent"] - log["stepped"], 99),
         "wake_latency_p50_s": pct(wake, 50), "wake_latency_p99_s": pct(wake, 99),
         "wake_latency_max_s": pct(wake, 100),
         "frame_age_mean_s": float(age.mean()) if age.size else None,
         "frame_age_p99_s": pct(age, 99),
         "measurements": out.measurements,
         "rate_hz": 1.0 / out.period_s, "wall_time_s": out.wall_s,
         "scheduler": out.scheduler, "sched_fifo_granted": out.sched_fifo,
         "memory_locked": out.memory_locked, "memory_lock": out.memory_lock,
         "stopped_by": out.stopped_by}
    if out.watchdog_overruns:
        d["event"], d["event_time_s"] = "watchdog_overrun", out.overrun_first_s
    return d


@dataclass
class RunHistory:
    """A run's histories in the form :func:`magman.metrics.compute_metrics` reads.

    The true state of a real ball is unknown to the runtime: ``positions`` and
    ``velocities`` are the controller's estimate (x, y on the ball-centre
    surface, h from it), so the metrics describe the motion as the loop saw it;
    ``estimate_rms_m`` is then meaningless and is reported as None.
    """

    scenario: Any
    t: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    estimates: np.ndarray
    measured: np.ndarray
    activations: np.ndarray
    force_desired: np.ndarray
    force_model: np.ndarray
    allocation_residual: np.ndarray
    reference: np.ndarray | None = None
    collisions: int = 0
    event: str | None = None

    @classmethod
    def from_log(cls, scenario: Any, log: TickLog, surface: Any) -> RunHistory:
        """Histories from a tick log; ``surface`` is the ball-centre surface (height h(x, y))."""
        t = log["woken"] - (log["woken"][0] if log.n else 0.0)
        est = log["estimate"]
        h = surface.height(est[..., 0], est[..., 1]) if log.n else np.zeros(est.shape[:2])
        pos = np.concatenate([est[..., :2], h[..., None]], axis=2)
        vel = np.concatenate([est[..., 2:4], np.zeros(est.shape[:2] + (1,))], axis=2)
        res = np.linalg.norm(log["force_desired"] - log["force_model"], axis=2)
        return cls(scenario, t, pos, vel, est, log["measured"], log["activations"],
                   log["force_desired"], log["force_model"], res)


def task_metrics(history: RunHistory) -> dict[str, Any]:
    """The scenario's metrics from a run's histories (``estimate_rms_m`` dropped, see above)."""
    finite = np.all(np.isfinite(history.estimates.reshape(len(history.t), -1)), axis=1)
    if len(history.t) < 10 or not np.any(finite):
        return {}
    m = compute_metrics(history).to_dict()
    m["estimate_rms_m"] = None
    for b in m.get("balls", []):
        b["estimate_rms_m"] = None
    return m


# -- one session: URLs in, report out -------------------------------------------------------

def _close_quietly(source: Any) -> None:
    with contextlib.suppress(Exception):
        source.close()


def run_session(scenario: Any, source_url: str, driver_url: str,
                duration_s: float | None = None, realtime: bool = True,
                recorder: Any = None, ready: Callable[[], None] | None = None,
                open_view: Callable[[], Any] | None = None,
                announce: Callable[[str], Any] | None = None,
                view_port: int | None = None) -> dict[str, Any]:
    """Open the source and the driver, run the scenario's control step, close; the report.

    Parameters
    ----------
    scenario : Scenario
        Platform and control settings (its plant and duration are not used).
    source_url, driver_url : str
        See :func:`magman.sources.open_source` and :func:`magman.drivers.open_driver`.
    duration_s : float or None
        Run time [s]; None: until SIGINT/SIGTERM.
    realtime : bool
        SCHED_FIFO, locked memory and a frozen GC for the loop.
    recorder : callable, optional
        Returns a :class:`magman.recording.Recorder` (``tick(k, t, measurements,
        status, cmd, stamps=...)`` every tick; it queues, its thread writes);
        called once the devices answer, so that bad input writes nothing.
    ready : callable, optional
        Called when the devices are open, just before the first tick.
    open_view : callable, optional
        Opens the live view once the control step is warm (e.g. ``lambda:
        magman.view.live.LiveView(scenario, port, "run", pace=False)``; the
        interface layer builds it, so this module imports no view code); its
        all-off button reaches the supervisor at the next tick, its stop ends the run.
    announce : callable, optional
        Called with the view's URL.
    view_port : int, optional
        Deprecated (one release): the port of a live view to open; use ``open_view``.

    Returns
    -------
    dict
        Timing figures, link counters and the task's metrics (see ``magman run --help``).

    Raises
    ------
    ValueError
        Bad URL, missing device (nothing is left open).
    """
    from magman.step_backends import make_control_step

    if isinstance(open_view, int) and not isinstance(open_view, bool):
        view_port, open_view = open_view, None  # the old positional view_port
    if view_port is not None:
        open_view = _view_on_port(scenario, view_port, "run")
    p = scenario.platform
    rate = p.rates.control_rate_hz
    source = open_source(source_url, scenario, clock=time.perf_counter)
    driver = open_driver(driver_url, p.coils.n_coils)
    step = make_control_step(scenario)
    warm_up(step, scenario)
    view = None
    if open_view is not None:
        view = open_view()  # a busy port: ValueError
        if announce is not None:
            announce(view.url)
    hook, rec = None, None
    with contextlib.ExitStack() as undo:  # a set-up step that fails closes what was opened
        if view is not None:
            undo.callback(view.close)
        driver.configure()
        undo.callback(driver.close)
        source.configure()
        undo.callback(_close_quietly, source)
        if recorder is not None:
            rec = recorder()
        undo.pop_all()  # all open: from here on the run's own finally closes them
    if rec is not None:

        def hook(i: int, t: float, meas: list, status: Any, cmd: Command, stamps: dict) -> None:
            rec.tick(i, t, meas, status, cmd, stamps=stamps)
    if view is not None and not hasattr(step.supervisor, "operator_off"):
        driver = _OperatorGate(driver, view.controls)  # a step without the operator's input
    rt = Runtime(step, source, driver, rate, scenario.initial.n_balls, p.coils.n_coils,
                 realtime=realtime)
    if view is not None:
        hook = _viewed(hook, view, step, rt)
    try:
        if ready is not None:
            ready()
        out = rt.run(duration_s, on_tick=hook)
    finally:
        if view is not None:
            view.close()
        try:
            end = driver.status()
        except Exception as exc:  # the report says so; the coils still go off below
            end = DriverStatus(ok=False, message=f"status failed: {exc}")
        with contextlib.suppress(Exception):
            source.close()
        driver.close()
        info = rec.close() if rec is not None else None
    report: dict[str, Any] = {"scenario": scenario.name, "seed": scenario.seed,
                              "model": scenario.model, "version": __version__,
                              "source": source_url, "driver": driver_url}
    report.update(timing_figures(out))
    sstats = source.stats() if hasattr(source, "stats") else {}
    dstats = driver.stats() if hasattr(driver, "stats") else {}
    report["frames_lost"] = sstats.get("frames_lost")
    report["commands_sent"] = dstats.get("commands_sent", out.ticks)
    report["all_off_ticks"] = int(np.nansum(out.log["all_off"]))
    report["fault_ticks"] = dict(sorted(out.fault_ticks.items()))
    report["driver_ok_at_end"] = end.ok
    report["driver_message"] = end.message
    # The link's round trips (command sent -> its ACK arrived), docs/protocol.md section 9.
    report["ack_rtt_p50_s"] = dstats.get("rtt_p50_s")
    report["ack_rtt_p99_s"] = dstats.get("rtt_p99_s")
    report["acks_late"] = dstats.get("acks_late")
    report["source_stats"] = sstats
    report["driver_stats"] = dstats
    hist = RunHistory.from_log(scenario, out.log, step.surface)
    report.update(task_metrics(hist))
    if info is not None:
        report["record"] = info
    if out.error is not None:
        raise out.error
    return report


def _viewed(hook: Any, view: Any, step: Any, rt: Runtime) -> Any:
    """The tick hook with a live view: the operator's buttons and the loop's health.

    The view's work (a non-blocking read of the controls every tick, a snapshot
    at 30 Hz) runs after the command was sent, outside the measured latency.
    """
    period = rt.period
    lat: deque[float] = deque(maxlen=int(round(1.0 / period)))
    state = {"ticks": 0, "missed": 0, "captured": math.nan}
    edges = np.linspace(0.0, 1e-3, 11)

    def viewed(i: int, t: float, meas: list, status: Any, cmd: Command, stamps: dict) -> None:
        if hook is not None:
            hook(i, t, meas, status, cmd, stamps)
        sent = stamps["sent_s"]
        lat.append(sent - stamps["woken_s"])
        state["ticks"] += 1
        state["missed"] += sent > stamps["release_s"] + period
        if meas:
            state["captured"] = max(m.capture_s for m in meas)
        health = None
        if view.publisher.due(t):
            a = np.fromiter(lat, float)
            health = {"deadline_miss_frac": state["missed"] / state["ticks"],
                      "step_latency_p99_s": float(np.percentile(a, 99)),
                      "latency_hist": np.histogram(np.minimum(a, edges[-1]), edges)[0].tolist(),
                      "latency_edges_s": edges.tolist(),
                      "frame_age_s": t - state["captured"]}
        view.tick(i, t, meas, status, cmd, health=health)
        c = view.controls
        if hasattr(step.supervisor, "operator_off"):
            step.supervisor.operator_off = bool(c.all_off)
        if c.stop:
            rt.request_stop("operator")

    return viewed


class _OperatorGate(Driver):
    """A driver that sends all-off while the operator's ``controls.all_off`` is set."""

    def __init__(self, driver: Driver, controls: Any) -> None:
        self.driver, self.controls, self.url = driver, controls, driver.url

    def send(self, activations: np.ndarray) -> None:
        """Forward the activations, or ALL_OFF while the operator holds the coils off."""
        if self.controls.all_off:
            self.driver.all_off()
        else:
            self.driver.send(activations)

    def all_off(self) -> None:
        self.driver.all_off()

    def status(self) -> Any:
        return self.driver.status()

    def stats(self) -> dict[str, Any]:
        return self.driver.stats() if hasattr(self.driver, "stats") else {}

    def close(self) -> None:
        self.driver.close()


def _view_on_port(scenario: Any, port: int, mode: str) -> Callable[[], Any]:
    """The deprecated ``view_port`` form: a LiveView opened here (warns, one release)."""
    import importlib
    import warnings

    warnings.warn("run_session(view_port=...) is deprecated: pass open_view=lambda: "
                  "magman.view.live.LiveView(scenario, port, 'run', pace=False)",
                  DeprecationWarning, stacklevel=3)
    live = importlib.import_module("magman.view.live")
    return lambda: live.LiveView(scenario, port, mode, pace=False)
