"""Model against measurement on windows the fit never saw (thesis Fig. 3.4).

Each verification window (:func:`magman.identify.windows.cut`) is simulated
from its start state, estimated from the frames as the thesis did, once with
the values the log's runtime assumed ("before") and once with the identified
ones ("after").  The position error |model - measured| at 0.5, 1 and 2 s after
the start is the table's figure: RMS over windows and balls.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from magman.identify.fit import Problem, run_windows
from magman.identify.shooting import hermite

__all__ = ["HORIZONS_S", "Verification", "verify"]

HORIZONS_S = (0.5, 1.0, 2.0)
"""Times after a window's start at which the error is tabled [s]."""


@dataclasses.dataclass(frozen=True)
class Verification:
    """The verification windows' trajectories and errors.

    Attributes
    ----------
    t_rel_s : list of numpy.ndarray
        Each window's frame times after its start [s].
    measured_m, before_m, after_m : list of numpy.ndarray
        Each window's (n, B, 2) measured and modelled positions [m].
    """

    t_rel_s: list[np.ndarray]
    measured_m: list[np.ndarray]
    before_m: list[np.ndarray]
    after_m: list[np.ndarray]

    @property
    def n_windows(self) -> int:
        """Verification windows."""
        return len(self.t_rel_s)

    def error_at(self, which: str, horizon_s: float) -> float | None:
        """RMS position error [m] at the frame nearest ``horizon_s`` after each start."""
        model = self.before_m if which == "before" else self.after_m
        errs = []
        for t, y, m in zip(self.t_rel_s, self.measured_m, model, strict=True):
            if not len(t):
                continue
            i = int(np.argmin(np.abs(t - horizon_s)))
            if abs(t[i] - horizon_s) <= 0.03:
                errs.append(np.linalg.norm(m[i] - y[i], axis=-1))
        return float(np.sqrt(np.mean(np.square(errs)))) if errs else None

    def to_dict(self) -> dict[str, Any]:
        """The table: RMS error at each horizon, before and after [m]."""
        return {"windows": self.n_windows, "window_s": max(HORIZONS_S),
                "horizons_s": list(HORIZONS_S),
                "rms_error_m": {w: {f"{h:g}": self.error_at(w, h) for h in HORIZONS_S}
                                for w in ("before", "after")}}


def verify(problem: Problem, windows: list, before: np.ndarray,
           after: np.ndarray) -> Verification:
    """Simulate the verification ``windows`` with the shared values ``before`` and ``after``.

    ``problem`` supplies the recordings and their shooters; ``before`` and
    ``after`` are all of :data:`magman.identify.fit.GLOBAL`.
    """
    ts, ys, bs, as_ = [], [], [], []
    if not windows:
        return Verification(ts, ys, bs, as_)
    runs = run_windows(problem.shooters, [(w, g, w.x0) for g in (before, after) for w in windows])
    n = len(windows)
    for i, w in enumerate(windows):
        dt = problem.shooters[w.log].dt
        ts.append(w.t_rel_s)
        ys.append(problem.recs[w.log].positions_m[w.frames])
        bs.append(hermite(runs[i], dt, w.t_rel_s + before[5]))
        as_.append(hermite(runs[n + i], dt, w.t_rel_s + after[5]))
    return Verification(ts, ys, bs, as_)

