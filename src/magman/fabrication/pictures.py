"""Pictures of the parts: shaded renders and dimensioned drawings (Fig. 2.2, 2.3).

The renders come from a small compiled z-buffer rasteriser (orthographic camera,
flat Lambert shading with a key and a fill light, 3x supersampling), because
no OpenGL is available and matplotlib's painter's algorithm mis-sorts the
facets of a concave bowl.  The drawings are matplotlib ``Figure`` objects
(no pyplot, the caller's backend untouched) in millimetres.  Nothing here changes a part.
"""

from __future__ import annotations

import math
from pathlib import Path

import manifold3d as mf
import numba as nb
import numpy as np
import trimesh
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Polygon, Rectangle

from magman.fabrication.checks import overhang_deg
from magman.fabrication.connector import ConnectorSolid
from magman.fabrication.solid import MM, BowlSolid, manifold_mesh
from magman.outputs import savefig_atomic

PLA = np.array([0.62, 0.78, 0.95])
"""Base colour of renders (light blue PLA)."""


@nb.njit(cache=True)
def _rasterise(sx: np.ndarray, sy: np.ndarray, depth: np.ndarray, faces: np.ndarray,
               colour: np.ndarray, width: int, height: int) -> np.ndarray:
    img = np.ones((height, width, 3))
    zbuf = np.full((height, width), np.inf)
    for k in range(faces.shape[0]):
        a, b, c = faces[k, 0], faces[k, 1], faces[k, 2]
        x0, y0, x1, y1, x2, y2 = sx[a], sy[a], sx[b], sy[b], sx[c], sy[c]
        area = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
        if abs(area) < 1e-12:
            continue
        xmin = max(int(math.floor(min(x0, x1, x2))), 0)
        xmax = min(int(math.ceil(max(x0, x1, x2))), width - 1)
        ymin = max(int(math.floor(min(y0, y1, y2))), 0)
        ymax = min(int(math.ceil(max(y0, y1, y2))), height - 1)
        inv = 1.0 / area
        for py in range(ymin, ymax + 1):
            cy = py + 0.5
            for px in range(xmin, xmax + 1):
                cx = px + 0.5
                w0 = ((x1 - cx) * (y2 - cy) - (x2 - cx) * (y1 - cy)) * inv
                w1 = ((x2 - cx) * (y0 - cy) - (x0 - cx) * (y2 - cy)) * inv
                w2 = 1.0 - w0 - w1
                if w0 < 0.0 or w1 < 0.0 or w2 < 0.0:
                    continue
                z = w0 * depth[a] + w1 * depth[b] + w2 * depth[c]
                if z < zbuf[py, px]:
                    zbuf[py, px] = z
                    img[py, px, 0] = colour[k, 0]
                    img[py, px, 1] = colour[k, 1]
                    img[py, px, 2] = colour[k, 2]
    return img


def _camera(azimuth_deg: float, elevation_deg: float) -> np.ndarray:
    """Rows: screen right, screen up, direction towards the viewer."""
    az, el = math.radians(azimuth_deg), math.radians(elevation_deg)
    view = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    right = np.array([-math.sin(az), math.cos(az), 0.0])
    up = np.cross(view, right)
    return np.vstack([right, up, view])


