"""The pinhole camera of OpenCV, in the platform's world frame, and sphere silhouettes.

A world point X (metres, platform frame: origin on the bowl's axis on the top
face of the flat region, z up) maps to camera coordinates X_c = R X + t (x_c to
the right of the image, y_c down, z_c forward along the optical axis), then to
normalised coordinates (x, y) = (x_c, y_c) / z_c, through OpenCV's distortion
model (k1, k2, p1, p2, k3) to (x_d, y_d), and to pixels u = f_x x_d + c_x,
v = f_y y_d + c_y.  The centre of pixel (row i, column j) is (u, v) = (j, i),
as in OpenCV, so :meth:`PinholeCamera.project` agrees with ``cv2.projectPoints``.

A sphere seen by a pinhole camera images as a conic, the section of the image
plane with the cone from the camera centre tangent to the sphere.  Off the
optical axis that ellipse is elongated radially and its centre is *not* the
projection of the sphere's centre: it lies further out by about
tan(theta) tan^2(alpha) in normalised units (theta the off-axis angle of the
centre, alpha = asin(r/D) the cone's half-angle).  For a 15 mm ball 100 mm off
axis, 385 mm below the camera, that is ~0.3 px or ~0.15 mm, as large as the
accuracy the platform aims at.  :meth:`PinholeCamera.silhouette` gives the
ellipse exactly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from magman.params import ParameterError, check_finite, check_positive

_DIST_LEN = 5


def _as_points(points: np.ndarray, dim: int, name: str) -> np.ndarray:
    a = np.asarray(points, dtype=float)
    if a.ndim == 0 or a.shape[-1] != dim:
        raise ParameterError(f"{name} must have shape (..., {dim}), got {a.shape}")
    return a


def _unit(v: np.ndarray, name: str) -> np.ndarray:
    v = np.asarray(v, dtype=float).reshape(3)
    n = float(np.linalg.norm(v))
    if not math.isfinite(n) or n < 1e-12:
        raise ParameterError(f"{name} must be a finite non-zero 3-vector, got {v.tolist()}")
    return v / n


def silhouette_centres_normalised(p_cam: np.ndarray, radius: np.ndarray | float
                                  ) -> np.ndarray:
    """Centres of sphere silhouettes in normalised image coordinates, shape (N, 2).

    Parameters
    ----------
    p_cam : ndarray, shape (N, 3)
        Sphere centres in the camera frame [m].
    radius : float or ndarray
        Sphere radii [m].

    Notes
    -----
    The ellipse lies along the radial line through the principal point; its
    centre is at tan(theta) (1 + tan^2 alpha) / (1 - tan^2 theta tan^2 alpha)
    from the axis (theta the centre's off-axis angle, alpha = asin(r / D)), the
    mid-point of tan(theta - alpha) and tan(theta + alpha).  NaN where the
    sphere is not entirely in front of the camera.
    """
    p = np.atleast_2d(np.asarray(p_cam, dtype=float))
    r = np.broadcast_to(np.asarray(radius, dtype=float), (p.shape[0],))
    z = p[:, 2]
    k = np.einsum("ij,ij->i", p, p) - r * r
    ok = (z > r) & (k > 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        ta2 = r * r / k  # tan^2(alpha)
        xy = p[:, :2] / z[:, None]  # projection of the centre, |xy| = tan(theta)
        scale = (1.0 + ta2) / (1.0 - np.einsum("ij,ij->i", xy, xy) * ta2)
    out = xy * scale[:, None]
    out[~ok] = np.nan
    return out


@dataclass(frozen=True)
class SphereSilhouette:
    """The image of spheres: ellipses in pixel coordinates (ideal pinhole, no distortion).

    Attributes
    ----------
    centres_px : ndarray, shape (N, 2)
        Centres (u, v) of the silhouette ellipses [px]; NaN where the sphere is
        not entirely in front of the camera.
    semi_axes_px : ndarray, shape (N, 2)
        Semi-major and semi-minor axes [px].
    angle_rad : ndarray, shape (N,)
        Direction of the major axis, measured from +u towards +v [rad].
    half_extent_px : ndarray, shape (N, 2)
        Half width (along u) and half height (along v) of the bounding box [px].
    """

    centres_px: np.ndarray
    semi_axes_px: np.ndarray
    angle_rad: np.ndarray
    half_extent_px: np.ndarray

    @property
    def mean_radius_px(self) -> np.ndarray:
        """Mean of the two semi-axes [px], the apparent radius of the ball."""
        return self.semi_axes_px.mean(axis=-1)


@dataclass(frozen=True, eq=False)
class PinholeCamera:
    """A calibrated pinhole camera (OpenCV model) placed in the platform frame.

    Attributes
    ----------
    width, height : int
        Image size [px].
    fx, fy, cx, cy : float
        Focal lengths and principal point [px].
    rotation : ndarray, shape (3, 3)
        World-to-camera rotation R, X_cam = R X_world + t.
    translation : ndarray, shape (3,)
        Translation t [m].
    dist_coeffs : ndarray, shape (5,)
        OpenCV distortion (k1, k2, p1, p2, k3) [-]; zeros for an ideal pinhole.
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    rotation: np.ndarray
    translation: np.ndarray
    dist_coeffs: np.ndarray = field(default_factory=lambda: np.zeros(_DIST_LEN))

    def __post_init__(self) -> None:
        for name in ("width", "height"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise ParameterError(f"camera.{name} must be a positive integer, got {v!r}")
            object.__setattr__(self, name, int(v))
        for name in ("fx", "fy"):
            object.__setattr__(self, name, check_positive(f"camera.{name}", getattr(self, name)))
        for name in ("cx", "cy"):
            object.__setattr__(self, name, check_finite(f"camera.{name}", getattr(self, name)))
        r = np.array(self.rotation, dtype=float)
        if r.shape != (3, 3) or not np.all(np.isfinite(r)):
            raise ParameterError(f"camera.rotation must be a finite 3x3 matrix, got {r.tolist()}")
        if np.max(np.abs(r @ r.T - np.eye(3))) > 1e-6 or np.linalg.det(r) < 0:
            raise ParameterError("camera.rotation must be a proper rotation (R R^T = I, "
                                 f"det R = +1), got {r.tolist()}")
        t = np.array(self.translation, dtype=float).reshape(-1)
        if t.shape != (3,) or not np.all(np.isfinite(t)):
            raise ParameterError(f"camera.translation must be a finite 3-vector, got {t}")
        d = np.array(self.dist_coeffs, dtype=float).reshape(-1)
        if d.size > _DIST_LEN or not np.all(np.isfinite(d)):
            raise ParameterError("camera.dist_coeffs must be at most 5 finite numbers "
                                 f"(k1, k2, p1, p2, k3), got {d.tolist()}")
        d = np.concatenate([d, np.zeros(_DIST_LEN - d.size)])
        for name, a in (("rotation", r), ("translation", t), ("dist_coeffs", d)):
            a.setflags(write=False)
            object.__setattr__(self, name, a)

    # -- basic properties --------------------------------------------------------
    @property
    def camera_matrix(self) -> np.ndarray:
        """Intrinsic matrix K [px], shape (3, 3)."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def centre_world(self) -> np.ndarray:
        """Camera centre C = -R^T t in the world frame [m]."""
        return -self.rotation.T @ self.translation

    @property
    def optical_axis(self) -> np.ndarray:
        """Unit viewing direction (the camera's +z) in the world frame."""
        return self.rotation[2].copy()

    @property
    def has_distortion(self) -> bool:
        """True when any distortion coefficient is non-zero."""
        return bool(np.any(self.dist_coeffs != 0.0))

    @property
    def image_size(self) -> tuple[int, int]:
        """(width, height) [px], the order OpenCV uses."""
        return self.width, self.height

    # -- distortion on normalised coordinates -----------------------------------
    def distort(self, xy: np.ndarray) -> np.ndarray:
        """Apply the distortion model to normalised coordinates, shape (..., 2)."""
        xy = _as_points(xy, 2, "xy")
        if not self.has_distortion:
            return xy.copy()
        return np.stack(self._lens(xy[..., 0], xy[..., 1])[:2], axis=-1)

    def _lens(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, ...]:
        # OpenCV's model: distorted (x_d, y_d), and r^2 and the radial factor.
        k1, k2, p1, p2, k3 = self.dist_coeffs
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        return xd, yd, r2, radial

    def undistort(self, xy_d: np.ndarray, iterations: int = 20) -> np.ndarray:
        """Invert :meth:`distort` by Newton's method (normalised coordinates, (..., 2)).

        Converges quadratically for the moderate distortions of real lenses; the
        residual is below 1e-12 (1e-9 px) after a few steps.
        """
        xy_d = _as_points(xy_d, 2, "xy_d")
        if not self.has_distortion:
            return xy_d.copy()
        k1, k2, p1, p2, k3 = self.dist_coeffs
        x, y = xy_d[..., 0].copy(), xy_d[..., 1].copy()
        for _ in range(iterations):
            xd, yd, r2, radial = self._lens(x, y)
            drad = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)  # d radial / d r2
            fx_, fy_ = xd - xy_d[..., 0], yd - xy_d[..., 1]
            a = radial + 2.0 * x * x * drad + 2.0 * p1 * y + 6.0 * p2 * x
            b = 2.0 * x * y * drad + 2.0 * p1 * x + 2.0 * p2 * y
            d = radial + 2.0 * y * y * drad + 6.0 * p1 * y + 2.0 * p2 * x
            det = a * d - b * b
            dx = (d * fx_ - b * fy_) / det
            dy = (a * fy_ - b * fx_) / det
            x -= dx
            y -= dy
            if np.all(np.abs(dx) + np.abs(dy) < 1e-14):
                break
        return np.stack([x, y], axis=-1)

    def pixels_to_normalised(self, pixels: np.ndarray) -> np.ndarray:
        """Undistorted normalised coordinates (x, y) of pixels (..., 2)."""
        return self.undistort(self.pixels_to_normalised_ideal(_as_points(pixels, 2, "pixels")))

    def normalised_to_pixels(self, xy: np.ndarray, distorted: bool = True) -> np.ndarray:
        """Pixels of normalised coordinates (..., 2), through the distortion if ``distorted``."""
        xy = self.distort(xy) if distorted else _as_points(xy, 2, "xy")
        return np.stack([self.fx * xy[..., 0] + self.cx, self.fy * xy[..., 1] + self.cy], -1)

    def undistort_pixels(self, pixels: np.ndarray) -> np.ndarray:
        """Pixels an ideal pinhole camera (same K, no distortion) would see, (..., 2)."""
        return self.normalised_to_pixels(self.pixels_to_normalised(pixels), distorted=False)

    # -- projection and rays ----------------------------------------------------------
    def to_camera(self, points_world: np.ndarray) -> np.ndarray:
        """Camera coordinates R X + t [m] of world points (..., 3)."""
        p = _as_points(points_world, 3, "points_world")
        return p @ self.rotation.T + self.translation

    def project(self, points_world: np.ndarray) -> np.ndarray:
        """Pixels (u, v) of world points [m], shape (..., 3) -> (..., 2).

        Points on or behind the camera's principal plane (z_c <= 0) give NaN.
        """
        pc = self.to_camera(points_world)
        z = pc[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            zi = np.where(z > 0.0, 1.0 / np.where(z > 0.0, z, 1.0), np.nan)
        xy = pc[..., :2] * zi[..., None]
        return self.normalised_to_pixels(xy)

    def rays(self, pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Back-project pixels (..., 2) to rays in the world frame.

        Returns
        -------
        origin : ndarray, shape (3,)
            The camera centre [m].
        directions : ndarray, shape (..., 3)
            Unit directions of the rays through the pixels.
        """
        return self.rays_normalised(self.pixels_to_normalised(pixels))

    def rays_normalised(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Rays through undistorted normalised coordinates (..., 2); see :meth:`rays`."""
        xy = _as_points(xy, 2, "xy")
        dc = np.concatenate([xy, np.ones(xy.shape[:-1] + (1,))], axis=-1)
        dw = dc @ self.rotation  # R^T d for row vectors
        dw /= np.linalg.norm(dw, axis=-1, keepdims=True)
        return self.centre_world, dw

    def pixel_rays(self) -> np.ndarray:
        """Unit world directions through every pixel centre, shape (H, W, 3), cached."""
        cached = self.__dict__.get("_pixel_rays")
        if cached is None:
            jj, ii = np.meshgrid(np.arange(self.width, dtype=float),
                                 np.arange(self.height, dtype=float))
            _, cached = self.rays(np.stack([jj, ii], axis=-1))
            cached = np.ascontiguousarray(cached)
            cached.setflags(write=False)
            object.__setattr__(self, "_pixel_rays", cached)
        return cached

    def in_image(self, pixels: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """True for pixels (..., 2) inside the image, ``margin`` px from its border."""
        p = _as_points(pixels, 2, "pixels")
        u, v = p[..., 0], p[..., 1]
        with np.errstate(invalid="ignore"):
            return ((u >= -0.5 + margin) & (u <= self.width - 0.5 - margin)
                    & (v >= -0.5 + margin) & (v <= self.height - 0.5 - margin))

    # -- spheres -------------------------------------------------------------------
    def silhouette(self, centres_world: np.ndarray, radius: np.ndarray | float,
                   ideal: bool = False) -> SphereSilhouette:
        """Exact silhouettes of spheres: ellipses in the ideal (undistorted) image.

        With lens distortion and ``ideal=False`` the returned centres are the
        area centroids of the *distorted* silhouettes (what a detector measures
        in the camera's image); axes, angles and extents stay those of the ideal
        ellipse.

        The cone from the camera centre tangent to a sphere of centre p (camera
        frame, |p| = D) and radius r is (X . p)^2 = |X|^2 (D^2 - r^2); on the
        normalised image plane X = (x, y, 1) this is the conic
        x^T (p p^T - (D^2 - r^2) I) x = 0, mapped to pixels by K.

        Parameters
        ----------
        centres_world : ndarray, shape (N, 3)
            Sphere centres [m].
        radius : float or ndarray, shape (N,)
            Sphere radii [m].
        ideal : bool
            Return the ideal-image centres even when the camera has distortion.
        """
        p = np.atleast_2d(self.to_camera(centres_world))
        n = p.shape[0]
        r = np.broadcast_to(np.asarray(radius, dtype=float), (n,))
        # Spheres entirely in front of the camera (an ellipse) and their conics on the
        # normalised plane, positive inside.
        k = np.einsum("ij,ij->i", p, p) - r * r
        ok = (p[:, 2] > r) & (k > 0.0)
        q = np.einsum("ni,nj->nij", p, p) - k[:, None, None] * np.eye(3)
        s = np.array([[1.0 / self.fx, 0.0, -self.cx / self.fx],
                      [0.0, 1.0 / self.fy, -self.cy / self.fy], [0.0, 0.0, 1.0]])
        qp = np.einsum("ji,njk,kl->nil", s, q, s)
        m = qp[:, :2, :2]
        g = qp[:, :2, 2]
        a, b, c = m[:, 0, 0], m[:, 0, 1], m[:, 1, 1]
        det = a * c - b * b
        with np.errstate(divide="ignore", invalid="ignore"):
            cu = -(c * g[:, 0] - b * g[:, 1]) / det
            cv = -(a * g[:, 1] - b * g[:, 0]) / det
            fc = qp[:, 2, 2] + g[:, 0] * cu + g[:, 1] * cv  # conic value at the centre
            half = 0.5 * (a + c)
            root = np.sqrt((0.5 * (a - c)) ** 2 + b * b)
            lam_small, lam_large = half + root, half - root  # both < 0; |lam_small| smaller
            major = np.sqrt(-fc / lam_small)
            minor = np.sqrt(-fc / lam_large)
            # Eigenvector of the larger (less negative) eigenvalue: the major axis.
            ang = 0.5 * np.arctan2(2.0 * b, a - c)
            hu = np.sqrt(-fc * c / det)
            hv = np.sqrt(-fc * a / det)
        centres = np.stack([cu, cv], axis=-1)
        axes = np.stack([major, minor], axis=-1)
        ext = np.stack([hu, hv], axis=-1)
        for a in (centres, axes, ext):
            a[~ok] = np.nan
        ang = np.where(ok, np.mod(ang, np.pi), np.nan)
        if self.has_distortion and not ideal:
            centres = self._distorted_centroids(centres, axes, ang)
        return SphereSilhouette(centres, axes, ang, ext)

    def _distorted_centroids(self, centres: np.ndarray, axes: np.ndarray, ang: np.ndarray,
                             n: int = 128) -> np.ndarray:
        # Area centroid (shoelace formula) of the ideal ellipse's boundary mapped through
        # the lens; the 128-gon's error is O((2 pi / n)^2) of the distortion's asymmetry
        # over the ball, far below 1e-3 px.
        t = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
        ca, sa = np.cos(ang)[:, None], np.sin(ang)[:, None]
        ex, ey = axes[:, :1] * np.cos(t), axes[:, 1:] * np.sin(t)
        ring = np.stack([centres[:, :1] + ex * ca - ey * sa,
                         centres[:, 1:] + ex * sa + ey * ca], axis=-1)
        q = self.normalised_to_pixels(self.pixels_to_normalised_ideal(ring))
        x, y = q[..., 0], q[..., 1]
        x1, y1 = np.roll(x, -1, axis=1), np.roll(y, -1, axis=1)
        cr = x * y1 - x1 * y
        area = 0.5 * cr.sum(axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            cx = ((x + x1) * cr).sum(axis=1) / (6.0 * area)
            cy = ((y + y1) * cr).sum(axis=1) / (6.0 * area)
        return np.stack([cx, cy], axis=-1)

    def pixels_to_normalised_ideal(self, ideal_pixels: np.ndarray) -> np.ndarray:
        """Normalised coordinates of *ideal* (undistorted) pixels, shape (..., 2)."""
        p = _as_points(ideal_pixels, 2, "ideal_pixels")
        return np.stack([(p[..., 0] - self.cx) / self.fx, (p[..., 1] - self.cy) / self.fy], -1)

    # -- serialisation -----------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """JSON-ready description (SI units, pixels); ``from_dict`` inverts it."""
        return {"model": "pinhole", "width": self.width, "height": self.height,
                "fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy,
                "rotation": self.rotation.tolist(), "translation": self.translation.tolist(),
                "dist_coeffs": self.dist_coeffs.tolist(),
                "centre_world": self.centre_world.tolist()}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> PinholeCamera:
        """Rebuild a camera from :meth:`to_dict` output (extra keys are ignored)."""
        if not isinstance(d, dict):
            raise ParameterError(f"camera description must be a dict, got {type(d).__name__}")
        if d.get("model", "pinhole") != "pinhole":
            raise ParameterError(f"camera model must be 'pinhole', got {d.get('model')!r}")
        need = ("width", "height", "fx", "fy", "cx", "cy", "rotation", "translation")
        missing = [k for k in need if k not in d]
        if missing:
            raise ParameterError(f"camera description lacks {', '.join(missing)}")
        return cls(width=d["width"], height=d["height"], fx=d["fx"], fy=d["fy"], cx=d["cx"],
                   cy=d["cy"], rotation=np.asarray(d["rotation"], dtype=float),
                   translation=np.asarray(d["translation"], dtype=float),
                   dist_coeffs=np.asarray(d.get("dist_coeffs", np.zeros(_DIST_LEN)), float))

    # -- constructors ---------------------------------------------------------------
    @classmethod
    def overhead(cls, height_m: float = 0.40, width: int = 640, height: int = 480,
                 view_radius_m: float = 0.115, yaw_deg: float = 0.0,
                 dist_coeffs: np.ndarray | None = None) -> PinholeCamera:
        """A camera ``height_m`` above the flat top face, on the axis, looking straight down.

        The focal length makes a disc of ``view_radius_m`` on the plane z = 0
        just fill the shorter image side: f = (min(W, H)/2) height_m / view_radius_m
        (834.8 px for the defaults; the whole surface, r_build = 103 mm, is in
        view).  The principal point is the image centre ((W-1)/2, (H-1)/2).  With
        ``yaw_deg = 0`` world +x points right in the image and world +y up.
        """
        hm = check_positive("height_m", height_m)
        vr = check_positive("view_radius_m", view_radius_m)
        yaw = math.radians(check_finite("yaw_deg", yaw_deg))
        f = 0.5 * min(int(width), int(height)) * hm / vr
        up = (-math.sin(yaw), math.cos(yaw), 0.0)
        return cls.look_at((0.0, 0.0, hm), (0.0, 0.0, 0.0), up, width, height, f,
                           dist_coeffs=dist_coeffs)

    @classmethod
    def look_at(cls, eye: np.ndarray | tuple[float, float, float],
                target: np.ndarray | tuple[float, float, float],
                up: np.ndarray | tuple[float, float, float] = (0.0, 1.0, 0.0),
                width: int = 640, height: int = 480, fx: float = 834.7826086956521,
                fy: float | None = None, cx: float | None = None, cy: float | None = None,
                dist_coeffs: np.ndarray | None = None) -> PinholeCamera:
        """A camera at ``eye`` [m] looking at ``target`` [m], ``up`` pointing up in the image.

        The principal point defaults to the image centre and ``fy`` to ``fx``
        (square pixels); the default ``fx`` is that of :meth:`overhead`.
        """
        eye_v = np.asarray(eye, dtype=float).reshape(3)
        fwd = _unit(np.asarray(target, dtype=float).reshape(3) - eye_v, "target - eye")
        up_v = _unit(up, "up")
        right = np.cross(fwd, up_v)
        if np.linalg.norm(right) < 1e-9:
            raise ParameterError(f"up = {up_v.tolist()} is parallel to the viewing direction")
        right /= np.linalg.norm(right)
        down = np.cross(fwd, right)
        rot = np.stack([right, down, fwd])
        w, h = int(width), int(height)
        return cls(width=w, height=h, fx=fx, fy=fx if fy is None else fy,
                   cx=(w - 1) / 2.0 if cx is None else cx,
                   cy=(h - 1) / 2.0 if cy is None else cy, rotation=rot,
                   translation=-rot @ eye_v,
                   dist_coeffs=np.zeros(_DIST_LEN) if dist_coeffs is None else dist_coeffs)

    def with_distortion(self, dist_coeffs: np.ndarray) -> PinholeCamera:
        """The same camera with other distortion coefficients."""
        return replace(self, dist_coeffs=dist_coeffs)
