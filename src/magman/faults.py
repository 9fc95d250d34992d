"""Fault injection: what goes wrong between the ball and the coils, on purpose.

A scenario's ``[faults]`` table (:class:`~magman.loop_params.FaultConfig`, which
lists the keys; docs/runtime.md shows the shipped fault scenarios) describes the
faults.  :class:`FaultInjector` applies them to the measurements of any source
(``simulate``'s camera model, the twin's camera); :class:`SimulatedLink` stalls
the coil link, and the device keeps its last command until its own watchdog
(``device_watchdog_s``, 50 ms as docs/protocol.md specifies) switches the coils
off.  A stalled source repeats its last frame (same capture time and frame id),
as a hung frame grabber does; an outlier is, equally often, a finite offset of
``outlier_offset_m`` in a random direction, 1e30 or NaN; an out-of-order frame
is held back 1.5 camera periods, so that it arrives after its successor.  The
injector draws from its own generator (seeded from the scenario's seed), so that
a scenario without faults draws exactly the camera noise it drew before faults
existed.

:func:`fault_metrics` measures the reactions: ``fault_to_all_off_s`` (from the
ball's removal to the first tick with every activation 0),
``max_activation_after_all_off`` (until the ball is back) and
``max_estimate_jump_m`` (largest single-tick change of any estimated position).
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numba as nb
import numpy as np

from magman.drivers.base import DriverStatus
from magman.loop_params import FaultConfig
from magman.measurement import Measurement


@nb.njit(cache=True)
def _draw_frame(rng: np.random.Generator, n_balls: int
                ) -> tuple[np.ndarray, np.ndarray, int, int]:
    # One frame's draws, all of them every frame, so that one fault's rate does not
    # shift another fault's draws: u (6,), the outliers' angles (B,) [rad], ball, kind.
    # Compiled once for apply() and predraw() alike (numba's Generator draws numpy's
    # numbers in numpy's order and leaves its state as numpy would).
    u = rng.random(6)
    angle = rng.uniform(0, 2 * np.pi, size=n_balls)
    ball = rng.integers(0, n_balls)
    kind = rng.integers(0, 3)
    return u, angle, ball, kind


@nb.njit(cache=True)
def _predraw_kernel(rng: np.random.Generator, n_frames: int, n_balls: int,
                    outlier_rate: float, loss_rate: float, out: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray]:
    # _draw_frame for n_frames frames: the codes and losses into out (n_frames, 3, 2);
    # returns which frames have an outlier and the angle of its ball [rad], whose
    # offsets the caller computes.  0.2 s of Python per 20 members of a fault scenario
    # when each frame was drawn from Python.
    hit = np.zeros(n_frames, dtype=np.bool_)
    angle_of = np.zeros(n_frames)
    for i in range(n_frames):
        u, angle, ball, kind = _draw_frame(rng, n_balls)
        if u[0] < outlier_rate:
            out[i, 0, 0] = kind + 1
            out[i, 0, 1] = ball
            hit[i] = True
            angle_of[i] = angle[ball]
        out[i, 2, 0] = 1.0 if u[1] < loss_rate else 0.0
    return hit, angle_of


def _in(windows: tuple[tuple[float, float], ...], t: float) -> bool:
    return any(a <= t < b for a, b in windows)


class FaultInjector:
    """Applies a :class:`FaultConfig` to measurements as they are captured.

    Parameters
    ----------
    seed : int
        Seed of the injector's own generator.
    camera_period_s : float
        T_cam [s] (the out-of-order hold-back is 1.5 periods).
    """

    def __init__(self, config: FaultConfig, seed: int, camera_period_s: float) -> None:
        self.config = config
        self.rng = np.random.default_rng([int(seed), 0xFA175])
        self.period = float(camera_period_s)
        self.last_good: Measurement | None = None
        self.counts: dict[str, int] = {}

    def _count(self, name: str) -> None:
        self.counts[name] = self.counts.get(name, 0) + 1

    def _draw(self, n_balls: int) -> tuple[np.ndarray, np.ndarray, int, int]:
        # one frame's draws (_draw_frame, which predraw's kernel calls too)
        u, angle, ball, kind = _draw_frame(self.rng, int(n_balls))
        return u, angle, int(ball), int(kind)

    def _offset(self, angle: float) -> np.ndarray:
        # a finite outlier's displacement (2,) [m]
        return self.config.outlier_offset_m * np.array([np.cos(angle), np.sin(angle)])

    def predraw(self, n_frames: int, n_balls: int) -> np.ndarray:
        """The draws of the next ``n_frames`` frames, as the compiled camera applies them.

        Draws from this injector's generator exactly what :meth:`apply` would draw
        for each of those frames (it then draws nothing more); returns
        (n_frames, 3, 2): per frame ``[code, ball]`` (code 0: no outlier, 1: the
        finite offset, 2: 1e30, 3: NaN), ``[dx, dy]`` the finite offset [m], and
        ``[lost, 0]`` (1: the frame is lost).  Only for the faults
        :func:`compiled_reason` accepts (no stall windows: their frames draw nothing).
        """
        c = self.config
        out = np.zeros((n_frames, 3, 2))
        hit, angle = _predraw_kernel(self.rng, n_frames, n_balls, c.outlier_rate,
                                     c.frame_loss_rate, out)
        # the offsets as _offset computes them (numpy's cos and sin, not the compiled
        # libm's: the same bits as apply()'s on any machine)
        for i in np.flatnonzero(hit):
            out[i, 1] = self._offset(angle[i])
        return out

    def apply(self, m: Measurement) -> list[Measurement]:
        """What the source delivers for the captured frame ``m`` (zero, one or two frames).

        The returned measurements carry their (possibly changed) delivery times;
        the caller delivers them when those times come.
        """
        c = self.config
        t = m.capture_s
        if not c.active:
            return [m]
        if _in(c.stall_windows_s, t):
            self._count("stalled")
            if self.last_good is None:
                return []
            return [replace(self.last_good, delivery_s=m.delivery_s)]
        pos = np.array(m.positions_m, dtype=float)
        if not c.ball_present(t):
            pos[:] = np.nan
        u, angle, ball, kind = self._draw(pos.shape[0])
        if u[0] < c.outlier_rate and np.all(np.isfinite(pos[ball])):
            self._count("outlier")
            if kind == 0:
                pos[ball] += self._offset(angle[ball])
            elif kind == 1:
                pos[ball] = 1e30
            else:
                pos[ball] = np.nan
        out = replace(m, positions_m=pos)
        self.last_good = out
        if _in(c.dropout_windows_s, t):
            self._count("dropout")
            return []
        if u[1] < c.frame_loss_rate:
            self._count("lost")
            return []
        if u[2] < c.late_rate:
            self._count("late")
            out = replace(out, delivery_s=out.delivery_s + c.late_delay_s)
        elif u[3] < c.out_of_order_rate:
            self._count("out_of_order")
            out = replace(out, delivery_s=out.delivery_s + 1.5 * self.period)
        if u[4] < c.duplicate_rate:
            self._count("duplicate")
            return [out, out]
        return [out]


def compiled_reason(config: FaultConfig) -> str | None:
    """Why the compiled camera model cannot inject ``config``'s faults (None: it can).

    It injects outlier frames, lost frames and the ball's removal
    (:meth:`FaultInjector.predraw`, :func:`magman.member_steps.camera_tick`); the
    others need the tick-by-tick loop.  Names the first key it cannot inject.
    """
    for name in ("dropout_windows_s", "stall_windows_s", "driver_stall_windows_s"):
        if getattr(config, name):
            return f"faults.{name} = {list(getattr(config, name))} (batched: none)"
    for name in ("duplicate_rate", "out_of_order_rate", "late_rate"):
        if getattr(config, name) > 0:
            return f"faults.{name} = {getattr(config, name)} (batched: 0)"
    return None


class SimulatedLink:
    """The coil link in simulation: commands reach the plant unless the link is stalled.

    The device side keeps its last command until its watchdog switches the
    coils off; the host side sees the acknowledgements stop (``last_ack_age_s``
    grows), which is what :class:`magman.supervisor.Supervisor` reacts to.

    Parameters
    ----------
    config : FaultConfig
        The stall windows and the device watchdog.
    """

    def __init__(self, config: FaultConfig, n_coils: int) -> None:
        self.config = config
        self.held = np.zeros(n_coils)
        self.last_rx_s: float | None = None
        self.sent = 0
        self.acked = 0

    def status(self, t_s: float) -> Any:
        """The driver's status at ``t_s`` as the host sees it."""
        age = float("nan") if self.last_rx_s is None else t_s - self.last_rx_s
        return DriverStatus(ok=True, sent=self.sent, acked=self.acked, last_ack_age_s=age,
                            message="stalled" if self.config.driver_stalled(t_s) else "")

    def transmit(self, t_s: float, activations: np.ndarray) -> np.ndarray:
        """Send at ``t_s``; returns what the coils hold over the next tick."""
        self.sent += 1
        if not self.config.driver_stalled(t_s):
            self.held = np.array(activations, dtype=float)
            self.last_rx_s = t_s
            self.acked += 1
        elif self.last_rx_s is None or t_s - self.last_rx_s >= self.config.device_watchdog_s:
            self.held = np.zeros_like(self.held)  # the device's watchdog
        return self.held