def render(mesh: trimesh.Trimesh, azimuth_deg: float = -60.0, elevation_deg: float = 35.0,
           size: tuple[int, int] = (900, 600), face_colours: np.ndarray | None = None,
           supersample: int = 3) -> np.ndarray:
    """Shaded orthographic image of a mesh, RGB floats in [0, 1], shape (h, w, 3).

    Parameters
    ----------
    azimuth_deg, elevation_deg : float
        Direction towards the viewer [deg]; negative elevation looks from below.
    size : tuple of int
        Width and height in pixels.
    face_colours : ndarray, optional
        Per-face base colour (n, 3); PLA blue if None.
    supersample : int
        Linear supersampling factor (box-filtered down).
    """
    cam = _camera(azimuth_deg, elevation_deg)
    v = mesh.vertices - mesh.bounds.mean(axis=0)
    p = v @ cam.T
    w, h = size[0] * supersample, size[1] * supersample
    span = max((p[:, 0].max() - p[:, 0].min()) / w, (p[:, 1].max() - p[:, 1].min()) / h)
    scale = 0.92 / span
    sx = (p[:, 0] - 0.5 * (p[:, 0].max() + p[:, 0].min())) * scale + 0.5 * w
    sy = 0.5 * h - (p[:, 1] - 0.5 * (p[:, 1].max() + p[:, 1].min())) * scale
    n = mesh.face_normals
    # Key light from the viewer's upper left, a weaker headlight as fill, both fixed to
    # the camera so that any view (also from below) is lit.
    key = np.array([-0.35, 0.40, 0.85]) @ cam
    key /= np.linalg.norm(key)
    fill = cam[2]
    shade = 0.22 + 0.58 * np.clip(n @ key, 0, 1) + 0.25 * np.clip(n @ fill, 0, 1)
    base = np.tile(PLA, (len(n), 1)) if face_colours is None else face_colours
    colour = np.clip(base * shade[:, None], 0, 1)
    img = _rasterise(sx, sy, -p[:, 2], np.ascontiguousarray(mesh.faces), colour, w, h)
    return img.reshape(size[1], supersample, size[0], supersample, 3).mean(axis=(1, 3))


def _section_mesh(mesh: trimesh.Trimesh, normal: tuple[float, float, float]) -> trimesh.Trimesh:
    """The half of a mesh on the side of ``-normal`` of the plane through the origin."""
    m = mf.Manifold(mf.Mesh64(np.ascontiguousarray(mesh.vertices, float),
                              np.ascontiguousarray(mesh.faces, np.uint64)))
    return manifold_mesh(m.trim_by_plane((-normal[0], -normal[1], -normal[2]), 0.0))


def render_bowl(solid: BowlSolid, path: str | Path) -> Path:
    """Three shaded views of a bowl into one PNG: top, underside, section through two holes.

    On the underside, facets steeper than the support angle (overhang over
    ``support_angle_deg``) are orange; the section's cut face is red.
    """
    mesh = solid.mesh
    fab = solid.params
    top = render(mesh, -60.0, 45.0)
    ov = overhang_deg(mesh.face_normals)
    z_bed = fab.z_bed_m * MM
    on_bed = (np.abs(mesh.vertices[:, 2] - z_bed) < 1e-6)[mesh.faces].all(axis=1)
    colours = np.tile(PLA, (len(mesh.faces), 1))
    colours[(ov > fab.support_angle_deg) & ~on_bed] = (1.0, 0.62, 0.25)
    colours[on_bed] = (0.92, 0.92, 0.92)
    under = render(mesh, -60.0, -55.0, face_colours=colours)
    # Cut along the diagonal through two holes; look at the cut face.
    nrm = (1 / math.sqrt(2), -1 / math.sqrt(2), 0.0)
    half = _section_mesh(mesh, nrm)
    d = half.vertices @ np.array(nrm)
    cut = (np.abs(d) < 1e-6)[half.faces].all(axis=1)
    col = np.tile(PLA, (len(half.faces), 1))
    col[cut] = (0.90, 0.35, 0.30)
    sec = render(half, -45.0 + 25.0, 22.0, face_colours=col)
    titles = [f"top face (design surface, faceted to {fab.chord_tol_m * MM:.3g} mm)",
              f"underside: grey = on the bed, orange = overhang > {fab.support_angle_deg:g} deg",
              "section through two mounting holes (cut face red)"]
    return _save_images(path, (top, under, sec), titles, (18, 4.6), 110)


