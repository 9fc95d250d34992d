"""What the page needs to know once: the platform's geometry and the run's labels."""

from __future__ import annotations

from typing import Any

import numpy as np


def coil_centres(rows: int, cols: int, pitch_m: float) -> np.ndarray:
    """Centres (K, 2) [m] of a rows x cols coil array centred under the origin, row-major.

    The same order as :func:`magman.coilfield.coil_positions` (checked by a test),
    written here so that the view process need not import the compiled field model.
    """
    ys = (np.arange(rows) - 0.5 * (rows - 1)) * pitch_m
    xs = (np.arange(cols) - 0.5 * (cols - 1)) * pitch_m
    gx, gy = np.meshgrid(xs, ys)
    return np.column_stack([gx.ravel(), gy.ravel()])


def scenario_layout(scenario: Any, mode: str, scenarios: list[str] | None = None,
                    controls: tuple[str, ...] = ("stop", "all_off")) -> dict[str, Any]:
    """The page's static description of a run (JSON-ready).

    Parameters
    ----------
    scenario : magman.scenario.Scenario
        The run's scenario.
    mode : str
        ``"simulate"``, ``"run"``, ``"twin"`` or ``"replay"``.
    scenarios : list of str, optional
        Scenario names the page may offer to switch to (where the process allows it).
    controls : tuple of str
        The controls this process honours.
    """
    p = scenario.platform
    c = p.coils
    return {
        "type": "layout", "mode": mode, "scenario": scenario.name, "model": scenario.model,
        "seed": scenario.seed,
        "coils": coil_centres(c.rows, c.cols, c.pitch_m).round(6).tolist(),
        "coil_radius_m": 0.5 * c.pitch_m, "i_max_a": c.i_max_a,
        "flat_radius_m": p.surface.flat_radius_m, "rim_radius_m": p.surface.build_radius_m,
        "ball_radius_m": p.ball.radius_m, "n_balls": scenario.initial.n_balls,
        "control_rate_hz": p.rates.control_rate_hz, "camera_rate_hz": p.camera.rate_hz,
        "duration_s": scenario.duration_s, "scenarios": scenarios or [],
        "controls": list(controls),
    }
