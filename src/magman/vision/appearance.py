"""How the rendered scene looks: the balls' paint and spots, the light and the materials.

Parameters only (frozen dataclasses); :mod:`magman.vision.render` draws them.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from magman.params import ParameterError, check_positive
from magman.vision.colour import PAINTS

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


__all__ = ["BALL_COLOURS", "BallLook", "Lighting", "default_looks"]
