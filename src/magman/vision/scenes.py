"""Random valid scenes for the renderer: balls resting apart on the bowl, random poses and speeds.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence

import numpy as np

from magman.params import ParameterError, SurfaceParams, check_positive
from magman.surface import Bowl
from magman.vision.appearance import BallLook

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


__all__ = ["quat_to_matrix", "random_quaternions", "sample_scenes"]
