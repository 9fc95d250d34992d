"""The verification figure of an identification (after the thesis's Fig. 3.4).

Top: one held-out window for each horizon (0.5, 1, 2 s), the measured x and y
(dots) against the model started from the same measured state, with the values
the runtime assumed (dashed) and the identified ones (solid).  Bottom: the RMS
position error over all held-out windows against the time since the start,
before and after.  A matplotlib ``Figure``; nothing touches pyplot.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from magman.identify.verification import HORIZONS_S

__all__ = ["verification_figure"]

MM = 1e3


def _error_curve(t: list[np.ndarray], y: list[np.ndarray], m: list[np.ndarray],
                 period: float) -> tuple[np.ndarray, np.ndarray]:
    bins: dict[int, list[float]] = {}
    for ti, yi, mi in zip(t, y, m, strict=True):
        e = np.linalg.norm(mi - yi, axis=-1).ravel() if len(ti) else []
        for k, ek in zip(np.repeat(np.rint(ti / period).astype(int), yi.shape[1]), e,
                         strict=True):
            bins.setdefault(int(k), []).append(float(ek))
    ks = np.array(sorted(bins))
    return ks * period, np.array([np.sqrt(np.mean(np.square(bins[k]))) for k in ks])


def verification_figure(ident: Any) -> Figure:
    """Model against measurement on held-out windows, before and after identification."""
    v = ident.verification
    period = ident.scenario.platform.camera.period_s
    fig = Figure(figsize=(12, 7.5), layout="constrained")
    gs = fig.add_gridspec(2, 3, height_ratios=(1.15, 1))
    for j, h in enumerate(HORIZONS_S):
        ax = fig.add_subplot(gs[0, j])
        if j >= v.n_windows:
            ax.set_axis_off()
            continue
        t, y, b, a = v.t_rel_s[j], v.measured_m[j], v.before_m[j], v.after_m[j]
        sel = t <= h + 1e-9
        for axis, colour in ((0, "tab:blue"), (1, "tab:orange")):
            name = "xy"[axis]
            ax.plot(t[sel], MM * y[sel, 0, axis], ".", color=colour, ms=4,
                    label=f"{name} measured")
            ax.plot(t[sel], MM * b[sel, 0, axis], "--", color=colour, lw=1,
                    label=f"{name} model, assumed values")
            ax.plot(t[sel], MM * a[sel, 0, axis], "-", color=colour, lw=1.5,
                    label=f"{name} model, identified")
        eb, ea = v.error_at("before", h), v.error_at("after", h)
        ax.set_title(f"a window of {h:g} s; RMS error at {h:g} s over all\n"
                     f"windows: {_mm(eb)} assumed, {_mm(ea)} identified", fontsize=9)
        ax.set(xlabel="time since the window's start [s]", ylabel="ball 1 position [mm]")
        if j == 0:
            ax.legend(fontsize=7, loc="best")
    ax = fig.add_subplot(gs[1, :])
    if v.n_windows:
        for which, style, model in (("assumed values", "--", v.before_m),
                                    ("identified", "-", v.after_m)):
            tt, e = _error_curve(v.t_rel_s, v.measured_m, model, period)
            ax.plot(tt, MM * e, style, lw=1.5, label=f"model with the {which}")
    noise = ident.estimates.get("camera.noise_std_m")
    if noise is not None and noise.value is not None:
        ax.axhline(MM * noise.value * np.sqrt(2), color="grey", lw=0.8, ls=":",
                   label="camera noise (per-axis sigma x sqrt 2)")
    ax.set(xlabel="time since the window's start [s]", ylabel="RMS position error [mm]")
    ax.set_title(f"{v.n_windows} held-out windows of {max(HORIZONS_S):g} s "
                 "(not used by the fit), each model started from the measured state",
                 fontsize=9)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    names = ", ".join(Path(r["path"]).name for r in ident.recordings)
    fig.suptitle(f"Identification of {names} -- model against measurement (cf. thesis "
                 "Fig. 3.4)", fontsize=10)
    return fig


def _mm(e: float | None) -> str:
    return "-" if e is None else f"{MM * e:.2f} mm"
