"""The safety layer between the measurements, the control step and the coils.

Kept out of the controllers so that every controller gets it, and the only
place that decides "safe state".  Each tick :class:`Supervisor`:

1. **gates the measurements** (:meth:`Supervisor.gate`): a frame whose capture
   time is not newer than the last accepted one is *stale* (duplicated,
   out-of-order, or a stalled source repeating itself) and dropped; a frame
   older than ``max_frame_age_s`` is *late* and dropped; a frame captured in
   the future is dropped.  Per ball, a non-finite position or one off the bowl
   is "not seen", and a position farther from the ball's last accepted one than
   the ball can have moved is an *outlier* (the ball is then NaN in the frame
   passed on).  The gate is physical (:class:`MotionLimits`): a ball on the bowl
   is never faster than ``v_max = sqrt(2 m g h_rim / I)`` (all the potential
   energy of the rim turned into rolling kinetic energy 1/2 I v^2, I = 7/5 m)
   and the coils accelerate it by at most ``a_max`` (the largest sum of the
   coils' pulls anywhere on the array, over I), so in Delta t since the last
   accepted capture it moves at most ``v_max Delta t + a_max Delta t^2 / 2``;
   the two measurements' noise adds ``gate_sigmas * sqrt(2) * sigma``.  The gate
   grows while frames are rejected, so a ball that really moved is accepted
   again after a while.
2. **times each ball** since it was last seen: beyond ``lost_timeout_s`` (0.2 s)
   the ball is lost and every coil is switched off; until then the loop
   coasts on the estimate.  A lost ball is **re-acquired** when
   ``reacquire_frames`` consecutive frames agree with each other within the
   gate; the control step then resets the estimator there and restarts the
   controller.
3. **checks the estimate**: a frame is accepted only if it also lies within
   the gate (over its age, plus ``divergence_margin_m``) of the current
   estimate, so that an outlier that slips through the first gate after lost
   frames is still rejected; when ``reacquire_frames + 1`` consecutive
   rejected frames agree with each other, the estimate is what diverged, and
   the estimator is reset there.  A non-finite estimate is reset at once
   (:meth:`Supervisor.diverged`).
4. **watches the coil driver** (:meth:`Supervisor.driver`): a status that is
   not ok, or no acknowledgement for ``driver_timeout_s``, switches all coils
   off until the driver is healthy again.

The verdict (:meth:`Supervisor.verdict`) is all-off or not, and the names of
the faults active this tick.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from magman.loop_params import SupervisorConfig
from magman.measurement import Measurement


@dataclass(frozen=True)
class MotionLimits:
    """How fast a ball on this platform can move (for the gate).

    Attributes
    ----------
    speed_max_m_s : float
        v_max = sqrt(2 m g h_rim / I) [m/s].
    accel_max_m_s2 : float
        Largest coil acceleration [m/s^2].
    noise_std_m : float
        Measurement noise per axis [m].
    bowl_radius_m : float
        Positions beyond this radius are not on the bowl [m].
    """

    speed_max_m_s: float
    accel_max_m_s2: float
    noise_std_m: float
    bowl_radius_m: float

    @classmethod
    def from_scenario(cls, scenario: Any) -> MotionLimits:
        """The limits of a scenario's platform (controller-side coil model)."""
        from magman.coilfield import field_model
        from magman.surface import Bowl

        p = scenario.platform
        surf = Bowl(p.surface).centre(p.ball.radius_m)
        h_rim = float(surf.height_rho(surf.rho_max))
        v_max = math.sqrt(2.0 * p.ball.mass_kg * p.plant.gravity_m_s2 * h_rim
                          / p.ball.inertance_kg)
        a_max = coil_pull_bound_n(field_model(p.coils, p.ball), p.coils.pitch_m) \
            / p.ball.inertance_kg
        return cls(v_max, a_max, float(p.camera.noise_std_m), float(surf.rho_max))

    def gate_m(self, interval_s: float, sigmas: float) -> float:
        """How far a ball can be from a position measured ``interval_s`` earlier [m]."""
        dt = max(float(interval_s), 0.0)
        noise = sigmas * math.sqrt(2.0) * max(self.noise_std_m, 1e-4)
        return self.speed_max_m_s * dt + 0.5 * self.accel_max_m_s2 * dt * dt + noise


def _hypot(x: float, y: float) -> float:
    """numpy's hypot of two finite floats (as the array call would give), quietly on overflow."""
    if abs(x) < 1e150 and abs(y) < 1e150:
        return np.hypot(x, y)
    with np.errstate(over="ignore"):
        return np.hypot(x, y)