def _save_images(path: str | Path, images: tuple[np.ndarray, ...], titles: list[str],
                 figsize: tuple[float, float], dpi: int) -> Path:
    """The renders side by side, titled, into one PNG."""
    fig = Figure(figsize=figsize, dpi=dpi)
    for ax, im, tt in zip(fig.subplots(1, len(images), squeeze=False)[0], images, titles,
                          strict=True):
        ax.imshow(im)
        ax.set_title(tt, fontsize=10)
        ax.axis("off")
    fig.tight_layout()
    return savefig_atomic(fig, path)


# -- dimensioned drawings -----------------------------------------------------------

def _dim(ax: Axes, p0: tuple[float, float], p1: tuple[float, float], text: str,
         offset: tuple[float, float] = (0.0, 0.0), fontsize: float = 8,
         ext: bool = True) -> None:
    """A dimension line from p0 to p1 shifted by ``offset``, with extension lines."""
    a = (p0[0] + offset[0], p0[1] + offset[1])
    b = (p1[0] + offset[0], p1[1] + offset[1])
    if ext and (offset[0] or offset[1]):
        for p, q in ((p0, a), (p1, b)):
            ax.plot([p[0], q[0]], [p[1], q[1]], color="0.35", lw=0.5)
    ax.annotate("", xy=a, xytext=b, arrowprops=dict(arrowstyle="<|-|>", lw=0.7, color="k",
                                                   shrinkA=0, shrinkB=0, mutation_scale=7))
    mid = (0.5 * (a[0] + b[0]), 0.5 * (a[1] + b[1]))
    ang = math.degrees(math.atan2(b[1] - a[1], b[0] - a[0]))
    if ang > 90 or ang < -90:
        ang += 180
    ax.text(mid[0], mid[1], text, ha="center", va="bottom", rotation=ang, fontsize=fontsize,
            rotation_mode="anchor", bbox=dict(fc="white", ec="none", pad=0.5))


def _leader(ax: Axes, at: tuple[float, float], text_at: tuple[float, float], text: str,
            fontsize: float = 8) -> None:
    ax.annotate(text, xy=at, xytext=text_at, fontsize=fontsize,
                arrowprops=dict(arrowstyle="-|>", lw=0.6, color="k", mutation_scale=7),
                bbox=dict(fc="white", ec="none", pad=0.5))


def _frame(ax: Axes, xlim: tuple[float, float], ylim: tuple[float, float], title: str) -> None:
    """Limits [mm], equal aspect, no axes, and a title."""
    ax.set(xlim=xlim, ylim=ylim, aspect="equal")
    ax.axis("off")
    ax.set_title(title, fontsize=10)


def _section_outline(solid: BowlSolid) -> list[np.ndarray]:
    """The union of the section's contours [mm] (rho >= 0)."""
    return [np.asarray(c) for c in mf.CrossSection(solid.section_mm).to_polygons()]