def fault_metrics(t: np.ndarray, activations: np.ndarray, estimates: np.ndarray,
                  config: FaultConfig) -> dict[str, float | None]:
    """Reactions to the injected faults (see the module docstring).

    Parameters
    ----------
    t : ndarray (N,)
        Tick times [s].
    activations : ndarray (N, K)
        Commanded activations.
    estimates : ndarray (N, B, >=2)
        Estimated positions [m] in the first two columns.
    """
    out: dict[str, float | None] = {}
    pos = np.asarray(estimates)[:, :, :2]
    if len(t) > 1:
        jump = np.linalg.norm(np.diff(pos, axis=0), axis=2)
        jump = jump[np.isfinite(jump)]
        out["max_estimate_jump_m"] = float(jump.max()) if jump.size else None
    else:
        out["max_estimate_jump_m"] = None
    if config.ball_removed_s >= 0:
        # The coils may be all off by chance (a ball on the slope gets no push): the
        # reaction is the first all-off tick after the removal from which the coils
        # stay off until the ball is back (or the run ends).
        end = config.ball_returned_s if config.ball_returned_s >= 0 else np.inf
        window = (t >= config.ball_removed_s) & (t < end)
        idx = np.flatnonzero(window)
        off = np.all(activations[idx] == 0.0, axis=1) if idx.size else np.zeros(0, bool)
        if idx.size and off[-1]:
            on = np.flatnonzero(~off)
            first = idx[on[-1] + 1] if on.size else idx[0]
            out["fault_to_all_off_s"] = float(t[first] - config.ball_removed_s)
            out["max_activation_after_all_off"] = float(np.max(activations[first:idx[-1] + 1]))
        else:
            out["fault_to_all_off_s"] = None
            out["max_activation_after_all_off"] = None
    return out
