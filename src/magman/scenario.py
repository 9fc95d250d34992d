"""Scenarios: everything one closed-loop experiment needs, read from TOML files.

A scenario file has top-level keys ``name``, ``description``, ``model``
(``"simplified"`` or ``"rolling"``), ``duration_s``, ``seed`` and tables
``[ball]`` (``preset = "large" | "small"`` plus any :class:`BallParams`
field), ``[coils]``, ``[surface]``, ``[camera]``, ``[plant]``, ``[rates]``,
``[estimator]``, ``[controller]`` (``kind`` plus that controller's Config
fields, sub-tables for its PID gains), ``[allocation]``, ``[sensor]`` and
``[initial]``.  Every key is checked: an unknown key or a bad value is an error
that names it.  All values are SI.

The default scenario is honest about the real platform: camera noise 0.3 mm,
the one-frame delay, friction, a 0.5 deg tilt, and a plant whose coils are 10%
weaker than the controller believes.
"""

from __future__ import annotations

import dataclasses
import tomllib
import typing
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from magman.allocation import AllocationParams
from magman.control import CONTROLLERS as _SINGLE
from magman.control import Controller
from magman.faults import FaultConfig
from magman.params import (
    BallParams,
    CameraParams,
    CoilArrayParams,
    ParameterError,
    PlantParams,
    Platform,
    RateParams,
    SurfaceParams,
)
from magman.supervisor import SupervisorConfig


def _all_controllers() -> dict[str, type[Controller]]:
    from magman.tasks import TASK_CONTROLLERS

    return {**_SINGLE, **TASK_CONTROLLERS}


CONTROLLERS = _all_controllers()
"""Every controller class by scenario ``kind``."""


@dataclass(frozen=True)
class EstimatorConfig:
    """Which estimator and how (Sec 5.4; see :mod:`magman.estimation`).

    Attributes
    ----------
    kind : str
        ``"predictor"`` (delay-compensating Kalman, default), ``"observer"``
        (Eq. 5.5), ``"reset"`` (Eq. 5.8) or ``"none"``.
    poles : tuple of float
        Observer eigenvalues as (real, imag) of a conjugate pair; (0.9, 0.05) (Eq. 5.7).
    gain : tuple of float
        Explicit observer gain L = (l1, l2) [m/d_c, m/(s d_c)]; overrides ``poles``.
    model_friction, model_slopes : str
        ``"auto"`` (on for the predictor, off for the thesis's estimators),
        ``"on"`` or ``"off"``: whether the estimator's model knows friction and
        the slopes' gravity.
    force_std_n : float
        Predictor: unmodelled force per control tick [N].
    force_rel_std : float
        Predictor: relative uncertainty of the coil force model [-].
    measurement_std_m : float
        Predictor: assumed camera noise [m]; 0 uses the camera's noise_std_m.
    """

    kind: str = "predictor"
    poles: tuple[float, ...] = (0.9, 0.05)
    gain: tuple[float, ...] = ()
    model_friction: str = "auto"
    model_slopes: str = "auto"
    force_std_n: float = 0.02
    force_rel_std: float = 0.2
    measurement_std_m: float = 0.0

    def __post_init__(self) -> None:
        from magman.estimation import ESTIMATORS

        if self.kind not in ESTIMATORS:
            raise ParameterError(f"estimator.kind must be one of {sorted(ESTIMATORS)}, "
                                 f"got {self.kind!r}")
        for name in ("model_friction", "model_slopes"):
            if getattr(self, name) not in ("auto", "on", "off"):
                raise ParameterError(f"estimator.{name} must be 'auto', 'on' or 'off', "
                                     f"got {getattr(self, name)!r}")
        if len(self.poles) != 2 or len(self.gain) not in (0, 2):
            raise ParameterError("estimator.poles needs (real, imag); estimator.gain (l1, l2)")

    def uses(self, name: str) -> bool:
        """Whether the model includes friction/slopes (resolving "auto")."""
        v = getattr(self, name)
        return self.kind == "predictor" if v == "auto" else v == "on"


@dataclass(frozen=True)
class SensorConfig:
    """How camera frames become positions.

    Attributes
    ----------
    mode : str
        ``"model"``: true position + noise (Sec 4.4); ``"rendered"``: render
        each frame and run the detector on it (:mod:`magman.vision`).
    detector : str
        Detector for the rendered mode: ``"projection"`` or ``"tracking"``.
    add_processing_delay : bool
        Add ``processing_delay_s`` to the camera delay.
    processing_delay_s : float
        Modelled processing time of the sensor [s] (measured once and written
        into the scenario; a simulation never reads the wall clock).
    """

    mode: str = "model"
    detector: str = "projection"
    add_processing_delay: bool = False
    processing_delay_s: float = 0.0

    def __post_init__(self) -> None:
        if self.mode not in ("model", "rendered"):
            raise ParameterError(f"sensor.mode must be 'model' or 'rendered', got {self.mode!r}")
        d = self.processing_delay_s
        if isinstance(d, bool) or not isinstance(d, (int, float)) or not 0 <= d < 1:
            raise ParameterError(f"sensor.processing_delay_s must be in [0, 1) s, got {d!r}")


