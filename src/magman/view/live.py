"""A live view attached to a loop: the server, the publisher, and pacing for simulations.

:class:`LiveView` is a tick hook (:data:`magman.objects_loop.TickHook`) and a
source of operator controls (``controls.all_off``, ``controls.stop``) for
:func:`magman.simulation.simulate` and the real-time runtime.  Viewed, a
simulation is paced to wall-clock time (``speed`` simulated seconds per
second) so that a person can watch it; the simulation's results do not depend
on the pacing (it never reads the clock), only on the operator's buttons.
"""

from __future__ import annotations

import time
from collections import deque
from typing import Any

import numpy as np

from magman.measurement import Command
from magman.view.layout import scenario_layout
from magman.view.publisher import Controls, LoopStatus, ViewPublisher, snapshot
from magman.view.server import ViewServer


class LiveView:
    """Serve one run on ``http://127.0.0.1:PORT/``.

    Parameters
    ----------
    port : int
        TCP port (0: a free one; see :attr:`url`).
    mode : str
        ``"simulate"``, ``"run"`` or ``"twin"`` (shown on the page).
    pace : bool
        Sleep so that simulated time follows wall-clock time (simulations).
    speed : float
        Simulated seconds per wall-clock second when pacing.
    scenarios : list of str, optional
        Scenario names the page may offer.
    rate_hz : float
        Snapshots per second.
    """

    def __init__(self, scenario: Any, port: int, mode: str = "simulate", pace: bool = True,
                 speed: float = 1.0, scenarios: list[str] | None = None,
                 rate_hz: float = 30.0) -> None:
        if not (0 < speed <= 100):
            raise ValueError(f"--speed must be in (0, 100], got {speed!r}")
        self.server = ViewServer(port)
        self.publisher = ViewPublisher(self.server, scenario_layout(
            scenario, mode, scenarios, controls=("stop", "all_off") +
            (("scenario",) if scenarios else ())), rate_hz)
        self.pace, self.speed = pace, speed
        self._wall0: float | None = None
        self._tick_walls: deque[float] = deque(maxlen=270)
        self.health: dict[str, Any] = {}
        self._measured: np.ndarray | None = None
        self.switchable = bool(scenarios)

    @property
    def url(self) -> str:
        """The page's address."""
        return self.server.url

    @property
    def controls(self) -> Controls:
        """The operator's controls, updated by every tick."""
        return self.publisher.controls

    def restart(self, scenario: Any, mode: str, scenarios: list[str] | None = None) -> None:
        """Show a new run (another scenario) on the same page."""
        self.publisher.layout = scenario_layout(scenario, mode, scenarios, controls=(
            "stop", "all_off") + (("scenario",) if scenarios else ()))
        self.server.send(__import__("json").dumps(self.publisher.layout).encode())
        self.publisher.controls.scenario = None
        self.publisher.controls.stop = False
        self._wall0 = None

    def tick(self, k: int, t_s: float, measurements: Any, driver_status: Any, cmd: Command,
             centres: np.ndarray | None = None, velocities: np.ndarray | None = None,
             health: dict[str, Any] | None = None) -> None:
        """One tick of the loop (the recorder's interface): publish when due, pace.

        Parameters
        ----------
        t_s : float
            Tick time [s] on the loop's clock.
        measurements : list of Measurement
            Delivered this tick (the newest is shown until the next one).
        centres, velocities : ndarray, optional
            The true ball states (simulation only).
        health : dict, optional
            The loop's health figures (tick rate, deadline misses, latency histogram).
        """
        now = time.perf_counter()
        if self._wall0 is None:
            self._wall0 = now - t_s / self.speed
        self._tick_walls.append(now)
        if measurements:
            self._measured = max(measurements, key=lambda m: m.capture_s).positions_m
        was_off = self.publisher.controls.all_off
        controls = self.publisher.poll_controls()
        if controls.all_off and not was_off:
            # Arrived during tick k's hook: the loop applies it from tick k + 1 on.
            controls.all_off_requested_tick = k
        if controls.scenario and self.switchable:
            controls.stop = True  # the run ends; simulate_viewed starts the chosen one
        if self.publisher.due(t_s):
            w = self._tick_walls
            rate = (len(w) - 1) / (w[-1] - w[0]) if len(w) > 1 and w[-1] > w[0] else None
            h = {"tick_rate_hz": rate, **self.health, **(health or {})}
            self.publisher.offer(t_s, lambda: snapshot(
                k, t_s, cmd.activations, cmd.estimate, cmd.force_desired, centres,
                self._measured, cmd.reference, LoopStatus(cmd.all_off, cmd.faults, h)))
        if self.pace:
            delay = self._wall0 + t_s / self.speed - time.perf_counter()
            if delay > 0:
                time.sleep(delay)

    def close(self) -> None:
        """Stop the server."""
        self.server.close()

    def __enter__(self) -> LiveView:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class Tee:
    """Hand each tick to several taps with the recorder's ``tick`` interface (None skipped)."""

    def __init__(self, *taps: Any) -> None:
        self.taps = [tap for tap in taps if tap is not None]

    def tick(self, *args: Any) -> None:
        """Forward one tick to every tap."""
        for tap in self.taps:
            tap.tick(*args)


class _Either:
    """The page's controls, with a second source that can also ask the loop to stop."""

    def __init__(self, page: Any, other: Any) -> None:
        self.page, self.other = page, other

    @property
    def stop(self) -> bool:
        return bool(self.page.stop or self.other.stop)

    @property
    def all_off(self) -> bool:
        return bool(self.page.all_off)


def simulate_viewed(scenario: Any, port: int, speed: float = 1.0,
                    scenarios: list[str] | None = None, load: Any = None,
                    announce: Any = None, recorder: Any = None, stop: Any = None,
                    **kwargs: Any) -> Any:
    """:func:`magman.simulation.simulate` with a live view, paced to wall-clock time.

    The page's "scenario" control (when ``scenarios`` and ``load`` are given)
    ends the current run and starts the chosen one on the same page; the
    result of the last run is returned.

    Parameters
    ----------
    scenario : Scenario
        The first run.
    speed : float
        Simulated seconds per wall-clock second.
    scenarios : list of str, optional
        Names the page may switch to.
    load : callable, optional
        ``load(name) -> Scenario`` for those names.
    announce : callable, optional
        Called with the page's URL once it is served.
    recorder : Recorder, optional
        Records the (first) run beside the view.
    stop : object, optional
        A second source of ``stop`` (e.g. :class:`magman.interrupts.StopOnSignal`):
        when it is set the run ends at its next tick, as with the page's stop.
    **kwargs
        Passed on to ``simulate`` (progress, ...).
    """
    from magman.simulation import simulate

    with LiveView(scenario, port, "simulate", True, speed, scenarios) as view:
        if announce is not None:
            announce(view.url)
        while True:
            controls = view.controls if stop is None else _Either(view.controls, stop)
            result = simulate(scenario, recorder=Tee(recorder, view), controls=controls,
                              **kwargs)
            recorder = None  # a recording holds one run
            nxt = view.controls.scenario
            if result.event != "stopped" or not (nxt and load is not None) or \
                    (stop is not None and stop.stop):
                return result
            scenario = load(nxt)
            view.restart(scenario, "simulate", scenarios)
