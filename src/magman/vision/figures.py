"""Reproductions of the thesis's Fig. 4.1 (homography error) and Fig. 4.2 (its correction).

Both are drawn in the radial cross-section of the centred camera (Sec 4.2):
rho along the platform, height above the plane of ball centres on the flat
region upwards (the thesis draws z downwards, in the camera's frame).  The
functions return :class:`matplotlib.figure.Figure` objects built without
pyplot (no global state; rendering through Agg when saved).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from magman.outputs import savefig_atomic
from magman.vision.correction import (
    CorrectionProfile,
    HomographyErrorProfile,
    centre_height_arc,
    correction_profile,
    homography_error_centred,
    homography_error_profile,
)

_MM = 1e3


def plot_homography_error(p: HomographyErrorProfile, arrow_step_m: float = 0.005) -> Figure:
    """Fig. 4.1: real ball centres on the arc and where the homography puts them.

    Parameters
    ----------
    p : HomographyErrorProfile
        From :func:`magman.vision.correction.homography_error_profile`.
    arrow_step_m : float
        Spacing of the drawn error arrows along rho [m].
    """
    fig = Figure(figsize=(8.0, 6.0), layout="constrained")
    ax, ax2 = fig.subplots(2, 1, height_ratios=[3, 2])
    rho = p.rho_c * _MM
    ax.plot(rho, p.height * _MM, color="0.3", lw=1.5, label="possible ball centres (Eq. 4.2)")
    ax.axhline(0.0, color="0.6", lw=1.0, ls="--", label="homography plane")
    sel = np.arange(p.flat_radius + arrow_step_m, p.rho_c[-1] + 1e-12, arrow_step_m)
    for r in sel:
        e_rho, h = homography_error_centred(r, p.z0, p.flat_radius, p.r_e)
        ax.annotate("", xy=((r + e_rho) * _MM, 0.0), xytext=(r * _MM, h * _MM),
                    arrowprops={"arrowstyle": "->", "color": "red", "lw": 1.2})
    ax.plot([], [], color="red", label="real -> measured (Eq. 4.3)")
    _label_section(ax, f"Reprojection error of the homography, z0 = {p.z0 * 100:g} cm")
    ax2.plot(rho, p.radial_error * _MM, color="red", label="radial error rho_hat - rho_c")
    ax2.plot(rho, p.height * _MM, color="0.3", ls="--", label="height error z0 - z_c")
    ax2.axvline(p.flat_radius * _MM, color="0.7", lw=0.8)
    ax2.set_xlabel("rho_c [mm]")
    ax2.set_ylabel("error [mm]")
    ax2.grid(alpha=0.3)
    ax2.legend(loc="upper left")
    return fig


def plot_correction(p: CorrectionProfile, arrow_step_m: float = 0.005) -> Figure:
    """Fig. 4.2: rays through the homography's points and the corrected centres (Eq. 4.8).

    Parameters
    ----------
    p : CorrectionProfile
        From :func:`magman.vision.correction.correction_profile`.
    arrow_step_m : float
        Spacing of the drawn corrections along rho_m [m].
    """
    fig = Figure(figsize=(8.0, 6.0), layout="constrained")
    ax, ax2 = fig.subplots(2, 1, height_ratios=[3, 2])
    rho = np.linspace(0.0, p.rho_m[-1], 400)
    ax.plot(rho * _MM, centre_height_arc(rho, p.flat_radius, p.r_e) * _MM, color="0.3", lw=1.5,
            label="possible ball centres (Eq. 4.7)")
    ax.axhline(0.0, color="0.6", lw=1.0, ls="--", label="homography plane")
    top = float(np.nanmax(p.height)) * 1.3
    for rm in np.arange(p.flat_radius + arrow_step_m, p.rho_m[-1] + 1e-12, arrow_step_m):
        i = int(np.argmin(np.abs(p.rho_m - rm)))
        rm, rw, hw = p.rho_m[i], p.rho_w[i], p.height[i]
        if not np.isfinite(rw):
            continue
        # The ray (Eq. 4.6) from the camera at (0, z0) through (rho_m, 0), clipped.
        r_top = rm * (1.0 - top / p.z0)
        ax.plot([r_top * _MM, rm * _MM], [top * _MM, 0.0], color="tab:blue", lw=0.6,
                alpha=0.6)
        ax.annotate("", xy=(rw * _MM, hw * _MM), xytext=(rm * _MM, 0.0),
                    arrowprops={"arrowstyle": "->", "color": "green", "lw": 1.2})
    ax.plot([], [], color="tab:blue", lw=0.6, label="rays to the camera (Eq. 4.6)")
    ax.plot([], [], color="green", label="measured -> corrected (Eq. 4.8)")
    _label_section(ax, f"Correction of the position measurement, z0 = {p.z0 * 100:g} cm")
    ax2.plot(p.rho_m * _MM, (p.rho_m - p.rho_w) * _MM, color="green",
             label="correction rho_m - rho_w [mm]")
    ax2.set_xlabel("rho_m [mm]")
    ax2.set_ylabel("correction [mm]")
    ax2.grid(alpha=0.3)
    ax3 = ax2.twinx()
    dis = np.maximum(np.abs(p.rho_w - p.rho_w_general), 1e-18)
    ax3.semilogy(p.rho_m * _MM, dis, color="0.5", lw=0.8,
                 label="|Eq. 4.8 - ray casting| [m]")
    ax3.set_ylabel("|Eq. 4.8 - ray casting| [m]")
    ax3.set_ylim(1e-18, 1e-6)
    lines = ax2.get_lines() + ax3.get_lines()
    ax2.legend(lines, [ln.get_label() for ln in lines], loc="upper left")
    return fig


def _label_section(ax: Axes, title: str) -> None:
    ax.set_xlabel("rho [mm]")
    ax.set_ylabel("height above the flat ball-centre plane [mm]")
    ax.set_title(title)
    ax.legend(loc="upper left")
    ax.set_aspect("equal", adjustable="datalim")


def fig_4_1(z0: float = 0.40, flat_radius: float = 0.053, r_e: float = 0.0895,
            rho_end: float = 0.103) -> Figure:
    """Fig. 4.1 for camera distance ``z0`` to the ball-centre plane [m] (thesis: 40 cm)."""
    return plot_homography_error(homography_error_profile(z0, flat_radius, r_e, rho_end, 301))


def fig_4_2(z0: float = 0.40, flat_radius: float = 0.053, r_e: float = 0.0895,
            rho_end: float = 0.103) -> Figure:
    """Fig. 4.2 for camera distance ``z0`` to the ball-centre plane [m] (thesis: 40 cm)."""
    return plot_correction(correction_profile(z0, flat_radius, r_e, rho_end, 301))


def save_figures(out_dir: str | Path, z0: float = 0.40, dpi: int = 120) -> list[Path]:
    """Write ``fig_4_1.png`` and ``fig_4_2.png`` into ``out_dir``; returns the paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    return [savefig_atomic(fig, out / name, dpi=dpi)
            for name, fig in (("fig_4_1.png", fig_4_1(z0)), ("fig_4_2.png", fig_4_2(z0)))]
