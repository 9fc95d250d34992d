"""The camera model's timing rules, once (Sec 4.4): frame instants, capture, delivery.

Frame n is taken at the instant ``t0 + n T_cam`` (whole periods from the first
frame, so the instants do not drift); a frame is due at the first control tick
at or after its instant, and a measurement is delivered at the first tick at or
after its delivery time.  Both comparisons allow :data:`TOL` of a period, so
that a tick computed as ``k dt`` that lands a rounding error before the instant
still takes the frame.

These are plain Python functions of floats and ints, the one source of the
rules for both callers: the Python objects
(:class:`magman.camera.CameraModel`, :class:`magman.sources.model.ModelSource`)
call them as they are, because a numba dispatcher called from Python costs
about twice as much as the plain function and they run on every tick of the
real-time loop; the compiled camera step (:func:`magman.member_steps.camera_tick`)
calls the same functions compiled by numba (``nb.njit(...)(f)``; none calls
another, as numba cannot call a plain Python function).  Both execute
the same IEEE operations in the same order, so the objects and the kernel agree
bit for bit.  Importing this module does not load numba.
"""

from __future__ import annotations

import math

__all__ = ["TOL", "delivered", "frame_due", "frame_instant", "frames_after"]

TOL = 1e-9
"""Tolerance of the frame and delivery comparisons, as a fraction of the camera period."""


def frame_instant(t0_s: float, frames: int, period_s: float) -> float:
    """Instant of frame number ``frames`` [s]: ``t0_s + frames * period_s``.

    Parameters
    ----------
    t0_s : float
        Instant of frame 0 [s].
    frames : int
        Frame number (the frames taken so far: the next frame's number).
    period_s : float
        Camera period T_cam [s].
    """
    return t0_s + frames * period_s


def frame_due(now_s: float, instant_s: float, period_s: float) -> bool:
    """True when the frame instant ``instant_s`` [s] has come at ``now_s`` [s] (to TOL of a period).

    Parameters
    ----------
    now_s : float
        The tick's time [s].
    instant_s : float
        The next frame's instant [s] (:func:`frame_instant`).
    period_s : float
        Camera period T_cam [s].
    """
    return now_s >= instant_s - TOL * period_s


def frames_after(now_s: float, t0_s: float, frames: int, period_s: float) -> int:
    """The number of the next frame after one taken at ``now_s`` [s].

    At least ``frames + 1``; a capture late by more than a period skips the
    instants it missed (a real camera's frames would be lost), so the next
    frame is the first instant after ``now_s``.

    Parameters
    ----------
    now_s : float
        Capture time [s].
    t0_s, frames, period_s
        As :func:`frame_instant`: frame 0's instant [s], the number of the frame
        taken, the camera period [s].
    """
    return max(frames + 1, int(math.floor((now_s - t0_s) / period_s + TOL)) + 1)


def delivered(delivery_s: float, now_s: float, period_s: float) -> bool:
    """True when a measurement with delivery time ``delivery_s`` [s] is due at ``now_s`` [s].

    To TOL of the camera period ``period_s`` [s].
    """
    return delivery_s <= now_s + TOL * period_s
