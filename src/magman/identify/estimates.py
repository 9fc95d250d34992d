"""From a fit to the scenario's keys: values, 95 % intervals, and what the log cannot tell.

Each key asked for gets an :class:`Estimate`: its interval is the delta-method
image of the fit's covariance (the noise's from the chi-square law), and it is
*identified* only when its 95 % half-width is within :data:`RESOLUTION`;
otherwise its value is None with the reason (docs/identification.md, "What the
log cannot tell"): the key it is most correlated with, that the log does not
constrain it, or, for a key not fitted at all, that the log does not excite it.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from magman.identify.fit import GLOBAL, KEYS, Fit, Problem

__all__ = ["CORRELATED", "RESOLUTION", "Estimate", "estimates"]

RESOLUTION = {
    "plant.tilt_deg": 0.1,
    "plant.tilt_azimuth_deg": 10.0,
    "plant.coil_coefficient_factor": 0.05,
    "plant.friction_b": 0.25,  # relative (of the value), at least 0.01 kg/s
    "plant.rolling_resistance": 0.01,
    "camera.latency_s": 0.25,  # camera periods
}
"""Largest 95 % half-width of an identified value (units of the key unless noted)."""
CORRELATED = 0.9
"""Correlation above which two keys are named as not told apart."""

_TILT = {"plant.tilt_deg", "plant.tilt_azimuth_deg"}

UNITS = {"plant.tilt_deg": "deg", "plant.tilt_azimuth_deg": "deg",
         "plant.coil_coefficient_factor": "-", "plant.friction_b": "kg/s",
         "plant.rolling_resistance": "-", "camera.noise_std_m": "m",
         "camera.delay_samples": "camera periods", "camera.latency_s": "s"}


@dataclasses.dataclass(frozen=True)
class Estimate:
    """One key's estimate.

    Attributes
    ----------
    key : str
        Scenario key (``plant.tilt_deg`` ...).
    value : float or int or None
        The estimate; None when the log does not tell it (see ``why``).
    ci95 : tuple of float or None
        95 % interval.
    fitted : float
        The value the fit ended at (also when not identified).
    why : str or None
        Why it is not identified.
    """

    key: str
    value: float | int | None
    ci95: tuple[float, float] | None
    fitted: float
    why: str | None = None

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return {"value": self.value, "ci95": None if self.ci95 is None else list(self.ci95),
                "unit": UNITS[self.key], "identified": self.value is not None,
                "fitted": self.fitted, "why": self.why}


def _gradients(g: np.ndarray, free: tuple[str, ...], latency_base_s: float,
               exposure_s: float) -> dict[str, tuple[float, np.ndarray]]:
    """Each key's value and its gradient with respect to the fitted shared unknowns."""
    tx, ty = g[0], g[1]
    tilt = math.hypot(tx, ty)
    out: dict[str, tuple[float, np.ndarray]] = {}

    def grad(**parts: float) -> np.ndarray:
        v = np.zeros(len(free))
        for name, d in parts.items():
            if name in free:
                v[free.index(name)] = d
        return v

    t = max(tilt, 1e-12)
    out["plant.tilt_deg"] = (tilt, grad(tilt_x=tx / t, tilt_y=ty / t))
    out["plant.tilt_azimuth_deg"] = (math.degrees(math.atan2(ty, tx)) % 360.0,
                                     math.degrees(1.0) * grad(tilt_x=-ty / t**2,
                                                              tilt_y=tx / t**2))
    out["plant.coil_coefficient_factor"] = (g[2], grad(coil=1.0))
    out["plant.friction_b"] = (g[3], grad(friction=1.0))
    out["plant.rolling_resistance"] = (g[4], grad(rolling=1.0))
    tau = latency_base_s - g[5]  # from the position's instant to its delivery
    out["camera.latency_s"] = (tau + exposure_s / 2.0, grad(offset=-1.0))
    return out


