"""The digital twin: the platform as hardware-in-the-loop, in wall-clock time.

A :class:`Twin` is two processes that behave like the real coil modules and
the real camera, and know nothing about the controller:

* the **device** (this process): listens on ``UDP HOST:PORT`` and speaks the
  device side of :mod:`magman.protocol` version 2
  (:class:`~magman.protocol_device.DeviceEndpoint`: ``modules`` modules, each with
  its session and sequence state, ACKs with currents, its 50 ms watchdog, ERROR
  replies; a boot id per process: the twin stays "powered" between runs, every
  run is a new session).  It integrates the plant (either model) on its own
  clock with the last valid command's activations held, as the modules' current
  loops do, and samples the true state at every camera exposure;
* the **camera** (a child process): streams over ``TCP HOST:PORT`` what a
  camera delivers, with the real latency (thesis Sec 4.4): for the exposure
  starting at t_e the capture time is mid-exposure, t_e + T_exp/2, and

  - ``positions``: ball centres [m] with the camera noise, sent at
    t_e + 26.1 ms (exposure + transfer + processing: a calibrated tracker);
  - ``frames``: the rendered image (:mod:`magman.vision.render`: shading,
    spots, noise, Bayer mosaic, motion blur), sent at t_e + 26.1 - 4.6 ms
    (exposure + transfer); the runtime detects the balls itself.

Both stamp their messages with their own clock (microseconds since the twin
started); the runtime maps them to its clock.  The ball is held at its initial
position until the first command that is not an ALL_OFF arrives (the operator's
hand lets go when the run starts ticking; the driver's ALL_OFF check when it
opens does not count), so runs started a few seconds apart are comparable.
"""

from __future__ import annotations

import contextlib
import heapq
import math
import multiprocessing as mp
import os
import selectors
import signal
import socket
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from magman import protocol
from magman._version import __version__
from magman.coilfield import activation_to_weight
from magman.dynamics import PlantSpec, make_model
from magman.measurement import Command
from magman.metrics import compute_metrics
from magman.protocol_device import DeviceEndpoint
from magman.realtime import pin_to_cpu, realtime_priority
from magman.scenario import Scenario
from magman.sources.background import die_with_parent

CAMERA_MODES = ("positions", "frames")
HISTORY_S = 600.0
"""The twin keeps the true trajectory of this long for its truth metrics [s]."""
PROCESSING_S = 0.0046
"""Detection time of the thesis's vision system [s] (part of the 26.1 ms latency);
in ``frames`` mode the runtime spends its own instead."""


@dataclass(frozen=True)
class TwinConfig:
    """What the twin needs besides the scenario.

    Attributes
    ----------
    host : str
        Address to listen on (loopback by default: a bench, not a service).
    port : int
        UDP port of the device and TCP port of the camera (the same number).
    camera : str
        ``"positions"`` or ``"frames"``.
    duration_s : float or None
        Stop after this long [s] (None: until SIGTERM/SIGINT).
    seed : int
        Seed of the camera noise.
    modules : int
        Modules the device endpoint serves (the platform's coils in that many
        consecutive blocks, ids 0..modules-1).
    """

    host: str = "127.0.0.1"
    port: int = 7700
    camera: str = "positions"
    duration_s: float | None = None
    seed: int = 0
    modules: int = 1

    def __post_init__(self) -> None:
        if self.camera not in CAMERA_MODES:
            raise ValueError(f"--camera must be one of {', '.join(CAMERA_MODES)}, "
                             f"got {self.camera!r}")
        if not 0 < int(self.port) < 65536:
            raise ValueError(f"--port must be in 1..65535, got {self.port}")
        if self.duration_s is not None and not (self.duration_s > 0):
            raise ValueError(f"--duration must be positive, got {self.duration_s}")
        if not 1 <= int(self.modules) <= protocol.MAX_MODULES:
            raise ValueError(f"--modules must be in 1..{protocol.MAX_MODULES}, "
                             f"got {self.modules}")


def free_port(host: str = "127.0.0.1") -> int:
    """A port number free for both UDP and TCP on ``host`` (now), for :func:`bind_sockets`.

    Used by the tests and benchmarks that start a twin on an unused port; another
    process may still take the port before the twin binds it.
    """
    while True:
        t = socket.socket()
        t.bind((host, 0))
        port = t.getsockname()[1]
        u = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            u.bind((host, port))
            return port
        except OSError:
            continue
        finally:
            t.close()
            u.close()


