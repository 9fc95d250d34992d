"""``identify(logs) -> Identification``: the twin made to match a platform (thesis Sec 3.7).

The method (docs/identification.md): output error over many short windows
started from measured states (multiple shooting, :mod:`magman.identify.fit`),
the recorded activations as inputs, the simplified plant of the project
(:mod:`magman.identify.shooting`); the camera's noise from the residuals and
its delay from the fitted offset of the frame stamps; 95 % intervals and the
keys the log cannot tell (:mod:`magman.identify.estimates`); a verification on
windows the fit never saw (:mod:`magman.identify.verification`).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from magman.coilfield import force as coil_force
from magman.dynamics import PlantSpec
from magman.identify.estimates import Estimate, correlation, estimates
from magman.identify.fit import KEYS, Fit, Problem, solve
from magman.identify.recordings import Recording, RecordingError, describe, read_recording
from magman.identify.shooting import Shooter, plant_values
from magman.identify.verification import Verification, verify
from magman.identify.windows import BLOCK_S, cut
from magman.scenario import Scenario

__all__ = ["DEFAULT_KEYS", "Identification", "identify"]

EXCITATION_MIN = 1.0
"""Smallest coil-force variation (RMS about its mean, relative to the mean) at which the
tilt and the coil factor are told apart: below it the ball holds one spot, where the
log shows only the balance of the coils' pull against the slope."""
DEFAULT_KEYS = ("plant.tilt_deg", "plant.tilt_azimuth_deg", "plant.coil_coefficient_factor",
                "plant.friction_b", "camera.noise_std_m", "camera.delay_samples",
                "camera.latency_s")
"""What ``magman identify`` estimates unless ``--fit`` says otherwise."""


@dataclasses.dataclass
class Identification:
    """What :func:`identify` found.

    Attributes
    ----------
    estimates : dict of str to Estimate
        Each key asked for.
    scenario : Scenario
        The first log's scenario with the identified values (a value not
        identified keeps the schema's default, which the fit assumed).
    verification : Verification
        Model against measurement on the held-out windows, before and after.
    recordings : list of dict
        A summary of each log read.
    not_excited : dict of str to str
        Keys asked for that the logs do not excite, with the reason.
    fit : Fit
        The least-squares solution.
    correlations : dict
        Correlations of the fitted unknowns.
    info : dict
        Windows, simulated windows, wall times.
    """

    estimates: dict[str, Estimate]
    scenario: Scenario
    verification: Verification
    recordings: list[dict[str, Any]]
    not_excited: dict[str, str]
    fit: Fit
    correlations: dict[str, dict[str, float]]
    info: dict[str, Any]

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form: estimates, the scenario's name, verification, the rest."""
        return {"estimates": {k: e.to_dict() for k, e in self.estimates.items()},
                "scenario": self.scenario.name,
                "verification": self.verification.to_dict(),
                "recordings": self.recordings,
                "identifiability": {"not_excited": self.not_excited,
                                    "not_identified": {k: e.why for k, e in
                                                       self.estimates.items()
                                                       if e.value is None},
                                    "correlations": self.correlations},
                "fit": self.info}

    def plot(self) -> Any:
        """The verification figure (thesis Fig. 3.4): a matplotlib Figure."""
        from magman.identify.figures import verification_figure

        return verification_figure(self)


def check_keys(keys: Sequence[str], option: str = "--fit") -> tuple[str, ...]:
    """``keys`` checked against :data:`magman.identify.fit.KEYS` (ValueError naming the bad one)."""
    out = []
    for k in keys:
        k = k.strip()
        if k not in KEYS:
            raise ValueError(f"{option}: {k!r} is not identifiable (one of: {', '.join(KEYS)})")
        if k not in out:
            out.append(k)
    if not out:
        raise ValueError(f"{option}: no key given")
    return tuple(out)


def _not_excited(recs: list[Recording], keys: tuple[str, ...]) -> dict[str, str]:
    out = {}
    if "plant.coil_coefficient_factor" in keys and max(r.coil_activity() for r in recs) == 0:
        out["plant.coil_coefficient_factor"] = (
            "not excited: the coils are off throughout the log(s), so nothing in them "
            "depends on the coils' strength")
    for k in ("camera.delay_samples", "camera.latency_s"):
        if k not in keys:
            continue
        if not all(r.has_commands for r in recs):
            out[k] = ("not excited: a log without commands (the coils off) cannot show the "
                      "camera's delay: a shift of its time axis is absorbed by the start states")
        elif any(r.delivery_s is None for r in recs):
            out[k] = "a log without delivery times cannot show the camera's delay"
    return out


