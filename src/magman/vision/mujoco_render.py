"""An independent renderer: the bowl and its balls drawn by MuJoCo's OpenGL renderer.

The package's own renderer (:mod:`magman.vision.render`) and the correction
(:mod:`magman.vision.correction`) share one camera model
(:class:`~magman.vision.pinhole.PinholeCamera`), so an error in that model
would cancel out of every accuracy figure measured on our own frames.  This
module renders the same scene with MuJoCo (PyPI ``mujoco``; off-screen with
OSMesa, Debian ``libosmesa6``, ``MUJOCO_GL=osmesa``), whose projection,
rasterisation, shading and lighting share no code with ours:

* the camera is built from plain numbers -- focal length [px], image size and
  the camera's position above the platform -- into a MuJoCo ``<camera>``
  (vertical field of view ``fovy = 2 atan(H / 2 f)``, principal point at the
  image centre, looking down the world's -z with world +x to the right and
  +y up in the image, which is :meth:`PinholeCamera.overhead`'s convention);
  nothing of :class:`PinholeCamera` is used to draw;
* the printed top face is a triangle mesh of ``Bowl(surface).physical`` on a
  polar grid, the balls are MuJoCo spheres at the given centres, with MuJoCo's
  own Phong shading, specular highlights, a head light and a directional light;
* 4x multisampling anti-aliases the outlines (as a real sensor's pixel area does).

It needs the optional extra ``magman[mujoco]``; :func:`mujoco_available`
says whether it can render here (and why not).
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from magman.params import ParameterError, SurfaceParams, check_positive

if TYPE_CHECKING:
    from magman.vision.evaluate import ErrorStats


def mujoco_available() -> tuple[bool, str]:
    """(True, "") if MuJoCo can render off-screen here, else (False, a one-line reason)."""
    if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY"):
        os.environ["MUJOCO_GL"] = "osmesa"
    try:
        import mujoco
    except ImportError:
        return False, "mujoco is not installed (pip install 'magman[mujoco]')"
    except Exception as exc:  # a broken GL back end raises at import
        return False, f"mujoco cannot load its GL back end: {exc}"
    try:
        m = mujoco.MjModel.from_xml_string(
            "<mujoco><worldbody><geom type='sphere' size='0.1'/></worldbody></mujoco>")
        r = mujoco.Renderer(m, 8, 8)
        r.close()
    except Exception as exc:
        gl = os.environ.get("MUJOCO_GL", "default")
        return False, (f"mujoco cannot render off-screen with MUJOCO_GL={gl} "
                       f"(Debian: apt-get install libosmesa6): {str(exc).splitlines()[0]}")
    return True, ""


@dataclass(frozen=True)
class MujocoScene:
    """What the MuJoCo renderer draws.

    Attributes
    ----------
    width, height : int
        Image size [px].
    focal_px : float
        Focal length [px] (square pixels, principal point at the image centre).
    camera_height_m : float
        Height of the camera above the flat top face, on the bowl's axis [m].
    ball_rgb : tuple of (int, int, int)
        Paint of each ball [DN]; the number of balls.
    ball_radius_m : float
        r_b [m].
    surface_rgb, floor_rgb : tuple of int
        Albedo of the print and of the floor outside r_build [DN].
    light_dir : tuple of float
        Direction towards the directional light (world frame).
    specular : float
        MuJoCo material specular weight of the paint [0-1].
    light_gain : float
        Scale of every light's intensity: 1 a well exposed frame; ~1.9 an
        over-exposed one, where the brightest channel of the paints clips (the
        orange ball's hue then turns from 24 deg towards 41 deg).
    """

    width: int = 640
    height: int = 480
    focal_px: float = 834.7826086956521
    camera_height_m: float = 0.40
    ball_rgb: tuple[tuple[int, int, int], ...] = ((200, 35, 35),)
    ball_radius_m: float = 0.015
    surface_rgb: tuple[int, int, int] = (212, 212, 206)
    floor_rgb: tuple[int, int, int] = (55, 55, 62)
    light_dir: tuple[float, float, float] = (0.25, 0.35, 1.0)
    specular: float = 0.5
    light_gain: float = 1.0

    def __post_init__(self) -> None:
        check_positive("scene.focal_px", self.focal_px)
        check_positive("scene.camera_height_m", self.camera_height_m)
        check_positive("scene.ball_radius_m", self.ball_radius_m)
        check_positive("scene.light_gain", self.light_gain)
        if not self.ball_rgb:
            raise ParameterError("scene.ball_rgb needs at least one ball")


def _bowl_mesh(surface: SurfaceParams, n_rho: int = 80, n_phi: int = 160
               ) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (N, 3) [m] and triangles (M, 3) of the printed top face, out to r_build."""
    from magman.surface import Bowl

    phys = Bowl(surface).physical
    rho = np.linspace(0.0, phys.rho_max, n_rho + 1)[1:]
    phi = np.linspace(0.0, 2.0 * math.pi, n_phi, endpoint=False)
    rr, pp = np.meshgrid(rho, phi, indexing="ij")
    x, y = rr * np.cos(pp), rr * np.sin(pp)
    verts = np.concatenate([[[0.0, 0.0, float(phys.height(np.zeros(1), np.zeros(1))[0])]],
                            np.column_stack([x.ravel(), y.ravel(),
                                             phys.height(x.ravel(), y.ravel())])])
    j, jn = np.arange(n_phi), (np.arange(n_phi) + 1) % n_phi
    fan = np.column_stack([np.zeros(n_phi, np.int64), 1 + j, 1 + jn])  # around the axis
    a = 1 + np.arange(n_rho - 1)[:, None] * n_phi + j
    b = a - j + jn
    quads = np.stack([a, a + n_phi, b, b, a + n_phi, b + n_phi], axis=-1).reshape(-1, 3)
    return verts, np.concatenate([fan, quads])


def _rgba(c: Sequence[int]) -> str:
    return " ".join(f"{v / 255.0:.6f}" for v in c) + " 1"


class MujocoRenderer:
    """Frames of balls on the bowl, drawn by MuJoCo (see the module docstring).

    Parameters
    ----------
    scene : MujocoScene
    surface : SurfaceParams, optional
        Bowl design (default: the thesis's).
    """

    def __init__(self, scene: MujocoScene | None = None,
                 surface: SurfaceParams | None = None) -> None:
        ok, why = mujoco_available()
        if not ok:
            raise RuntimeError(why)
        import mujoco

        self.scene = MujocoScene() if scene is None else scene
        self.surface = SurfaceParams() if surface is None else surface
        s = self.scene
        verts, tri = _bowl_mesh(self.surface)
        fovy = math.degrees(2.0 * math.atan(0.5 * s.height / s.focal_px))
        lx, ly, lz = (-v for v in s.light_dir)  # MuJoCo's light shines along dir
        g = s.light_gain

        def grey(v: float) -> str:
            return " ".join([f"{g * v:.4f}"] * 3)
        balls = "\n".join(
            f"<geom name='ball{k}' type='sphere' size='{s.ball_radius_m}' pos='0 0 -1' "
            f"rgba='{_rgba(c)}' material='paint' contype='0' conaffinity='0'/>"
            for k, c in enumerate(s.ball_rgb))
        xml = f"""
<mujoco>
  <visual>
    <global offwidth='{s.width}' offheight='{s.height}' fovy='45'/>
    <quality offsamples='4' shadowsize='4096'/>
    <headlight ambient='{grey(0.3)}' diffuse='{grey(0.15)}' specular='{grey(0.1)}'/>
    <map znear='0.01' zfar='50'/>
  </visual>
  <asset>
    <mesh name='bowl' vertex='{" ".join(f"{v:.7f}" for v in verts.ravel())}'
          face='{" ".join(str(int(i)) for i in tri.ravel())}' inertia='shell'/>
    <material name='print' rgba='{_rgba(s.surface_rgb)}' specular='0.05' shininess='0.1'/>
    <material name='paint' specular='{s.specular}' shininess='0.6'/>
  </asset>
  <worldbody>
    <light directional='true' dir='{lx} {ly} {lz}' pos='0 0 1' diffuse='{grey(0.55)}'
           specular='{grey(0.3)}' castshadow='true'/>
    <geom type='plane' size='1 1 0.01' pos='0 0 -0.002' rgba='{_rgba(s.floor_rgb)}'
          contype='0' conaffinity='0'/>
    <geom type='mesh' mesh='bowl' material='print' contype='0' conaffinity='0'/>
    {balls}
    <camera name='overhead' pos='0 0 {s.camera_height_m}' xyaxes='1 0 0 0 1 0'
            fovy='{fovy:.12f}'/>
  </worldbody>
</mujoco>"""
        self._mj = mujoco
        self.model = mujoco.MjModel.from_xml_string(xml)
        self.data = mujoco.MjData(self.model)
        self._renderer = mujoco.Renderer(self.model, s.height, s.width)
        self._ball_ids = [mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, f"ball{k}")
                          for k in range(len(s.ball_rgb))]

    def render(self, centres_m: np.ndarray) -> np.ndarray:
        """The (H, W, 3) uint8 RGB frame of balls at ``centres_m`` (B, 3) [m, world frame]."""
        c = np.asarray(centres_m, dtype=float)
        if c.shape != (len(self._ball_ids), 3) or not np.all(np.isfinite(c)):
            raise ParameterError(f"centres_m must be finite of shape ({len(self._ball_ids)}, 3),"
                                 f" got {c.shape}")
        for gid, p in zip(self._ball_ids, c, strict=True):
            self.model.geom_pos[gid] = p
        self._mj.mj_forward(self.model, self.data)
        self._renderer.update_scene(self.data, camera="overhead")
        return np.ascontiguousarray(self._renderer.render())

    def close(self) -> None:
        """Free the GL context (also done when the renderer is garbage-collected)."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __enter__(self) -> MujocoRenderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclass(frozen=True, eq=False)
class MujocoAccuracy:
    """Our detector and correction on MuJoCo frames (:func:`mujoco_accuracy`).

    Attributes
    ----------
    flat, slope : ErrorStats
        Platform (x, y) errors [mm] of the corrected detections against the
        true centres, balls on the flat region / on the slopes.
    colours : tuple of str
        The balls' preset colours, in frame order.
    missed : dict
        Balls not found, per colour name.
    light_gain : float
        The scene's lighting (:class:`MujocoScene`).
    cut_by_border : int
        Balls left out because the image border cuts their disc.
    hough_flat, hough_slope : ErrorStats or None
        The peer (``peer=True``): ``cv2.HoughCircles`` on the blurred S channel
        (within the bowl's region, radius 0.8-1.25 x), its centres matched to
        the nearest true ball and mapped through the same correction [mm].
    """

    flat: ErrorStats
    slope: ErrorStats
    colours: tuple[str, ...]
    missed: dict[str, int]
    light_gain: float
    cut_by_border: int = 0
    hough_flat: ErrorStats | None = None
    hough_slope: ErrorStats | None = None

    def to_dict(self) -> dict:
        """JSON-ready summary."""
        return {"flat_mm": self.flat.to_dict(), "slope_mm": self.slope.to_dict(),
                "colours": list(self.colours), "missed": dict(self.missed),
                "light_gain": self.light_gain, "cut_by_border": self.cut_by_border,
                "hough_flat_mm": None if self.hough_flat is None else self.hough_flat.to_dict(),
                "hough_slope_mm": None if self.hough_slope is None
                else self.hough_slope.to_dict()}


def mujoco_accuracy(n_frames: int = 10, colours: Sequence[str] = ("red", "orange", "yellow",
                                                                     "blue"),
                    light_gain: float = 1.0, seed: int = 0, ball_radius: float = 0.015,
                    surface: SurfaceParams | None = None, peer: bool = False
                    ) -> MujocoAccuracy:
    """Render balls with MuJoCo, detect them with the presets, correct, compare with the truth.

    ``n_frames`` scenes with the balls on the flat region and as many on the
    slopes (:func:`magman.vision.render.sample_scenes`), one ball of each
    colour of ``colours`` (:data:`magman.vision.colour.PRESETS`, painted with
    :data:`~magman.vision.colour.PAINTS`) per frame; the default overhead
    camera (f = 834.8 px, 0.40 m above the flat top face, 640x480).  The
    detector is :class:`~magman.vision.detectors.ProjectionDetector` with the
    presets, its apparent radius from our camera model; the correction is
    :func:`~magman.vision.correction.pixel_to_world` with a
    :class:`~magman.vision.pinhole.PinholeCamera` made from the same numbers
    (:meth:`PinholeCamera.overhead`).  With ``peer`` also the Hough transform's
    centres through the same correction (:class:`MujocoAccuracy`).
    """
    from magman.vision.annotate import AnnotateOptions, annotate_image, bowl_region
    from magman.vision.colour import PAINTS, PRESETS, ColourClassifier
    from magman.vision.detectors import ProjectionDetector
    from magman.vision.evaluate import error_stats, match_nearest, pixels_to_platform
    from magman.vision.pinhole import PinholeCamera
    from magman.vision.render import BallLook, sample_scenes

    names = tuple(colours)
    unknown = [c for c in names if c not in PRESETS]
    if unknown:
        raise ParameterError(f"colours: no preset {unknown[0]!r}; presets are {sorted(PRESETS)}")
    if len(set(names)) != len(names):
        raise ParameterError("colours must be distinct (one ball per colour)")
    surf = SurfaceParams() if surface is None else surface
    scene = MujocoScene(ball_rgb=tuple(PAINTS[c] for c in names), ball_radius_m=ball_radius,
                        light_gain=light_gain)
    cam = PinholeCamera.look_at((0.0, 0.0, scene.camera_height_m), (0.0, 0.0, 0.0),
                                (0.0, 1.0, 0.0), scene.width, scene.height, scene.focal_px)
    r_px = float(cam.silhouette(np.array([[0.0, 0.0, ball_radius]]), ball_radius)
                 .mean_radius_px[0])
    det = ProjectionDetector(ColourClassifier([PRESETS[c] for c in names]), r_px)
    looks = [BallLook(radius_m=ball_radius, rgb=PAINTS[c]) for c in names]
    missed = dict.fromkeys(names, 0)
    cut = 0
    stats = {}
    hough_stats: dict[str, ErrorStats] = {}
    opt = AnnotateOptions.for_radius(r_px, max_circles=len(names))
    region_mask = bowl_region(cam, surf) if peer else None
    with MujocoRenderer(scene, surf) as ren:
        for k, region in enumerate(("flat", "slope")):
            est, tru, hough_px, truth_px = [], [], [], []
            for centres, _, _ in sample_scenes(n_frames, looks, region, seed=seed + 1000 * k,
                                               surface=surf):
                image = ren.render(centres)
                dets = det.detect(image)
                px = np.array([d.centre_px if d.found else (np.nan, np.nan) for d in dets])
                # balls whose disc the image border cuts are left out (the detector
                # needs the whole outline); which ones, our camera model only decides
                whole = cam.in_image(cam.project(centres), margin=1.1 * r_px + 2.0)
                cut += int(np.count_nonzero(~whole))
                for c, d, w in zip(names, dets, whole, strict=True):
                    missed[c] += int(w and not d.found)
                px[~whole] = np.nan
                est.append(pixels_to_platform(px, ball_radius, camera=cam, surface=surf))
                tru.append(np.where(whole[:, None], centres, np.nan))
                if peer:
                    hp = np.full((len(names), 2), np.nan)
                    for j, a in enumerate(annotate_image(image, opt, region_mask)):
                        hp[j] = a.hough_centre_px
                    hough_px.append(hp)
                    truth_px.append(np.where(whole[:, None], cam.project(centres), np.nan))
            e = np.concatenate(est)[:, :2] * 1e3
            stats[region] = error_stats(e, np.concatenate(tru)[:, :2] * 1e3, "mm")
            if peer:
                # pair each true ball with the nearest Hough circle (in the image), then map
                matched = match_nearest(np.stack(hough_px), np.stack(truth_px), r_px)
                hw = pixels_to_platform(matched.reshape(-1, 2), ball_radius, camera=cam,
                                        surface=surf)
                hough_stats[region] = error_stats(hw[:, :2] * 1e3,
                                                  np.concatenate(tru)[:, :2] * 1e3, "mm")
    return MujocoAccuracy(stats["flat"], stats["slope"], names, missed, float(light_gain), cut,
                          hough_stats.get("flat"), hough_stats.get("slope"))
