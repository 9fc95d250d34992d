"""Figures of designs and closed-loop runs, as files people read without the code.

Nothing here computes physics: every function takes a result object and draws
it.  Lengths are drawn in millimetres, speeds in m/s, forces in newtons, coil
currents in milliamperes.  The figures are :class:`matplotlib.figure.Figure`
objects, not pyplot: nothing here touches matplotlib's global state or its
backend (a notebook keeps its own), and the file's format follows its suffix
(PNG, PDF, SVG).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Patch, Rectangle

from magman.coilfield import coil_positions
from magman.metrics import Y_BAND_M
from magman.outputs import savefig_atomic
from magman.params import SurfaceParams
from magman.surface import Bowl, SurfaceDesign, flat_arc

MM = 1e3
MA = 1e3
DPI = 110
# The run figures are laid out by hand (fixed margins, checked by eye on the PNGs):
# matplotlib's constrained layout draws every figure twice more, which doubled the
# time of ``magman demo``'s figures.


def _camera(result: Any) -> str:
    return f"{result.scenario.platform.camera.rate_hz:g} Hz, delayed, held"


def _save(fig: Figure, path: str | os.PathLike[str]) -> str:
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    # PNG at zlib level 1: a third of the default encoding time, files ~1.3x larger
    kw = {"pil_kwargs": {"compress_level": 1}} if str(path).lower().endswith(".png") else {}
    savefig_atomic(fig, path, dpi=DPI, **kw)  # a reader never meets half a figure
    return str(path)


def surface_design_figure(design: SurfaceDesign) -> Figure:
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
    fig = Figure(figsize=(11, 4.4), layout="constrained")
    ax1, ax2 = fig.subplots(1, 2)
    for surf, label, style in ((first, "first design, r_s = 50 mm", "--"),
                               (current, f"current, r_s = {p.side_radius_m * MM:.1f} mm", "-"),
                               (parab, f"parabola, a = {a:.2f} 1/m", ":")):
        ax1.plot(rho * MM, surf.height_rho(rho) * MM, style, label=label)
        ax2.plot(rho * MM, surf.slope_deg(rho), style, label=label)
    # The two limits are 1.5 deg apart: name them in the legend, not as text on the lines.
    ax2.axhline(design.alpha_max_deg, color="k", lw=0.8,
                label=f"alpha_max = {design.alpha_max_deg:g} deg (design slope at r_build)")
    ax2.axhline(30.0, color="r", lw=0.8, ls="--", label="ball stops rolling (about 30 deg)")
    for ax in (ax1, ax2):
        ax.axvline(p.flat_radius_m * MM, color="0.6", lw=0.6)
        ax.set_xlabel("rho, distance from the axis [mm]")
        ax.grid(alpha=0.3)
    ax1.text(p.flat_radius_m * MM, 0.98, " R (edge of the flat region)", color="0.4",
             fontsize=8, va="top", transform=ax1.get_xaxis_transform())
    ax1.set_ylabel("z [mm]")
    ax1.set_title("a) radial cross-section", y=1.0)
    ax1.set_aspect("equal", adjustable="datalim")
    ax1.legend(fontsize=8, loc="upper left", bbox_to_anchor=(0.0, 0.9))
    ax2.set(ylabel="slope angle [deg]", ylim=(0, 92))
    ax2.set_title("b) slope angle", y=1.0)
    ax2.legend(fontsize=8, loc="upper left")
    return fig


def _draw_platform(ax: Any, result: Any, labels: bool = True) -> list[Any]:
    """Coils, the flat region's edge and the bowl's edge; returns legend handles."""
    p = result.scenario.platform
    half = p.coils.pitch_m / 2 * MM
    for cx, cy in coil_positions(p.coils) * MM:
        ax.add_patch(Rectangle((cx - half, cy - half), 2 * half, 2 * half, fill=False,
                               ec="0.75", lw=0.8))
        ax.add_patch(Circle((cx, cy), half * 0.8, fill=False, ec="0.8", lw=0.6))
    r_flat = p.surface.flat_radius_m * MM
    r_edge = p.surface.build_radius_m * MM
    ax.add_patch(Circle((0, 0), r_flat, fill=False, ec="0.4", ls="--", lw=0.9))
    ax.add_patch(Circle((0, 0), r_edge, fill=False, ec="k", lw=1.1))
    if not labels:
        return []
    return [Line2D([], [], color="0.4", ls="--", lw=0.9,
                   label=f"edge of the flat region (R = {r_flat:.0f} mm)"),
            Line2D([], [], color="k", lw=1.1, label=f"edge of the bowl ({r_edge:.0f} mm)"),
            Patch(fill=False, ec="0.75", label=f"coils ({p.coils.rows} x {p.coils.cols}, "
                  f"d_c = {p.coils.pitch_m * MM:.0f} mm)")]


def top_view_figure(result: Any) -> Figure:
    """Top view of the trajectories over the surface and the coils (like Fig. 5.6)."""
    fig = Figure(figsize=(6.8, 7.4))
    ax = fig.add_axes((0.13, 0.19, 0.80, 0.80 * 6.8 / 7.4))  # square
    handles = _draw_platform(ax, result)
    pos = result.positions * MM
    for b in range(pos.shape[1]):
        (line,) = ax.plot(pos[:, b, 0], pos[:, b, 1], lw=0.7, color=f"C{b}",
                          label=f"ball {b + 1}")
        handles.insert(b, line)
        ax.plot(pos[0, b, 0], pos[0, b, 1], "o", ms=6, color=f"C{b}", mec="k", mew=0.6)
        ax.plot(pos[-1, b, 0], pos[-1, b, 1], "s", ms=5, color=f"C{b}", mec="k", mew=0.6)
    handles.append(Line2D([], [], ls="none", marker="o", ms=6, color="0.5", mec="k", mew=0.6,
                          label="start"))
    handles.append(Line2D([], [], ls="none", marker="s", ms=5, color="0.5", mec="k", mew=0.6,
                          label=f"end (t = {result.duration_s:.1f} s)"))
    if result.reference is not None:
        ref = result.reference * MM
        (rl,) = ax.plot(ref[:, 0, 0], ref[:, 0, 1], "k--", lw=0.8, label="planned reference")
        handles.append(rl)
    r = result.scenario.platform.surface.build_radius_m * MM * 1.05
    ax.set(xlim=(-r, r), ylim=(-r, r), aspect="equal", xlabel="x [mm]", ylabel="y [mm]")
    ax.set_title(f"{result.scenario.name}: trajectory seen from above", y=1.0)
    fig.legend(handles=handles, fontsize=8, loc="lower center", bbox_to_anchor=(0.5, 0.005),
               ncols=2)
    return fig


def time_series_figure(result: Any) -> Figure:
    """x, y and v_x against time for every ball: truth, camera measurement, steady band."""
    fig = Figure(figsize=(10, 8.2))
    fig.subplots_adjust(left=0.08, right=0.98, top=0.95, bottom=0.165, hspace=0.12)
    axes = fig.subplots(3, 1, sharex=True)
    t = result.t
    n = result.positions.shape[1]
    for b in range(n):
        c = f"C{b}"
        for i, ax in enumerate(axes[:2]):
            # truth wide and pale underneath, the measurement thin and dark on top
            ax.plot(t, result.positions[:, b, i] * MM, lw=3.0, color=c, alpha=0.3,
                    solid_capstyle="butt")
            ax.plot(t, result.measured[:, b, i] * MM, lw=0.8, color="k" if n == 1 else c,
                    drawstyle="steps-post")
        axes[2].plot(t, result.velocities[:, b, 0], lw=1.0, color=c)
    band = Y_BAND_M * MM
    axes[1].axhspan(-band, band, color="g", alpha=0.08)
    handles = [Line2D([], [], lw=3.0, color="C0", alpha=0.3, label="true position"),
               Line2D([], [], lw=0.8, color="k" if n == 1 else "C0",
                      label=f"camera measurement ({_camera(result)})"),
               Patch(color="g", alpha=0.15, label=f"|y| < {band:g} mm: required for a "
                     "steady oscillation")]
    if n > 1:
        handles += [Line2D([], [], color=f"C{b}", lw=2, label=f"ball {b + 1}")
                    for b in range(n)]
    m = result.metrics()
    if m.time_to_steady_s is not None:
        for ax in axes:
            ax.axvline(m.time_to_steady_s, color="g", lw=0.9, ls="--")
        handles.append(Line2D([], [], color="g", lw=0.9, ls="--",
                              label=f"steady from t = {m.time_to_steady_s:.2f} s"))
    for ax, label in zip(axes, ("x [mm]", "y [mm]", "true v_x [m/s]"), strict=True):
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[2].set_xlabel("t [s]")
    axes[0].set_title(f"{result.scenario.name}: position and velocity", y=1.0)
    fig.legend(handles=handles, fontsize=8, loc="lower center", bbox_to_anchor=(0.5, 0.005),
               ncols=2)
    return fig


def phase_portrait_figure(result: Any) -> Figure:
    """Phase portrait (x, v_x) with the limit cycle of the last period (Fig. 5.5)."""
    fig = Figure(figsize=(7.5, 5.6))
    fig.subplots_adjust(left=0.11, right=0.97, top=0.93, bottom=0.25)
    ax = fig.subplots()
    t = result.t
    m = result.metrics()
    for b in range(result.positions.shape[1]):
        x = result.positions[:, b, 0] * MM
        v = result.velocities[:, b, 0]
        ax.plot(x, v, lw=0.4, color=f"C{b}", alpha=0.5,
                label=f"ball {b + 1}: whole run")
        if m.period_s:
            last = t >= t[-1] - m.period_s
            ax.plot(x[last], v[last], lw=2.0, color=f"C{b}",
                    label=f"ball {b + 1}: last period (limit cycle)")
    R = result.scenario.platform.surface.flat_radius_m * MM
    for s in (-R, R):
        ax.axvline(s, color="0.5", ls="--", lw=0.8,
                   label=f"edge of the flat region (x = +-{R:.0f} mm)" if s > 0 else None)
    ax.set(xlabel="x [mm]", ylabel="v_x [m/s]")
    ax.set_title("phase portrait", y=1.0)
    ax.grid(alpha=0.3)
    fig.legend(*ax.get_legend_handles_labels(), fontsize=8, loc="lower center",
               bbox_to_anchor=(0.5, 0.005), ncols=2)
    return fig


def activations_figure(result: Any) -> Figure:
    """Each coil's activation over the run, drawn at the coil's place on the array.

    Left: the array seen from above (as in the top view); inside each coil's
    square its activation u(t) over the whole run (bottom edge u = 0, top edge
    u = 1, i.e. i_max) and its number.  Right: the largest and the mean
    activation over time, in u and in milliamperes (i = u i_max).
    """
    p = result.scenario.platform
    u = np.asarray(result.activations)
    t = result.t
    i_max_ma = p.coils.i_max_a * MA
    fig = Figure(figsize=(12, 5.6))
    ax1 = fig.add_axes((0.06, 0.24, 0.35 * 0.95, 0.95 * 0.75))  # square: 0.35 * 12 = 0.75 * 5.6
    ax2 = fig.add_axes((0.50, 0.24, 0.40, 0.70))
    xy = coil_positions(p.coils) * MM
    pitch = p.coils.pitch_m * MM
    half = pitch / 2
    pos = result.positions * MM
    for b in range(pos.shape[1]):
        ax1.plot(pos[:, b, 0], pos[:, b, 1], lw=0.5, color=f"C{b}", alpha=0.35, zorder=1)
    tt = (t - t[0]) / max(t[-1] - t[0], 1e-12) if t.size > 1 else np.zeros_like(t)
    mean_u = u.mean(axis=0) if u.size else np.zeros(len(xy))
    for k, (cx, cy) in enumerate(xy):
        shade = 1.0 - 0.5 * min(mean_u[k] * 4.0, 1.0)  # darker: more used on average
        ax1.add_patch(Rectangle((cx - half, cy - half), pitch, pitch, fc=str(shade),
                                ec="0.55", lw=0.8, zorder=0))
        x0, w = cx - 0.45 * pitch, 0.9 * pitch
        y0, h = cy - 0.42 * pitch, 0.8 * pitch
        ax1.plot(x0 + tt * w, y0 + u[:, k] * h, lw=0.6, color="C3", zorder=2)
        ax1.text(cx - 0.46 * pitch, cy + 0.46 * pitch, str(k), fontsize=7, va="top",
                 ha="left", color="0.2", zorder=3)
    lim = (max(p.coils.rows, p.coils.cols) / 2 + 0.3) * pitch
    ax1.set(xlim=(-lim, lim), ylim=(-lim, lim), aspect="equal", xlabel="x [mm]",
            ylabel="y [mm]")
    ax1.set_title("coils seen from above: u(t) of each coil", fontsize=10, y=1.0)
    ax1.legend(handles=[
        Line2D([], [], color="C3", lw=0.8, label=f"u over 0..{result.duration_s:.0f} s "
               f"(square's bottom 0, top 1 = {i_max_ma:.0f} mA)"),
        Patch(fc="0.6", ec="0.55", label="shade: mean activation"),
        Line2D([], [], color="C0", lw=0.8, alpha=0.5, label="ball trajectory")],
        fontsize=7, loc="lower center", bbox_to_anchor=(0.06 + 0.35 * 0.95 / 2, 0.005),
        bbox_transform=fig.transFigure, ncols=1)
    peak = u.max(axis=1) if u.size else np.zeros_like(t)
    ax2.plot(t, peak, lw=0.6, color="C1", label="largest activation of any coil")
    ax2.plot(t, u.mean(axis=1) if u.size else np.zeros_like(t), lw=0.9, color="C0",
             label="mean over the coils")
    ax2.set(ylim=(-0.02, 1.02), xlabel="t [s]", ylabel="activation u [-]")
    sec = ax2.secondary_yaxis("right", functions=(lambda v: v * i_max_ma,
                                                  lambda c: c / i_max_ma))
    sec.set_ylabel(f"coil current [mA] (i = u x {i_max_ma:.0f} mA)")
    ax2.set_title("activations over time", fontsize=10, y=1.0)
    ax2.legend(fontsize=8, loc="upper right")
    ax2.grid(alpha=0.3)
    return fig


def estimate_figure(result: Any) -> Figure:
    """Estimate against truth: x over the last 1.5 s, and the error over the whole run."""
    fig = Figure(figsize=(10, 6.5))
    fig.subplots_adjust(left=0.08, right=0.98, top=0.95, bottom=0.08, hspace=0.38)
    ax1, ax2 = fig.subplots(2, 1)
    t = result.t
    window = min(1.5, float(t[-1] - t[0])) if t.size > 1 else 0.0
    win = t >= t[-1] - window
    ax1.plot(t[win], result.positions[win, 0, 0] * MM, "k", lw=1.2, label="truth")
    ax1.plot(t[win], result.measured[win, 0, 0] * MM, "C1", lw=0.8, drawstyle="steps-post",
             label=f"camera ({_camera(result)})")
    ax1.plot(t[win], result.estimates[win, 0, 0] * MM, "C0", lw=0.9,
             label=f"estimate ({result.scenario.estimator.kind})")
    ax1.set(ylabel="x [mm]", xlabel="t [s]")
    ax1.set_title(f"ball 1: x over the last {window:.1f} s", y=1.0)
    ax1.legend(fontsize=8, loc="upper left")
    ax1.grid(alpha=0.3)
    for b in range(result.positions.shape[1]):
        err = np.linalg.norm(result.estimates[:, b, :2] - result.positions[:, b, :2], axis=1)
        merr = np.linalg.norm(result.measured[:, b, :2] - result.positions[:, b, :2], axis=1)
        ax2.plot(t, merr * MM, lw=0.5, alpha=0.6, color="C1", label="camera" if b == 0 else None)
        ax2.plot(t, err * MM, lw=0.6, color="C0", label="estimate" if b == 0 else None)
    ax2.set(xlabel="t [s]", ylabel="position error [mm]", yscale="log")
    ax2.set_title("distance from the true position, whole run"
                  + (" (all balls)" if result.positions.shape[1] > 1 else ""), y=1.0)
    ax2.legend(fontsize=8, loc="lower right")
    ax2.grid(alpha=0.3)
    return fig


def pair_distance_figure(result: Any) -> Figure:
    """Distances between the balls' centres over time, against contact (2 r_b)."""
    fig = Figure(figsize=(10, 3.8))
    fig.subplots_adjust(left=0.08, right=0.74, top=0.9, bottom=0.14)
    ax = fig.subplots()
    pos = result.positions
    n = pos.shape[1]
    for i in range(n):
        for j in range(i + 1, n):
            d = np.linalg.norm(pos[:, i] - pos[:, j], axis=1) * MM
            ax.plot(result.t, d, lw=0.8, label=f"balls {i + 1}-{j + 1}")
    contact = 2 * result.scenario.platform.ball.radius_m * MM
    ax.axhline(contact, color="r", lw=0.8, label=f"contact (2 r_b = {contact:.0f} mm)")
    m = result.metrics().to_dict()
    if m.get("time_to_sync_s") is not None:
        ax.axvline(m["time_to_sync_s"], color="g", ls="--", lw=0.8,
                   label=f"in sync from t = {m['time_to_sync_s']:.2f} s")
    ax.set(xlabel="t [s]", ylabel="centre distance [mm]")
    ax.set_title(f"ball-ball distance ({m.get('collisions', 0)} collisions)", y=1.0)
    ax.grid(alpha=0.3)
    fig.legend(*ax.get_legend_handles_labels(), fontsize=8, loc="upper left",
               bbox_to_anchor=(0.75, 0.9))
    return fig


