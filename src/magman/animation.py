"""Animations of a run for papers and slides: the top view with the traces, as MP4 or GIF.

Frames are drawn with matplotlib (a :class:`~matplotlib.figure.Figure` on an Agg
canvas of its own: the user's backend is never changed) and encoded by
ffmpeg from the ``imageio-ffmpeg`` package (H.264, yuv420p: plays in
browsers, slide software and every player) or, for GIF, by Pillow.  The
artists are created once and updated per frame, so a 20 s run at 25 frames
per second takes seconds, not minutes.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from magman.params import ParameterError

SUFFIXES = (".mp4", ".gif")
MM = 1e3


def _frame_indices(t: np.ndarray, fps: float, speed: float) -> np.ndarray:
    """Tick indices of the frames: one every speed/fps seconds of run time."""
    if t.size == 0:
        return np.zeros(0, dtype=int)
    times = np.arange(t[0], t[-1] + 1e-12, speed / fps)
    return np.minimum(np.searchsorted(t, times - 1e-12), t.size - 1)


def animate(run: Any, path: str | os.PathLike[str], fps: float = 25.0, speed: float = 1.0,
            trail_s: float = 1.5, trace_s: float = 6.0, dpi: int = 80,
            progress: Callable[[float], None] | None = None) -> dict[str, Any]:
    """Write the top view (coils coloured by activation, balls, trails) and x/y traces.

    Parameters
    ----------
    run : SimulationResult or a recording's run
        Needs ``t`` (N,) [s], ``positions`` (N, B, 3) or None, ``estimates``
        (N, B, 4), ``measured`` (N, B, 2), ``activations`` (N, K), ``reference``
        (N, B, 2) or None, and ``scenario``.
    path : path
        ``.mp4`` or ``.gif``.
    fps : float
        Frames per second of the file.
    speed : float
        Run seconds per second of the file (2: twice as fast).
    trail_s, trace_s : float
        Lengths of the trails on the top view and of the traces [s].
    dpi : int
        Resolution (the figure is 10 x 4.6 inches).
    progress : callable, optional
        Called with the fraction done.

    Returns
    -------
    dict
        ``path``, ``frames``, ``fps``, ``width``, ``height``.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.collections import PatchCollection
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle

    from magman.coilfield import coil_positions

    out = Path(path)
    if out.suffix.lower() not in SUFFIXES:
        raise ParameterError(f"--out {str(path)!r} must end in .mp4 or .gif")
    if not (0 < fps <= 120):
        raise ParameterError(f"--fps must be in (0, 120], got {fps!r}")
    if not (0 < speed <= 100):
        raise ParameterError(f"--speed must be in (0, 100], got {speed!r}")
    sc = run.scenario
    p = sc.platform
    t = np.asarray(run.t, dtype=float)
    est = np.asarray(run.estimates, dtype=float)
    true = None if getattr(run, "positions", None) is None else np.asarray(run.positions)
    meas = np.asarray(run.measured, dtype=float)
    ref = None if getattr(run, "reference", None) is None else np.asarray(run.reference)
    u = np.nan_to_num(np.asarray(run.activations, dtype=float))
    n_balls = est.shape[1]
    idx = _frame_indices(t, fps, speed)
    if idx.size == 0:
        raise ParameterError("the run has no ticks to animate")
    dt = float(t[1] - t[0]) if t.size > 1 else 1.0 / p.rates.control_rate_hz
    n_trail = max(1, int(round(trail_s / dt)))
    n_trace = max(1, int(round(trace_s / dt)))

    fig = Figure(figsize=(10, 4.6), dpi=dpi)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_axes((0.005, 0.04, 0.40, 0.88))
    cax = fig.add_axes((0.405, 0.12, 0.012, 0.72))
    ax_x = fig.add_axes((0.56, 0.56, 0.42, 0.36))
    ax_y = fig.add_axes((0.56, 0.11, 0.42, 0.36), sharex=ax_x)
    rim = p.surface.build_radius_m * MM
    ax.set(xlim=(-rim * 1.05, rim * 1.05), ylim=(-rim * 1.05, rim * 1.05), aspect="equal",
           xticks=[], yticks=[])
    for r, label in ((rim, "rim"), (p.surface.flat_radius_m * MM, "flat region")):
        ax.add_patch(Circle((0, 0), r, fill=False, color="0.6", lw=0.8))
        ax.text(0, -r + 2, label, ha="center", va="bottom", fontsize=7, color="0.4")
    centres = coil_positions(p.coils) * MM
    coils = PatchCollection([Circle(c, 0.46 * p.coils.pitch_m * MM) for c in centres],
                            cmap="Oranges", edgecolor="0.5", linewidth=0.5)
    coils.set_clim(0.0, 1.0)
    ax.add_collection(coils)
    cb = fig.colorbar(coils, cax=cax)
    cb.set_label(f"coil activation u (1 = {p.coils.i_max_a * 1e3:.0f} mA)", fontsize=7)
    cb.ax.tick_params(labelsize=7)
    colours = ["C0", "C2", "C4", "C5"]
    trails, dots, rings, crosses, refs, lx, ly, lxt, lyt = [], [], [], [], [], [], [], [], []
    rb = p.ball.radius_m * MM
    for b in range(n_balls):
        c = colours[b % len(colours)]
        trails.append(ax.plot([], [], "-", color=c, lw=1, alpha=0.7)[0])
        dots.append(ax.add_patch(Circle((np.nan, np.nan), rb, color=c, alpha=0.45,
                                        label="true" if b == 0 else None)))
        rings.append(ax.add_patch(Circle((np.nan, np.nan), rb, fill=False, color=c, lw=1.5,
                                         label="estimate" if b == 0 else None)))
        crosses.append(ax.plot([], [], "kx", ms=5, label="measured" if b == 0 else None)[0])
        refs.append(ax.plot([], [], "D", mfc="none", color="C1", ms=5,
                            label="reference" if b == 0 and ref is not None else None)[0])
        lx.append(ax_x.plot([], [], "-", color=c, lw=1.2)[0])
        ly.append(ax_y.plot([], [], "-", color=c, lw=1.2)[0])
        lxt.append(ax_x.plot([], [], ":", color=c, lw=1)[0])
        lyt.append(ax_y.plot([], [], ":", color=c, lw=1)[0])
    ax.legend(loc="upper left", fontsize=7, framealpha=0.8, ncol=2)
    for i, (a, name) in enumerate(((ax_x, "x"), (ax_y, "y"))):
        col = est[:, :, i][np.isfinite(est[:, :, i])]
        lim = max(float(np.max(np.abs(col))) * MM if col.size else 0.0, 5.0)
        a.set(ylim=(-lim * 1.1, lim * 1.1), ylabel=f"{name} [mm]")
        a.grid(alpha=0.3)
    ax_x.tick_params(labelbottom=False)
    ax_y.set_xlabel("t [s]")
    ax_x.set_title("estimate (solid), true (dotted)", fontsize=8)
    title = ax.set_title("", fontsize=9)

    writer, frames = _writer(out, fps, canvas), 0
    try:
        for n, k in enumerate(idx):
            lo = max(0, k - n_trail)
            coils.set_array(u[k])
            for b in range(n_balls):
                src = true if true is not None else est
                trails[b].set_data(src[lo:k + 1, b, 0] * MM, src[lo:k + 1, b, 1] * MM)
                if true is not None:
                    dots[b].center = (true[k, b, 0] * MM, true[k, b, 1] * MM)
                rings[b].center = (est[k, b, 0] * MM, est[k, b, 1] * MM)
                crosses[b].set_data([meas[k, b, 0] * MM], [meas[k, b, 1] * MM])
                if ref is not None:
                    refs[b].set_data([ref[k, b, 0] * MM], [ref[k, b, 1] * MM])
                lo_t = max(0, k - n_trace)
                lx[b].set_data(t[lo_t:k + 1], est[lo_t:k + 1, b, 0] * MM)
                ly[b].set_data(t[lo_t:k + 1], est[lo_t:k + 1, b, 1] * MM)
                if true is not None:
                    lxt[b].set_data(t[lo_t:k + 1], true[lo_t:k + 1, b, 0] * MM)
                    lyt[b].set_data(t[lo_t:k + 1], true[lo_t:k + 1, b, 1] * MM)
            ax_x.set_xlim(max(t[0], t[k] - trace_s), max(t[k], t[0] + trace_s))
            title.set_text(f"{sc.name}   t = {t[k]:6.2f} s")
            canvas.draw()
            writer.send(np.asarray(canvas.buffer_rgba())[:, :, :3])
            frames += 1
            if progress is not None and n % 25 == 0:
                progress(n / idx.size)
    finally:
        writer.close()
    if progress is not None:
        progress(1.0)
    w, h = canvas.get_width_height()
    return {"path": str(out), "frames": frames, "fps": fps, "width": w, "height": h}


