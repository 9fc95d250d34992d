"""Figures of merit of a closed-loop run (SI units).

Oscillation metrics (for the oscillation tasks; None for trajectories and
launches) are taken along each ball's oscillation axis (the controller's
``axis_deg``; x by default) and across it ("y"):

* a *crossing* is a passage of the along-axis coordinate through zero, i.e. a
  traversal of the flat region through its centre line; its speed is the
  ball's speed interpolated at the crossing;
* the run is *steady* from the first crossing after which every crossing has a
  speed within +-10% of the mean crossing speed of the last 5 s and the
  across-axis coordinate stays below 5 mm; ``time_to_steady_s`` is that
  crossing's time (None if never);
* ``flat_speed_m_s`` is that mean, ``period_s`` twice the mean interval of the
  steady crossings, ``y_rms_m`` the RMS of the across-axis coordinate after
  steady (over the last 5 s if never steady).
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

SPEED_BAND = 0.10
"""Relative speed band of a steady crossing."""
Y_BAND_M = 0.005
"""Largest across-axis excursion of a steady oscillation [m]."""
WINDOW_S = 5.0
"""Window at the end of the run that defines the steady speed [s]."""


@dataclass(frozen=True)
class BallMetrics:
    """Oscillation metrics of one ball (see the module docstring)."""

    time_to_steady_s: float | None
    flat_speed_m_s: float | None
    period_s: float | None
    y_rms_m: float | None
    crossings: int
    estimate_rms_m: float


@dataclass(frozen=True)
class Metrics:
    """Metrics of a run; for several balls the oscillation figures are the worst ball's.

    Attributes
    ----------
    time_to_steady_s, flat_speed_m_s, period_s, y_rms_m
        See the module docstring (None where undefined).
    mean_activation, max_activation, min_activation : float
        Over all coils and ticks (dimensionless, in [0, 1]).
    left_surface : bool
        Whether a ball left the surface.
    estimate_rms_m : float
        RMS distance between the controller's position estimate and the truth [m].
    max_allocation_residual_n : float
        Largest |F_desired - F_model| [N].
    balls : list of BallMetrics
        Per-ball figures.
    extra : dict
        Task-specific figures added by other tasks (collisions, tracking error, ...).
    """

    time_to_steady_s: float | None
    flat_speed_m_s: float | None
    period_s: float | None
    y_rms_m: float | None
    mean_activation: float
    max_activation: float
    min_activation: float
    left_surface: bool
    estimate_rms_m: float
    max_allocation_residual_n: float
    balls: list[BallMetrics] = field(default_factory=list)
    extra: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (NaN becomes None)."""
        d = asdict(self)
        extra = d.pop("extra")
        d.update(extra)
        return _clean(d)

    def table(self) -> str:
        """A human-readable table."""
        rows = [(k, "-" if v is None else f"{v:.4g}" if isinstance(v, float) else str(v))
                for k, v in self.to_dict().items() if not isinstance(v, list)]
        w = max(len(k) for k, _ in rows)
        return "\n".join(f"{k:<{w}}  {v}" for k, v in rows)