def draw_bowl(solid: BowlSolid, path: str | Path) -> Path:
    """Dimensioned drawing of a bowl (like Fig. 2.2): section A-A, detail and plan, in mm."""
    sp, fab = solid.surface_params, solid.params
    wall = solid.wall
    big_r, rb, t = wall.flat_radius * MM, wall.build_radius * MM, fab.thickness_m * MM
    c = fab.hole_centre_distance_m * MM
    rh, depth = fab.hole_diameter_m * MM / 2, fab.hole_depth_m * MM
    z_bed = -t
    h_e = float(wall.top(wall.build_radius)) * MM
    r_base = fab.base_radius_m * MM
    outline = _section_outline(solid)
    r_max = max(float(np.max(o[:, 0])) for o in outline)
    z_max = max(float(np.max(o[:, 1])) for o in outline)

    fig = Figure(figsize=(15, 10.5), dpi=110)
    gs = fig.add_gridspec(2, 2, height_ratios=[1.0, 1.35], width_ratios=[1.35, 1.0])
    ax_s = fig.add_subplot(gs[0, :])
    ax_d = fig.add_subplot(gs[1, 0])
    ax_p = fig.add_subplot(gs[1, 1])

    def section(ax: Axes) -> None:
        for sgn in (1, -1):
            for o in outline:
                ax.add_patch(Polygon(np.column_stack([sgn * o[:, 0], o[:, 1]]), closed=True,
                                     fc="#cfe0f3", ec="k", lw=0.8, hatch="////"))
            # Section A-A runs along the diagonal: two holes are cut.
            ax.add_patch(Rectangle((sgn * c - rh, z_bed), 2 * rh, depth, fc="white", ec="k",
                                   lw=0.8))
        ax.axvline(0.0, color="0.4", lw=0.6, ls="-.")
        ax.set_aspect("equal")
        ax.axis("off")

    # Section A-A, whole part.
    section(ax_s)
    _dim(ax_s, (-rb, h_e), (rb, h_e), f"Ø{2 * rb:.1f} (2 r_build)", offset=(0, 9), fontsize=8)
    _dim(ax_s, (-big_r, 0), (big_r, 0), f"Ø{2 * big_r:.1f} flat (2R)", offset=(0, 4.5))
    _dim(ax_s, (-c, z_bed), (c, z_bed), f"{2 * c:.2f} (hole square {fab.hole_square_m * MM:g}"
         f" on the diagonal)", offset=(0, -5.5))
    if r_base > big_r:
        _dim(ax_s, (-r_base, z_bed), (r_base, z_bed), f"Ø{2 * r_base:.1f} base",
             offset=(0, -10))
    _dim(ax_s, (r_max, z_bed), (r_max, z_max), f"{z_max - z_bed:.2f}", offset=(6, 0))
    ax_s.set(xlim=(-r_max - 12, r_max + 14), ylim=(z_bed - 14, z_max + 14))
    ax_s.set_title(f"Section A-A (along the hole diagonal), scale 1:1 in mm — {sp.profile} "
                   f"profile, wall {t:g} mm along the outer normal", fontsize=10)

    # Detail of the edge, the base and a hole.
    section(ax_d)
    x0 = max(c - rh - 14, big_r - 8)
    ax_d.set(xlim=(x0, r_max + 9), ylim=(z_bed - 7, z_max + 6))
    _dim(ax_d, (c - rh, z_bed), (c + rh, z_bed), f"Ø{2 * rh:.1f}", offset=(0, -2.5))
    _dim(ax_d, (c - rh, z_bed), (c - rh, z_bed + depth), f"{depth:g}", offset=(-2.5, 0))
    clear = float(wall.top((c - rh) / MM)) * MM - (z_bed + depth)
    _leader(ax_d, (c - rh, z_bed + depth + 0.5 * clear), (x0 + 1, z_bed + depth + 4.5),
            f"{clear:.2f} above the hole")
    # Wall thickness along the normal at a point of the slope outside the base.
    rho_n = 0.5 * (max(r_base, big_r) + rb) / MM
    if rho_n * MM < rb:
        s_, c_ = (float(v) for v in wall.slope(rho_n))
        p_top = (rho_n * MM, float(wall.top(rho_n)) * MM)
        p_bot = (p_top[0] + t * s_, p_top[1] - t * c_)
        _dim(ax_d, p_top, p_bot, "", ext=False)
        _leader(ax_d, (0.5 * (p_top[0] + p_bot[0]), 0.5 * (p_top[1] + p_bot[1])),
                (p_top[0] + 2, p_top[1] - 5), f"t = {t:g} (normal)")
    if r_base > big_r:
        _leader(ax_d, (r_base, z_bed + 0.5), (r_base - 10, z_bed - 5),
                f"base edge, r = {r_base:.1f}")
    if sp.profile == "arc":
        lab = f"top face: arc R{sp.side_radius_m * MM:.1f} (centre {sp.side_radius_m * MM:.1f}" \
              f" above the flat face, at rho = {big_r:g})"
    else:
        lab = f"top face: z = {sp.parabola_a:.4g} (rho - R)^2, lengths in m"
    rho_l = 0.5 * (c + rb) / MM
    _leader(ax_d, (rho_l * MM, float(wall.top(rho_l)) * MM), (x0 + 1, z_max + 1), lab)
    alpha = float(wall.surface.slope_deg(wall.build_radius))
    at = (rb + 2.5, h_e - 2.0) if fab.rim_height_m > 0 else (rb - 3, h_e + 4.5)
    _leader(ax_d, (rb, h_e), at, f"{alpha:.1f}° at r_build = {rb:g}")
    if fab.rim_height_m > 0:
        _leader(ax_d, (rb + 0.5 * fab.rim_width * MM, h_e + fab.rim_height_m * MM),
                (rb - 6, z_max + 3), f"rim {fab.rim_height_m * MM:g} high")
    ax_d.set_title("Detail of the edge, base and a mounting hole (enlarged)", fontsize=10)

    # Plan view from above; holes and base edge are hidden (dashed).
    ax_p.add_patch(Circle((0, 0), r_max, fc="#eef4fb", ec="k", lw=0.8))
    ax_p.add_patch(Circle((0, 0), rb, fc="none", ec="k", lw=0.6))
    ax_p.add_patch(Circle((0, 0), big_r, fc="none", ec="0.3", lw=0.6, ls="--"))
    if r_base > big_r:
        ax_p.add_patch(Circle((0, 0), r_base, fc="none", ec="0.3", lw=0.6, ls=(0, (6, 3))))
    for x, y in fab.hole_centres_m() * MM:
        ax_p.add_patch(Circle((x, y), rh, fc="none", ec="k", lw=0.7, ls="--"))
        ax_p.plot([x - rh - 2, x + rh + 2], [y, y], color="0.4", lw=0.4, ls="-.")
        ax_p.plot([x, x], [y - rh - 2, y + rh + 2], color="0.4", lw=0.4, ls="-.")
    a = 0.5 * fab.hole_square_m * MM
    _dim(ax_p, (-a, a), (a, a), f"{2 * a:g}", offset=(0, r_max - a + 6))
    _dim(ax_p, (a, -a), (a, a), f"{2 * a:g}", offset=(r_max - a + 6, 0))
    ax_p.plot([-r_max - 4, r_max + 4], [r_max + 4, -r_max - 4], color="k", lw=0.6, ls="-.")
    ax_p.text(-r_max - 6, r_max + 6, "A", fontsize=10, ha="right")
    ax_p.text(r_max + 6, -r_max - 6, "A", fontsize=10, va="top")
    ax_p.text(0, -big_r + 4, f"flat region Ø{2 * big_r:g}", ha="center", fontsize=7)
    ax_p.text(0, -r_base + 3 if r_base > big_r else -rb + 3,
              f"base Ø{2 * r_base:g} (hidden)" if r_base > big_r else "", ha="center",
              fontsize=7)
    ax_p.text(0, a + 6, f"4x Ø{2 * rh:g} x {depth:g} deep, from below", ha="center",
              fontsize=7)
    _frame(ax_p, (-r_max - 12, r_max + 22), (-r_max - 12, r_max + 22),
           "Plan (hidden: holes, base edge)")
    fig.tight_layout()
    return savefig_atomic(fig, path)