def estimates(fit: Fit, problem: Problem, keys: tuple[str, ...], latency_base_s: float | None,
              camera: Any, not_excited: dict[str, str]) -> dict[str, Estimate]:
    """The :class:`Estimate` of each key asked for.

    Parameters
    ----------
    keys : tuple of str
        Keys asked for (:data:`magman.identify.fit.KEYS`).
    latency_base_s : float or None
        Median delivery delay after the frame stamps [s] (None: the log has no
        delivery times).
    camera : CameraParams
        The platform's camera (rate, exposure).
    not_excited : dict
        Keys not fitted, each with the reason.
    """
    free = problem.free
    vals = _gradients(fit.shared, free, latency_base_s or 0.0, camera.exposure_s)
    cov = fit.cov
    period = camera.period_s
    grads = {k: gr for k, (_, gr) in vals.items()}
    sd = {k: math.sqrt(max(float(gr @ cov @ gr), 0.0)) if gr.any() else math.inf
          for k, gr in grads.items()}
    out: dict[str, Estimate] = {}
    for k in keys:
        if k in not_excited:
            fitted = vals[k][0] if k in vals and all(n in free for n in KEYS[k]) else math.nan
            out[k] = Estimate(k, None, None, fitted, not_excited[k])
            continue
        if k == "camera.noise_std_m":
            out[k] = Estimate(k, fit.noise_std_m, fit.noise_ci95, fit.noise_std_m)
            continue
        if k == "camera.delay_samples":
            lat = _one(vals, sd, grads, cov, "camera.latency_s", period)
            tau = (vals["camera.latency_s"][0] - camera.exposure_s / 2.0) / period
            h = 1.96 * sd["camera.latency_s"] / period
            # the whole periods the latency's interval rounds to
            ci = (float(round(tau - h)), float(round(tau + h)))
            if lat.value is None or ci[0] != ci[1]:
                out[k] = Estimate(k, None, ci, tau, lat.why or f"{tau:.2f} +- {h:.2f} "
                                  "periods: the interval holds more than one whole period")
            else:
                out[k] = Estimate(k, int(round(tau)), ci, tau)
            continue
        out[k] = _one(vals, sd, grads, cov, k, period)
    return out


def _one(vals: dict, sd: dict, grads: dict, cov: np.ndarray, k: str, period: float) -> Estimate:
    v = float(vals[k][0])
    h = 1.96 * sd[k]
    ci = (v - h, v + h)
    res = RESOLUTION[k]
    if k == "plant.friction_b":
        res = max(res * abs(v), 0.01)
    elif k == "camera.latency_s":
        res = res * period
    ok = h <= res
    if k == "plant.tilt_azimuth_deg":
        t, ht = vals["plant.tilt_deg"][0], 1.96 * sd["plant.tilt_deg"]
        ok = ok and t - ht > 0  # a tilt that may be zero has no direction
    if ok:
        return Estimate(k, v, ci, v)
    why = f"not constrained by this log (95 % interval +-{h:.3g}, needs +-{res:.3g})"
    worst, r_worst = None, 0.0
    for other, g2 in grads.items():
        if other == k or not g2.any() or {k, other} == _TILT:
            continue  # the tilt and its direction are one vector, not two keys to confuse
        c = float(grads[k] @ cov @ g2)
        denom = sd[k] * sd[other]
        r = c / denom if denom > 0 and math.isfinite(denom) else 0.0
        if abs(r) > abs(r_worst):
            worst, r_worst = other, r
    if worst is not None and abs(r_worst) >= CORRELATED:
        why = (f"the log cannot tell it from {worst} (correlation {r_worst:+.2f}); "
               f"95 % interval +-{h:.3g}")
    return Estimate(k, None, ci, v, why)


def correlation(fit: Fit, problem: Problem) -> dict[str, dict[str, float]]:
    """Correlations of the fitted shared unknowns (:data:`GLOBAL` names)."""
    sd = np.sqrt(np.clip(np.diag(fit.cov), 0.0, None))
    with np.errstate(invalid="ignore", divide="ignore"):
        r = fit.cov / np.outer(sd, sd)
    names = [n for n in GLOBAL if n in problem.free]
    return {a: {b: float(np.nan_to_num(r[i, j])) for j, b in enumerate(names)}
            for i, a in enumerate(names)}