def _clean(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, (float, np.floating)):
        return None if not math.isfinite(float(obj)) else float(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


def crossings(t: np.ndarray, along: np.ndarray, speed: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray]:
    """Times and interpolated speeds where ``along`` changes sign (linear interpolation)."""
    s = np.sign(along)
    idx = np.nonzero(s[:-1] * s[1:] < 0)[0]
    frac = along[idx] / (along[idx] - along[idx + 1])
    tc = t[idx] + frac * (t[idx + 1] - t[idx])
    vc = speed[idx] + frac * (speed[idx + 1] - speed[idx])
    return tc, vc


def oscillation_metrics(t: np.ndarray, along: np.ndarray, across: np.ndarray,
                        speed: np.ndarray, window_s: float = WINDOW_S
                        ) -> tuple[float | None, float | None, float | None, float | None, int]:
    """(time_to_steady, flat_speed, period, y_rms, n_crossings) of one ball's oscillation."""
    tc, vc = crossings(t, along, speed)
    t_end = t[-1]
    last = tc >= t_end - window_s
    if tc.size < 3 or np.count_nonzero(last) < 2:
        tail = t >= t_end - window_s
        return None, None, None, float(np.sqrt(np.mean(across[tail] ** 2))), int(tc.size)
    v_mean = float(np.mean(vc[last]))
    good = np.abs(vc - v_mean) <= SPEED_BAND * v_mean
    # The steady start is the first crossing after the last bad crossing...
    bad = np.nonzero(~good)[0]
    first = bad[-1] + 1 if bad.size else 0
    # ...and after the last sample with |across| >= band.
    big = np.nonzero(np.abs(across) >= Y_BAND_M)[0]
    if big.size:
        t_big = t[big[-1]]
        first = max(first, int(np.searchsorted(tc, t_big, side="right")))
    if first >= tc.size - 1:
        tail = t >= t_end - window_s
        return None, v_mean, None, float(np.sqrt(np.mean(across[tail] ** 2))), int(tc.size)
    t_steady = float(tc[first])
    period = 2.0 * float(np.mean(np.diff(tc[first:])))
    after = t >= t_steady
    y_rms = float(np.sqrt(np.mean(across[after] ** 2)))
    return t_steady, v_mean, period, y_rms, int(tc.size)


PHASE_TOLERANCE = 0.05
"""Largest phase error of a synchronised oscillation, in periods."""


def sync_metrics(result: Any) -> dict[str, Any]:
    """Phase of N balls oscillating on their axes, evenly spread (two: a quarter period apart).

    At every centre crossing of ball k (k = 1..N-1, counting from 0), its delay
    after ball 0's latest crossing should be k/(2N) of ball 0's current period
    (measured over its last two half periods, which a tilted bowl makes
    unequal; a quarter period for two balls); the phase error is the
    difference, in fractions of that period, modulo half a period.  The balls are
    *in sync* from the first crossing after which every phase error is below
    5 % and all stay within 5 mm of their axes; ``time_to_sync_s`` is that time
    and ``phase_error_frac`` the largest error from then on.
    """
    t = result.t
    n_b = result.positions.shape[1]
    tc, ax = [], []
    for along, across, speed in _ball_axes(result):
        tc.append(crossings(t, along, speed)[0])
        ax.append(across)
    t1 = tc[0]
    events = []
    for k in range(1, n_b):
        for c in tc[k]:
            prev = t1[t1 < c]
            if prev.size < 3:
                continue
            period = prev[-1] - prev[-3]  # a whole period: robust to unequal half periods
            err = ((c - prev[-1]) - k / (2 * n_b) * period) / period
            events.append((c, (err + 0.25) % 0.5 - 0.25))  # crossings come every half period
    events.sort(key=lambda ev: ev[0])
    times_a = np.array([ev[0] for ev in events])
    errs_a = np.abs(np.array([ev[1] for ev in events]))
    out: dict[str, Any] = {"time_to_sync_s": None, "phase_error_frac": None,
                           "sync_crossings": int(times_a.size)}
    if times_a.size < 3:
        return out
    off_axis = np.max(np.abs(np.array(ax)), axis=0) >= Y_BAND_M
    t_off = t[np.nonzero(off_axis)[0][-1]] if np.any(off_axis) else -np.inf
    bad = np.nonzero((errs_a >= PHASE_TOLERANCE) | (times_a <= t_off))[0]
    first = bad[-1] + 1 if bad.size else 0
    if first >= times_a.size - 1:
        out["phase_error_frac"] = float(errs_a[-3:].max())
        return out
    out["time_to_sync_s"] = float(times_a[first])
    out["phase_error_frac"] = float(errs_a[first:].max())
    out["sync_held_s"] = float(t[-1] - times_a[first])
    return out


def tracking_metrics(result: Any, settle_s: float = 1.0) -> dict[str, Any]:
    """RMS distance from the reference on the flat region, ``settle_s`` after it starts moving."""
    ref = result.reference
    moving = np.any(np.linalg.norm(np.diff(ref, axis=0), axis=2) > 0, axis=1)
    if not np.any(moving):
        return {"tracking_rms_m": None}
    t0 = result.t[np.argmax(moving)] + settle_s
    flat = np.linalg.norm(result.positions[:, :, :2], axis=2) < \
        result.scenario.platform.surface.flat_radius_m
    sel = (result.t >= t0)[:, None] & flat
    err = np.linalg.norm(result.positions[:, :, :2] - ref, axis=2)[sel]
    return {"tracking_rms_m": float(np.sqrt(np.mean(err**2))) if err.size else None,
            "tracking_max_m": float(err.max()) if err.size else None}


def height_metrics(result: Any) -> dict[str, Any]:
    """Peak height of each excursion in the launch direction against the requested heights."""
    cfg = result.scenario.controller
    a = math.radians(cfg.direction_deg)
    e = np.array([math.cos(a), math.sin(a)])
    pos = result.positions[:, 0]
    R = result.scenario.platform.surface.flat_radius_m
    out_dir = (np.linalg.norm(pos[:, :2], axis=1) > R) & (pos[:, :2] @ e > 0)
    edges = np.diff(out_dir.astype(int))
    starts = list(np.nonzero(edges == 1)[0] + 1)
    ends = list(np.nonzero(edges == -1)[0] + 1)
    if out_dir[-1]:
        ends.append(out_dir.size)
    peaks = [float(pos[s:e_, 2].max()) for s, e_ in zip(starts, ends, strict=False)]
    req = list(cfg.heights_m)
    errs = [p - h for p, h in zip(peaks, req, strict=False)]
    return {"heights_requested_m": req, "heights_reached_m": peaks[:len(req)],
            "height_error_m": float(max(np.abs(errs))) if len(errs) == len(req) else None}


def task_metrics(result: Any) -> dict[str, Any]:
    """The figures of the scenario's task (collisions, phase, tracking, height)."""
    out: dict[str, Any] = {"collisions": int(getattr(result, "collisions", 0))}
    kind = result.scenario.controller_kind
    if kind == "sync_oscillation":
        out.update(sync_metrics(result))
    if result.reference is not None:
        out.update(tracking_metrics(result))
    if kind == "exit_velocity":
        out.update(height_metrics(result))
    return out


def _ball_axes(result: Any) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Each ball's (along-axis, across-axis coordinate [m], speed [m/s]) over the run."""
    n = result.positions.shape[1]
    axis_deg = getattr(result.scenario.controller, "axis_deg", (0.0,))
    angles = np.radians(np.resize(np.asarray(axis_deg, dtype=float), n))
    for b in range(n):
        e = np.array([math.cos(angles[b]), math.sin(angles[b])])
        xy = result.positions[:, b, :2]
        speed = np.linalg.norm(result.velocities[:, b, :], axis=1)
        yield xy @ e, xy @ np.array([-e[1], e[0]]), speed


OSCILLATION_TASKS = ("natural_oscillation", "reference_tracking", "sync_oscillation")
"""Controller kinds whose runs the oscillation metrics describe (None for the others)."""


def compute_metrics(result: Any) -> Metrics:
    """Metrics of a :class:`magman.result.SimulationResult`."""
    t = result.t
    pos = result.positions
    oscillating = result.scenario.controller_kind in OSCILLATION_TASKS
    balls = []
    for b, (along, across, speed) in enumerate(_ball_axes(result)):
        if oscillating:
            ts, vs, per, yr, nc = oscillation_metrics(t, along, across, speed)
        else:
            ts, vs, per, yr, nc = None, None, None, None, len(crossings(t, along, speed)[0])
        est_err = np.linalg.norm(result.estimates[:, b, :2] - pos[:, b, :2], axis=1)
        balls.append(BallMetrics(ts, vs, per, yr, nc, float(np.sqrt(np.mean(est_err**2)))))

    def worst(values: list[float | None], fn=max) -> float | None:
        if any(v is None for v in values):
            return None
        return fn(values) if values else None

    u = result.activations
    res = result.allocation_residual
    return Metrics(
        time_to_steady_s=worst([b.time_to_steady_s for b in balls]),
        flat_speed_m_s=worst([b.flat_speed_m_s for b in balls], min),
        period_s=worst([b.period_s for b in balls]),
        y_rms_m=worst([b.y_rms_m for b in balls]),
        mean_activation=float(u.mean()) if u.size else 0.0,
        max_activation=float(u.max()) if u.size else 0.0,
        min_activation=float(u.min()) if u.size else 0.0,
        left_surface=result.event == "left_surface",
        estimate_rms_m=max(b.estimate_rms_m for b in balls),
        max_allocation_residual_n=float(np.max(res[np.isfinite(res)], initial=0.0)),
        balls=balls, extra=task_metrics(result))
