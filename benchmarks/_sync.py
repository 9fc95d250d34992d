"""What the synchronised-oscillation benchmarks (``two_balls.py``, ``n_balls.py``) share.

The seed's perturbed scenario, the success judgement of a run, and the printed
table; each benchmark keeps its own scenarios, peers and summary keys.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any

import numpy as np

from magman.scenario import InitialState

SYNC_WITHIN_S = 10.0
"""A successful seed is in sync within this long [s] ..."""
HOLD_S = 60.0
"""... and stays so for this long [s]."""


def seed_variant(base: Any, n_balls: int, seed: int, duration: float) -> Any:
    """``base`` with the seed's perturbations.

    Rest positions of ``n_balls`` balls drawn in the flat region (8 mm inside its
    edge, at least 5 mm between ball surfaces), a tilt azimuth, and a coil model
    error of the plant against the controller alternating 0.8 / 1.2 with the seed.
    """
    rng = np.random.default_rng(1000 + seed)
    r_max = base.platform.surface.flat_radius_m - 0.008
    gap = 2 * base.platform.ball.radius_m + 0.005
    while True:
        rho = r_max * np.sqrt(rng.uniform(0, 1, n_balls))
        phi = rng.uniform(0, 2 * np.pi, n_balls)
        p = np.column_stack([rho * np.cos(phi), rho * np.sin(phi)])
        d = np.linalg.norm(p[:, None] - p[None], axis=2) + np.eye(n_balls)
        if np.all(d > gap):
            break
    factor = 0.8 if seed % 2 == 0 else 1.2
    plant = dataclasses.replace(base.platform.plant, coil_coefficient_factor=factor,
                                tilt_azimuth_deg=float(rng.uniform(0, 360)))
    return base.replace(platform=base.platform.with_(plant=plant), seed=seed,
                        duration_s=duration,
                        initial=InitialState(positions_m=tuple(map(tuple, p.tolist()))))


def judge(result: Any, peer: Any) -> tuple[dict[str, Any], bool]:
    """(metrics, success) of one run: in sync within :data:`SYNC_WITHIN_S`, held for
    :data:`HOLD_S`, phase error below 5 % of the period, no collision, on the surface.

    A peer's controller reports no sync metrics of its own: they are computed from
    the trajectory (:func:`magman.metrics.sync_metrics`).
    """
    m = result.metrics().to_dict()
    if peer:
        from magman.metrics import sync_metrics

        m.update(sync_metrics(result))
    t_sync = m.get("time_to_sync_s")
    held = (result.duration_s - t_sync) if t_sync is not None else 0.0
    ok = (t_sync is not None and t_sync <= SYNC_WITHIN_S and held >= HOLD_S - 1e-9
          and m["collisions"] == 0 and m["phase_error_frac"] is not None
          and m["phase_error_frac"] < 0.05 and not m["left_surface"])
    return m, bool(ok)


def worst(key: str, rs: list[dict]) -> Any:
    """The largest ``key`` over the runs, or None if any run has none."""
    vals = [r[key] for r in rs]
    return None if any(v is None for v in vals) else max(vals)


def print_table(runs: list[dict], out: dict, skip: tuple[str, ...],
                extra: Callable[[dict], str] = lambda r: "") -> None:
    """One line per run (``extra(run)`` before its verdict), then every summary entry
    of ``out`` but those in ``skip``."""
    for r in runs:
        ts = "-" if r["time_to_sync_s"] is None else f"{r['time_to_sync_s']:.1f}"
        pe = "-" if r["phase_error_frac"] is None else f"{r['phase_error_frac']:.3f}"
        print(f"seed {r['seed']:3d}  coil x{r['coil_factor']:.1f}  sync {ts:>5} s  "
              f"phase err {pe}  collisions {r['collisions']}  "
              f"{extra(r)}{'ok' if r['success'] else 'FAIL'}")
    for k, v in out.items():
        if k not in skip:
            print(f"{k:28s} {v:.4g}" if isinstance(v, float) and math.isfinite(v)
                  else f"{k:28s} {v}")