def coil_pull_bound_n(field: Any, margin_m: float, step_m: float = 5e-4) -> float:
    """Largest sum of every coil's full in-plane pull at one point [N] (flat region).

    Upper bound of |sum_k w_k F_k| for any weights w_k in [0, 1]: each coil at
    full activation pulls with strength * rho_k / (rho_k^2 + d^2)^3 in the plane
    (:class:`magman.coilfield.FieldModel`); the sum of the magnitudes is taken
    on a ``step_m`` grid over the array plus ``margin_m``.
    """
    return _pull_bound(tuple(map(tuple, np.asarray(field.coil_xy, dtype=float))),
                       float(field.strength), float(field.depth_m), float(margin_m),
                       float(step_m))


@functools.lru_cache(maxsize=32)
def _pull_bound(coil_xy: tuple, strength: float, depth_m: float, margin_m: float,
                step_m: float) -> float:
    xy = np.asarray(coil_xy)
    ext = float(np.max(np.abs(xy))) + margin_m
    g = np.arange(-ext, ext + 0.5 * step_m, step_m)
    gx, gy = np.meshgrid(g, g)
    total = np.zeros_like(gx)
    d2 = depth_m ** 2
    for cx, cy in xy:
        r2 = (gx - cx) ** 2 + (gy - cy) ** 2
        total += strength * np.sqrt(r2) / (r2 + d2) ** 3
    return float(total.max())