def coil_force_variation(recs: list[Recording], shooters: list[Shooter]) -> float:
    """RMS variation of the coils' force on the balls over the logs, relative to its mean.

    The force of the model's coils (coil factor 1) at the measured positions under
    the recorded activations: a ball held at one spot sees a nearly constant pull
    (about 0.3), an oscillation one that swings through zero (2 and more).
    """
    forces = []
    for rec, sh in zip(recs, shooters, strict=True):
        if not rec.has_commands:
            continue
        spec = PlantSpec.from_platform(rec.scenario.platform)
        seen = np.isfinite(rec.positions_m).all(axis=(1, 2))
        xy = rec.positions_m[seen]
        w = sh.weights[np.clip(sh.tick_of(rec.t_s[seen]), 0, len(sh.weights) - 1)]
        z = spec.surface.height(xy[..., 0], xy[..., 1])[..., None]
        pos = np.concatenate([xy, z], axis=-1)
        forces += [coil_force(spec.field, pos[i], w[i])[:, :2] for i in range(len(xy))]
    if not forces:
        return 0.0
    f = np.array(forces)  # (n, B, 2)
    mean = f.mean(axis=0)
    var = np.sqrt(np.mean(np.sum((f - mean) ** 2, axis=-1)))
    return float(var / max(float(np.linalg.norm(mean, axis=-1).mean()), 1e-12))


def _confounded(est: dict[str, Estimate], variation: float) -> dict[str, Estimate]:
    """Tilt and coil factor withdrawn when the coils' pull barely changed (see EXCITATION_MIN)."""
    keys = [k for k in ("plant.tilt_deg", "plant.tilt_azimuth_deg",
                        "plant.coil_coefficient_factor") if k in est]
    if variation >= EXCITATION_MIN or "plant.coil_coefficient_factor" not in keys \
            or len(keys) < 2:
        return est
    why = (f"the log cannot tell the tilt from the coil factor: the coils' pull varies by "
           f"{variation:.2f} of its mean (needs {EXCITATION_MIN:g}; the ball holds one spot, "
           "so the log shows only the pull balancing the slope); record an oscillation")
    out = dict(est)
    for k in keys:
        out[k] = dataclasses.replace(est[k], value=None, why=why)
    return out


def _identified_scenario(base: Scenario, est: dict[str, Estimate], source: str,
                         azimuth_deg: float) -> Scenario:
    """``base`` with the identified values; a tilt keeps its fitted direction ``azimuth_deg``."""
    p = base.platform
    plant, cam = p.plant, p.camera
    pk = {k.split(".", 1)[1]: e.value for k, e in est.items()
          if k.startswith("plant.") and e.value is not None}
    ck = {k.split(".", 1)[1]: e.value for k, e in est.items()
          if k.startswith("camera.") and e.value is not None}
    if "tilt_deg" in pk and "tilt_azimuth_deg" not in pk:
        pk["tilt_azimuth_deg"] = azimuth_deg  # a tilt is meaningless without its direction
    if "tilt_azimuth_deg" in pk and "tilt_deg" not in pk:
        pk.pop("tilt_azimuth_deg")  # no direction without a tilt
    plant = dataclasses.replace(plant, **{k: float(v) for k, v in pk.items()})
    cam = dataclasses.replace(cam, **{k: (int(v) if k == "delay_samples" else float(v))
                                      for k, v in ck.items()})
    return base.replace(name=f"{base.name}_identified",
                        description=f"{base.description} -- plant and camera identified "
                        f"from {source} by magman identify",
                        platform=dataclasses.replace(p, plant=plant, camera=cam))


