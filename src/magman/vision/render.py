"""A fast camera simulator: coloured balls on the white bowl, as the overhead camera sees them.

What is modelled, per pixel (centre (u, v) = (column, row)):

* the printed surface (top face of ``Bowl(surface).physical`` out to r_build)
  found by ray casting once per camera (lens distortion included: every
  pixel's ray is undistorted), Lambert-shaded by one directional light plus
  ambient light; outside r_build a darker floor at z = 0;
* each ball as an exact sphere: the pixel's ray is intersected with it (so the
  silhouette is the exact conic, occlusions follow depth, and the bowl's rim
  hides what is behind it), with an analytic 1-px box-filter coverage at the
  edge (anti-aliasing), Lambert shading, a Blinn-Phong highlight, and
  scraped-paint spots that are fixed in the ball's body frame and turn with
  its quaternion (w, x, y, z), body -> world;
* a soft contact shadow: ambient occlusion by the sphere (cos(phi) (r/d)^2,
  cut smoothly at d = 2 r) and the penumbra of the directional light;
* motion blur: the exposure (7.5 ms) is averaged over sub-frames at the
  mid-points of equal sub-intervals (per ball just enough, up to
  ``blur_samples``, for image steps <= ``blur_step_px``), the ball
  translating with its velocity (kept on its centre surface) and rolling
  without slip, omega = n x v / r_b; coverage and colour are averaged per
  ball and the balls then composited by depth (exact unless two moving balls
  overlap in the image);
* the sensor: an RGGB Bayer mosaic (R at row 0, column 0), Gaussian read noise
  of ``noise_std`` DN per raw pixel (exact normal quantiles from a 16-bit
  table), rounding and clipping to 8 bits, and OpenCV's bilinear demosaicing.

Only the balls' bounding boxes are redrawn per frame over a precomputed
background, so a 640x480 frame with 1-4 balls takes a few milliseconds.  The
ground truth (:class:`RenderedFrame`) is the mid-exposure state: 3D centres,
their projections, the exact silhouette ellipses and visibility.
"""

from __future__ import annotations

import functools
import json
import math
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numba as nb
import numpy as np

from magman.params import ParameterError, SurfaceParams, check_positive
from magman.surface import Bowl
from magman.vision.colour import PAINTS
from magman.vision.correction import ray_surface_intersection
from magman.vision.pinhole import PinholeCamera

# -- appearance -------------------------------------------------------------------------

BALL_COLOURS: dict[str, tuple[int, int, int]] = dict(PAINTS)
"""Paint colours [DN at full illumination], in the order :func:`default_looks` uses."""


@dataclass(frozen=True)
class BallLook:
    """How one ball looks.

    Attributes
    ----------
    radius_m : float
        Ball radius r_b [m].
    rgb : tuple of int
        Paint colour at full illumination [DN, 0-255].
    spots : int
        Number of scraped-paint spots.
    spot_seed : int
        Seed of the spots' placement and size (fixed in the body frame).
    spot_radius_rad : tuple of float
        Range of the spots' angular radii [rad] (0.08-0.2 rad: 1.2-3 mm on r_b = 15 mm).
    spot_rgb : tuple of int
        Colour of the bare steel [DN].
    """

    radius_m: float = 0.015
    rgb: tuple[int, int, int] = BALL_COLOURS["red"]
    spots: int = 8
    spot_seed: int = 0
    spot_radius_rad: tuple[float, float] = (0.08, 0.2)
    spot_rgb: tuple[int, int, int] = (150, 150, 155)

    def __post_init__(self) -> None:
        check_positive("look.radius_m", self.radius_m)
        for name in ("rgb", "spot_rgb"):
            c = tuple(getattr(self, name))
            if len(c) != 3 or not all(0 <= float(x) <= 255 for x in c):
                raise ParameterError(f"look.{name} must be three values in [0, 255], got {c!r}")
            object.__setattr__(self, name, tuple(int(round(float(x))) for x in c))
        if isinstance(self.spots, bool) or not isinstance(self.spots, int) or self.spots < 0:
            raise ParameterError(f"look.spots must be an integer >= 0, got {self.spots!r}")
        lo, hi = self.spot_radius_rad
        if not 0.0 < lo <= hi < 0.5 * math.pi:
            raise ParameterError(
                f"look.spot_radius_rad must satisfy 0 < lo <= hi < pi/2, got {(lo, hi)!r}")

    def spot_geometry(self) -> tuple[np.ndarray, np.ndarray]:
        """Spot centres (S, 3), unit vectors in the body frame, and cosines (S,) of their radii."""
        return _spot_geometry(self.spots, self.spot_seed, tuple(self.spot_radius_rad))