class Supervisor:
    """Gating, ball-lost timers, estimator checks and the driver watch (module docstring).

    Parameters
    ----------
    config : SupervisorConfig
        Timeouts and gate settings.
    limits : MotionLimits
        The physical gate.
    n_balls : int
        B.
    """

    def __init__(self, config: SupervisorConfig, limits: MotionLimits, n_balls: int) -> None:
        self.config = config
        self.limits = limits
        self.n_balls = int(n_balls)
        self.reset(0.0, None)

    def reset(self, t_s: float, positions: np.ndarray | None) -> None:
        """Start at ``t_s``; balls with finite ``positions`` (B, 2) [m] count as seen then."""
        b = self.n_balls
        pos = np.full((b, 2), np.nan) if positions is None else \
            np.array(positions, dtype=float).reshape(b, 2)
        self.acquired = np.all(np.isfinite(pos), axis=1)
        self.last_pos = pos.copy()  # last accepted position per ball
        self.last_seen = np.where(self.acquired, t_s, -np.inf)  # its capture time
        self.cand_pos = np.full((b, 2), np.nan)  # re-acquisition candidates
        self.cand_t = np.full(b, -np.inf)
        self.cand_n = np.zeros(b, dtype=int)
        self.last_capture = -np.inf
        self.last_frame_id: int | None = None
        self.driver_fault = False
        self.operator_off = False  # an operator's "all coils off" (the live view's button)
        self.reacquired: list[int] = []
        self.counts: dict[str, int] = {}
        self.tick_faults: set[str] = set()
        self._refresh_oldest()

    def _refresh_oldest(self) -> None:
        # Oldest last-seen time of the acquired balls (inf: none): t - a is monotone
        # in a under rounding, so "some acquired ball has t - last_seen > timeout"
        # is exactly "t - oldest > timeout", one float comparison per healthy tick.
        acq = self.last_seen[self.acquired]
        self._oldest_seen = float(acq.min()) if acq.size else math.inf

    def _check_lost(self, t_s: float) -> None:
        """The ball-lost timers at ``t_s`` [s]."""
        if not t_s - self._oldest_seen > self.config.lost_timeout_s:
            return
        lost = self.acquired & (t_s - self.last_seen > self.config.lost_timeout_s)
        if lost.any():
            self.acquired[lost] = False
            self.cand_n[lost] = 0
            self._count("ball_lost")
            self._refresh_oldest()

    def _count(self, name: str) -> None:
        self.counts[name] = self.counts.get(name, 0) + 1
        self.tick_faults.add(name)

    def gate(self, t_s: float, measurements: Sequence[Measurement],
             estimate: np.ndarray | None = None, estimate_t_s: float | None = None
             ) -> list[Measurement]:
        """The measurements to pass on, oldest first, with rejected balls NaN.

        ``estimate`` (B, >=2) is the estimator's latest state, valid at
        ``estimate_t_s``: an accepted position must lie within the gate both of
        the ball's last accepted position and of that estimate.  Frames that fail
        are candidates: ``reacquire_frames + 1`` consecutive candidates that agree
        with each other mean the estimate, not the frames, is wrong, and the ball
        is re-locked there.  Updates the timers; the balls re-acquired or
        re-locked in this call (the estimator must be reset to them) are left in
        :attr:`reacquired`.
        """
        self.tick_faults = set()
        self.reacquired = []
        if not measurements:
            self._check_lost(t_s)
            return []
        out = []
        cfg, lim = self.config, self.limits
        est = None if estimate is None else np.asarray(estimate, dtype=float)
        for m in sorted(measurements, key=lambda m: m.capture_s):
            c = float(m.capture_s)
            if not math.isfinite(c) or c > t_s + 1e-9:
                self._count("bad_time")
                continue
            if c <= self.last_capture or (m.frame_id >= 0 and m.frame_id == self.last_frame_id):
                self._count("stale_frame")
                continue
            if t_s - c > cfg.max_frame_age_s:
                self._count("late_frame")
                continue
            self.last_capture = c
            self.last_frame_id = m.frame_id
            y = np.array(m.positions_m, dtype=float).reshape(self.n_balls, 2)
            # Ball by ball in Python floats (B is 1..4), with numpy's hypot: the same
            # numbers as the row-wise numpy expressions, without their call overhead.
            ys = y.tolist()
            finite = [math.isfinite(yx) and math.isfinite(yy) for yx, yy in ys]
            seen = [f and _hypot(yx, yy) <= lim.bowl_radius_m
                    for f, (yx, yy) in zip(finite, ys, strict=True)]
            if any(f and not s for f, s in zip(finite, seen, strict=True)):
                self._count("off_bowl")
            est_xy = None if est is None or estimate_t_s is None else est[:, :2].tolist()
            for b in range(self.n_balls):
                if not seen[b]:
                    y[b] = np.nan
                    continue
                yx, yy = ys[b]
                if self.acquired[b]:
                    lx, ly = self.last_pos[b].tolist()
                    near_last = np.hypot(yx - lx, yy - ly) <= \
                        lim.gate_m(c - float(self.last_seen[b]), cfg.gate_sigmas)
                    if est_xy is None:
                        near_est = True
                    else:
                        ex, ey = est_xy[b]
                        near_est = not (math.isfinite(ex) and math.isfinite(ey)) or \
                            np.hypot(yx - ex, yy - ey) <= \
                            lim.gate_m(abs(c - estimate_t_s), cfg.gate_sigmas) + \
                            cfg.divergence_margin_m
                    if near_last and near_est:
                        self.last_pos[b] = y[b]
                        self.last_seen[b] = c
                        self.cand_n[b] = 0
                        continue
                    self._count("outlier")
                    need = cfg.reacquire_frames + 1
                else:
                    need = cfg.reacquire_frames
                # a candidate: re-acquire (lost ball) or re-lock (the estimate is wrong)
                # once enough consecutive candidates agree with each other
                gate = lim.gate_m(c - self.cand_t[b], cfg.gate_sigmas)
                if self.cand_n[b] > 0 and np.hypot(*(y[b] - self.cand_pos[b])) <= gate:
                    self.cand_n[b] += 1
                else:
                    self.cand_n[b] = 1
                self.cand_pos[b] = y[b]
                self.cand_t[b] = c
                if self.cand_n[b] >= need:
                    self._count("reacquired" if not self.acquired[b] else "estimator_reset")
                    self.acquired[b] = True
                    self.last_pos[b] = y[b]
                    self.last_seen[b] = c
                    self.cand_n[b] = 0
                    self.reacquired.append(b)
                else:
                    y[b] = np.nan
            out.append(Measurement(m.capture_s, m.delivery_s, y, m.source, m.frame_id))
        self._refresh_oldest()  # last_seen and acquired may have changed
        self._check_lost(t_s)
        return out

    def diverged(self, estimate: np.ndarray) -> np.ndarray:
        """(B,) bool: balls whose estimate is not finite (to be reset)."""
        bad = ~np.all(np.isfinite(np.asarray(estimate, dtype=float)), axis=1)
        if np.any(bad):
            self._count("estimator_reset")
        return bad

    def driver(self, t_s: float, status: Any) -> None:
        """Take the coil driver's :class:`~magman.drivers.base.DriverStatus` into account."""
        age = float(status.last_ack_age_s)
        fault = (not status.ok) or (math.isfinite(age) and age > self.config.driver_timeout_s)
        self.driver_fault = bool(fault)
        if fault:
            self._count("driver")

    def verdict(self) -> tuple[bool, tuple[str, ...]]:
        """(all coils off?, the faults active this tick)."""
        acq = self.acquired
        # a handful of balls: a list's all() costs less than numpy's reduction
        all_seen = all(acq.tolist()) if acq.size <= 64 else bool(acq.all())
        if all_seen and not self.tick_faults and not self.operator_off:
            return self.driver_fault, ()
        faults = set(self.tick_faults)
        if not all_seen:
            faults.add("ball_lost")
        if self.operator_off:
            faults.add("operator_off")
        return self.driver_fault or self.operator_off or not all_seen, tuple(sorted(faults))