def render_connector(solid: ConnectorSolid, path: str | Path) -> Path:
    """A shaded view of the connector into a PNG."""
    img = render(solid.mesh, -60.0, 25.0, size=(900, 500))
    return _save_images(path, (img,), ["interconnecting part (Fig. 2.3)"], (9, 5), 100)


def draw_connector(solid: ConnectorSolid, path: str | Path) -> Path:
    """Dimensioned drawing of the connector (like Fig. 2.3): plan and side view, in mm."""
    p = solid.params
    length, w = p.link_length_m * MM, p.link_width_m * MM
    t, d, lp = p.link_thickness_m * MM, p.peg_diameter_m * MM, p.peg_length_m * MM
    fig = Figure(figsize=(8, 8), dpi=110)
    ax_p, ax_e = fig.subplots(2, 1)
    # Plan.
    th = np.linspace(np.pi / 2, 3 * np.pi / 2, 60)
    left = np.column_stack([w / 2 * np.cos(th), w / 2 * np.sin(th)])
    right = np.column_stack([length - w / 2 * np.cos(th), -w / 2 * np.sin(th)])
    ax_p.add_patch(Polygon(np.vstack([left, right]), closed=True, fc="#cfe0f3", ec="k", lw=0.8))
    ax_p.add_patch(Circle((0, 0), d / 2, fc="none", ec="k", lw=0.8))
    ax_p.add_patch(Circle((length, 0), d / 2, fc="none", ec="k", lw=0.8,
                          ls="--" if p.opposite else "-"))
    for x in (0, length):
        ax_p.plot([x - d / 2 - 2, x + d / 2 + 2], [0, 0], color="0.4", lw=0.4, ls="-.")
        ax_p.plot([x, x], [-d / 2 - 2, d / 2 + 2], color="0.4", lw=0.4, ls="-.")
    _dim(ax_p, (0, w / 2), (length, w / 2), f"{length:g} (link length)", offset=(0, 4))
    _dim(ax_p, (length + w / 2, -w / 2), (length + w / 2, w / 2), f"{w:g}", offset=(4, 0))
    _dim(ax_p, (-d / 2, 0), (d / 2, 0), f"Ø{d:g}", offset=(0, -w / 2 - 5))
    _frame(ax_p, (-w / 2 - 6, length + w / 2 + 12), (-w / 2 - 10, w / 2 + 10), "Plan")
    # Side view.
    ax_e.add_patch(Rectangle((-w / 2, 0), length + w, t, fc="#cfe0f3", ec="k", lw=0.8))
    ax_e.add_patch(Rectangle((-d / 2, t), d, lp, fc="#cfe0f3", ec="k", lw=0.8))
    zb = -lp if p.opposite else t
    ax_e.add_patch(Rectangle((length - d / 2, zb), d, lp, fc="#cfe0f3", ec="k", lw=0.8))
    _dim(ax_e, (-w / 2, 0), (-w / 2, t), f"{t:g}", offset=(-4, 0))
    _dim(ax_e, (d / 2, t), (d / 2, t + lp), f"{lp:g}", offset=(4, 0))
    _dim(ax_e, (-d / 2, t + lp), (d / 2, t + lp), f"Ø{d:g}", offset=(0, 2.5))
    _dim(ax_e, (-w / 2, zb), (length + w / 2, zb), f"{length + w:g}",
         offset=(0, -8 if p.opposite else -4 - t))
    ax_e.text(0, t + lp + 7, f"into the surface's Ø{p.hole_diameter_m * MM:g} hole",
              ha="center", fontsize=7)
    ax_e.text(length, zb - 2.5 if p.opposite else t + lp + 7, "into the rack", ha="center",
              va="top" if p.opposite else "bottom", fontsize=7)
    _frame(ax_e, (-w / 2 - 10, length + w / 2 + 10), (min(zb, 0) - 12, t + lp + 12),
           "Side view")
    fig.suptitle("Interconnecting part, dimensions in mm", fontsize=11)
    fig.tight_layout()
    return savefig_atomic(fig, path)


def write_bowl_pictures(solid: BowlSolid, folder: str | Path) -> list[Path]:
    """Render and drawing of a bowl into ``folder`` (created): bowl_render.png, bowl_drawing.png."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    return [render_bowl(solid, folder / "bowl_render.png"),
            draw_bowl(solid, folder / "bowl_drawing.png")]


def write_connector_pictures(solid: ConnectorSolid, folder: str | Path) -> list[Path]:
    """Render and drawing of a connector into ``folder``: connector_render/drawing.png."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    return [render_connector(solid, folder / "connector_render.png"),
            draw_connector(solid, folder / "connector_drawing.png")]
