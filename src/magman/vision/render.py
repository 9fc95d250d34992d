"""A fast camera simulator: coloured balls on the white bowl, as the overhead camera sees them.

What is modelled, per pixel (centre (u, v) = (column, row)):

* the printed surface (top face of ``Bowl(surface).physical`` out to r_build),
  ray cast once per camera through the undistorted pixel rays, Lambert-shaded
  by one directional light plus ambient light; outside r_build a darker floor at z = 0;
* each ball as an exact sphere intersected with the pixel's ray (exact conic
  silhouette, occlusion by depth, the bowl's rim hides what is behind it), with
  an analytic 1-px box-filter edge coverage, Lambert shading, a Blinn-Phong
  highlight, and scraped-paint spots fixed in the ball's body frame, turning
  with its quaternion (w, x, y, z), body -> world;
* a soft contact shadow: ambient occlusion by the sphere (cos(phi) (r/d)^2,
  cut smoothly at d = 2 r) and the penumbra of the directional light;
* motion blur: the exposure (7.5 ms) averaged over sub-frames at the mid-points
  of equal sub-intervals (per ball just enough, up to ``blur_samples``, for
  image steps <= ``blur_step_px``), the ball translating on its centre surface
  and rolling without slip, omega = n x v / r_b; coverage and colour averaged
  per ball, the balls then composited by depth (exact unless two moving balls
  overlap in the image);
* the sensor: an RGGB Bayer mosaic (R at row 0, column 0), Gaussian read noise
  of ``noise_std`` DN per raw pixel (exact normal quantiles from a 16-bit
  table), rounding and clipping to 8 bits, and OpenCV's bilinear demosaicing.

Only the balls' bounding boxes are redrawn per frame over a precomputed
background (a 640x480 frame with 1-4 balls takes a few milliseconds).  The
ground truth (:class:`RenderedFrame`) is the mid-exposure state: 3D centres,
their projections, the exact silhouette ellipses and visibility.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from magman.deprecation import moved_names
from magman.params import ParameterError, SurfaceParams, check_positive
from magman.surface import Bowl
from magman.vision.appearance import BALL_COLOURS, BallLook, Lighting, default_looks
from magman.vision.correction import ray_surface_intersection
from magman.vision.pinhole import PinholeCamera
from magman.vision.render_kernels import (
    _F_AA,
    _F_BAYER,
    _F_SHADING,
    _F_SHADOW,
    _F_SPECULAR,
    _F_SPOTS,
    _bayer_code,
    _draw,
    _mosaic,
    _normal_table,
    _quantise,
)
from magman.vision.scenes import (
    _axis_angle_matrix,
    quat_to_matrix,
    random_quaternions,
    sample_scenes,
)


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
        balls = [{"centre_m": self.centres_m[b].tolist(),
                  "centre_px": _nan_to_none(self.centres_px[b]),
                  "silhouette_px": _nan_to_none(self.silhouette_px[b]),
                  "radius_px": _nan_to_none(self.radii_px[b:b + 1])[0],
                  "semi_axes_px": _nan_to_none(self.semi_axes_px[b]),
                  "visible": bool(self.visible[b]),
                  "velocity_m_s": self.velocities_m_s[b].tolist(),
                  "orientation_wxyz": self.orientations[b].tolist(),
                  "blur_samples": int(self.blur_samples[b]) if b < self.blur_samples.size else 1}
                 for b in range(self.centres_m.shape[0])]
        return {"height": int(self.image.shape[0]), "width": int(self.image.shape[1]),
                "seed": self.seed, "balls": balls}


def _box_union(b: np.ndarray, axis: int) -> np.ndarray:
    """The boxes [i0, i1, j0, j1) (..., 4) spanning those along ``axis``."""
    return np.stack([b[..., 0].min(axis), b[..., 1].max(axis), b[..., 2].min(axis),
                     b[..., 3].max(axis)], axis=-1)


def _nan_to_none(a: np.ndarray) -> list:
    return [None if not math.isfinite(float(v)) else float(v) for v in np.ravel(a)]


# -- renderer ---------------------------------------------------------------------------

class Renderer:
    """Renders balls on the bowl as ``camera`` sees them (see the module docstring).

    Parameters
    ----------
    camera : PinholeCamera
        The camera (distortion is honoured: per-pixel rays are undistorted).
    surface, options, lighting : SurfaceParams, RenderOptions, Lighting
        The bowl's design, the effects to simulate, light and materials.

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
        sil = cam.silhouette(c, radius)
        centres_px, sil_px, axes = cam.project(c), sil.centres_px, sil.semi_axes_px
        visible = cam.in_image(sil_px) & np.all(np.isfinite(sil_px), axis=1)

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
        big = np.iinfo(np.int64).max
        sub = np.where(valid[..., None], sub.reshape(nb_, kmax, 4), np.array([big, -1, big, -1]))
        boxes = ball_boxes = _box_union(sub, 1)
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
            shadow_boxes = _box_union(self._sphere_boxes(cents, rads, 1.0).reshape(2, nb_, 4), 0)
            boxes = _box_union(np.stack([ball_boxes, shadow_boxes]), 0)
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
        _draw(frame.reshape(h, w, -1), (self._bg_rgb, self._pts, self._nrm, self._depth),
              (self._dirs, self._origin),
              (boxes, np.ascontiguousarray(ball_boxes, np.int64), shadow_boxes.astype(np.int64)),
              (np.ascontiguousarray(pos), nks, np.ascontiguousarray(mid), radius, albedo),
              (spot_dir, spot_cos, spot_n, spot_rgb), (ang_px, edge_in, edge_out),
              lt.light_unit, prm, flags)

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


# magman.vision.samples imports this module: the old path of its function warns (one
# release), not an import back up.
__getattr__ = moved_names(__name__, {"render_samples": "magman.vision.samples"})


__all__ = ["BALL_COLOURS", "BallLook", "Lighting", "RenderOptions", "RenderedFrame", "Renderer",
           "default_looks", "quat_to_matrix", "random_quaternions", "sample_scenes"]
