"""The windows of a recording: where the model is started and what it is compared with.

As the thesis compared its model with the platform in 2 s windows (Sec 3.7,
Fig. 3.4), a recording is cut into blocks of :data:`BLOCK_S`: two of every three
hold the *fit* windows (of ``fit_window_s`` each), the third one *verification*
window.  A window's start state is a local quadratic fit of the frames around
its start (:func:`start_state`).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from magman.identify.recordings import Recording
from magman.identify.shooting import Shooter

__all__ = ["BLOCK_S", "Window", "cut", "start_state"]

BLOCK_S = 2.0
"""Length of the alternating fit / verification blocks [s] (the thesis's 2 s windows)."""
START_SPAN_S = 0.1
"""Half-width of the frames a start state is estimated from [s] (9 frames at 45 Hz)."""


@dataclasses.dataclass(frozen=True)
class Window:
    """One stretch of one recording, simulated from its start tick.

    Attributes
    ----------
    log : int
        Index of the recording.
    start : int
        First tick on the recording's control grid (:class:`Shooter`).
    steps : int
        Ticks simulated.
    frames : numpy.ndarray
        Indices of the recording's frames compared, every ball seen.
    t_rel_s : numpy.ndarray
        Their stamps relative to the start tick [s].
    x0 : numpy.ndarray
        (B, 4) start state estimated from the frames: x, y [m], vx, vy [m/s].
    """

    log: int
    start: int
    steps: int
    frames: np.ndarray
    t_rel_s: np.ndarray
    x0: np.ndarray


def start_state(rec: Recording, t_s: float) -> np.ndarray | None:
    """(B, 4) position and velocity at ``t_s`` from a quadratic through nearby frames.

    None if fewer than 5 frames with every ball seen lie within
    :data:`START_SPAN_S` of ``t_s``.
    """
    seen = np.isfinite(rec.positions_m).all(axis=(1, 2))
    near = seen & (np.abs(rec.t_s - t_s) <= START_SPAN_S)
    if near.sum() < 5:
        return None
    dt = rec.t_s[near] - t_s
    B = rec.n_balls
    out = np.empty((B, 4))
    v = np.vander(dt, 3)  # columns dt^2, dt, 1
    coef, *_ = np.linalg.lstsq(v, rec.positions_m[near].reshape(len(dt), -1), rcond=None)
    out[:, :2] = coef[2].reshape(B, 2)
    out[:, 2:] = coef[1].reshape(B, 2)
    return out


def _window(rec: Recording, log: int, sh: Shooter, t0: float, length: float,
            lead_s: float) -> Window | None:
    start = int(sh.tick_of(t0))
    t_start = sh.grid_t[start]
    steps = int(np.ceil((length + lead_s) / sh.dt)) + 1
    if start + steps >= len(sh.grid_t):
        return None
    seen = np.isfinite(rec.positions_m).all(axis=(1, 2))
    sel = np.flatnonzero(seen & (rec.t_s > t_start) & (rec.t_s <= t_start + length))
    x0 = start_state(rec, t_start)
    if len(sel) < 0.5 * length * rec.scenario.platform.camera.rate_hz or x0 is None:
        return None  # too few frames seen (a dropout): no window here
    return Window(log=log, start=start, steps=steps, frames=sel,
                  t_rel_s=rec.t_s[sel] - t_start, x0=x0)


def cut(recs: list[Recording], shooters: list[Shooter], fit_window_s: float = 2.0,
        lead_s: float = 0.1) -> tuple[list[Window], list[Window]]:
    """The fit windows and the verification windows of the recordings.

    ``lead_s`` [s] is simulated past each window's last frame, so that a
    measurement-time offset of up to that much stays inside the simulation.
    """
    fit: list[Window] = []
    verify: list[Window] = []
    for i, (rec, sh) in enumerate(zip(recs, shooters, strict=True)):
        t_first = max(rec.t_s[0], sh.grid_t[0]) + START_SPAN_S
        n_blocks = int((rec.t_s[-1] - t_first) // BLOCK_S)
        for b in range(n_blocks):
            t_b = t_first + b * BLOCK_S
            if b % 3 == 2:
                w = _window(rec, i, sh, t_b, BLOCK_S, lead_s)
                if w is not None:
                    verify.append(w)
                continue
            for j in range(int(round(BLOCK_S / fit_window_s))):
                w = _window(rec, i, sh, t_b + j * fit_window_s, fit_window_s, lead_s)
                if w is not None:
                    fit.append(w)
        # the tail after the last whole block, when it would be a fit block
        t_tail = t_first + n_blocks * BLOCK_S
        while n_blocks % 3 != 2 and t_tail + fit_window_s <= rec.t_s[-1] - lead_s:
            w = _window(rec, i, sh, t_tail, fit_window_s, lead_s)
            if w is not None:
                fit.append(w)
            t_tail += fit_window_s
    return fit, verify