def identify(logs: Sequence[str | Path], fit: Sequence[str] | None = None,
             scenario: Scenario | None = None, calibration: str | None = None,
             fit_window_s: float = 2.0,
             progress: Callable[[str], None] | None = None) -> Identification:
    """Identify the plant and camera values of a platform from its recordings.

    Parameters
    ----------
    logs : sequence of path
        MCAP recordings (``magman run --record``) and/or CSV position logs
        (:mod:`magman.identify.recordings`), of one platform.
    fit : sequence of str, optional
        Keys to estimate (default :data:`DEFAULT_KEYS`; any of
        :data:`magman.identify.fit.KEYS`).
    scenario : Scenario, optional
        The platform's geometry for CSV logs (default: the shipped one).
    calibration : str, optional
        Calibration file for CSV logs in pixels.
    fit_window_s : float
        Length of each fit window [s] (2 s, the thesis's; the verification windows
        are 2 s too).
    progress : callable, optional
        Called with a line of text at each stage.

    Returns
    -------
    Identification

    Raises
    ------
    RecordingError
        A log that cannot be read or is too short (the message names it).
    ValueError
        A key that is not identifiable, logs of different platforms.
    """
    say = progress or (lambda _: None)
    keys = check_keys(list(fit) if fit is not None else list(DEFAULT_KEYS))
    if not logs:
        raise ValueError("LOG: give at least one recording")
    if not 0.2 <= fit_window_s <= BLOCK_S:
        raise ValueError(f"fit_window_s must be in [0.2, {BLOCK_S:g}] s, got {fit_window_s!r}")
    t_start = time.perf_counter()
    recs = [read_recording(p, scenario, calibration) for p in logs]
    for r in recs[1:]:
        if r.n_balls != recs[0].n_balls or \
                r.scenario.platform.coils != recs[0].scenario.platform.coils:
            raise ValueError(f"LOG {r.path!r}: another platform than {recs[0].path!r} "
                             "(balls or coils differ)")
    say(f"read {len(recs)} log(s): {sum(r.duration_s for r in recs):.1f} s of frames")
    not_excited = _not_excited(recs, keys)
    free = tuple(dict.fromkeys(n for k in keys if k not in not_excited for n in KEYS[k]))
    shooters = [Shooter(r.scenario, r.command_t_s, r.activations,
                        r.command_t_s[0] if r.has_commands else r.t_s[0], r.t_s[-1] + 0.5)
                for r in recs]
    fit_w, ver_w = cut(recs, shooters, fit_window_s)
    if len(fit_w) < 2:
        raise RecordingError(f"LOG {recs[0].path!r}: too short or too sparse to identify from "
                             f"({len(fit_w)} fit window(s) of {fit_window_s:g} s with the ball "
                             f"seen; needs at least 2, i.e. about {2 * BLOCK_S + 1:g} s)")
    problem = Problem(recs, shooters, fit_w, free)
    say(f"fitting {len(free)} shared unknown(s) and {len(fit_w)} window start states")
    t_fit = time.perf_counter()
    sol, problem = solve(problem)
    fit_s = time.perf_counter() - t_fit
    base = float(np.median(np.concatenate([r.delivery_s - r.t_s for r in recs]))) \
        if all(r.delivery_s is not None for r in recs) else None
    cam = recs[0].scenario.platform.camera
    variation = coil_force_variation(recs, shooters)
    est = estimates(sol, problem, keys, base, cam, not_excited)
    if "coil" in free:  # fitted, so the coils did switch: did their pull vary enough?
        est = _confounded(est, variation)
    source = ", ".join(Path(r.path).name for r in recs)
    azimuth = math.degrees(math.atan2(sol.shared[1], sol.shared[0])) % 360.0
    # The log's loop (controller, estimator) on the platform as the fit assumed it
    # (geometry(): the schema's defaults), then the values identified.
    base = recs[0].assumed.replace(platform=recs[0].scenario.platform)
    identified = _identified_scenario(base, est, source, azimuth)
    say(f"verifying on {len(ver_w)} held-out window(s) of {BLOCK_S:g} s")
    before = np.concatenate([plant_values(recs[0].assumed.platform.plant), [0.0]])
    after = np.concatenate([plant_values(identified.platform.plant),
                            [sol.shared[5] if _has(est, "camera.latency_s") else 0.0]])
    ver = verify(problem, ver_w, before, after)
    n_sim = sol.simulated_windows
    info = {"coil_force_variation": variation, "fit_windows": len(problem.windows),
            "fit_windows_rejected": sol.rejected, "fit_window_s": fit_window_s,
            "verification_windows": len(ver_w), "shared_unknowns": list(free),
            "unknowns": int(sol.z.size), "residuals": int(sol.residuals.size),
            "simulated_windows": n_sim, "fit_wall_s": fit_s,
            "wall_s_per_simulated_window": fit_s / max(n_sim, 1),
            "total_wall_s": time.perf_counter() - t_start,
            "solver": {"status": int(sol.result.status), "message": str(sol.result.message),
                       "nfev": int(sol.result.nfev), "njev": int(sol.result.njev or 0),
                       "cost": float(sol.result.cost)}}
    return Identification(estimates=est, scenario=identified, verification=ver,
                          recordings=[describe(r) for r in recs], not_excited=not_excited,
                          fit=sol, correlations=correlation(sol, problem), info=info)


def _has(est: dict[str, Estimate], key: str) -> bool:
    return key in est and est[key].value is not None