@dataclass(frozen=True)
class InitialState:
    """Initial ball states (SI).

    Attributes
    ----------
    positions_m : tuple of (x, y)
        Horizontal centre positions [m], one pair per ball.
    velocities_m_s : tuple of (vx, vy)
        Horizontal velocities [m/s] (default: at rest).
    spin_rad_s : tuple of float
        Spin about the surface normal [rad/s] (rolling model only).
    """

    positions_m: tuple[tuple[float, float], ...] = ((0.02, 0.015),)
    velocities_m_s: tuple[tuple[float, float], ...] = ()
    spin_rad_s: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        p = np.asarray(self.positions_m, dtype=float)
        if p.ndim != 2 or p.shape[1] != 2 or p.shape[0] < 1:
            raise ParameterError(f"initial.positions_m must be a list of [x, y] pairs, "
                                 f"got {self.positions_m!r}")
        if not np.all(np.isfinite(p)):
            raise ParameterError(f"initial.positions_m has a non-finite value: "
                                 f"{self.positions_m!r}")
        v = np.asarray(self.velocities_m_s, dtype=float)
        if v.size and (v.shape != p.shape or not np.all(np.isfinite(v))):
            raise ParameterError(f"initial.velocities_m_s must match positions_m, "
                                 f"got {self.velocities_m_s!r}")
        s = np.asarray(self.spin_rad_s, dtype=float)
        if s.size and (s.shape != (p.shape[0],) or not np.all(np.isfinite(s))):
            raise ParameterError(f"initial.spin_rad_s needs one finite value per ball, "
                                 f"got {self.spin_rad_s!r}")

    @property
    def n_balls(self) -> int:
        """Number of balls."""
        return len(self.positions_m)

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(positions (B, 2), velocities (B, 2), spin (B,)) as arrays."""
        p = np.asarray(self.positions_m, dtype=float)
        v = np.asarray(self.velocities_m_s, dtype=float) if self.velocities_m_s else \
            np.zeros_like(p)
        s = np.asarray(self.spin_rad_s, dtype=float) if self.spin_rad_s else np.zeros(len(p))
        return p, v, s


@dataclass(frozen=True)
class Scenario:
    """One closed-loop experiment.

    Attributes
    ----------
    name, description : str
        Labels.
    platform : Platform
        The physical platform (ball, coils, surface, camera, plant, rates).
    model : str
        Plant model: ``"simplified"`` or ``"rolling"``.
    controller : Controller.Config
        The controller's configuration; its class is ``CONTROLLERS[controller_kind]``.
    controller_kind : str
        Key of :data:`magman.control.CONTROLLERS`.
    estimator, allocation, sensor, initial
        See the respective dataclasses.
    duration_s : float
        Simulated time [s].
    seed : int
        Seed of all noise.
    """

    name: str = "natural_oscillation"
    description: str = ""
    platform: Platform = field(default_factory=Platform)
    model: str = "simplified"
    controller_kind: str = "natural_oscillation"
    controller: Any = None
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    allocation: AllocationParams = field(default_factory=AllocationParams)
    sensor: SensorConfig = field(default_factory=SensorConfig)
    initial: InitialState = field(default_factory=InitialState)
    faults: FaultConfig = field(default_factory=FaultConfig)
    supervisor: SupervisorConfig = field(default_factory=SupervisorConfig)
    duration_s: float = 20.0
    seed: int = 0

    def __post_init__(self) -> None:
        if self.model not in ("simplified", "rolling"):
            raise ParameterError(f"model must be 'simplified' or 'rolling', got {self.model!r}")
        if self.controller_kind not in CONTROLLERS:
            raise ParameterError(f"controller.kind must be one of {sorted(CONTROLLERS)}, "
                                 f"got {self.controller_kind!r}")
        cfg_cls = CONTROLLERS[self.controller_kind].Config
        if self.controller is None:
            object.__setattr__(self, "controller", cfg_cls())
        elif not isinstance(self.controller, cfg_cls):
            raise ParameterError(f"controller config must be a {cfg_cls.__qualname__}")
        if not (isinstance(self.duration_s, (int, float)) and 0 < self.duration_s < 1e5):
            raise ParameterError(f"duration_s must be in (0, 1e5) s, got {self.duration_s!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int):
            raise ParameterError(f"seed must be an integer, got {self.seed!r}")

    @property
    def controller_class(self) -> type[Controller]:
        """The controller's class."""
        return CONTROLLERS[self.controller_kind]

    def replace(self, **changes: Any) -> Scenario:
        """A copy with some fields replaced."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """Nested plain-data form (what a TOML file would hold)."""
        d = _asdict(self)
        d["controller"] = {"kind": self.controller_kind, **d["controller"]}
        d.pop("controller_kind")
        return d


def _asdict(obj: Any) -> Any:
    if dataclasses.is_dataclass(obj):
        return {f.name: _asdict(getattr(obj, f.name)) for f in fields(obj)}
    if isinstance(obj, (tuple, list)):
        return [_asdict(v) for v in obj]
    return obj


# -- TOML ----------------------------------------------------------------------------

_TOP_KEYS = {"name", "description", "model", "duration_s", "seed"}
_PLATFORM_TABLES = {"ball": BallParams, "coils": CoilArrayParams, "surface": SurfaceParams,
                    "camera": CameraParams, "plant": PlantParams, "rates": RateParams}
_OTHER_TABLES = {"estimator": EstimatorConfig, "allocation": AllocationParams,
                 "sensor": SensorConfig, "initial": InitialState, "controller": None,
                 "faults": FaultConfig, "supervisor": SupervisorConfig}


def _convert(value: Any, annotation: Any, default: Any, where: str) -> Any:
    """Coerce a TOML value toward the field's type (lists -> tuples, int -> float)."""
    if dataclasses.is_dataclass(default) and not isinstance(default, type):
        if not isinstance(value, dict):
            raise ParameterError(f"{where} must be a table, got {value!r}")
        return build_dataclass(type(default), value, where)
    if isinstance(value, list):
        return tuple(_convert(v, None, None, where) for v in value)
    if isinstance(default, float) and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if isinstance(value, dict):
        raise ParameterError(f"{where} must be a value, not a table")
    return value