def bind_sockets(host: str, port: int) -> tuple[socket.socket, socket.socket]:
    """The device's UDP socket and the camera's listening TCP socket, or a ValueError."""
    udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tcp = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    # A twin started again on the port of one that was killed (a power cycle) must not
    # wait for the old camera connections' TIME_WAIT; a live listener still refuses it.
    tcp.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        for s, kind in ((udp, "UDP"), (tcp, "TCP")):
            try:
                s.bind((host, port))
            except OSError as exc:
                reason = "in use" if exc.errno == 98 else exc.strerror
                raise ValueError(f"--port {port}: {kind} port {port} on {host} is {reason}") \
                    from None
        tcp.listen(4)
    except BaseException:
        udp.close()
        tcp.close()
        raise
    udp.setblocking(False)
    udp.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
    tcp.setblocking(False)
    return udp, tcp


class Twin:
    """The device process of the twin (see the module docstring).

    Parameters
    ----------
    scenario : Scenario
        The plant (model, platform, initial state); its controller is not used.
    config : TwinConfig
        Address, camera mode, duration, seed.
    """

    def __init__(self, scenario: Scenario, config: TwinConfig) -> None:
        self.scenario = scenario
        self.config = config
        p = scenario.platform
        self.coils = p.coils
        self.spec = PlantSpec.from_platform(p)
        self.plant = make_model(scenario.model, self.spec)
        pos0, vel0, spin0 = scenario.initial.arrays()
        self.n_balls = pos0.shape[0]
        self.x = self.plant.initial_state(pos0, vel0, spin=spin0)
        k, m = p.coils.n_coils, int(config.modules)
        if k % m or k // m > protocol.MAX_COILS:
            raise ValueError(f"--modules {m} must divide the {k} coils into modules of at "
                             f"most {protocol.MAX_COILS}")
        self.device = DeviceEndpoint([k // m] * m, p.coils.i_max_a)
        self.udp, self.tcp = bind_sockets(config.host, config.port)
        self.w = np.zeros(p.coils.n_coils)
        self.t_plant = 0.0
        self.held = True
        self.event: str | None = None
        self.event_time_s: float | None = None
        self.frames_captured = 0
        self.acks_sent = 0
        self._stop = False
        # The true state at every applied command, for the truth metrics: a ring of the
        # last HISTORY_S seconds at 270 Hz (float32: 6 MB per ball and 10 minutes).
        n = int(HISTORY_S * 300)
        self._hist_t = np.zeros(n)
        self._hist_pos = np.zeros((n, self.n_balls, 3), np.float32)
        self._hist_vel = np.zeros((n, self.n_balls, 3), np.float32)
        self._hist_u = np.zeros((n, p.coils.n_coils), np.float32)
        self._n_hist = 0
        self._warm_up()
        self._camera: Any = None
        self._pipe: Any = None
        self.camera_stats: dict[str, Any] = {}
        self.view: Any = None  # a LiveView of the plant (attach_view)
        self.estop = False  # the view's all-off: the device's emergency stop

    # -- plant -----------------------------------------------------------------------------
    def _warm_up(self) -> None:
        """Compile the integrator and maps now, not on the first command."""
        w = activation_to_weight(np.full(self.coils.n_coils, 0.5), self.coils)
        self.plant.advance(self.x.copy(), w, 0.0, 1e-3)
        self.plant.kinematics(self.x)
        if hasattr(self.plant, "orientation"):
            self.plant.orientation(self.x)

    def _advance(self, t: float) -> None:
        """Integrate the plant to twin time ``t`` with the held weights."""
        dt = t - self.t_plant
        if dt <= 0:
            return
        if self.held or self.event is not None:
            self.t_plant = t
            return
        x, ev = self.plant.advance(self.x, self.w, self.t_plant, dt)
        self.x = x
        self.t_plant = t
        if ev is not None:
            self.event, self.event_time_s = ev, t

    def _record(self, t: float) -> None:
        c, v = self.plant.kinematics(self.x)
        i = self._n_hist % len(self._hist_t)
        self._hist_t[i], self._hist_pos[i], self._hist_vel[i] = t, c, v
        self._hist_u[i] = self.device.activations
        self._n_hist += 1

    # -- live view -----------------------------------------------------------------------------
    def attach_view(self, view: Any, announce: Any = None) -> None:
        """Serve a live view of the plant (true state, held activations, device counters).

        ``view`` is an open :class:`magman.view.live.LiveView` of this twin's scenario
        (``LiveView(twin.scenario, port, "twin", pace=False)``; the interface layer
        builds it, so this module imports no view code).  The page's all-off button is
        the device's emergency stop: commands are still received and acknowledged, but
        every coil stays off until "drive" is pressed.  A port number in place of
        ``view`` (the old form) still opens one here, with a DeprecationWarning.
        """
        if isinstance(view, int) and not isinstance(view, bool):
            import importlib
            import warnings

            warnings.warn("Twin.attach_view(port) is deprecated: pass an open "
                          "magman.view.live.LiveView(twin.scenario, port, 'twin', pace=False)",
                          DeprecationWarning, stacklevel=2)
            view = importlib.import_module("magman.view.live").LiveView(
                self.scenario, view, "twin", pace=False)
        self.view = view
        if announce is not None:
            announce(self.view.url)

    def _publish(self, k: int, now: float) -> None:
        view = self.view
        if not view.publisher.due(now):
            view.publisher.poll_controls()
        else:
            c, v = self.plant.kinematics(self.x)
            nan = np.full((self.n_balls, 4), np.nan)
            u = np.zeros(self.coils.n_coils) if self.estop else self.device.activations
            cmd = Command(now, u, nan, nan[:, :2], nan[:, :2], all_off=self.estop,
                          faults=("estop",) if self.estop else ())
            view.tick(k, now, None, None, cmd, centres=c,
                      health={k: v for k, v in self.device.counters().items()
                              if k in ("commands_received", "command_seq_gaps",
                                       "watchdog_trips")})
        estop = bool(view.controls.all_off)
        if estop != self.estop:
            self.estop = estop
            self.w = np.zeros_like(self.w) if estop else activation_to_weight(
                self.device.activations, self.coils)
        if view.controls.stop:
            self._stop = True

    def close(self) -> None:
        """Release the sockets and the view (when :meth:`serve` was not run)."""
        if self.view is not None:
            self.view.close()
        self.udp.close()
        self.tcp.close()

    # -- camera ------------------------------------------------------------------------------
    def _start_camera(self, epoch: float) -> None:
        ctx = mp.get_context("fork")
        parent, child = ctx.Pipe(duplex=True)
        cam = self.scenario.platform.camera
        self._camera = ctx.Process(
            target=_camera_main, name="magman-twin-camera", daemon=True,
            args=(child, parent, self.tcp, self.udp, self.scenario, self.config.camera, epoch,
                  self.config.seed, cam.latency_s, cam.noise_std_m))
        self._camera.start()
        child.close()
        self._pipe = parent
        if not parent.poll(120.0):
            raise RuntimeError("the twin's camera did not start")
        msg = parent.recv()
        if msg != "ready":
            raise RuntimeError(f"the twin's camera failed: {msg}")

    def _capture(self, k: int, t_exposure: float, t_capture: float) -> None:
        self._advance(t_capture)
        c, v = self.plant.kinematics(self.x)
        q = self.plant.orientation(self.x) if hasattr(self.plant, "orientation") else None
        lost = self.event is not None
        try:
            self._pipe.send((k, t_exposure, t_capture, c, v, q, lost))
        except (BrokenPipeError, OSError):
            self._stop = True
        self.frames_captured += 1

    # -- main loop ---------------------------------------------------------------------------
    def _on_signal(self, signum: int, frame: Any) -> None:
        self._stop = True

    def serve(self, ready: Any = None) -> dict[str, Any]:
        """Run until the duration has passed or a signal arrives; returns the report.

        Parameters
        ----------
        ready : callable, optional
            Called once when the device and camera listen (e.g. to print "ready").
        """
        old = {s: signal.signal(s, self._on_signal) for s in (signal.SIGTERM, signal.SIGINT)}
        epoch = time.monotonic()
        try:
            self._start_camera(epoch)
            sched = realtime_priority(20)
            pinned = pin_to_cpu("first")  # the devices' own processors: not the loop's CPU
            if pinned:
                sched += f", {pinned}"
            cam = self.scenario.platform.camera
            period, half_exp = cam.period_s, 0.5 * cam.exposure_s
            sel = selectors.DefaultSelector()
            sel.register(self.udp, selectors.EVENT_READ)
            epoch = time.monotonic()  # the twin's clock starts when it listens
            self._pipe.send(("epoch", epoch))
            if ready is not None:
                ready()
            k = 0
            dur = self.config.duration_s if self.config.duration_s is not None else math.inf
            while not self._stop:
                now = time.monotonic() - epoch
                if now >= dur:
                    break
                t_next_cap = k * period + half_exp
                timeout = min(t_next_cap, self.device.watchdog_deadline_s, dur, now + 0.05) - now
                sel.select(max(0.0, timeout))
                now = time.monotonic() - epoch
                while k * period + half_exp <= now:
                    self._capture(k, k * period, k * period + half_exp)
                    k += 1
                    if self.view is not None:
                        self._publish(k, now)
                self._receive(now)
                if self.device.check_watchdog(now):
                    self._advance(now)
                    self.w = np.zeros_like(self.w)
                    if not self.held:
                        self._record(now)
            t_end = time.monotonic() - epoch
            self._advance(t_end)
        finally:
            for s, h in old.items():
                signal.signal(s, h)
            self._shutdown()
        return self.report(t_end, sched)

    def _receive(self, now: float) -> None:
        while True:
            try:
                data, addr = self.udp.recvfrom(65536)
            except OSError:  # BlockingIOError included: nothing more to read
                return
            self._advance(now)
            received = self.device.commands_received
            reply = self.device.receive(data, now)
            applied = self.device.commands_received > received
            if applied and self.held and not self.device.last_all_off:
                self.held = False  # the run's first tick: the operator lets go
            # Every frame may have changed the outputs (an ALL_OFF of any version or
            # session switches off even when it is refused).
            self.w = activation_to_weight(self.device.activations, self.coils)
            if self.estop:
                self.w = np.zeros_like(self.w)
            if applied and not self.held:
                self._record(now)
            if reply is None:
                continue
            with contextlib.suppress(OSError):
                self.udp.sendto(reply, addr)
                if reply[2] == protocol.ACK:
                    self.acks_sent += 1

    def _shutdown(self) -> None:
        if self.view is not None:
            self.view.close()
        if self._pipe is not None:
            with contextlib.suppress(OSError, BrokenPipeError, EOFError):
                self._pipe.send(None)
                if self._pipe.poll(2.0):
                    self.camera_stats = self._pipe.recv()
        if self._camera is not None:
            self._camera.join(2.0)
            if self._camera.is_alive():
                self._camera.terminate()
                self._camera.join(1.0)
        self.udp.close()
        self.tcp.close()

    def report(self, t_end: float, sched: str = "") -> dict[str, Any]:
        """The twin's figures (device counters, camera, plant truth)."""
        d: dict[str, Any] = {"scenario": self.scenario.name, "seed": self.config.seed,
                             "model": self.scenario.model, "version": __version__,
                             "camera": self.config.camera, "port": self.config.port,
                             "duration_s": t_end, "scheduler": sched}
        d.update(self.device.counters())
        d.update({"acks_sent": self.acks_sent, "frames_captured": self.frames_captured,
                  "plant_event": self.event, "plant_event_time_s": self.event_time_s})
        d.update(self.camera_stats)
        d["truth"] = self.truth_metrics()
        return d

    def truth_metrics(self) -> dict[str, Any] | None:
        """Metrics of the true trajectory, sampled at every applied command, from the release
        (the last :data:`HISTORY_S` seconds)."""
        if self._n_hist < 10:
            return None

        n = len(self._hist_t)
        order = np.arange(self._n_hist - min(self._n_hist, n), self._n_hist) % n
        t = self._hist_t[order]
        res = _TruthRun(self.scenario, t - t[0], self._hist_pos[order].astype(float),
                        self._hist_vel[order].astype(float), self._hist_u[order].astype(float),
                        self.event)
        m = compute_metrics(res).to_dict()
        m.pop("estimate_rms_m", None)
        for b in m.get("balls", []):
            b.pop("estimate_rms_m", None)
        return m


@dataclass
class _TruthRun:
    """What :func:`magman.metrics.compute_metrics` reads, from the twin's true histories."""

    scenario: Scenario
    t: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    activations: np.ndarray
    event: str | None

    def __post_init__(self) -> None:
        self.estimates = np.concatenate([self.positions[:, :, :2], self.velocities[:, :, :2]],
                                        axis=2)
        self.allocation_residual = np.zeros(self.positions.shape[:2])
        self.reference = None
        self.collisions = 0


# -- the camera process ------------------------------------------------------------------------

def _camera_main(pipe: Any, parent_end: Any, listener: socket.socket, udp: socket.socket,
                 scenario: Scenario, mode: str, epoch: float, seed: int, latency_s: float,
                 noise_std_m: float) -> None:
    """The camera: renders or measures each snapshot and streams it at its delivery time."""
    die_with_parent()
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the device process decides when to stop
    parent_end.close()
    udp.close()
    try:
        cam = _Camera(scenario, mode, seed, latency_s, noise_std_m)
    except Exception as exc:  # report, never hang the parent
        pipe.send(f"{type(exc).__name__}: {exc}")
        return

    realtime_priority(5)  # below the device and the control loop, above everything else
    pin_to_cpu("first")  # with the device: the camera is hardware too
    pipe.send("ready")
    cam.run(pipe, listener, epoch)


class _Camera:
    def __init__(self, scenario: Scenario, mode: str, seed: int, latency_s: float,
                 noise_std_m: float) -> None:
        self.mode = mode
        self.rng = np.random.default_rng(seed + 7919)
        self.seed = seed
        self.noise = float(noise_std_m)
        p = scenario.platform
        self.rb = p.ball.radius_m
        self.delay = latency_s - (PROCESSING_S if mode == "frames" else 0.0)
        self.subscribers: list[socket.socket] = []
        self.subscribers_seen = 0
        self.frames_sent = 0
        self.frames_dropped = 0
        if mode == "frames":
            from magman.vision.pinhole import PinholeCamera
            from magman.vision.render import Renderer, default_looks

            self.renderer = Renderer(PinholeCamera.overhead(), p.surface)
            self.looks = default_looks(scenario.initial.n_balls, self.rb)
            pos0 = scenario.initial.arrays()[0]
            self.renderer.render(np.column_stack([pos0, np.full(len(pos0), self.rb)]),
                                 self.looks, seed=seed)  # compile before the clock runs

    def _message(self, snap: tuple) -> tuple[float, int, float, Any]:
        k, t_exp, t_cap, c, v, q, lost = snap
        if self.mode == "positions":
            xy = np.array(c[:, :2], dtype=float)
            if self.noise > 0:
                xy += self.rng.normal(0.0, self.noise, size=xy.shape)
            if lost:
                xy[:] = np.nan
            return t_exp + self.delay, k, t_cap, xy
        world = np.array(c, dtype=float)
        world[:, 2] += self.rb
        if lost:
            world[:, 0] += 10.0  # off the image: the ball left the surface
        img = self.renderer.render(world, self.looks, q, v, seed=self.seed + k).image
        return t_exp + self.delay, k, t_cap, img

    def run(self, pipe: Any, listener: socket.socket, epoch: float) -> None:
        """Serve until the device process says stop (or dies).

        One snapshot is taken from the pipe at a time and due frames are sent
        in between; a snapshot whose delivery time has already passed when the
        camera gets to it is dropped (a real camera loses a frame rather than
        delivering a backlog).
        """
        sel = selectors.DefaultSelector()
        sel.register(pipe, selectors.EVENT_READ, "pipe")
        sel.register(listener, selectors.EVENT_READ, "listen")
        pending: list[tuple[float, int, float, Any]] = []
        while True:
            now = time.monotonic() - epoch
            while pending and pending[0][0] <= now:
                _, k, t_cap, data = heapq.heappop(pending)
                self._publish(k, t_cap, data, time.monotonic() - epoch)
                now = time.monotonic() - epoch
            timeout = (pending[0][0] - now) if pending else 0.1
            for key, _ in sel.select(max(0.0, timeout)):
                if key.data == "listen":
                    with contextlib.suppress(OSError):
                        conn, _ = listener.accept()
                        conn.setblocking(True)
                        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                        conn.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 8 << 20)
                        self.subscribers.append(conn)
                        self.subscribers_seen += 1
                    continue
                try:
                    snap = pipe.recv()
                except (EOFError, OSError):
                    return self._close(None)
                if snap is None:
                    return self._close(pipe)
                if snap[0] == "epoch":
                    epoch = snap[1]
                    continue
                if snap[1] + self.delay < time.monotonic() - epoch:
                    self.frames_dropped += 1
                    continue
                heapq.heappush(pending, self._message(snap))

    def _publish(self, k: int, t_cap: float, data: Any, t_send: float) -> None:
        if not self.subscribers:
            return
        if self.mode == "positions":
            frame = protocol.encode_positions(k, protocol.us(t_cap), protocol.us(t_send), data)
        else:
            frame = protocol.encode_image(k, protocol.us(t_cap), protocol.us(t_send), data)
        msg = protocol.length_prefixed(frame)
        for s in list(self.subscribers):
            try:
                s.sendall(msg)
            except OSError:
                self.subscribers.remove(s)
                s.close()
        self.frames_sent += 1

    def _close(self, pipe: Any) -> None:
        for s in self.subscribers:
            with contextlib.suppress(OSError):
                s.close()
        if pipe is not None:
            with contextlib.suppress(OSError):
                pipe.send({"frames_published": self.frames_sent,
                           "camera_frames_dropped": self.frames_dropped,
                           "subscribers": self.subscribers_seen})
        os._exit(0)
