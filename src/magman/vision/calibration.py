"""Camera calibration: the thesis's homography and a full camera model, as JSON.

* :func:`fit_homography` -- the projective map from the image to one plane
  (``cv2.findHomography``, least squares over all point pairs).  The thesis's
  vision system maps to the plane of ball centres on the flat region
  (z = r_b): exact there, several millimetres off on the slopes (Eq. 4.3-4.4).
* :func:`calibrate_camera` -- intrinsics and pose from markers
  (``cv2.solvePnP`` with a known camera matrix, or ``cv2.calibrateCamera``
  refining the focal length, and optionally distortion, from a
  non-coplanar marker set), for exact ray casting with
  :func:`magman.vision.correction.pixel_to_world`.
* :func:`calibrate_from_markers` -- both at once, as a :class:`Calibration`
  (camera + the homography it implies for the ball-centre plane), the object
  :func:`save_calibration` / :func:`load_calibration` store as JSON.

Markers: :func:`marker_points` puts one over each coil centre on the flat top
face (z = 0; for the 4x4 array they span rho <= 53 mm = R, the flat region),
:func:`ring_marker_points` a ring on the slope's top face, whose height
(~6.8 mm at rho = 90 mm) separates focal length from distance.  A single view
of coplanar markers cannot do that: for a camera looking straight down at a
plane only f/Z is observable.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from magman.outputs import write_atomic
from magman.params import CoilArrayParams, ParameterError, SurfaceParams, check_positive
from magman.vision.pinhole import PinholeCamera

_FORMAT = "magman-vision-calibration"
_VERSION = 1


def _points(a: np.ndarray, dim: int, name: str, min_n: int = 1) -> np.ndarray:
    p = np.asarray(a, dtype=float)
    if p.ndim != 2 or p.shape[1] != dim:
        raise ParameterError(f"{name} must have shape (N, {dim}), got {p.shape}")
    if p.shape[0] < min_n:
        raise ParameterError(f"{name} needs at least {min_n} points, got {p.shape[0]}")
    if not np.all(np.isfinite(p)):
        raise ParameterError(f"{name} must be finite")
    return np.ascontiguousarray(p)


# -- homography ---------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class Homography:
    """A projective map from image pixels to platform coordinates on one plane.

    Attributes
    ----------
    matrix : ndarray, shape (3, 3)
        H with (x, y, 1) ~ H (u, v, 1): pixels -> platform xy [m].
    plane_z_m : float
        Height of the plane in the world frame [m] (r_b for the ball-centre
        plane); NaN if unknown.
    rms_m : float
        RMS residual of the fit in the plane [m]; NaN if not fitted.
    """

    matrix: np.ndarray
    plane_z_m: float = math.nan
    rms_m: float = math.nan

    def __post_init__(self) -> None:
        h = np.array(self.matrix, dtype=float)
        if h.shape != (3, 3) or not np.all(np.isfinite(h)) or abs(np.linalg.det(h)) < 1e-300:
            raise ParameterError(f"homography matrix must be a finite invertible 3x3, got {h}")
        h = h / h[2, 2] if h[2, 2] != 0 else h
        h.setflags(write=False)
        object.__setattr__(self, "matrix", h)

    def apply(self, pixels: np.ndarray) -> np.ndarray:
        """Platform (x, y) [m] of pixels (..., 2)."""
        return _apply(self.matrix, pixels)

    def inverse_apply(self, xy: np.ndarray) -> np.ndarray:
        """Pixels of platform points (..., 2) [m] on the plane."""
        return _apply(np.linalg.inv(self.matrix), xy)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return {"matrix": self.matrix.tolist(),
                "plane_z_m": None if math.isnan(self.plane_z_m) else self.plane_z_m,
                "rms_m": None if math.isnan(self.rms_m) else self.rms_m}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Homography:
        """Inverse of :meth:`to_dict`."""
        if not isinstance(d, dict) or "matrix" not in d:
            raise ParameterError("homography description lacks 'matrix'")
        pz, rms = d.get("plane_z_m"), d.get("rms_m")
        return cls(np.asarray(d["matrix"], dtype=float),
                   math.nan if pz is None else float(pz), math.nan if rms is None else float(rms))


def _apply(h: np.ndarray, p: np.ndarray) -> np.ndarray:
    p = np.asarray(p, dtype=float)
    if p.shape[-1:] != (2,):
        raise ParameterError(f"points must have shape (..., 2), got {p.shape}")
    w = p[..., 0, None] * h[2, 0] + p[..., 1, None] * h[2, 1] + h[2, 2]
    x = p[..., 0, None] * h[:2, 0] + p[..., 1, None] * h[:2, 1] + h[:2, 2]
    return x / w


def fit_homography(image_points: np.ndarray, platform_points: np.ndarray,
                   plane_z_m: float = math.nan) -> Homography:
    """Least-squares homography from >= 4 pixel / platform-point pairs (``cv2.findHomography``).

    Parameters
    ----------
    image_points : ndarray, shape (N, 2)
        Pixels (u, v).
    platform_points : ndarray, shape (N, 2)
        The same points' platform (x, y) [m], all on one plane.
    plane_z_m : float
        That plane's height [m], stored for reference.
    """
    import cv2
    img = _points(image_points, 2, "image_points", 4)
    plat = _points(platform_points, 2, "platform_points", 4)
    if img.shape[0] != plat.shape[0]:
        raise ParameterError(f"got {img.shape[0]} image points but {plat.shape[0]} "
                             "platform points")
    h, _ = cv2.findHomography(img, plat, 0)
    if h is None:
        raise ParameterError("homography fit failed: the points are degenerate "
                             "(collinear or repeated)")
    res = _apply(h, img) - plat
    return Homography(h, float(plane_z_m), float(np.sqrt(np.mean(np.sum(res**2, axis=1)))))


def homography_from_camera(camera: PinholeCamera, plane_z_m: float) -> Homography:
    """The exact homography of an (undistorted) camera for the plane z = ``plane_z_m``.

    For X = (x, y, z_p): (u, v, 1) ~ K [r1, r2, z_p r3 + t] (x, y, 1); the
    returned map is its inverse.  Lens distortion is ignored (it is not projective).
    """
    r = camera.rotation
    m = camera.camera_matrix @ np.column_stack([r[:, 0], r[:, 1],
                                                plane_z_m * r[:, 2] + camera.translation])
    return Homography(np.linalg.inv(m), float(plane_z_m))


# -- markers ------------------------------------------------------------------------------

def marker_points(coils: CoilArrayParams | None = None, z_m: float = 0.0) -> np.ndarray:
    """Markers over the coil centres, (K, 3) [m], row-major as ``coilfield.coil_positions``.

    ``z_m = 0`` puts them on the flat top face; ``z_m = r_b`` gives the centres
    of a ball placed on each coil (the points the thesis's homography maps to).
    The corner coils of the 4x4 array lie 0.03 mm beyond R, where the face is
    5 nm higher: flat to any purpose.
    """
    from magman.coilfield import coil_positions
    xy = coil_positions(CoilArrayParams() if coils is None else coils)
    return np.column_stack([xy, np.full(xy.shape[0], float(z_m))])


def ring_marker_points(surface: SurfaceParams | None = None, rho_m: float = 0.09,
                       n: int = 8, phase_rad: float = math.pi / 8) -> np.ndarray:
    """``n`` markers on the printed top face at radius ``rho_m``, (n, 3) [m]."""
    from magman.surface import Bowl
    phys = Bowl(SurfaceParams() if surface is None else surface).physical
    rho = check_positive("rho_m", rho_m)
    if rho > phys.rho_max:
        raise ParameterError(f"rho_m = {rho} m lies outside the surface (r_build = "
                             f"{phys.rho_max} m)")
    a = phase_rad + 2.0 * np.pi * np.arange(int(n)) / int(n)
    x, y = rho * np.cos(a), rho * np.sin(a)
    return np.column_stack([x, y, phys.height(x, y)])


def default_markers(coils: CoilArrayParams | None = None,
                    surface: SurfaceParams | None = None) -> np.ndarray:
    """The default marker set: the coil markers (flat top face) then 8 on the slope ring."""
    return np.concatenate([marker_points(coils), ring_marker_points(surface)])


def observe_markers(camera: PinholeCamera, world_points: np.ndarray, noise_px: float = 0.0,
                    seed: int = 0) -> np.ndarray:
    """Simulated marker detections: projections plus Gaussian noise, ``noise_px`` [px] per axis."""
    w = _points(world_points, 3, "world_points")
    check_positive("noise_px", noise_px, allow_zero=True)
    p = camera.project(w)
    if noise_px > 0:
        p = p + np.random.default_rng(seed).normal(0.0, noise_px, p.shape)
    return p


# -- full camera --------------------------------------------------------------------------

def _coplanar(w: np.ndarray, tol: float = 1e-6) -> bool:
    c = w - w.mean(axis=0)
    return bool(np.linalg.svd(c, compute_uv=False)[-1] < tol * max(1.0, np.abs(c).max()))


def calibrate_camera(image_points: np.ndarray, world_points: np.ndarray,
                     image_size: tuple[int, int],
                     camera_matrix_guess: np.ndarray | None = None,
                     dist_coeffs: np.ndarray | None = None,
                     estimate_intrinsics: bool = False,
                     estimate_distortion: bool = False) -> PinholeCamera:
    """Camera pose (and optionally focal length / distortion) from marker correspondences.

    Parameters
    ----------
    image_points : ndarray, shape (N, 2)
        Detected markers [px].
    world_points : ndarray, shape (N, 3)
        Their world positions [m].
    image_size : (int, int)
        (width, height) [px].
    camera_matrix_guess : ndarray, shape (3, 3), optional
        Known or initial K.  Without it the principal point is the image centre
        and f is estimated from non-coplanar markers (``estimate_intrinsics``
        is then implied).
    dist_coeffs : ndarray, optional
        Known distortion (k1, k2, p1, p2, k3); zeros by default.
    estimate_intrinsics : bool
        Refine a common focal length fx = fy (principal point fixed) with
        ``cv2.calibrateCamera``; needs markers off one plane.
    estimate_distortion : bool
        Also estimate k1, k2 (with intrinsics).

    Returns
    -------
    PinholeCamera
    """
    import cv2
    img = _points(image_points, 2, "image_points", 6)
    w = _points(world_points, 3, "world_points", 6)
    if img.shape[0] != w.shape[0]:
        raise ParameterError(f"got {img.shape[0]} image points but {w.shape[0]} world points")
    width, height = (int(image_size[0]), int(image_size[1]))
    dist = np.zeros(5) if dist_coeffs is None else np.asarray(dist_coeffs, float).reshape(-1)
    if dist.size > 5:
        raise ParameterError(f"dist_coeffs holds at most 5 values (k1, k2, p1, p2, k3), "
                             f"got {dist.size}")
    dist = np.concatenate([dist, np.zeros(5 - dist.size)])
    k = None if camera_matrix_guess is None else np.asarray(camera_matrix_guess, dtype=float)
    if k is not None and k.shape != (3, 3):
        raise ParameterError(f"camera_matrix_guess must be 3x3, got {k.shape}")
    estimate_intrinsics = estimate_intrinsics or estimate_distortion or k is None
    if estimate_intrinsics and _coplanar(w):
        raise ParameterError(
            "one view of coplanar markers cannot separate focal length from distance; "
            "give the camera matrix (--camera-matrix; camera_matrix_guess in Python) or add "
            "markers off the plane (the 8 slope markers)")
    if estimate_intrinsics:
        if k is None:
            k = _initial_camera_matrix(img, w, width, height)
        flags = (cv2.CALIB_USE_INTRINSIC_GUESS | cv2.CALIB_FIX_PRINCIPAL_POINT
                 | cv2.CALIB_FIX_ASPECT_RATIO | cv2.CALIB_ZERO_TANGENT_DIST | cv2.CALIB_FIX_K3)
        if not estimate_distortion:
            flags |= cv2.CALIB_FIX_K1 | cv2.CALIB_FIX_K2
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-15)
        _, k, dist_out, rvecs, tvecs = cv2.calibrateCamera(
            [w.astype(np.float32)], [img.astype(np.float32)], (width, height), k.copy(),
            dist.copy(), flags=flags, criteria=crit)
        # calibrateCamera works in float32 points; polish the pose in double precision.
        dist = np.asarray(dist_out, dtype=float).reshape(-1)[:5]
        ok, rvec, tvec = cv2.solvePnP(w, img, k, dist, rvecs[0], tvecs[0],
                                      useExtrinsicGuess=True, flags=cv2.SOLVEPNP_ITERATIVE)
    else:
        # coplanar markers (the 16 over the coils): IPPE, the planar solver, starts the pose
        start = cv2.SOLVEPNP_IPPE if _coplanar(w) else cv2.SOLVEPNP_ITERATIVE
        ok, rvec, tvec = cv2.solvePnP(w, img, k, dist, flags=start)
        if ok:
            ok, rvec, tvec = cv2.solvePnP(w, img, k, dist, rvec, tvec, useExtrinsicGuess=True,
                                          flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok:
        raise ParameterError("camera pose estimation failed (degenerate marker layout?)")
    rot, _ = cv2.Rodrigues(rvec)
    return PinholeCamera(width=width, height=height, fx=float(k[0, 0]), fy=float(k[1, 1]),
                         cx=float(k[0, 2]), cy=float(k[1, 2]), rotation=rot,
                         translation=np.asarray(tvec, float).reshape(3), dist_coeffs=dist)


def _initial_camera_matrix(img: np.ndarray, w: np.ndarray, width: int, height: int
                           ) -> np.ndarray:
    # Focal guess from the DLT of the non-coplanar points (principal point at the
    # image centre); a fixed guess of the image width is the fallback.
    cx, cy = (width - 1) / 2.0, (height - 1) / 2.0
    rows = []
    for (x, y, z), (u, v) in zip(w, img, strict=True):
        rows.append([x, y, z, 1, 0, 0, 0, 0, -u * x, -u * y, -u * z, -u])
        rows.append([0, 0, 0, 0, x, y, z, 1, -v * x, -v * y, -v * z, -v])
    p = np.linalg.svd(np.asarray(rows))[2][-1].reshape(3, 4)
    m = p[:, :3]
    m = m / np.linalg.norm(m[2])
    q = m @ m.T  # = K K^T for the normalised DLT
    fx2 = q[0, 0] - q[0, 2] ** 2
    fy2 = q[1, 1] - q[1, 2] ** 2
    f = math.sqrt(0.5 * (fx2 + fy2)) if fx2 > 0 and fy2 > 0 else float(width)
    return np.array([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]])


def reprojection_rms(camera: PinholeCamera, image_points: np.ndarray,
                     world_points: np.ndarray) -> float:
    """RMS distance between detected and projected markers [px]."""
    img = _points(image_points, 2, "image_points")
    d = camera.project(_points(world_points, 3, "world_points")) - img
    return float(np.sqrt(np.mean(np.sum(d**2, axis=1))))


# -- calibration record -------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class Calibration:
    """What :func:`save_calibration` stores: a camera and/or a homography.

    Attributes
    ----------
    camera : PinholeCamera or None
        Full camera model, for :func:`magman.vision.correction.pixel_to_world`.
    homography : Homography or None
        Image -> plane map (the thesis's pipeline).
    ball_radius_m : float or None
        r_b the homography's plane refers to [m].
    rms_px : float
        Marker reprojection RMS [px]; NaN if unknown.
    info : dict
        Free-form metadata (JSON-serialisable).
    """

    camera: PinholeCamera | None = None
    homography: Homography | None = None
    ball_radius_m: float | None = None
    rms_px: float = math.nan
    info: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form, tagged with format and version."""
        return {"format": _FORMAT, "version": _VERSION,
                "camera": None if self.camera is None else self.camera.to_dict(),
                "homography": None if self.homography is None else self.homography.to_dict(),
                "ball_radius_m": self.ball_radius_m,
                "rms_px": None if math.isnan(self.rms_px) else self.rms_px, "info": self.info}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Calibration:
        """Inverse of :meth:`to_dict`; also accepts a bare camera or homography dict."""
        if not isinstance(d, dict):
            raise ParameterError(f"calibration must be a JSON object, got {type(d).__name__}")
        if d.get("format") != _FORMAT:
            if "matrix" in d:
                return cls(homography=Homography.from_dict(d))
            if "fx" in d:
                return cls(camera=PinholeCamera.from_dict(d))
            raise ParameterError(f"not a {_FORMAT} file (format = {d.get('format')!r})")
        if int(d.get("version", 0)) > _VERSION:
            raise ParameterError(f"calibration version {d.get('version')} is newer than "
                                 f"this reader ({_VERSION})")
        cam, hom, rms = d.get("camera"), d.get("homography"), d.get("rms_px")
        return cls(camera=None if cam is None else PinholeCamera.from_dict(cam),
                   homography=None if hom is None else Homography.from_dict(hom),
                   ball_radius_m=d.get("ball_radius_m"),
                   rms_px=math.nan if rms is None else float(rms), info=dict(d.get("info", {})))


def save_calibration(path: str | Path, obj: Calibration | PinholeCamera | Homography) -> Path:
    """Write a calibration (or a bare camera / homography) as JSON; returns the path."""
    if isinstance(obj, PinholeCamera):
        obj = Calibration(camera=obj)
    elif isinstance(obj, Homography):
        obj = Calibration(homography=obj)
    elif not isinstance(obj, Calibration):
        raise ParameterError(f"cannot save a {type(obj).__name__} as a calibration")
    return write_atomic(Path(path), json.dumps(obj.to_dict(), indent=1))


def load_calibration(path: str | Path) -> Calibration:
    """Read a file written by :func:`save_calibration`."""
    p = Path(path)
    try:
        d = json.loads(p.read_text())
    except json.JSONDecodeError as exc:
        raise ParameterError(f"{p}: not valid JSON ({exc.msg}, line {exc.lineno})") from None
    return Calibration.from_dict(d)


MARKER_ORDER = ("row by row, the rows from the image's bottom edge up and each row from left "
                "to right, as an overhead camera with world +x to the right and +y up sees "
                "the coils (coil k = row * cols + col of coilfield.coil_positions; the first is "
                "the coil at the smallest x and y), then the 8 slope markers counter-clockwise "
                "from the one at 22.5 deg")
"""The order of plain ``u,v`` marker rows (no world points given)."""


def check_calibration(camera: PinholeCamera, image_points: np.ndarray,
                      world_points: np.ndarray, labelled: bool = True,
                      max_rms_px: float | None = None) -> float:
    """Refuse a calibration that cannot be right; return its reprojection RMS [px].

    A camera must lie above the surface, with every marker in front of it (a fit
    that puts it below has matched a mirrored image: e.g. the points listed
    column by column); its fit must be finite and within ``max_rms_px`` (default: a
    quarter of the smallest distance between two image points, since a point
    matched to the wrong marker is off by at least that distance).  For plain
    ``u,v`` rows (``labelled`` False) the order is :data:`MARKER_ORDER`; the coil
    array looks the same turned by 90 deg, so such rows are accepted only when the
    fit has world +x within 45 deg of the image's +u, as that order implies; a
    camera mounted otherwise needs labelled points (u,v,x,y,z).

    Raises
    ------
    ParameterError
        Saying which check failed, with the figure.
    """
    img = _points(image_points, 2, "image_points")
    w = _points(world_points, 3, "world_points")
    rms = reprojection_rms(camera, img, w)
    order = "" if labelled else f"; plain u,v rows must be in the order: {MARKER_ORDER}"
    if not math.isfinite(rms):
        raise ParameterError(f"the marker fit failed (reprojection RMS {rms} px): the image "
                             f"points do not match the markers in the order given{order}")
    if max_rms_px is None:
        from scipy.spatial.distance import pdist
        max_rms_px = 0.25 * float(pdist(img).min(initial=np.inf))
    if rms > max_rms_px:
        raise ParameterError(f"reprojection RMS {rms:.2f} px exceeds {max_rms_px:.2f} px: the "
                             f"image points do not match the markers in the order given{order}")
    centre = camera.centre_world
    top = float(w[:, 2].max())
    if centre[2] <= top:
        raise ParameterError(f"the fit puts the camera {top - centre[2]:.3f} m below the "
                             f"surface: the image points are mirrored against the markers "
                             f"(e.g. listed column by column){order}")
    depth = (w @ camera.rotation.T + camera.translation)[:, 2]
    if np.any(depth <= 0):
        raise ParameterError("the fit puts markers behind the camera: the image points do "
                             f"not match the markers{order}")
    if not labelled:
        ux = camera.rotation[0]  # the image's +u direction in the world
        ang = math.degrees(math.atan2(ux[1], ux[0]))
        if abs(ang) > 45.0:
            raise ParameterError(f"the fit turns the coil array by {ang:.0f} deg (world +x at "
                                 f"{ang:.0f} deg from the image's +u); plain u,v rows must be "
                                 f"in the order: {MARKER_ORDER}; for a camera mounted turned, "
                                 "give labelled rows u,v,x,y,z")
    return rms


def calibrate_from_markers(image_points: np.ndarray, world_points: np.ndarray | None = None,
                           image_size: tuple[int, int] = (640, 480),
                           camera_matrix_guess: np.ndarray | None = None,
                           ball_radius: float = 0.015, estimate_intrinsics: bool = False,
                           estimate_distortion: bool = False,
                           coils: CoilArrayParams | None = None,
                           surface: SurfaceParams | None = None,
                           max_rms_px: float | None = None) -> Calibration:
    """Calibrate the camera from markers and derive the ball-centre-plane homography.

    The result is checked (:func:`check_calibration`): a camera below the surface, a
    non-finite or too large fit, and plain image points (no ``world_points``) whose
    fit turns the coil array against :data:`MARKER_ORDER` are refused.

    Parameters
    ----------
    image_points : ndarray, shape (N, 2)
        Detected markers [px], in the order of ``world_points``.
    world_points : ndarray, shape (N, 3), optional
        Marker positions [m]; by default :func:`default_marker_set` for the
        number of image points: the 16 coil markers row-major (coplanar: needs
        ``camera_matrix_guess``), or those then 8 on the slope ring at rho = 90 mm,
        in :data:`MARKER_ORDER`.
    image_size : (int, int)
        (width, height) [px].
    camera_matrix_guess, estimate_intrinsics, estimate_distortion :
        As in :func:`calibrate_camera`.
    ball_radius : float
        r_b [m]: the homography maps to the plane z = r_b of ball centres on the
        flat region, as the thesis's vision pipeline does.
    coils, surface :
        Platform geometry for the default markers.
    max_rms_px : float, optional
        Largest reprojection RMS accepted [px] (default: see :func:`check_calibration`).

    Returns
    -------
    Calibration
    """
    rb = check_positive("ball_radius", ball_radius)
    img = _points(image_points, 2, "image_points", 4)
    w = default_marker_set(img.shape[0], coils, surface) if world_points is None \
        else world_points
    cam = calibrate_camera(image_points, w, image_size, camera_matrix_guess,
                           estimate_intrinsics=estimate_intrinsics,
                           estimate_distortion=estimate_distortion)
    rms = check_calibration(cam, img, w, labelled=world_points is not None,
                            max_rms_px=max_rms_px)
    return Calibration(camera=cam, homography=homography_from_camera(cam, rb),
                       ball_radius_m=rb, rms_px=rms,
                       info={"markers": int(np.asarray(w).shape[0])})


# -- inputs and the synthetic calibration ------------------------------------------------

def read_marker_points(path: str | Path, option: str = "--points"
                       ) -> tuple[np.ndarray, np.ndarray | None]:
    """Marker image points (N, 2) [px] and, if given, their world points (N, 3) [m].

    CSV rows ``u,v`` (the default markers, in order: 16 coil markers, or those
    and the 8 slope markers) or ``u,v,x,y,z``; a header line is skipped; or
    JSON ``{"image_points": [...], "world_points": [...]}``.
    """
    p = Path(path)
    try:
        text = p.read_text()
    except FileNotFoundError:
        raise ParameterError(f"{option} {str(path)!r}: no such file") from None
    except UnicodeDecodeError:
        raise ParameterError(f"{option} {str(path)!r}: not a text file") from None
    if p.suffix.lower() == ".json":
        try:
            d = json.loads(text)
            img = np.asarray(d["image_points"], dtype=float)
            world = np.asarray(d["world_points"], dtype=float) if d.get("world_points") \
                else None
        except (json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
            raise ParameterError(f"{option} {str(path)!r}: expected JSON with image_points "
                                 f"(and world_points): {exc}") from None
        return img, world
    rows = []
    for line in text.splitlines():
        line = line.split("#")[0].strip()
        if not line:
            continue
        try:
            rows.append([float(x) for x in line.replace(";", ",").split(",")])
        except ValueError:
            if rows:
                raise ParameterError(f"{option} {str(path)!r}: not numbers: {line!r}") from None
            continue  # a header line
    if not rows or len({len(r) for r in rows}) != 1 or len(rows[0]) not in (2, 5):
        raise ParameterError(f"{option} {str(path)!r}: expected rows of u,v or u,v,x,y,z")
    if len(rows) < 6:
        raise ParameterError(f"{option} {str(path)!r}: {len(rows)} points; a camera needs at "
                             "least 6 markers")
    a = np.asarray(rows)
    return a[:, :2], (a[:, 2:] if a.shape[1] == 5 else None)


def read_camera_matrix(spec: str, option: str = "--camera-matrix") -> np.ndarray:
    """A 3x3 camera matrix from ``"fx,fy,cx,cy"`` [px] or a JSON file.

    The file holds a 3x3 list, an object with ``camera_matrix`` (3x3), a
    camera (``fx, fy, cx, cy``) or a calibration written by :func:`save_calibration`.
    """
    parts = spec.replace(";", ",").split(",")
    if len(parts) == 4:
        try:
            fx, fy, cx, cy = (float(x) for x in parts)
        except ValueError:
            raise ParameterError(f"{option} {spec!r}: expected fx,fy,cx,cy or a JSON file") \
                from None
        k = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    else:
        p = Path(spec)
        try:
            d = json.loads(p.read_text())
        except FileNotFoundError:
            raise ParameterError(f"{option} {spec!r}: neither fx,fy,cx,cy nor a file") from None
        except (json.JSONDecodeError, UnicodeDecodeError):
            raise ParameterError(f"{option} {spec!r}: not a JSON file") from None
        if isinstance(d, dict) and "camera_matrix" in d:
            d = d["camera_matrix"]
        if isinstance(d, dict):
            try:
                cam = Calibration.from_dict(d).camera
            except ParameterError:
                cam = None
            if cam is None:
                raise ParameterError(f"{option} {spec!r}: holds no camera matrix")
            d = cam.camera_matrix.tolist()
        try:
            k = np.asarray(d, dtype=float)
        except (TypeError, ValueError):
            raise ParameterError(f"{option} {spec!r}: the camera matrix is not numbers") from None
    if k.shape != (3, 3) or not np.all(np.isfinite(k)) or k[0, 0] <= 0 or k[1, 1] <= 0 \
            or not np.allclose(k[2], [0.0, 0.0, 1.0]):
        raise ParameterError(f"{option} {spec!r}: need fx, fy > 0 and a last row 0 0 1, got "
                             f"{k.tolist()}")
    return k


def default_marker_set(n_points: int, coils: CoilArrayParams | None = None,
                       surface: SurfaceParams | None = None) -> np.ndarray:
    """The default markers for ``n_points`` image points: the 16 coil markers (coplanar) or
    those and the 8 slope markers (:func:`default_markers`)."""
    coil = marker_points(coils)
    full = default_markers(coils, surface)
    if n_points == coil.shape[0]:
        return coil
    if n_points == full.shape[0]:
        return full
    raise ParameterError(f"--points: {n_points} image points without world points; the default "
                         f"markers are {coil.shape[0]} (coils) or {full.shape[0]} (coils and "
                         "slope ring), or give u,v,x,y,z rows")


def synthetic_calibration_points(camera: PinholeCamera, ball_radius: float, seed: int = 0
                                 ) -> tuple[np.ndarray, np.ndarray]:
    """Render balls on known centres, detect them: (image points, world centres).

    Balls rest over the 16 coil centres (flat region, z = r_b) and on two rings
    of 8 points on the slope (rho = 0.92 and 0.7 of the centre's reach, up to
    ~8 mm higher), four per frame and of four colours, so that the layout is
    not coplanar and separates focal length from distance.  The detected points
    are silhouette centres; :func:`calibrate_synthetic` removes their off-axis bias.
    """
    from magman.surface import Bowl
    from magman.vision.colour import PAINTS, ColourClassifier, HueRule
    from magman.vision.pipeline import make_detector, radius_from_camera
    from magman.vision.render import BallLook, Renderer, RenderOptions

    rb = check_positive("ball_radius", ball_radius)
    cs = Bowl(SurfaceParams()).centre(rb)
    coils = marker_points(z_m=rb)
    rings = []
    for frac, phase in ((0.92, np.pi / 8), (0.7, 0.0)):
        ang = phase + np.arange(8) * np.pi / 4
        x, y = frac * cs.rho_max * np.cos(ang), frac * cs.rho_max * np.sin(ang)
        rings.append(np.column_stack([x, y, rb + cs.height(x, y)]))
    # groups of 4 far enough apart: coils of one (row, col) parity, alternate ring points
    groups = [coils[[k for k in range(16) if (k // 4) % 2 == a and (k % 4) % 2 == b]]
              for a in (0, 1) for b in (0, 1)]
    groups += [ring[i::2] for ring in rings for i in (0, 1)]
    names = ["red", "blue", "green", "yellow"]
    looks = [BallLook(radius_m=rb, rgb=PAINTS[n], spots=0) for n in names]
    rules = [HueRule.from_rgb(n, PAINTS[n], 15.0) for n in names]
    ren = Renderer(camera, options=RenderOptions(motion_blur=False))
    det = make_detector("projection", ColourClassifier(rules), [0, 1, 2, 3],
                        radius_from_camera(camera, rb))
    img, world = [], []
    for g, centres in enumerate(groups):
        fr = ren.render(centres, looks, seed=seed + g)
        for d, c in zip(det.detect(fr.image), centres, strict=True):
            if d.found:
                img.append(d.centre_px)
                world.append(c)
    return np.asarray(img), np.asarray(world)


def calibrate_synthetic(camera_height_m: float = 0.40, ball_radius: float = 0.015,
                        seed: int = 0, estimate_intrinsics: bool = False) -> Calibration:
    """Calibrate the simulated overhead camera from rendered balls (``vision calibrate
    --synthetic``): intrinsics known (as from a checkerboard) unless ``estimate_intrinsics``,
    pose from the detected balls, the silhouettes' off-axis bias removed in two rounds.
    ``info`` reports the camera centre's and the focal length's errors."""
    rb = check_positive("--ball-radius", ball_radius)
    true_cam = PinholeCamera.overhead(height_m=check_positive("--camera-height",
                                                              camera_height_m))
    img, world = synthetic_calibration_points(true_cam, rb, seed)
    if img.shape[0] < 6:
        raise ParameterError(f"only {img.shape[0]} balls were detected in the synthetic frames")
    size = (true_cam.width, true_cam.height)
    k = None if estimate_intrinsics else true_cam.camera_matrix
    cam = calibrate_camera(img, world, size, k)
    for _ in range(2):
        # detections are silhouette centres: remove their off-axis bias, recalibrate
        bias = cam.silhouette(world, rb).centres_px - cam.project(world)
        cam = calibrate_camera(img - bias, world, size, k)
    bias = cam.silhouette(world, rb).centres_px - cam.project(world)
    rms = check_calibration(cam, img - bias, world)
    info = {"source": "synthetic", "points": int(img.shape[0]),
            "intrinsics": "estimated" if estimate_intrinsics else "known",
            "true_camera_centre_m": true_cam.centre_world.tolist(),
            "camera_centre_error_m": float(np.linalg.norm(cam.centre_world
                                                          - true_cam.centre_world)),
            "focal_error_px": float(cam.fx - true_cam.fx)}
    return Calibration(camera=cam, homography=homography_from_camera(cam, rb),
                       ball_radius_m=rb, rms_px=rms, info=info)