def build_dataclass(cls: type, table: dict[str, Any], where: str) -> Any:
    """Build a frozen dataclass from a TOML table, rejecting unknown keys by name."""
    known = {f.name: f for f in fields(cls)}
    unknown = sorted(set(table) - set(known))
    if unknown:
        raise ParameterError(f"unknown key '{where}.{unknown[0]}' (expected one of: "
                             f"{', '.join(sorted(known))})")
    defaults = cls()
    hints = typing.get_type_hints(cls)
    kwargs = {k: _convert(v, hints.get(k), getattr(defaults, k), f"{where}.{k}")
              for k, v in table.items()}
    try:
        return cls(**kwargs)
    except TypeError as exc:  # e.g. a string where a number belongs
        raise ParameterError(f"bad value in [{where}]: {exc}") from None


def scenario_from_dict(data: dict[str, Any]) -> Scenario:
    """Build a :class:`Scenario` from the parsed TOML structure (see the module docstring)."""
    allowed = _TOP_KEYS | set(_PLATFORM_TABLES) | set(_OTHER_TABLES)
    unknown = sorted(set(data) - allowed)
    if unknown:
        raise ParameterError(f"unknown key '{unknown[0]}' in scenario (expected one of: "
                             f"{', '.join(sorted(allowed))})")
    parts: dict[str, Any] = {}
    for key, cls in _PLATFORM_TABLES.items():
        table = dict(data.get(key, {}))
        if not isinstance(table, dict):
            raise ParameterError(f"[{key}] must be a table")
        if key == "ball":
            preset = table.pop("preset", "large")
            if preset not in ("large", "small"):
                raise ParameterError(f"ball.preset must be 'large' or 'small', got {preset!r}")
            base = BallParams.small() if preset == "small" else BallParams.large()
            merged = {**dataclasses.asdict(base), **table}
            unknown_b = sorted(set(table) - set(dataclasses.asdict(base)))
            if unknown_b:
                raise ParameterError(f"unknown key 'ball.{unknown_b[0]}' (expected preset or "
                                     f"one of: {', '.join(dataclasses.asdict(base))})")
            parts[key] = build_dataclass(cls, merged, key)
        else:
            parts[key] = build_dataclass(cls, table, key)
    platform = Platform(**parts)
    ctrl = dict(data.get("controller", {}))
    kind = ctrl.pop("kind", "natural_oscillation")
    if kind not in CONTROLLERS:
        raise ParameterError(f"controller.kind must be one of {sorted(CONTROLLERS)}, "
                             f"got {kind!r}")
    controller = build_dataclass(CONTROLLERS[kind].Config, ctrl, "controller")
    kwargs = {k: build_dataclass(cls, dict(data.get(k, {})), k)
              for k, cls in _OTHER_TABLES.items() if cls is not None}
    top = {k: data[k] for k in _TOP_KEYS if k in data}
    if "duration_s" in top and isinstance(top["duration_s"], int):
        top["duration_s"] = float(top["duration_s"])
    return Scenario(platform=platform, controller_kind=kind, controller=controller,
                    **kwargs, **top)


def load_scenario(path: str | Path) -> Scenario:
    """Read a scenario TOML file; errors name the file and the offending key."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"scenario file not found: {p}")
    try:
        data = tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(f"{p}: invalid TOML: {exc}") from None
    try:
        return scenario_from_dict(data)
    except ParameterError as exc:
        raise ParameterError(f"{p}: {exc}") from None


SCENARIO_DIR = Path(__file__).parent / "scenarios"
"""Scenario files shipped with the package."""


def builtin_scenario(name: str) -> Scenario:
    """A shipped scenario by name (file ``magman/scenarios/NAME.toml``)."""
    path = SCENARIO_DIR / f"{name}.toml"
    if not path.is_file():
        names = sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))
        raise ParameterError(f"unknown scenario {name!r} (shipped: {', '.join(names)})")
    return load_scenario(path)

