"""Scenarios: everything one closed-loop experiment needs, read from TOML files.

A scenario file has top-level keys ``name``, ``description``, ``model``
(``"simplified"`` or ``"rolling"``), ``duration_s``, ``seed`` and tables
``[ball]`` (``preset = "large" | "small"`` plus any :class:`BallParams`
field), ``[coils]``, ``[surface]``, ``[camera]``, ``[plant]``, ``[rates]``,
``[estimator]``, ``[controller]`` (``kind`` plus that controller's Config
fields, sub-tables for its PID gains), ``[allocation]``, ``[sensor]`` and
``[initial]``.  All values are SI.

Every key is checked against its declaration in :mod:`magman.schema` (type,
unit, range, plausibility: no millimetres where metres belong); a bad one is a
:class:`~magman.params.ParameterError` naming the dotted key and the value.
The file's layout follows the dataclasses: every dataclass-typed field of
:class:`Scenario` and :class:`~magman.params.Platform` is a table of that name,
the other fields of :class:`Scenario` are top-level keys, and its field
``controller_<key>`` is ``<key>`` of ``[controller]``; so a new field is
checked as soon as it is declared.  A scenario is also refused when its balls
start off the surface or overlapping, or when its recorded history would not
fit :data:`HISTORY_LIMIT_BYTES`.

The default scenario is honest about the real platform: camera noise 0.3 mm,
the one-frame delay, friction, a 0.5 deg tilt, and a plant whose coils are 10%
weaker than the controller believes.
"""

from __future__ import annotations

import dataclasses
import importlib
import math
import tomllib
from collections.abc import Iterator
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np

from magman.loop_params import AllocationParams, FaultConfig, SupervisorConfig
from magman.params import (
    BallParams,
    ParameterError,
    Platform,
)
from magman.registry import Registry
from magman.schema import Key, Spec, build, check_value, key, spec_of, type_hints, validate, walk

if TYPE_CHECKING:
    from magman.control import Controller

_C = TypeVar("_C", bound=type)

# The package's own controllers and estimators are looked up by module name on first
# use, as the plugins' entry points are: a scenario is parameters checked against the
# bowl's geometry (layer 2 of docs/architecture.md, above the physics, below the
# control step) and imports none of the control step's code.
_BUILTIN_CONTROLLERS = (("magman.control", "CONTROLLERS"), ("magman.tasks", "TASK_CONTROLLERS"))


def _all_controllers() -> dict[str, type[Controller]]:
    out: dict[str, type[Controller]] = {}
    for module, table in _BUILTIN_CONTROLLERS:
        out.update(getattr(importlib.import_module(module), table))
    return out


def _controller_base() -> type[Controller]:
    return importlib.import_module("magman.control").Controller


CONTROLLERS = Registry("controller", "magman.controllers", _all_controllers,
                       base=_controller_base)
"""Every controller class by scenario ``kind``: built-ins, registered, entry points."""


def register_controller(cls: _C, name: str | None = None) -> _C:
    """Make a :class:`~magman.control.Controller` subclass available to scenarios.

    Usable as a decorator.  ``name`` defaults to ``cls.name``, the value of
    ``[controller] kind`` that selects it.
    """
    return CONTROLLERS.register(cls, name)