@functools.lru_cache(maxsize=256)
def _spot_geometry(n: int, seed: int, radius_rad: tuple[float, float]
                   ) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    d = rng.standard_normal((n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    ang = rng.uniform(radius_rad[0], radius_rad[1], n)
    c = np.cos(ang)
    d.setflags(write=False)
    c.setflags(write=False)
    return d, c


def default_looks(n: int, radius_m: float = 0.015) -> list[BallLook]:
    """``n`` balls of distinct colours (cycling through :data:`BALL_COLOURS`)."""
    names = list(BALL_COLOURS)
    return [BallLook(radius_m=radius_m, rgb=BALL_COLOURS[names[k % len(names)]], spot_seed=k)
            for k in range(int(n))]


@dataclass(frozen=True)
class Lighting:
    """Light and materials of the scene.

    Attributes
    ----------
    light_dir : tuple of float
        Direction *towards* the (distant) light, world frame; normalised.
    ambient, diffuse : float
        Shares of ambient and direct light; a surface facing the light gets
        ambient + diffuse (1 at most).
    surface_rgb : tuple of int
        Albedo of the white print [DN at full illumination].
    floor_rgb : tuple of int
        Albedo outside r_build [DN].
    specular : float
        Peak highlight of the paint [DN]; ``shininess`` its Blinn-Phong exponent.
    spot_specular, spot_shininess : float
        The same for bare steel.
    shadow_strength : float
        Share of the ambient light a ball blocks at its contact point (0-1).
    light_radius_rad : float
        Angular width of the light's penumbra [rad].
    """

    light_dir: tuple[float, float, float] = (0.25, 0.35, 1.0)
    ambient: float = 0.35
    diffuse: float = 0.65
    surface_rgb: tuple[int, int, int] = (212, 212, 206)
    floor_rgb: tuple[int, int, int] = (55, 55, 62)
    specular: float = 160.0
    shininess: float = 60.0
    spot_specular: float = 220.0
    spot_shininess: float = 25.0
    shadow_strength: float = 0.8
    light_radius_rad: float = 0.15

    def __post_init__(self) -> None:
        d = np.asarray(self.light_dir, dtype=float)
        if d.shape != (3,) or not np.all(np.isfinite(d)) or d[2] <= 0:
            raise ParameterError(f"lighting.light_dir must be a 3-vector with z > 0, got {d}")
        for name in ("ambient", "diffuse", "specular", "shininess", "spot_specular",
                     "spot_shininess", "shadow_strength"):
            check_positive(f"lighting.{name}", getattr(self, name), allow_zero=True)
        check_positive("lighting.light_radius_rad", self.light_radius_rad)
        if self.ambient + self.diffuse <= 0:
            raise ParameterError("lighting.ambient + lighting.diffuse must be > 0")

    @property
    def light_unit(self) -> np.ndarray:
        """Unit vector towards the light."""
        d = np.asarray(self.light_dir, dtype=float)
        return d / np.linalg.norm(d)


@dataclass(frozen=True)
class RenderOptions:
    """What the renderer simulates.

    Attributes
    ----------
    shading : bool
        Lambert shading of surface and balls (off: flat albedo colours).
    specular : bool
        Highlights on the balls.
    spots : bool
        Scraped-paint spots.
    noise_std : float
        Read noise per raw pixel [DN].
    bayer : bool
        RGGB mosaic and bilinear demosaicing.
    motion_blur : bool
        Average over the exposure.
    exposure_s : float
        Exposure time [s]; 7.5 ms (Sec 4.4).
    blur_samples : int
        Most sub-frames per exposure.
    shadow : bool
        Soft contact shadows (needs ``shading``).
    antialias : bool
        Analytic edge coverage; off: point sampling at pixel centres.
    blur_step_px : float
        A ball gets the fewest sub-frames (up to ``blur_samples``) that keep the
        steps of its image below this [px] (finer steps are invisible behind the
        pixel's own box filter); 0: always ``blur_samples`` for a moving ball.
    keep_linear : bool
        Also return the sensor's input (before noise, mosaic and 8-bit rounding)
        as :attr:`RenderedFrame.linear`.
    """

    shading: bool = True
    specular: bool = True
    spots: bool = True
    noise_std: float = 2.0
    bayer: bool = True
    motion_blur: bool = True
    exposure_s: float = 0.0075
    blur_samples: int = 5
    shadow: bool = True
    antialias: bool = True
    blur_step_px: float = 1.0
    keep_linear: bool = False

    def __post_init__(self) -> None:
        check_positive("options.noise_std", self.noise_std, allow_zero=True)
        check_positive("options.exposure_s", self.exposure_s, allow_zero=True)
        check_positive("options.blur_step_px", self.blur_step_px, allow_zero=True)
        k = self.blur_samples
        if isinstance(k, bool) or not isinstance(k, int) or not 1 <= k <= 64:
            raise ParameterError(f"options.blur_samples must be an integer in [1, 64], got {k!r}")

    @classmethod
    def ideal(cls) -> RenderOptions:
        """Flat colours, no highlight, spots, noise, mosaic, blur or shadow (for geometry tests)."""
        return cls(shading=False, specular=False, spots=False, noise_std=0.0, bayer=False,
                   motion_blur=False, shadow=False)


@dataclass(frozen=True, eq=False)
class RenderedFrame:
    """A rendered image and its ground truth at mid-exposure.

    Attributes
    ----------
    image : ndarray, shape (H, W, 3), uint8
        RGB image.
    centres_m : ndarray, shape (B, 3)
        World centres of the balls [m].
    centres_px : ndarray, shape (B, 2)
        Projections of the 3D centres (through the lens distortion) [px].
    radii_px : ndarray, shape (B,)
        Apparent radii: mean semi-axis of the silhouette ellipses [px].
    visible : ndarray, shape (B,)
        True where the silhouette centre is inside the frame.
    silhouette_px : ndarray, shape (B, 2)
        Centres of the exact silhouette ellipses [px], what an unbiased
        detector measures; they differ from ``centres_px`` off the optical axis.
    semi_axes_px : ndarray, shape (B, 2)
        Semi-major and semi-minor axes of the silhouettes [px].
    velocities_m_s : ndarray, shape (B, 3)
        Ball velocities [m/s].
    orientations : ndarray, shape (B, 4)
        Unit quaternions (w, x, y, z), body -> world, at mid-exposure.
    seed : int
        Noise seed.
    blur_samples : ndarray, shape (B,)
        Sub-frames each ball was averaged over.
    linear : ndarray or None
        With ``RenderOptions.keep_linear``: the irradiance image in DN before the
        sensor, float32 (H, W, 3), or the raw RGGB mosaic (H, W) with ``bayer``.
    """

    image: np.ndarray
    centres_m: np.ndarray
    centres_px: np.ndarray
    radii_px: np.ndarray
    visible: np.ndarray
    silhouette_px: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    semi_axes_px: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    velocities_m_s: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    orientations: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    seed: int = 0
    blur_samples: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    linear: np.ndarray | None = None

    def to_dict(self) -> dict[str, Any]:
        """Ground truth in JSON-ready form (no image): metres, pixels."""
        balls = []
        for b in range(self.centres_m.shape[0]):
            balls.append({"centre_m": self.centres_m[b].tolist(),
                          "centre_px": _nan_to_none(self.centres_px[b]),
                          "silhouette_px": _nan_to_none(self.silhouette_px[b]),
                          "radius_px": _nan_to_none(self.radii_px[b:b + 1])[0],
                          "semi_axes_px": _nan_to_none(self.semi_axes_px[b]),
                          "visible": bool(self.visible[b]),
                          "velocity_m_s": self.velocities_m_s[b].tolist(),
                          "orientation_wxyz": self.orientations[b].tolist(),
                          "blur_samples": int(self.blur_samples[b])
                          if b < self.blur_samples.size else 1})
        return {"height": int(self.image.shape[0]), "width": int(self.image.shape[1]),
                "seed": self.seed, "balls": balls}


def _nan_to_none(a: np.ndarray) -> list:
    return [None if not math.isfinite(float(v)) else float(v) for v in np.ravel(a)]


# -- rotations --------------------------------------------------------------------------

def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of quaternions (..., 4) (w, x, y, z), normalised first."""
    q = np.asarray(q, dtype=float)
    if q.shape[-1:] != (4,):
        raise ParameterError(f"quaternions must have shape (..., 4), got {q.shape}")
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(~np.isfinite(n)) or np.any(n < 1e-12):
        raise ParameterError("quaternions must be finite and non-zero")
    w, x, y, z = np.moveaxis(q / n, -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def _axis_angle_matrix(rotvec: np.ndarray) -> np.ndarray:
    """Rodrigues' formula, rotation vectors (..., 3) [rad] -> matrices (..., 3, 3)."""
    th = np.linalg.norm(rotvec, axis=-1)
    safe = np.where(th > 1e-15, th, 1.0)
    k = rotvec / safe[..., None]
    kx = np.zeros(rotvec.shape[:-1] + (3, 3))
    kx[..., 0, 1], kx[..., 0, 2] = -k[..., 2], k[..., 1]
    kx[..., 1, 0], kx[..., 1, 2] = k[..., 2], -k[..., 0]
    kx[..., 2, 0], kx[..., 2, 1] = -k[..., 1], k[..., 0]
    s, c = np.sin(th)[..., None, None], (1.0 - np.cos(th))[..., None, None]
    return np.eye(3) + s * kx + c * (kx @ kx)


def random_quaternions(n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` uniformly distributed unit quaternions (w, x, y, z) (Shoemake's method)."""
    u1, u2, u3 = rng.random((3, n))
    a, b = np.sqrt(1.0 - u1), np.sqrt(u1)
    return np.stack([a * np.sin(2 * np.pi * u2), a * np.cos(2 * np.pi * u2),
                     b * np.sin(2 * np.pi * u3), b * np.cos(2 * np.pi * u3)], axis=-1)


# -- compiled kernels -------------------------------------------------------------------

_F_SHADING, _F_SPECULAR, _F_SPOTS, _F_SHADOW, _F_AA, _F_BAYER = 1, 2, 4, 8, 16, 32


# fastmath without "nnan"/"ninf": NaN depths (rays that miss everything) must compare false.
@nb.njit(cache=True, error_model="numpy", fastmath={"nsz", "arcp", "contract", "afn", "reassoc"})
def _draw(out: np.ndarray, bg_rgb: np.ndarray, bg_pts: np.ndarray, bg_nrm: np.ndarray,
          bg_depth: np.ndarray, dirs: np.ndarray, o: np.ndarray, boxes: np.ndarray,
          ball_boxes: np.ndarray, shadow_boxes: np.ndarray, pos: np.ndarray, nks: np.ndarray,
          pos_mid: np.ndarray, radius: np.ndarray, albedo: np.ndarray,
          spot_dir: np.ndarray, spot_cos: np.ndarray, spot_n: np.ndarray, spot_rgb: np.ndarray,
          ang_px: np.ndarray, edge_in: np.ndarray, edge_out: np.ndarray, light: np.ndarray,
          prm: np.ndarray, flags: int) -> None:
    """Redraw the pixels of ``boxes`` in ``out``: (H, W, 1) mosaic or (H, W, 3) RGB, in DN.

    Per pixel and ball, coverage and colour are averaged over the ball's ``nks[b]``
    sub-frames; the balls are then composited by depth over the (shadowed)
    background.  For balls that do not overlap in the image this equals the
    average of composited sub-frames.
    """
    nb_ = pos.shape[0]
    shading = (flags & _F_SHADING) != 0
    specular = (flags & _F_SPECULAR) != 0
    spots = (flags & _F_SPOTS) != 0
    shadow = (flags & _F_SHADOW) != 0
    aa = (flags & _F_AA) != 0
    bayer = (flags & _F_BAYER) != 0
    amb, dif = prm[0], prm[1]
    ks, shin, ks_spot, shin_spot = prm[2], prm[3], prm[4], prm[5]
    ao_k, pen = prm[6], prm[7]
    lx, ly, lz = light[0], light[1], light[2]
    cos_hp, sin_hp = math.cos(0.5 * pen), math.sin(0.5 * pen)
    ox, oy, oz = o[0], o[1], o[2]
    lay_t = np.empty(nb_)
    lay_c = np.empty(nb_)
    lay_rgb = np.empty((nb_, 3))
    col = np.empty(3)
    bgc = np.empty(3)
    for m in range(boxes.shape[0]):
        for i in range(boxes[m, 0], boxes[m, 1]):
            for j in range(boxes[m, 2], boxes[m, 3]):
                dx, dy, dz = dirs[i, j, 0], dirs[i, j, 1], dirs[i, j, 2]
                bgc[0], bgc[1], bgc[2] = bg_rgb[i, j, 0], bg_rgb[i, j, 1], bg_rgb[i, j, 2]
                depth = bg_depth[i, j]
                nl = 0
                for b in range(nb_):
                    if (i < ball_boxes[b, 0] or i >= ball_boxes[b, 1]
                            or j < ball_boxes[b, 2] or j >= ball_boxes[b, 3]):
                        continue
                    r = radius[b]
                    r2 = r * r
                    sum_c = 0.0
                    col[0] = 0.0
                    col[1] = 0.0
                    col[2] = 0.0
                    t_min = math.inf
                    for k in range(nks[b]):
                        px, py, pz = pos[b, k, 0], pos[b, k, 1], pos[b, k, 2]
                        wx, wy, wz = px - ox, py - oy, pz - oz
                        d2 = wx * wx + wy * wy + wz * wz
                        bp = dx * wx + dy * wy + dz * wz
                        if bp <= 0.0:
                            continue
                        perp2 = max(d2 - bp * bp, 0.0)
                        if aa:
                            # sin^2 of the angle to the centre against the cone's
                            # half-angle -+ half a pixel: trigonometry only at the edge.
                            s2 = perp2 / d2
                            if s2 >= edge_out[b, k]:
                                continue
                            if s2 <= edge_in[b, k]:
                                cov = 1.0
                            else:
                                theta = math.atan2(math.sqrt(perp2), bp)
                                alpha = math.asin(min(r / math.sqrt(d2), 1.0))
                                cov = 0.5 + (alpha - theta) / ang_px[b]
                                if cov <= 0.0:
                                    continue
                                if cov > 1.0:
                                    cov = 1.0
                        else:
                            if perp2 >= r2:
                                continue
                            cov = 1.0
                        t = bp - math.sqrt(max(r2 - perp2, 0.0))
                        if depth < t:
                            continue  # the bowl is in front of the ball
                        t_min = min(t_min, t)
                        hx = ox + t * dx - px
                        hy = oy + t * dy - py
                        hz = oz + t * dz - pz
                        hn = math.sqrt(hx * hx + hy * hy + hz * hz)
                        hx /= hn
                        hy /= hn
                        hz /= hn
                        is_spot = False
                        if spots:
                            # Spot centres already turned to the world frame for this
                            # sub-frame (R s), visible ones first.
                            for s in range(spot_n[b, k]):
                                if (hx * spot_dir[b, k, s, 0] + hy * spot_dir[b, k, s, 1]
                                        + hz * spot_dir[b, k, s, 2]) > spot_cos[b, k, s]:
                                    is_spot = True
                                    break
                        cnl = hx * lx + hy * ly + hz * lz
                        lam = amb + dif * max(cnl, 0.0) if shading else 1.0
                        sp = 0.0
                        if specular and shading and cnl > 0.0:
                            ex, ey, ez = lx - dx, ly - dy, lz - dz
                            nh = (hx * ex + hy * ey + hz * ez) / math.sqrt(ex * ex + ey * ey
                                                                           + ez * ez)
                            if nh > 0.8:  # 0.8^25 = 4e-3: no visible highlight below
                                sp = ks_spot * nh ** shin_spot if is_spot else ks * nh ** shin
                        for c in range(3):
                            base = spot_rgb[b, c] if is_spot else albedo[b, c]
                            col[c] += cov * (base * lam + sp)
                        sum_c += cov
                    if sum_c <= 0.0:
                        continue
                    # Insert (depth, mean coverage, premultiplied colour), sorted by depth.
                    p_l = nl
                    while p_l > 0 and lay_t[p_l - 1] > t_min:
                        lay_t[p_l] = lay_t[p_l - 1]
                        lay_c[p_l] = lay_c[p_l - 1]
                        for c in range(3):
                            lay_rgb[p_l, c] = lay_rgb[p_l - 1, c]
                        p_l -= 1
                    inv_k = 1.0 / nks[b]
                    lay_t[p_l] = t_min
                    lay_c[p_l] = sum_c * inv_k
                    for c in range(3):
                        lay_rgb[p_l, c] = col[c] * inv_k
                    nl += 1
                trans_all = 1.0
                for L in range(nl):
                    trans_all *= 1.0 - lay_c[L]
                touched = False
                if shadow and depth == depth and trans_all > 1e-6:
                    sx, sy, sz = bg_pts[i, j, 0], bg_pts[i, j, 1], bg_pts[i, j, 2]
                    nx, ny, nz = bg_nrm[i, j, 0], bg_nrm[i, j, 1], bg_nrm[i, j, 2]
                    amb_f = 1.0
                    vis = 1.0
                    for b in range(nb_):
                        if (i < shadow_boxes[b, 0] or i >= shadow_boxes[b, 1]
                                or j < shadow_boxes[b, 2] or j >= shadow_boxes[b, 3]):
                            continue
                        wx = pos_mid[b, 0] - sx
                        wy = pos_mid[b, 1] - sy
                        wz = pos_mid[b, 2] - sz
                        dist = math.sqrt(wx * wx + wy * wy + wz * wz)
                        r = radius[b]
                        if dist <= r:
                            continue
                        sa = r / dist
                        cphi = (nx * wx + ny * wy + nz * wz) / dist
                        if cphi > 0.0 and sa > 0.5:
                            # Sphere's ambient occlusion cos(phi) (r/d)^2, cut at d = 2 r
                            # and rescaled so that it is 1 at the contact point.
                            amb_f *= 1.0 - ao_k * cphi * (sa * sa - 0.25) * (4.0 / 3.0)
                        # Direct light: the angle beta between the light and the ball's
                        # centre against the ball's angular radius asin(r/d), over a
                        # penumbra of width pen: visibility 0.5 + (beta - asin(r/d))/pen,
                        # with sin(beta - a) for beta - a (|beta - a| <= pen/2 is small).
                        cb = (lx * wx + ly * wy + lz * wz) / dist
                        ca = math.sqrt(1.0 - sa * sa)
                        if cb > ca * cos_hp - sa * sin_hp:
                            sb = math.sqrt(max(1.0 - cb * cb, 0.0))
                            v = 0.5 + (sb * ca - cb * sa) / pen
                            vis *= min(max(v, 0.0), 1.0)
                    if amb_f < 1.0 or vis < 1.0:
                        cnl = max(nx * lx + ny * ly + nz * lz, 0.0)
                        fac = (amb * amb_f + dif * cnl * vis) / (amb + dif * cnl)
                        bgc[0] *= fac
                        bgc[1] *= fac
                        bgc[2] *= fac
                        touched = True
                if nl == 0 and not touched:
                    continue
                trans = 1.0
                for c in range(3):
                    col[c] = 0.0
                for L in range(nl):
                    for c in range(3):
                        col[c] += trans * lay_rgb[L, c]
                    trans *= 1.0 - lay_c[L]
                for c in range(3):
                    col[c] += trans * bgc[c]
                if bayer:
                    out[i, j, 0] = col[(i & 1) + (j & 1)]  # RGGB: R (0,0), G, G, B (1,1)
                else:
                    for c in range(3):
                        out[i, j, c] = col[c]


@nb.njit(cache=True)
def _quantise(src: np.ndarray, bits: np.ndarray, table: np.ndarray, std: float,
              dst: np.ndarray) -> None:
    """dst = clip(round(src + std * N(0, 1)), 0, 255); four 16-bit normal quantiles per word."""
    mask = np.uint64(0xFFFF)
    for i in range(src.size):
        v = src[i]
        if std > 0.0:
            word = bits[i >> 2]
            idx = (word >> np.uint64(16 * (i & 3))) & mask
            v += std * table[np.int64(idx)]
        q = math.floor(v + 0.5)
        if q < 0.0:
            q = 0.0
        elif q > 255.0:
            q = 255.0
        dst[i] = np.uint8(q)


_NORMAL_TABLE: np.ndarray | None = None


def _normal_table() -> np.ndarray:
    # Quantiles of N(0, 1) at (k + 1/2) / 2^16: an exact normal to 16-bit resolution,
    # tails to +-4.3 sigma; a 16-bit index costs a quarter of one random word.
    global _NORMAL_TABLE
    if _NORMAL_TABLE is None:
        from scipy.special import ndtri
        _NORMAL_TABLE = ndtri((np.arange(65536) + 0.5) / 65536.0).astype(np.float32)
    return _NORMAL_TABLE


def _bayer_code() -> int:
    import cv2
    # OpenCV 5 names the pattern by its first 2x2 block; older versions by the
    # second row ("BG" meant RGGB).
    return int(getattr(cv2, "COLOR_BayerRGGB2RGB", cv2.COLOR_BayerBG2RGB))


# -- renderer ---------------------------------------------------------------------------

class Renderer:
    """Renders balls on the bowl as ``camera`` sees them (see the module docstring).

    Parameters
    ----------
    camera : PinholeCamera
        The camera (distortion is honoured: per-pixel rays are undistorted).
    surface : SurfaceParams
        The bowl's design.
    options : RenderOptions
        Effects to simulate.
    lighting : Lighting
        Light and materials.

    Notes
    -----
    Construction ray-casts every pixel against the bowl once (~0.3 s for
    640x480); :meth:`with_options` reuses that work.
    """

    def __init__(self, camera: PinholeCamera, surface: SurfaceParams | None = None,
                 options: RenderOptions | None = None, lighting: Lighting | None = None,
                 *, _geometry: tuple[np.ndarray, ...] | None = None) -> None:
        self.camera = camera
        self.surface = SurfaceParams() if surface is None else surface
        self.options = RenderOptions() if options is None else options
        self.lighting = Lighting() if lighting is None else lighting
        self._bowl = Bowl(self.surface)
        self._dirs = camera.pixel_rays()
        self._origin = np.ascontiguousarray(camera.centre_world)
        if _geometry is None:
            _geometry = self._cast_background()
        self._pts, self._nrm, self._depth, self._is_floor = _geometry
        self._bg_rgb = self._shade_background()
        self._bg_raw = _mosaic(self._bg_rgb)

    # -- background ------------------------------------------------------------------
    def _cast_background(self) -> tuple[np.ndarray, ...]:
        phys = self._bowl.physical
        pts, s = ray_surface_intersection(self._origin, self._dirs, phys, 0.0)
        nrm = phys.normal(pts[..., 0], pts[..., 1])
        miss = ~np.isfinite(s)
        # Outside r_build: the floor z = 0 (rays that do not reach it stay NaN).
        dz = self._dirs[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            sf = np.where(dz < 0, -self._origin[2] / np.where(dz < 0, dz, -1.0), np.nan)
        floor = miss & np.isfinite(sf) & (sf > 0)
        s = np.where(floor, sf, s)
        pts = np.where(floor[..., None], self._origin + sf[..., None] * self._dirs, pts)
        nrm = np.where(floor[..., None], np.array([0.0, 0.0, 1.0]), nrm)
        return (np.ascontiguousarray(pts, dtype=np.float32),
                np.ascontiguousarray(nrm, dtype=np.float32),
                np.ascontiguousarray(s, dtype=np.float32), floor)

    def _shade_background(self) -> np.ndarray:
        lt = self.lighting
        alb = np.where(self._is_floor[..., None], np.asarray(lt.floor_rgb, float),
                       np.asarray(lt.surface_rgb, float))
        if self.options.shading:
            cnl = np.clip(self._nrm.astype(float) @ lt.light_unit, 0.0, None)
            alb = alb * (lt.ambient + lt.diffuse * cnl)[..., None]
        alb = np.where(np.isfinite(self._depth)[..., None], alb, 0.0)
        return np.ascontiguousarray(alb, dtype=np.float32)

    def with_options(self, options: RenderOptions, lighting: Lighting | None = None
                     ) -> Renderer:
        """The same camera and bowl with other options (no new ray casting)."""
        return Renderer(self.camera, self.surface, options,
                        self.lighting if lighting is None else lighting,
                        _geometry=(self._pts, self._nrm, self._depth, self._is_floor))

    @property
    def background_dn(self) -> np.ndarray:
        """The empty scene before the sensor, float DN (H, W, 3) (a copy)."""
        return self._bg_rgb.astype(float)

    def background(self) -> np.ndarray:
        """The empty scene, noise-free and without mosaic, uint8 RGB (H, W, 3)."""
        return np.clip(np.floor(self._bg_rgb + 0.5), 0, 255).astype(np.uint8)

    # -- frames ----------------------------------------------------------------------
    def render(self, centres_m: np.ndarray, looks: Sequence[BallLook],
               orientations: np.ndarray | None = None, velocities: np.ndarray | None = None,
               seed: int = 0) -> RenderedFrame:
        """Render one frame.

        Parameters
        ----------
        centres_m : ndarray, shape (B, 3)
            Ball centres at mid-exposure, world frame [m] (on the bowl: z = r_b + h_c).
        looks : sequence of BallLook
            One per ball.
        orientations : ndarray, shape (B, 4), optional
            Quaternions (w, x, y, z), body -> world; identity by default.
        velocities : ndarray, shape (B, 3), optional
            Velocities [m/s] for the motion blur; zero by default.
        seed : int
            Seed of the sensor noise (the frame is a deterministic function of
            its arguments).

        Returns
        -------
        RenderedFrame
        """
        cam, opt = self.camera, self.options
        c = np.asarray(centres_m, dtype=float)
        c = c.reshape(-1, 3) if c.size else np.zeros((0, 3))
        nb_ = c.shape[0]
        if len(looks) != nb_:
            raise ParameterError(f"got {nb_} ball centres but {len(looks)} looks")
        if not np.all(np.isfinite(c)):
            raise ParameterError("ball centres must be finite")
        q = (np.tile([1.0, 0.0, 0.0, 0.0], (nb_, 1)) if orientations is None
             else np.asarray(orientations, dtype=float).reshape(nb_, 4))
        v = (np.zeros((nb_, 3)) if velocities is None
             else np.asarray(velocities, dtype=float).reshape(nb_, 3))
        if not np.all(np.isfinite(v)):
            raise ParameterError("ball velocities must be finite")
        radius = np.array([lk.radius_m for lk in looks], dtype=float)
        rot0 = quat_to_matrix(q) if nb_ else np.zeros((0, 3, 3))
        qn = q / np.linalg.norm(q, axis=1, keepdims=True) if nb_ else q
        normals = self._contact_normals(c, radius)
        pos, rot, nks = self._sweep(c, v, radius, rot0, normals)

        # Ground truth at mid-exposure.
        if nb_:
            sil = cam.silhouette(c, radius)
            centres_px, sil_px, axes = cam.project(c), sil.centres_px, sil.semi_axes_px
            visible = cam.in_image(sil_px) & np.all(np.isfinite(sil_px), axis=1)
        else:
            centres_px, sil_px, axes = np.zeros((0, 2)), np.zeros((0, 2)), np.zeros((0, 2))
            visible = np.zeros(0, bool)

        frame = self._bg_raw.copy() if opt.bayer else self._bg_rgb.copy()
        if nb_:
            self._draw_balls(frame, looks, pos, nks, c, rot, radius, normals)
        rng = np.random.default_rng(seed)
        bits = (rng.bit_generator.random_raw((frame.size + 3) // 4).astype(np.uint64)
                if opt.noise_std > 0 else np.zeros(1, np.uint64))
        raw = np.empty(frame.shape, np.uint8)
        _quantise(frame.reshape(-1), bits, _normal_table(), float(opt.noise_std),
                  raw.reshape(-1))
        if opt.bayer:
            import cv2
            image = cv2.cvtColor(raw, _bayer_code())
        else:
            image = raw
        return RenderedFrame(image=np.ascontiguousarray(image), centres_m=c.copy(),
                             centres_px=centres_px, radii_px=axes.mean(axis=1),
                             visible=visible, silhouette_px=sil_px, semi_axes_px=axes,
                             velocities_m_s=v.copy(), orientations=qn.copy(), seed=int(seed),
                             blur_samples=nks.copy(),
                             linear=frame if opt.keep_linear else None)

    def _contact_normals(self, c: np.ndarray, radius: np.ndarray) -> np.ndarray:
        """Surface normal at each ball's contact; NaN rows for balls not on their surface."""
        normals = np.full((c.shape[0], 3), np.nan)
        for b in range(c.shape[0]):
            cs = self._bowl.centre(radius[b])
            if (math.hypot(c[b, 0], c[b, 1]) <= cs.rho_max
                    and abs(c[b, 2] - radius[b] - float(cs.height(c[b, 0], c[b, 1]))) < 1e-6):
                normals[b] = cs.normal(c[b, 0], c[b, 1])
        return normals

    def _sweep(self, c: np.ndarray, v: np.ndarray, radius: np.ndarray, rot0: np.ndarray,
               normals: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Sub-frame centres, orientations and counts (B,) over the exposure.

        Ball b gets K_b sub-frames at the mid-points of K_b equal parts of the
        exposure, K_b the fewest (up to ``blur_samples``) that keep the steps of
        its image below ``blur_step_px``.  A ball resting on its centre surface
        stays on it (z follows h_c) and rolls without slip, omega = n x v / r_b.
        """
        opt, cam = self.options, self.camera
        nb_ = c.shape[0]
        nks = np.ones(nb_, np.int64)
        if opt.motion_blur and opt.exposure_s > 0 and nb_:
            half = 0.5 * opt.exposure_s * v
            ends = cam.project(np.concatenate([c - half, c + half]))
            length = np.linalg.norm(ends[nb_:] - ends[:nb_], axis=1)
            length = np.where(np.isfinite(length), length, 0.0)
            if opt.blur_step_px > 0:
                nks = np.clip(np.ceil(length / opt.blur_step_px), 1, opt.blur_samples)
            else:
                nks = np.where(length > 0, opt.blur_samples, 1)
            nks = nks.astype(np.int64)
        kmax = int(nks.max(initial=1))
        k = np.arange(kmax)
        tk = ((k[None, :] + 0.5) / nks[:, None] - 0.5) * opt.exposure_s  # (B, K)
        tk = np.where(k[None, :] < nks[:, None], tk, 0.0)
        pos = c[:, None, :] + v[:, None, :] * tk[..., None]
        on = np.all(np.isfinite(normals), axis=1)
        for b in np.flatnonzero(on & (nks > 1)):
            cs = self._bowl.centre(radius[b])
            pos[b, :, 2] = radius[b] + cs.height(pos[b, :, 0], pos[b, :, 1])
        n_roll = np.where(on[:, None], normals, 0.0)
        omega = np.cross(n_roll, v) / radius[:, None]
        rot = _axis_angle_matrix(omega[:, None, :] * tk[..., None]) @ rot0[:, None]
        return pos, rot, nks

    def _draw_balls(self, frame: np.ndarray, looks: Sequence[BallLook], pos: np.ndarray,
                    nks: np.ndarray, mid: np.ndarray, rot: np.ndarray, radius: np.ndarray,
                    normals: np.ndarray) -> None:
        cam, opt, lt = self.camera, self.options, self.lighting
        nb_, kmax = pos.shape[0], pos.shape[1]
        h, w = cam.height, cam.width
        # Boxes: union of the sub-frame silhouettes (+2 px for the anti-aliased edge
        # and the ellipse sampling under distortion) ...
        valid = np.arange(kmax)[None, :] < nks[:, None]
        sub = self._sphere_boxes(pos.reshape(-1, 3), np.repeat(radius, kmax), 2.0)
        sub = sub.reshape(nb_, kmax, 4)
        big = np.iinfo(np.int64).max
        ball_boxes = np.stack([np.where(valid, sub[..., 0], big).min(axis=1),
                               np.where(valid, sub[..., 1], -1).max(axis=1),
                               np.where(valid, sub[..., 2], big).min(axis=1),
                               np.where(valid, sub[..., 3], -1).max(axis=1)], axis=1)
        # ... and the shadow's reach: the ground within 2 r_b of the centre (ambient
        # occlusion) lies in a sphere of 1.75 r_b about the contact point; the cast
        # shadow in one of r_b (1/(L.n) + 0.2) about the point below the centre
        # along the light (the umbra's ellipse plus the penumbra).
        shadow_boxes = np.zeros((nb_, 4), np.int64)
        if opt.shadow and opt.shading:
            n = np.where(np.all(np.isfinite(normals), axis=1)[:, None], normals,
                         np.array([0.0, 0.0, 1.0]))
            lu = lt.light_unit
            ln = np.maximum(n @ lu, 0.2)
            cents = np.concatenate([mid - radius[:, None] * n,
                                    mid - (radius / ln)[:, None] * lu])
            rads = np.concatenate([1.75 * radius, radius * (1.0 / ln + 0.2)])
            sb = self._sphere_boxes(cents, rads, 1.0).reshape(2, nb_, 4)
            shadow_boxes = np.stack([sb[..., 0].min(0), sb[..., 1].max(0),
                                     sb[..., 2].min(0), sb[..., 3].max(0)], axis=1)
        boxes = np.stack([np.minimum(ball_boxes[:, 0], shadow_boxes[:, 0]),
                          np.maximum(ball_boxes[:, 1], shadow_boxes[:, 1]),
                          np.minimum(ball_boxes[:, 2], shadow_boxes[:, 2]),
                          np.maximum(ball_boxes[:, 3], shadow_boxes[:, 3])], axis=1)
        if not (opt.shadow and opt.shading):
            boxes = ball_boxes.copy()
        boxes = np.clip(boxes, 0, [h, h, w, w])
        boxes = np.ascontiguousarray(boxes[(boxes[:, 1] > boxes[:, 0])
                                           & (boxes[:, 3] > boxes[:, 2])], np.int64)
        if not boxes.size:
            return
        spot_dir, spot_cos, spot_n = self._world_spots(looks, pos, nks, rot, radius)
        albedo = np.array([lk.rgb for lk in looks], dtype=float)
        spot_rgb = np.array([lk.spot_rgb for lk in looks], dtype=float)
        # Angular size of one pixel at the ball, for the edge coverage: 1/f scaled by
        # cos^1.5 of the off-axis angle (between the radial cos^2 and tangential cos).
        pc = cam.to_camera(mid)
        cos_off = pc[:, 2] / np.linalg.norm(pc, axis=1)
        ang_px = cos_off ** 1.5 / (0.5 * (cam.fx + cam.fy))
        # sin^2 of the cone half-angle -+ half a pixel, per sub-frame: beyond them a
        # pixel is fully outside / inside the ball.
        dist = np.linalg.norm(pos - self._origin, axis=-1)
        alpha = np.arcsin(np.clip(radius[:, None] / dist, 0.0, 1.0))
        half = 0.5 * ang_px[:, None]
        edge_in = np.ascontiguousarray(np.sin(np.clip(alpha - half, 0.0, None)) ** 2)
        edge_out = np.ascontiguousarray(np.sin(np.minimum(alpha + half, 0.5 * np.pi)) ** 2)
        prm = np.array([lt.ambient, lt.diffuse, lt.specular, lt.shininess, lt.spot_specular,
                        lt.spot_shininess, lt.shadow_strength, lt.light_radius_rad])
        flags = ((_F_SHADING if opt.shading else 0) | (_F_SPECULAR if opt.specular else 0)
                 | (_F_SPOTS if opt.spots else 0)
                 | (_F_SHADOW if (opt.shadow and opt.shading) else 0)
                 | (_F_AA if opt.antialias else 0) | (_F_BAYER if opt.bayer else 0))
        _draw(frame.reshape(h, w, -1), self._bg_rgb, self._pts, self._nrm, self._depth,
              self._dirs, self._origin, boxes, np.ascontiguousarray(ball_boxes, np.int64),
              shadow_boxes.astype(np.int64), np.ascontiguousarray(pos), nks,
              np.ascontiguousarray(mid), radius, albedo, spot_dir, spot_cos, spot_n, spot_rgb,
              ang_px, edge_in, edge_out, lt.light_unit, prm, flags)

    def _world_spots(self, looks: Sequence[BallLook], pos: np.ndarray, nks: np.ndarray,
                     rot: np.ndarray, radius: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Spot centres in the world frame per sub-frame, (B, K, S, 3), cosines, counts.

        Spots on the far side are dropped: a cap of angular radius s centred at
        direction d can only be seen if the angle between d and the direction to
        the camera is below 90 deg - alpha + s (alpha the tangent cone's half-angle).
        """
        nb_, kmax = pos.shape[0], pos.shape[1]
        smax = max([lk.spots for lk in looks] + [1])
        sdir = np.zeros((nb_, kmax, smax, 3))
        scos = np.full((nb_, kmax, smax), 2.0)  # cos > 1: never a spot
        count = np.zeros((nb_, kmax), np.int64)
        if not self.options.spots:
            return sdir, scos, count
        view = self._origin - pos
        dist = np.linalg.norm(view, axis=-1)
        view /= dist[..., None]
        alpha = np.arcsin(np.clip(radius[:, None] / dist, 0.0, 1.0))
        for b, lk in enumerate(looks):
            if not lk.spots:
                continue
            d, cs = lk.spot_geometry()
            for k in range(int(nks[b])):
                dw = d @ rot[b, k].T
                reach = np.minimum(0.5 * np.pi - alpha[b, k] + np.arccos(cs) + 0.02, np.pi)
                vis = np.flatnonzero(dw @ view[b, k] > np.cos(reach))
                count[b, k] = vis.size
                sdir[b, k, :vis.size] = dw[vis]
                scos[b, k, :vis.size] = cs[vis]
        return sdir, scos, count

    def _sphere_boxes(self, centres: np.ndarray, radii: np.ndarray, pad: float) -> np.ndarray:
        """Pixel boxes [i0, i1, j0, j1) (half-open, clipped) of spheres' silhouettes, (N, 4)."""
        cam = self.camera
        sil = cam.silhouette(centres, radii, ideal=True)
        cen, ext = sil.centres_px, sil.half_extent_px
        if cam.has_distortion:
            # Sample the ideal ellipses' bounding boxes and map them through the lens.
            a = np.linspace(0.0, 2.0 * np.pi, 33)[:-1]
            ring = cen[:, None, :] + ext[:, None, :] * 1.42 * np.stack([np.cos(a),
                                                                        np.sin(a)], -1)
            pts = cam.normalised_to_pixels(cam.pixels_to_normalised_ideal(ring))
            lo, hi = pts.min(axis=1), pts.max(axis=1)
        else:
            lo, hi = cen - ext, cen + ext
        ok = np.all(np.isfinite(lo) & np.isfinite(hi), axis=1)
        lo = np.where(ok[:, None], lo, 0.0)
        hi = np.where(ok[:, None], hi, -10.0)
        j0, i0 = np.floor(lo - pad).astype(np.int64).T
        j1, i1 = (np.ceil(hi + pad).astype(np.int64) + 1).T
        out = np.stack([np.maximum(i0, 0), np.minimum(i1, cam.height), np.maximum(j0, 0),
                        np.minimum(j1, cam.width)], axis=1)
        out[~ok] = 0
        return out


def _mosaic(rgb: np.ndarray) -> np.ndarray:
    """RGGB mosaic (H, W) of an RGB image (H, W, 3): R at (0, 0), B at (1, 1)."""
    raw = np.empty(rgb.shape[:2], dtype=rgb.dtype)
    raw[0::2, 0::2] = rgb[0::2, 0::2, 0]
    raw[0::2, 1::2] = rgb[0::2, 1::2, 1]
    raw[1::2, 0::2] = rgb[1::2, 0::2, 1]
    raw[1::2, 1::2] = rgb[1::2, 1::2, 2]
    return raw


# -- random scenes ----------------------------------------------------------------------

_REGIONS = ("flat", "slope", "any")


def sample_scenes(n: int, looks: Sequence[BallLook], region: str = "any", seed: int = 0,
                  surface: SurfaceParams | None = None, max_speed: float = 0.4,
                  gap_m: float = 0.001, max_tries: int = 10000
                  ) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Random valid scenes: balls resting on the bowl, apart, in random states.

    Each ball's centre is drawn uniformly by area over the region of its centre
    surface (``"flat"``: rho <= R; ``"slope"``: R < rho <= rho_max, where the
    contact point reaches r_build; ``"any"``: rho <= rho_max) at
    z = r_b + h_c(rho); balls are kept ``gap_m`` apart.  Orientations are
    uniform on SO(3); velocities are tangent to the centre surface with a
    uniform direction and a speed uniform in [0, max_speed].

    Parameters
    ----------
    n : int
        Number of scenes.
    looks : sequence of BallLook
        The balls (their radii matter).
    region : str
        ``"flat"``, ``"slope"`` or ``"any"``.
    seed : int
        Seed; the scenes are a deterministic function of the arguments.
    surface : SurfaceParams, optional
        Bowl design.
    max_speed : float
        Largest speed [m/s]; ~0.4 m/s is the most the coils give a ball (Eq. 2.10).
    gap_m : float
        Smallest clearance between balls [m].
    max_tries : int
        Rejection-sampling attempts per scene before giving up.

    Yields
    ------
    centres_m : ndarray, shape (B, 3)
    orientations : ndarray, shape (B, 4)
        Unit quaternions (w, x, y, z).
    velocities : ndarray, shape (B, 3) [m/s]
    """
    if region not in _REGIONS:
        raise ParameterError(f"region must be one of {_REGIONS}, got {region!r}")
    check_positive("max_speed", max_speed, allow_zero=True)
    check_positive("gap_m", gap_m, allow_zero=True)
    bowl = Bowl(SurfaceParams() if surface is None else surface)
    big_r = bowl.params.flat_radius_m
    radii = np.array([lk.radius_m for lk in looks], dtype=float)
    cs = [bowl.centre(r) for r in radii]
    rng = np.random.default_rng(seed)
    nb_ = len(looks)
    for _ in range(int(n)):
        for _attempt in range(max_tries):
            c = np.empty((nb_, 3))
            for b in range(nb_):
                lo = big_r if region == "slope" else 0.0
                hi = big_r if region == "flat" else cs[b].rho_max
                rho = math.sqrt(rng.uniform(lo * lo, hi * hi))
                phi = rng.uniform(0.0, 2.0 * np.pi)
                x, y = rho * math.cos(phi), rho * math.sin(phi)
                c[b] = x, y, radii[b] + float(cs[b].height(x, y))
            dist = np.linalg.norm(c[:, None] - c[None], axis=-1)
            need = radii[:, None] + radii[None] + gap_m
            np.fill_diagonal(dist, np.inf)
            if np.all(dist >= need):
                break
        else:
            raise ParameterError(f"could not place {nb_} balls apart in region {region!r} "
                                 f"after {max_tries} tries")
        q = random_quaternions(nb_, rng)
        v = np.zeros((nb_, 3))
        for b in range(nb_):
            nrm = cs[b].normal(c[b, 0], c[b, 1])
            t1 = np.cross(nrm, [0.0, 0.0, 1.0]) if abs(nrm[2]) < 1 - 1e-12 else \
                np.array([1.0, 0.0, 0.0])
            t1 /= np.linalg.norm(t1)
            t2 = np.cross(nrm, t1)
            a = rng.uniform(0.0, 2.0 * np.pi)
            v[b] = rng.uniform(0.0, max_speed) * (math.cos(a) * t1 + math.sin(a) * t2)
        yield c, q, v


def render_samples(out_dir: str | Path, n: int, seed: int = 0, n_balls: int = 1,
                   region: str = "any", camera: PinholeCamera | None = None,
                   looks: Sequence[BallLook] | None = None,
                   options: RenderOptions | None = None,
                   surface: SurfaceParams | None = None,
                   max_speed: float = 0.4) -> Path:
    """Render ``n`` random frames to PNG files plus ``truth.json`` (for ``magman vision render``).

    Writes ``frame_0000.png`` ... and ``truth.json`` with the camera
    (:meth:`PinholeCamera.to_dict`), surface, options, looks and, per frame, the
    file name and :meth:`RenderedFrame.to_dict`.  Frame k uses noise seed
    ``seed + k``; scenes come from :func:`sample_scenes` with ``seed``.

    Returns
    -------
    Path
        The ``truth.json`` path.
    """
    import cv2
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cam = PinholeCamera.overhead() if camera is None else camera
    lks = default_looks(n_balls) if looks is None else list(looks)
    surf = SurfaceParams() if surface is None else surface
    ren = Renderer(cam, surf, options)
    frames = []
    for k, (c, q, v) in enumerate(sample_scenes(n, lks, region, seed, surf, max_speed)):
        fr = ren.render(c, lks, q, v, seed=seed + k)
        name = f"frame_{k:04d}.png"
        if not cv2.imwrite(str(out / name), cv2.cvtColor(fr.image, cv2.COLOR_RGB2BGR)):
            raise OSError(f"could not write {out / name}")
        frames.append({"file": name, **fr.to_dict()})
    truth = {"camera": cam.to_dict(), "surface": asdict(surf), "options": asdict(ren.options),
             "looks": [asdict(lk) for lk in lks], "frames": frames}
    path = out / "truth.json"
    path.write_text(json.dumps(truth, indent=1))
    return path


__all__ = ["BALL_COLOURS", "BallLook", "Lighting", "RenderOptions", "RenderedFrame", "Renderer",
           "default_looks", "quat_to_matrix", "random_quaternions", "render_samples",
           "sample_scenes"]