class _Mp4:
    def __init__(self, path: Path, fps: float, size: tuple[int, int]) -> None:
        import imageio_ffmpeg

        # libx264 needs even sizes; the figure size is chosen so, but pad anyway.
        self.gen = imageio_ffmpeg.write_frames(
            str(path), size, fps=fps, codec="libx264", pix_fmt_out="yuv420p",
            macro_block_size=2, quality=7, ffmpeg_log_level="error")
        self.gen.send(None)

    def send(self, rgb: np.ndarray) -> None:
        self.gen.send(np.ascontiguousarray(rgb))

    def close(self) -> None:
        self.gen.close()


class _Gif:
    def __init__(self, path: Path, fps: float) -> None:
        self.path, self.fps, self.frames = path, fps, []

    def send(self, rgb: np.ndarray) -> None:
        from PIL import Image

        self.frames.append(Image.fromarray(rgb).quantize(colors=128))

    def close(self) -> None:
        if self.frames:
            self.frames[0].save(self.path, save_all=True, append_images=self.frames[1:],
                                duration=int(round(1000 / self.fps)), loop=0)


def _writer(out: Path, fps: float, canvas: Any) -> Any:
    out.parent.mkdir(parents=True, exist_ok=True)
    if out.suffix.lower() == ".gif":
        return _Gif(out, fps)
    return _Mp4(out, fps, canvas.get_width_height())
