"""Figures of designs and closed-loop runs (matplotlib, Agg backend, PNG files).

Nothing here computes physics: every function takes a result object and draws it.
Lengths are drawn in millimetres, speeds in m/s, forces in newtons.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Circle, Rectangle  # noqa: E402

from magman.coilfield import coil_positions  # noqa: E402
from magman.params import SurfaceParams  # noqa: E402
from magman.surface import Bowl, SurfaceDesign, flat_arc  # noqa: E402

MM = 1e3


def _save(fig: plt.Figure, path: str | os.PathLike) -> str:
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return str(path)


def plot_surface_design(design: SurfaceDesign, path: str | os.PathLike) -> str:
    """Fig. 2.1: cross-sections and slope angle of the first (r_s = 50 mm) and current design.

    A parabola of equal edge height is drawn for comparison, as in the thesis.
    """
    p = design.params
    first = flat_arc(p.flat_radius_m, 0.050, p.build_radius_m)  # the first, vertical-edged bowl
    current = Bowl(p).physical
    span = p.build_radius_m - p.flat_radius_m
    a = design.edge_height_m / span**2
    parab = Bowl(SurfaceParams(p.flat_radius_m, p.side_radius_m, p.build_radius_m,
                               "parabola", a)).physical
    rho = np.linspace(0.0, p.build_radius_m * 0.99999, 800)
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4))
    for surf, label, style in ((first, "first design, r_s = 50 mm", "--"),
                               (current, f"current, r_s = {p.side_radius_m * MM:.1f} mm", "-"),
                               (parab, f"parabola, a = {a:.2f} 1/m", ":")):
        ax1.plot(rho * MM, surf.height_rho(rho) * MM, style, label=label)
        ax2.plot(rho * MM, surf.slope_deg(rho), style, label=label)
    ax2.axhline(design.alpha_max_deg, color="k", lw=0.8)
    ax2.text(2, design.alpha_max_deg + 1.5, f"alpha_max = {design.alpha_max_deg:g} deg")
    ax2.axhline(30.0, color="r", lw=0.6, ls="--")
    ax2.text(2, 31.5, "ball stops rolling (~30 deg)", color="r")
    for ax in (ax1, ax2):
        ax.axvline(p.flat_radius_m * MM, color="0.6", lw=0.6)
        ax.set_xlabel("rho [mm]")
        ax.grid(alpha=0.3)
    ax1.set_ylabel("z [mm]")
    ax1.set_title("a) radial cross-section")
    ax1.set_aspect("equal", adjustable="datalim")
    ax1.legend(fontsize=8)
    ax2.set_ylabel("slope angle [deg]")
    ax2.set_ylim(0, 92)
    ax2.set_title("b) slope angle")
    return _save(fig, path)


def _draw_platform(ax: plt.Axes, result: Any) -> None:
    p = result.scenario.platform
    half = p.coils.pitch_m / 2 * MM
    for cx, cy in coil_positions(p.coils) * MM:
        ax.add_patch(Rectangle((cx - half, cy - half), 2 * half, 2 * half, fill=False,
                               ec="0.75", lw=0.8))
        ax.add_patch(Circle((cx, cy), half * 0.8, fill=False, ec="0.8", lw=0.6))
    ax.add_patch(Circle((0, 0), p.surface.flat_radius_m * MM, fill=False, ec="0.4", ls="--",
                        lw=0.8))
    ax.add_patch(Circle((0, 0), p.surface.build_radius_m * MM, fill=False, ec="k", lw=1.0))


def plot_top_view(result: Any, path: str | os.PathLike) -> str:
    """Top view of the trajectories over the surface and the coils (like Fig. 5.6)."""
    fig, ax = plt.subplots(figsize=(6, 6))
    _draw_platform(ax, result)
    pos = result.positions * MM
    for b in range(pos.shape[1]):
        ax.plot(pos[:, b, 0], pos[:, b, 1], lw=0.7, label=f"ball {b + 1}")
        ax.plot(pos[0, b, 0], pos[0, b, 1], "o", ms=5, color=f"C{b}")
    if result.reference is not None:
        ref = result.reference * MM
        ax.plot(ref[:, 0, 0], ref[:, 0, 1], "k--", lw=0.8, label="planned reference")
        ax.legend(fontsize=8)
    r = result.scenario.platform.surface.build_radius_m * MM * 1.05
    ax.set_xlim(-r, r)
    ax.set_ylim(-r, r)
    ax.set_aspect("equal")
    ax.set_xlabel("x [mm]")
    ax.set_ylabel("y [mm]")
    ax.set_title(f"{result.scenario.name}: trajectory (o = start)")
    if pos.shape[1] > 1:
        ax.legend(fontsize=8)
    return _save(fig, path)


def plot_time_series(result: Any, path: str | os.PathLike) -> str:
    """x, y and v_x against time for every ball, with the measurements."""
    fig, axes = plt.subplots(3, 1, figsize=(10, 7), sharex=True)
    t = result.t
    for b in range(result.positions.shape[1]):
        axes[0].plot(t, result.positions[:, b, 0] * MM, lw=0.8, color=f"C{b}")
        axes[0].plot(t, result.measured[:, b, 0] * MM, lw=0.5, color=f"C{b}", alpha=0.4)
        axes[1].plot(t, result.positions[:, b, 1] * MM, lw=0.8, color=f"C{b}")
        axes[2].plot(t, result.velocities[:, b, 0], lw=0.8, color=f"C{b}")
    m = result.metrics()
    if m.time_to_steady_s is not None:
        for ax in axes:
            ax.axvline(m.time_to_steady_s, color="g", lw=0.8, ls="--")
        axes[0].text(m.time_to_steady_s, axes[0].get_ylim()[1] * 0.9, " steady", color="g")
    axes[1].axhspan(-5, 5, color="g", alpha=0.08)
    axes[0].set_ylabel("x [mm]")
    axes[1].set_ylabel("y [mm]")
    axes[2].set_ylabel("v_x [m/s]")
    axes[2].set_xlabel("t [s]")
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[0].set_title("position (thin: delayed camera measurement) and velocity")
    return _save(fig, path)


def plot_phase_portrait(result: Any, path: str | os.PathLike) -> str:
    """Phase portrait (x, v_x) with the limit cycle of the last period (Fig. 5.5)."""
    fig, ax = plt.subplots(figsize=(7, 5))
    t = result.t
    m = result.metrics()
    for b in range(result.positions.shape[1]):
        x = result.positions[:, b, 0] * MM
        v = result.velocities[:, b, 0]
        ax.plot(x, v, lw=0.4, color=f"C{b}", alpha=0.5)
        if m.period_s:
            last = t >= t[-1] - m.period_s
            ax.plot(x[last], v[last], lw=2.0, color=f"C{b}",
                    label=f"ball {b + 1}: last period (limit cycle)")
    R = result.scenario.platform.surface.flat_radius_m * MM
    for s in (-R, R):
        ax.axvline(s, color="0.5", ls="--", lw=0.8)
    ax.set_xlabel("x [mm]")
    ax.set_ylabel("v_x [m/s]")
    ax.set_title("phase portrait (dashed: edge of the flat region)")
    ax.grid(alpha=0.3)
    if m.period_s:
        ax.legend(fontsize=8)
    return _save(fig, path)


def plot_activations(result: Any, path: str | os.PathLike) -> str:
    """Coil activations over time (one row per coil) and their mean."""
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(10, 6), sharex=True,
                                   gridspec_kw={"height_ratios": [3, 1]})
    u = result.activations
    t = result.t
    im = ax1.imshow(u.T, aspect="auto", origin="lower", extent=(t[0], t[-1], -0.5,
                                                                u.shape[1] - 0.5),
                    vmin=0, vmax=1, cmap="viridis", interpolation="nearest")
    fig.colorbar(im, ax=ax1, label="activation u")
    ax1.set_ylabel("coil index (row-major)")
    ax1.set_title("coil activations")
    ax2.plot(t, u.mean(axis=1), lw=0.8, label="mean")
    ax2.plot(t, u.max(axis=1), lw=0.5, alpha=0.7, label="max")
    ax2.set_ylim(-0.02, 1.02)
    ax2.set_xlabel("t [s]")
    ax2.set_ylabel("u")
    ax2.legend(fontsize=8)
    ax2.grid(alpha=0.3)
    return _save(fig, path)


def plot_estimate(result: Any, path: str | os.PathLike) -> str:
    """Estimate against truth: x over a short window, and the error over the run."""
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(10, 6))
    t = result.t
    win = (t >= t[-1] - 1.5)
    ax1.plot(t[win], result.positions[win, 0, 0] * MM, "k", lw=1.2, label="truth")
    ax1.plot(t[win], result.measured[win, 0, 0] * MM, "C1", lw=0.8, drawstyle="steps-post",
             label="camera (held, delayed)")
    ax1.plot(t[win], result.estimates[win, 0, 0] * MM, "C0", lw=0.9,
             label=f"estimate ({result.scenario.estimator.kind})")
    ax1.set_ylabel("x [mm]")
    ax1.set_title("ball 1, last 1.5 s")
    ax1.legend(fontsize=8)
    ax1.grid(alpha=0.3)
    for b in range(result.positions.shape[1]):
        err = np.linalg.norm(result.estimates[:, b, :2] - result.positions[:, b, :2], axis=1)
        merr = np.linalg.norm(result.measured[:, b, :2] - result.positions[:, b, :2], axis=1)
        ax2.plot(t, merr * MM, lw=0.5, alpha=0.6, color="C1", label="camera" if b == 0 else None)
        ax2.plot(t, err * MM, lw=0.6, color="C0", label="estimate" if b == 0 else None)
    ax2.set_xlabel("t [s]")
    ax2.set_ylabel("position error [mm]")
    ax2.set_yscale("log")
    ax2.legend(fontsize=8)
    ax2.grid(alpha=0.3)
    return _save(fig, path)


def plot_pair_distance(result: Any, path: str | os.PathLike) -> str:
    """Distances between the balls' centres over time, against contact (2 r_b)."""
    fig, ax = plt.subplots(figsize=(10, 3.5))
    pos = result.positions
    n = pos.shape[1]
    for i in range(n):
        for j in range(i + 1, n):
            d = np.linalg.norm(pos[:, i] - pos[:, j], axis=1) * MM
            ax.plot(result.t, d, lw=0.8, label=f"balls {i + 1}-{j + 1}")
    ax.axhline(2 * result.scenario.platform.ball.radius_m * MM, color="r", lw=0.8)
    ax.text(result.t[0], 2 * result.scenario.platform.ball.radius_m * MM + 1, "contact",
            color="r")
    m = result.metrics().to_dict()
    if m.get("time_to_sync_s") is not None:
        ax.axvline(m["time_to_sync_s"], color="g", ls="--", lw=0.8)
        ax.text(m["time_to_sync_s"], ax.get_ylim()[1] * 0.92, " in sync", color="g")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("centre distance [mm]")
    ax.set_title(f"ball-ball distance ({m.get('collisions', 0)} collisions)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path)


def plot_simulation(result: Any, out_dir: str | os.PathLike, prefix: str = "") -> list[str]:
    """All standard figures of a run into ``out_dir``; returns the file paths."""
    out = Path(out_dir)
    files = [plot_top_view(result, out / f"{prefix}top_view.png"),
             plot_time_series(result, out / f"{prefix}time_series.png"),
             plot_phase_portrait(result, out / f"{prefix}phase_portrait.png"),
             plot_activations(result, out / f"{prefix}activations.png"),
             plot_estimate(result, out / f"{prefix}estimate.png")]
    if result.positions.shape[1] > 1:
        files.append(plot_pair_distance(result, out / f"{prefix}ball_distance.png"))
    return files