def _writer(figure: Callable[[Any], Figure]) -> Callable[[Any, str | os.PathLike[str]], str]:
    """``plot_X(obj, path)``: write ``figure(obj)`` to ``path`` (format from its suffix)
    and return the path, for each ``X_figure`` of this module."""
    def write(obj: Any, path: str | os.PathLike[str]) -> str:
        return _save(figure(obj), path)

    write.__name__ = write.__qualname__ = "plot_" + figure.__name__.removesuffix("_figure")
    write.__doc__ = (f"Write :func:`{figure.__name__}` to ``path`` (format from its suffix); "
                     "returns it.")
    return write


plot_surface_design = _writer(surface_design_figure)
plot_top_view = _writer(top_view_figure)
plot_time_series = _writer(time_series_figure)
plot_phase_portrait = _writer(phase_portrait_figure)
plot_activations = _writer(activations_figure)
plot_estimate = _writer(estimate_figure)
plot_pair_distance = _writer(pair_distance_figure)


def simulation_jobs(result: Any) -> list[tuple[Callable[[Any, Any], str], str]]:
    """(writer, name) of each standard figure of a run, in two halves of about equal
    drawing time (:func:`plot_simulation` draws the first half in its own process)."""
    jobs = [(plot_estimate, "estimate"), (plot_phase_portrait, "phase_portrait"),
            (plot_top_view, "top_view"), (plot_activations, "activations"),
            (plot_time_series, "time_series")]
    if result.positions.shape[1] > 1:
        jobs.append((plot_pair_distance, "ball_distance"))
    return jobs


