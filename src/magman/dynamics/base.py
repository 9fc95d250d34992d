"""The plant interface shared by the simplified and the rolling model.

State is a numpy array of shape (B, n) for B balls; each model defines its n and
the meaning of the columns, and exposes positions and velocities in a common
form.  Time integration between two control ticks (inputs held) is the model's
job (:meth:`PlantModel.advance`), with steps no longer than the physics step of
the scenario, separate from the control period.
"""

from __future__ import annotations

import importlib
import math
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field

import numba as nb
import numpy as np

from magman.coilfield import FieldModel, field_model
from magman.params import BallParams, ParameterError, PlantParams, Platform
from magman.surface import Bowl, SurfaceOfRevolution

EVENTS = {0: None, 1: "left_surface", 2: "non_finite_state"}
"""Event codes returned by the compiled integrators."""


@dataclass(frozen=True, eq=False)
class PlantSpec:
    """Everything a plant model needs, in SI units.

    Attributes
    ----------
    ball : BallParams
        Ball kind (all balls of a run are alike).
    surface : SurfaceOfRevolution
        The surface the ball *centre* moves on (offset of the printed surface).
    field : FieldModel
        The plant's coil field (the true one, which may differ from the model
        the controller uses).
    plant : PlantParams
        Friction, rolling resistance, tilt, gravity.
    physics_dt_s : float
        Largest integration step [s].
    """

    ball: BallParams
    surface: SurfaceOfRevolution
    field: FieldModel
    plant: PlantParams = field(default_factory=PlantParams)
    physics_dt_s: float = 1.0 / 1080.0

    @property
    def gravity(self) -> np.ndarray:
        """Gravity vector in the platform frame [m/s^2], shape (3,)."""
        return np.array(self.plant.gravity_vector())

    @classmethod
    def from_platform(cls, platform: Platform) -> PlantSpec:
        """The true plant of a platform: its bowl's centre surface and the mismatched field."""
        surface = Bowl(platform.surface).centre(platform.ball.radius_m)
        fm = field_model(platform.coils, platform.ball, platform.plant.coil_coefficient_factor)
        return cls(platform.ball, surface, fm, platform.plant, platform.rates.physics_dt_s)


class PlantModel(ABC):
    """A model of B balls on a surface of revolution, driven by coil weights.

    Subclasses implement a pure right-hand side ``rhs(t, x, w)`` and a compiled
    ``advance``; everything downstream (closed loop, metrics, figures) only uses
    the methods below.

    Parameters
    ----------
    spec : PlantSpec
        The physical plant.
    """

    name: str = "abstract"

    def __init__(self, spec: PlantSpec) -> None:
        self.spec = spec
        # Ball-ball collisions so far (impacts faster than 1 mm/s), for the metrics;
        # a one-element array so that compiled integrators can increment it.
        self.impacts = np.zeros(1, dtype=np.int64)

    @property
    @abstractmethod
    def state_dim(self) -> int:
        """Number of state columns per ball."""

    @abstractmethod
    def initial_state(self, positions: np.ndarray, velocities: np.ndarray,
                      spin: np.ndarray | None = None,
                      orientation: np.ndarray | None = None) -> np.ndarray:
        """State (B, n) of balls at horizontal ``positions`` (B, 2) [m] with horizontal
        ``velocities`` (B, 2) [m/s]; ``spin`` (B,) is the angular velocity about
        the surface normal [rad/s] and ``orientation`` (B, 4) a unit quaternion
        (w, x, y, z); models without them ignore them."""

    @abstractmethod
    def rhs(self, t: float, x: np.ndarray, w: np.ndarray) -> np.ndarray:
        """Time derivative of the state (B, n) with coil weights ``w`` (K,) held."""

    @abstractmethod
    def advance(self, x: np.ndarray, w: np.ndarray, t: float, dt: float
                ) -> tuple[np.ndarray, str | None]:
        """Integrate from t to t + dt with weights held; returns (state, event).

        ``event`` is None, ``"left_surface"`` (a ball passed the surface's edge;
        the state is the last one on the surface) or ``"non_finite_state"``.
        The returned state is always finite.
        """

    @abstractmethod
    def positions(self, x: np.ndarray) -> np.ndarray:
        """Ball centres (x, y, h) [m], shape (B, 3); h above the flat-region height."""

    @abstractmethod
    def velocities(self, x: np.ndarray) -> np.ndarray:
        """Ball centre velocities [m/s], shape (B, 3)."""

    def kinematics(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(positions, velocities) together; models override it to compute them in one pass."""
        return self.positions(x), self.velocities(x)

    @abstractmethod
    def energy(self, x: np.ndarray, w: np.ndarray) -> np.ndarray:
        """Total energy per ball [J], shape (B,): kinetic (translation + rotation),
        gravity and the coil potential at weights ``w``."""

    def check_state(self, x: np.ndarray) -> np.ndarray:
        """Return ``x`` as a float array of shape (B, n), or raise naming what is wrong."""
        a = np.asarray(x, dtype=float)
        if a.ndim != 2 or a.shape[1] != self.state_dim:
            raise ParameterError(
                f"{self.name} state must have shape (B, {self.state_dim}), got {a.shape}")
        if not np.all(np.isfinite(a)):
            bad = np.argwhere(~np.isfinite(a))[0]
            raise ParameterError(
                f"{self.name} state has a non-finite value {a[tuple(bad)]!r} at "
                f"ball {bad[0]}, column {bad[1]}")
        return a


ModelFactory = Callable[[PlantSpec], PlantModel]
"""Builds a plant model from a :class:`PlantSpec` (a :class:`PlantModel` subclass is one)."""

_MODELS: dict[str, ModelFactory | str] = {}


def register_model(name: str, factory: ModelFactory | str) -> None:
    """Make a plant model available to :func:`make_model` (and scenarios) under ``name``.

    ``factory`` is a callable ``factory(spec) -> PlantModel`` or, to import it
    only when first used, the string ``"package.module:attribute"``.
    """
    if not isinstance(name, str) or not name:
        raise ParameterError(f"model name must be a non-empty string, got {name!r}")
    if not (callable(factory) or (isinstance(factory, str) and ":" in factory)):
        raise ParameterError(f"model {name!r}: factory must be callable or 'module:attribute', "
                             f"got {factory!r}")
    _MODELS[name] = factory


def model_names() -> tuple[str, ...]:
    """Names :func:`make_model` accepts."""
    return tuple(_MODELS)


def make_model(name: str, spec: PlantSpec) -> PlantModel:
    """Instantiate the plant model registered as ``name`` (``"simplified"``, ``"rolling"``, ...)."""
    factory = _MODELS.get(name) if isinstance(name, str) else None
    if factory is None:
        names = " or ".join(repr(n) for n in _MODELS)
        raise ParameterError(f"model must be {names}, got {name!r}")
    if isinstance(factory, str):  # imported on first use, then kept
        module, attr = factory.split(":", 1)
        factory = getattr(importlib.import_module(module), attr)
        _MODELS[name] = factory
    return factory(spec)


@nb.njit(cache=True)
def substeps(dt: float, max_dt: float) -> int:
    """Number of equal steps no longer than ``max_dt`` that cover ``dt``."""
    return max(1, int(math.ceil(dt / max_dt - 1e-9)))
