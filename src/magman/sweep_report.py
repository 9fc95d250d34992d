"""Figures of a finished sweep: success maps over pairs of swept keys, metric maps, histograms.

Every pair of swept keys gets one panel; a panel's cell holds the points whose
two values fall in it (grid values are their own cells, random draws are
binned into ``bins`` equal intervals over their range), marginalised over every
other key.  Success maps show the fraction of successful points per cell;
metric maps the median of a metric per cell (failed points and undefined
values left out, their share printed in the title).  ``marks`` (dotted key ->
value, e.g. the thesis's Table 5.1 gains) are drawn as a star on every panel
holding both keys.  Figures are :class:`matplotlib.figure.Figure` objects; no
pyplot.
"""

from __future__ import annotations

import itertools
import math
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from magman.outputs import savefig_atomic
from magman.sweep import SweepSpec, numeric_column


def _cells(spec: SweepSpec, rows: list[dict[str, Any]], key: str, bins: int
           ) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Cell index per row, cell centres, and tick labels for one key."""
    if key in spec.grid:
        vals = list(spec.grid[key])
        lookup = {json_key(v): i for i, v in enumerate(vals)}
        idx = np.array([lookup.get(json_key(r.get(key)), -1) for r in rows])
        numeric = all(isinstance(v, (int, float)) for v in vals)
        centres = np.array(vals, dtype=float) if numeric else np.arange(len(vals), dtype=float)
        return idx, centres, [f"{v:.3g}" if numeric else str(v) for v in vals]
    x = numeric_column(rows, key)
    lo, hi = np.nanmin(x), np.nanmax(x)
    edges = np.linspace(lo, hi, bins + 1) if hi > lo else np.array([lo - 0.5, lo + 0.5])
    idx = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, len(edges) - 2)
    centres = 0.5 * (edges[:-1] + edges[1:])
    return idx, centres, [f"{c:.3g}" for c in centres]


def json_key(v: Any) -> str:
    """A hashable key for a value read back from Parquet (floats compared exactly)."""
    return repr(float(v)) if isinstance(v, (int, float)) and not isinstance(v, bool) else repr(v)


def _pairs(spec: SweepSpec) -> list[tuple[str, str]]:
    keys = list(spec.keys)
    if len(keys) == 1:
        return [(keys[0], keys[0])]
    return list(itertools.combinations(keys, 2))


def _map_figure(spec: SweepSpec, rows: list[dict[str, Any]], value: np.ndarray,
                reducer: str, title: str, cbar: str, bins: int,
                marks: dict[str, float], cmap: str) -> Figure:
    pairs = _pairs(spec)
    n = len(pairs)
    ncols = min(3, n)
    nrows = math.ceil(n / ncols)
    fig = Figure(figsize=(4.6 * ncols, 3.9 * nrows), layout="constrained")
    axes = fig.subplots(nrows, ncols, squeeze=False)
    for ax in axes.ravel()[n:]:
        ax.set_visible(False)
    panels = []
    for kx, ky in pairs:
        ix, cx, lx = _cells(spec, rows, kx, bins)
        iy, cy, ly = _cells(spec, rows, ky, bins) if ky != kx else (np.zeros_like(ix),
                                                                  np.array([0.0]), [""])
        grid = np.full((len(cy), len(cx)), np.nan)
        for a in range(len(cx)):
            for b in range(len(cy)):
                sel = (ix == a) & (iy == b) & np.isfinite(value)
                if np.any(sel):
                    grid[b, a] = np.mean(value[sel]) if reducer == "mean" else \
                        np.median(value[sel])
        panels.append((kx, ky, cx, lx, cy, ly, grid))
    # colour limits from what is drawn (the cells), not from single outlying points
    drawn = np.concatenate([g.ravel() for *_, g in panels])
    drawn = drawn[np.isfinite(drawn)]
    vmin, vmax = (0.0, 1.0) if reducer == "mean" or not drawn.size else (drawn.min(),
                                                                        drawn.max())
    im = None
    for ax, (kx, ky, cx, lx, cy, ly, grid) in zip(axes.ravel(), panels, strict=False):
        im = ax.imshow(grid, origin="lower", aspect="auto", cmap=cmap, vmin=vmin, vmax=vmax,
                       extent=(-0.5, len(cx) - 0.5, -0.5, len(cy) - 0.5))
        ax.set_xticks(range(len(cx)), lx, rotation=45, fontsize=7)
        ax.set_yticks(range(len(cy)), ly, fontsize=7)
        ax.set(xlabel=kx, ylabel=ky if ky != kx else "")
        if kx in marks and ky in marks:
            mx = np.interp(marks[kx], cx, np.arange(len(cx)))
            my = np.interp(marks[ky], cy, np.arange(len(cy))) if ky != kx else 0.0
            ax.plot([mx], [my], marker="*", color="white", markeredgecolor="black",
                    markersize=14, label="marked")
    if im is not None:
        fig.colorbar(im, ax=axes.ravel().tolist(), label=cbar, shrink=0.8)
    fig.suptitle(title)
    return fig


def draw_report(spec: SweepSpec, rows: list[dict[str, Any]], out_dir: str | Path,
                bins: int = 8, marks: dict[str, float] | None = None) -> list[str]:
    """Write the sweep's figures as PNG files into ``out_dir`` (must exist); returns the paths.

    Parameters
    ----------
    spec, rows : SweepSpec, list of dict
        The sweep and its results (from :func:`magman.sweep.read_results`).
    bins : int
        Cells per random key.
    marks : dict, optional
        Dotted key -> value to mark (a star) on the maps.
    """
    marks = dict(marks or {})
    paths: list[str] = []

    def save(fig: Figure, name: str) -> None:
        p = Path(out_dir) / name
        savefig_atomic(fig, p, dpi=110)
        paths.append(str(p))

    n = len(rows)
    ok = np.array([r.get("status") == "ok" for r in rows])
    succ = np.array([bool(r.get("success")) for r in rows], dtype=float)
    crit = "run ok, on the surface" if spec.success is None else (
        f"{spec.success.metric} in [{spec.success.min:.3g}, {spec.success.max:.3g}]")
    fig = _map_figure(spec, rows, succ, "mean",
                      f"success fraction ({crit}); {int(succ.sum())}/{n} points", "success "
                      "fraction", bins, marks, "RdYlGn")
    save(fig, "success_maps.png")
    numeric = [m for m in spec.metrics
               if all(isinstance(r.get(m), (int, float, type(None))) for r in rows)]
    for m in numeric:
        v = numeric_column(rows, m)
        defined = np.isfinite(v) & ok
        fig = _map_figure(spec, rows, np.where(defined, v, np.nan), "median",
                          f"median {m} ({defined.sum()}/{n} points defined)", m, bins, marks,
                          "viridis")
        save(fig, f"map_{m}.png")
    if numeric:
        fig = Figure(figsize=(4.2 * len(numeric), 3.4), layout="constrained")
        axes = fig.subplots(1, len(numeric), squeeze=False)[0]
        for ax, m in zip(axes, numeric, strict=True):
            v = numeric_column(rows, m)
            v = v[np.isfinite(v) & ok]
            if v.size:
                ax.hist(v, bins=min(50, max(5, int(np.sqrt(v.size)))), color="tab:blue")
            ax.set(xlabel=m, ylabel="points")
            ax.set_title(f"{v.size}/{n} defined", fontsize=9)
        fig.suptitle("metric distributions")
        save(fig, "metric_distributions.png")
    return paths