def plot_simulation(result: Any, out_dir: str | os.PathLike[str], prefix: str = "",
                    workers: int | None = None) -> list[str]:
    """All standard figures of a run into ``out_dir``; returns the file paths.

    Parameters
    ----------
    result : SimulationResult
        The run.
    out_dir : path
        Folder for the PNG files (created if missing).
    prefix : str
        Prepended to every file name.
    workers : int, optional
        Processes that draw (the figures are independent; drawing is most of the
        time of ``magman demo`` after the loop).  Default: 2 where the platform
        forks and has two processors, else 1.  The figures are the same either way.
    """
    out = Path(out_dir)
    jobs = simulation_jobs(result)
    paths = [out / f"{prefix}{name}.png" for _, name in jobs]
    if workers is None:
        workers = 2 if (os.cpu_count() or 1) > 1 and hasattr(os, "fork") else 1
    if workers > 1 and hasattr(os, "fork"):
        import multiprocessing

        out.mkdir(parents=True, exist_ok=True)
        result.metrics()  # computed once, inherited by the child
        # A fork inherits the result: nothing is pickled.
        half = (len(jobs) + 1) // 2
        child = multiprocessing.get_context("fork").Process(
            target=draw_all, args=(result, jobs[half:], paths[half:]), daemon=True)
        child.start()
        try:
            draw_all(result, jobs[:half], paths[:half])
        finally:
            child.join()
        if child.exitcode != 0:
            raise RuntimeError(f"drawing {[n for _, n in jobs[half:]]} failed in a worker "
                               f"process (exit code {child.exitcode})")
    else:
        draw_all(result, jobs, paths)
    order = ["top_view", "time_series", "phase_portrait", "activations", "estimate",
             "ball_distance"]
    by_name = {name: str(p) for (_, name), p in zip(jobs, paths, strict=True)}
    return [by_name[n] for n in order if n in by_name]


def draw_all(result: Any, jobs: list[tuple[Any, str]], paths: list[Path]) -> None:
    """Draw each of ``jobs`` (:func:`simulation_jobs`' (function, name) pairs) into its path."""
    for (fn, _), path in zip(jobs, paths, strict=True):
        fn(result, path)
