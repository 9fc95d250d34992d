"""The loop's side of the live view: offer snapshots, read the controls.

:class:`ViewPublisher` is called once per control tick.  It builds and sends a
snapshot only when one is due (``rate_hz``, default 30 Hz), so the 270 Hz
path pays a comparison on most ticks and a few tens of microseconds on the
others; it never waits for the page.  :class:`Controls` holds what the page
asked for; the loop applies it at the next tick.
"""

from __future__ import annotations

import base64
import json
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from magman.view.server import ViewServer


@dataclass
class Controls:
    """The page's requests, as the loop sees them.

    Attributes
    ----------
    all_off : bool
        Switch every coil off from the next tick until ``drive`` is requested.
    stop : bool
        End the run at the next tick.
    scenario : str or None
        A scenario the page asked to switch to (honoured where the process allows it).
    requests : int
        Control messages received.
    all_off_requested_tick : int
        The tick during which the last all-off request arrived (-1: none).
    """

    all_off: bool = False
    stop: bool = False
    scenario: str | None = None
    requests: int = 0
    all_off_requested_tick: int = -1

    def apply(self, msg: dict[str, Any]) -> None:
        """Apply one control message from the page."""
        action = msg.get("action")
        self.requests += 1
        if action == "all_off":
            self.all_off = True
        elif action == "drive":
            self.all_off = False
        elif action == "stop":
            self.stop = True
        elif action == "scenario" and isinstance(msg.get("name"), str):
            self.scenario = msg["name"]


def _xy(a: Any) -> list[float] | None:
    a = np.asarray(a, dtype=float)
    if a.size == 0 or not np.all(np.isfinite(a)):
        return None
    return [round(float(v), 6) for v in a]


def encode_frame(image: np.ndarray, max_width: int = 320, quality: int = 70) -> str | None:
    """A camera frame as a base64 JPEG data URL, scaled to at most ``max_width`` px."""
    try:
        import cv2
    except ImportError:  # pragma: no cover - OpenCV is a dependency
        return None
    img = np.asarray(image)
    if img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    elif img.shape[2] == 3:
        img = cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
    scale = min(1.0, max_width / img.shape[1])
    if scale < 1.0:
        img = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        return None
    return "data:image/jpeg;base64," + base64.b64encode(buf.tobytes()).decode("ascii")


@dataclass(frozen=True)
class LoopStatus:
    """The loop's safety status in a snapshot.

    Attributes
    ----------
    all_off : bool
        Every coil is switched off.
    faults : tuple of str
        The faults active at this tick.
    health : dict or None
        The loop's health figures (tick rate, deadline misses, latency histogram).
    """

    all_off: bool = False
    faults: tuple[str, ...] = ()
    health: dict[str, Any] | None = None


@dataclass(frozen=True)
class CameraFrame:
    """A camera frame shown with a snapshot.

    Attributes
    ----------
    frame : str
        The frame as a data URL (:func:`encode_frame`).
    size : (int, int) or None
        Width and height of the frame [px] the detections refer to.
    detections_px : ndarray or None
        ``(n, 2)`` detected centres [px].
    """

    frame: str
    size: tuple[int, int] | None = None
    detections_px: np.ndarray | None = None


def snapshot(tick: int, t_s: float, activations: np.ndarray, estimate: np.ndarray,
             force_desired: np.ndarray, true_positions: np.ndarray | None = None,
             measured: np.ndarray | None = None, reference: np.ndarray | None = None,
             status: LoopStatus | None = None,
             camera: CameraFrame | None = None) -> dict[str, Any]:
    """One snapshot of the loop (JSON-ready); positions in metres, forces in newtons.

    ``status`` carries the all-off flag, the active faults and the health figures;
    ``camera`` an optional frame with its detections.
    """
    status = LoopStatus() if status is None else status
    balls = [{"true": None if true_positions is None else _xy(true_positions[b, :2]),
              "meas": None if measured is None else _xy(measured[b, :2]),
              "est": _xy(estimate[b, :4]),
              "ref": None if reference is None else _xy(reference[b, :2]),
              "force": _xy(force_desired[b, :2])} for b in range(estimate.shape[0])]
    u = np.nan_to_num(np.asarray(activations, dtype=float), nan=0.0)
    snap: dict[str, Any] = {"type": "snapshot", "tick": int(tick), "t": round(float(t_s), 6),
                            "u": [round(float(v), 4) for v in u], "balls": balls,
                            "all_off": bool(status.all_off), "faults": list(status.faults),
                            "health": status.health or {}}
    if camera is not None:
        snap["frame"] = camera.frame
        snap["frame_size"] = list(camera.size) if camera.size else None
        snap["detections_px"] = ([] if camera.detections_px is None else
                                 [_xy(d) for d in np.asarray(camera.detections_px, float)])
    return snap


class ViewPublisher:
    """Sends snapshots to a :class:`ViewServer` at a bounded rate; collects its controls.

    Parameters
    ----------
    server : ViewServer
        The running server.
    layout : dict
        The run's layout (:func:`magman.view.layout.scenario_layout`).
    rate_hz : float
        Snapshots per second at most (the page redraws on each).
    """

    def __init__(self, server: ViewServer, layout: dict[str, Any], rate_hz: float = 30.0) -> None:
        self.server = server
        self.layout = layout
        self.period = 1.0 / rate_hz
        self.next_due = -math.inf
        self.controls = Controls()
        self.sent = 0
        server.send(json.dumps(layout).encode())
        self._layout_every = max(1, int(rate_hz))  # re-send: a page opened late gets it

    def due(self, t_s: float) -> bool:
        """True when a snapshot should be sent at time ``t_s`` [s] (loop clock)."""
        return t_s >= self.next_due

    def offer(self, t_s: float, build: Callable[[], dict[str, Any]]) -> bool:
        """Call ``build`` and send its snapshot if one is due; returns whether it sent."""
        self.poll_controls()
        if t_s < self.next_due:
            return False
        self.next_due = max(self.next_due + self.period, t_s) if math.isfinite(
            self.next_due) else t_s + self.period
        snap = build()
        c = self.controls
        snap["controls"] = {"all_off": c.all_off, "stop": c.stop, "requests": c.requests,
                            "all_off_requested_tick": c.all_off_requested_tick}
        ok = self.server.send(json.dumps(snap, separators=(",", ":")).encode())
        self.sent += 1
        if self.sent % self._layout_every == 0:
            self.server.send(json.dumps(self.layout).encode())
        return ok

    def poll_controls(self) -> Controls:
        """Drain the page's control messages (cheap; call every tick)."""
        for msg in self.server.controls_received():
            self.controls.apply(msg)
        return self.controls