def _estimator_kinds() -> list[str]:
    return list(importlib.import_module("magman.estimation").ESTIMATORS)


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

    kind: str = key("predictor", choices=_estimator_kinds)
    poles: tuple[float, float] = key((0.9, 0.05), unit="-", gt=-1.0, lt=1.0)
    gain: tuple[float, ...] = key((), unit="-", max_items=2, plausible=(-1e3, 1e3))
    model_friction: str = key("auto", choices=("auto", "on", "off"))
    model_slopes: str = key("auto", choices=("auto", "on", "off"))
    force_std_n: float = key(0.02, unit="N", ge=0, plausible=(0, 10.0))
    force_rel_std: float = key(0.2, unit="-", ge=0, plausible=(0, 10.0))
    measurement_std_m: float = key(0.0, unit="m", ge=0, plausible=(0, 0.01))

    def __post_init__(self) -> None:
        validate(self, "estimator")
        if len(self.gain) not in (0, 2):
            raise ParameterError(f"estimator.gain needs (l1, l2) or nothing, got {self.gain!r}")
        if math.hypot(*self.poles) >= 1.0:
            raise ParameterError(f"estimator.poles = {list(self.poles)!r}: the pole "
                                 "(real, imag) must lie inside the unit circle (stable observer)")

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

    mode: str = key("model", choices=("model", "rendered"))
    detector: str = key("projection", choices=("projection", "tracking"))
    add_processing_delay: bool = key(False)
    processing_delay_s: float = key(0.0, unit="s", ge=0, lt=1.0, plausible=(0, 0.1))

    def __post_init__(self) -> None:
        validate(self, "sensor")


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

    positions_m: tuple[tuple[float, float], ...] = key(
        ((0.02, 0.015),), unit="m", min_items=1, max_items=64, plausible=(-1.0, 1.0))
    velocities_m_s: tuple[tuple[float, float], ...] = key((), unit="m/s",
                                                          plausible=(-5.0, 5.0))
    spin_rad_s: tuple[float, ...] = key((), unit="rad/s", plausible=(-1e4, 1e4))

    def __post_init__(self) -> None:
        validate(self, "initial")
        n = len(self.positions_m)
        if self.velocities_m_s and len(self.velocities_m_s) != n:
            raise ParameterError(f"initial.velocities_m_s needs one [vx, vy] per ball ({n}), "
                                 f"got {self.velocities_m_s!r}")
        if self.spin_rad_s and len(self.spin_rad_s) != n:
            raise ParameterError(f"initial.spin_rad_s needs one value per ball ({n}), "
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


HISTORY_LIMIT_BYTES = 2**30
"""Largest history a run may record in memory [bytes] (1 GiB).

:func:`magman.simulation.simulate` keeps every tick's state, estimate, forces and
activations (8-byte floats), and the metrics and figures copy parts of it.  1 GiB
keeps that well inside a laptop's memory, 200 times the largest shipped scenario
(40 s, two balls: 5.4 MB), about 3.5 h with one ball at 270 Hz; longer runs are
refused before they start instead of ending in a MemoryError.
"""

_FLOATS_PER_BALL_TICK = 23
"""Floats recorded per ball and control tick by :func:`magman.simulation.simulate`:
position 3, velocity 3, estimate 4, measurement 2, desired / model / plant
force 2 + 2 + 3, allocation residual 1, spin 1, reference 2."""


@dataclass(frozen=True)
class Scenario:
    """One closed-loop experiment.

    Attributes
    ----------
    platform : Platform
        The physical platform (ball, coils, surface, camera, plant, rates).
    model : str
        Plant model: ``"simplified"`` or ``"rolling"``.
    controller_kind : str
        Key of :data:`CONTROLLERS` (``kind`` in the ``[controller]`` table).
    controller : Controller.Config
        The controller's configuration; its class is ``CONTROLLERS[controller_kind]``.
    controller_backend : str
        ``[controller] backend``: ``"python"`` (default), ``"c"`` (the C99
        firmware core through :mod:`magman.firmware`, software in the loop) or
        ``"pil"`` (the firmware in the emulated microcontroller, processor in
        the loop).
    estimator, allocation, sensor, initial
        See the respective dataclasses.
    duration_s : float
        Simulated time [s].
    seed : int
        Seed of all noise (>= 0).
    """

    name: str = key("natural_oscillation")
    description: str = key("")
    platform: Platform = field(default_factory=Platform)
    model: str = key("simplified", choices=("simplified", "rolling"))
    controller_kind: str = key("natural_oscillation", choices=lambda: CONTROLLERS)
    controller: Any = None
    controller_backend: str = key("python", choices=("python", "c", "pil"))
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    allocation: AllocationParams = field(default_factory=AllocationParams)
    sensor: SensorConfig = field(default_factory=SensorConfig)
    initial: InitialState = field(default_factory=InitialState)
    faults: FaultConfig = field(default_factory=FaultConfig)
    supervisor: SupervisorConfig = field(default_factory=SupervisorConfig)
    duration_s: float = key(20.0, unit="s", gt=0)
    seed: int = key(0, ge=0, le=2**63 - 1)

    def __post_init__(self) -> None:
        validate(self, "")
        cfg_cls = CONTROLLERS[self.controller_kind].Config
        if self.controller is None:
            object.__setattr__(self, "controller", cfg_cls())
        elif not isinstance(self.controller, cfg_cls):
            raise ParameterError(f"controller config must be a {cfg_cls.__qualname__}")
        self._check_initial()
        need = self.history_bytes()
        if need > HISTORY_LIMIT_BYTES:
            per_s = need / self.duration_s
            raise ParameterError(
                f"duration_s = {self.duration_s:g} s would record {need / 1e9:.2f} GB of "
                f"history, above the bound of {HISTORY_LIMIT_BYTES / 2**30:g} GiB that keeps "
                f"a run in memory; at most {HISTORY_LIMIT_BYTES / per_s:.0f} s here")

    def _check_initial(self) -> None:
        """Balls on the surface (inside the centre's domain) and not overlapping."""
        from magman.surface import Bowl

        p, _, _ = self.initial.arrays()
        r_b = self.platform.ball.radius_m
        centre = Bowl(self.platform.surface).centre(r_b)
        rho = np.hypot(p[:, 0], p[:, 1])
        for i in np.flatnonzero(rho >= centre.rho_max):
            raise ParameterError(
                f"initial.positions_m[{i}] = {list(self.initial.positions_m[i])!r} m lies "
                f"{rho[i]:.4g} m from the centre, off the surface (the ball's centre must stay "
                f"within {centre.rho_max:.4g} m); values are SI metres")
        if len(p) > 1:
            c = np.column_stack([p, centre.height(p[:, 0], p[:, 1])])
            d = np.linalg.norm(c[:, None, :] - c[None, :, :], axis=2)
            i, j = np.triu_indices(len(p), 1)
            bad = np.flatnonzero(d[i, j] < 2.0 * r_b)
            if bad.size:
                a, b = int(i[bad[0]]), int(j[bad[0]])
                pa, pb = list(self.initial.positions_m[a]), list(self.initial.positions_m[b])
                raise ParameterError(
                    f"initial.positions_m: balls {a} and {b} at {pa!r} and {pb!r} m overlap "
                    f"(centres {d[a, b]:.4g} m apart, less than 2 r_b = {2 * r_b:g} m)")

    def history_bytes(self) -> int:
        """Memory the run's recorded history takes [bytes] (see :data:`HISTORY_LIMIT_BYTES`)."""
        n_ticks = round(self.duration_s * self.platform.rates.control_rate_hz)
        per_tick = _FLOATS_PER_BALL_TICK * self.initial.n_balls + self.platform.coils.n_coils + 1
        return 8 * n_ticks * per_tick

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
        ctrl = {k.removeprefix("controller_"): d.pop(k) for k in list(d)
                if k.startswith("controller_")}
        d["controller"] = {**ctrl, **d["controller"]}
        return d


def _asdict(obj: Any) -> Any:
    if dataclasses.is_dataclass(obj):
        return {f.name: _asdict(getattr(obj, f.name)) for f in fields(obj)}
    if isinstance(obj, (tuple, list)):
        return [_asdict(v) for v in obj]
    return obj


# -- TOML ----------------------------------------------------------------------------

def _is_table(tp: Any) -> bool:
    return isinstance(tp, type) and dataclasses.is_dataclass(tp)


def _layout() -> tuple[dict[str, type], dict[str, type], list[str], list[str]]:
    """(platform tables, scenario tables, top-level keys, [controller] keys) of a file."""
    ph, sh = type_hints(Platform), type_hints(Scenario)
    platform = {f.name: ph[f.name] for f in fields(Platform)}
    tables = {f.name: sh[f.name] for f in fields(Scenario)
              if f.name != "platform" and _is_table(sh[f.name])}
    ctrl = [f.name for f in fields(Scenario) if f.name.startswith("controller_")]
    top = [f.name for f in fields(Scenario) if f.name not in tables and f.name != "platform"
           and f.name != "controller" and f.name not in ctrl]
    return platform, tables, top, ctrl


def scenario_from_dict(data: dict[str, Any]) -> Scenario:
    """Build a :class:`Scenario` from the parsed TOML structure (see the module docstring).

    Raises
    ------
    ParameterError
        Naming the dotted key and the value of the first bad entry.
    """
    if not isinstance(data, dict):
        raise ParameterError(f"a scenario must be a table of keys, got {data!r}")
    platform_t, tables_t, top_keys, ctrl_keys = _layout()
    allowed = set(platform_t) | set(tables_t) | set(top_keys) | {"controller"}
    unknown = sorted(set(data) - allowed)
    if unknown:
        raise ParameterError(f"unknown key '{unknown[0]}' in scenario (expected one of: "
                             f"{', '.join(sorted(allowed))})")
    for name in [*platform_t, *tables_t, "controller"]:
        if name in data and not isinstance(data[name], dict):
            raise ParameterError(f"{name} must be a table ([{name}]), got {data[name]!r}")
    parts: dict[str, Any] = {}
    for name, cls in platform_t.items():
        table = dict(data.get(name, {}))
        base = None
        if name == "ball":
            preset = check_value(table.pop("preset", "large"), str,
                                 Spec(choices=("large", "small")), "ball.preset")
            base = BallParams.small() if preset == "small" else BallParams.large()
        parts[name] = build(cls, table, name, base=base)
    try:
        platform = Platform(**parts)
    except (TypeError, ValueError) as exc:
        raise ParameterError(str(exc)) from None
    sh = type_hints(Scenario)
    ctrl = dict(data.get("controller", {}))
    ctrl_kwargs = {}
    for k in ctrl_keys:
        sub = k.removeprefix("controller_")
        if sub in ctrl:
            ctrl_kwargs[k] = check_value(ctrl.pop(sub), sh[k], spec_of(Scenario, k),
                                         f"controller.{sub}")
    kind = ctrl_kwargs.get("controller_kind", "natural_oscillation")
    try:
        controller = build(CONTROLLERS[kind].Config, ctrl, "controller")
    except ParameterError as exc:
        if "controller_kind" in ctrl_kwargs or not str(exc).startswith("unknown key"):
            raise
        raise ParameterError(f"{exc}; no controller.kind given, so these are the keys of "
                             f"{kind!r}") from None
    kwargs = {k: build(cls, data.get(k, {}), k) for k, cls in tables_t.items()}
    top = {k: check_value(data[k], sh[k], spec_of(Scenario, k), k) for k in top_keys if k in data}
    return Scenario(platform=platform, controller=controller, **ctrl_kwargs, **kwargs, **top)


def file_keys() -> Iterator[Key]:
    """Every table and key a scenario file can hold, with its type and :class:`Spec`.

    A table is a :class:`~magman.schema.Key` too (its type is the dataclass);
    a controller's keys come once per ``kind``, with that kind in ``context``.
    """
    platform_t, tables_t, top, ctrl = _layout()
    sh = type_hints(Scenario)
    defaults = Scenario()
    for k in top:
        yield Key((k,), sh[k], spec_of(Scenario, k), getattr(defaults, k))
    for name, cls in {**platform_t, **tables_t}.items():
        yield Key((name,), cls, Spec(), cls())
        if name == "ball":
            yield Key(("ball", "preset"), str, Spec(choices=("large", "small")), "large")
        yield from walk(cls, (name,))
    for k in ctrl:
        yield Key(("controller", k.removeprefix("controller_")), sh[k], spec_of(Scenario, k),
                  getattr(defaults, k))
    for kind, ccls in CONTROLLERS.items():
        ctx = {"controller": {"kind": kind}}
        yield Key(("controller",), ccls.Config, Spec(), ccls.Config(), ctx)
        yield from walk(ccls.Config, ("controller",), context=ctx)


build_dataclass = build
"""Build a dataclass from a TOML table (alias of :func:`magman.schema.build`)."""


def load_scenario(path: str | Path) -> Scenario:
    """Read a scenario TOML file; errors name the file and the offending key.

    Raises
    ------
    FileNotFoundError
        No such file.
    ParameterError
        Not a UTF-8 TOML text, empty, or a bad key (named, with its value).
    """
    p = Path(path)
    if p.is_dir():
        raise ParameterError(f"{p} is a folder, not a scenario file")
    if not p.is_file():
        raise FileNotFoundError(f"scenario file not found: {p}")
    raw = p.read_bytes()
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ParameterError(f"{p}: not a TOML text file (byte {exc.start} is not UTF-8)") \
            from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(f"{p}: invalid TOML: {exc}") from None
    if not data:
        raise ParameterError(f"{p}: empty scenario (no keys); start from a shipped one in "
                             f"{SCENARIO_DIR}")
    try:
        return scenario_from_dict(data)
    except ParameterError as exc:
        raise ParameterError(f"{p}: {exc}") from None


SCENARIO_DIR = Path(__file__).parent / "scenarios"
"""Scenario files shipped with the package."""


def builtin_names() -> list[str]:
    """Names of the shipped scenarios (files ``magman/scenarios/NAME.toml``)."""
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))


def builtin_scenario(name: str) -> Scenario:
    """A shipped scenario by name (file ``magman/scenarios/NAME.toml``); nothing else."""
    names = builtin_names()
    if name not in names:
        raise ParameterError(f"unknown scenario {name!r} (shipped: {', '.join(names)}; "
                             f"a file of your own: magman simulate FILE.toml)")
    return load_scenario(SCENARIO_DIR / f"{name}.toml")
