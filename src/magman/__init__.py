"""magman: steering steel balls over a coil array on a curved surface.

The Python API in one import (every name is loaded on first use, PEP 562, so
``import magman`` itself costs a few milliseconds and pulls in neither numba,
scipy, matplotlib nor OpenCV)::

    import magman

    scenario = magman.builtin_scenario("natural_oscillation").replace(duration_s=5.0)
    result = magman.simulate(scenario)
    print(result.metrics().table())
    magman.save_run(result, "out")          # series.npz + metrics.json
    result.plot("out")                      # the standard figures (PNG)

Scenarios: :class:`Scenario`, :func:`load_scenario`, :func:`builtin_scenario`,
:func:`builtin_scenario_names`.  The loop: :func:`simulate`,
:class:`SimulationResult`, :func:`save_run`, :func:`load_run`; many runs at once:
:func:`simulate_batch`, or :func:`compile` (scenarios -> :class:`Model`, whose
:class:`State` :func:`magman.batch.run` advances).  Plant models:
:class:`SimplifiedModel`, :class:`RollingModel` (:class:`PlantModel`,
:class:`PlantSpec`, :func:`make_model`).  Feedback linearisation:
:class:`Allocator`.  Control and estimation: :class:`Controller`,
:class:`Estimator` and the package's implementations; add your own with
:func:`register_controller` / :func:`register_estimator` (or the entry-point
groups ``magman.controllers`` / ``magman.estimators``, see
:mod:`magman.registry`).  Vision: :class:`ProjectionDetector`,
:class:`TrackingDetector`.  The control step on its own (:class:`ControlStep`,
driven by ``simulate``, the real-time runtime and :func:`replay`), with
:func:`open_source` and :func:`open_driver` by URL.  Parameters:
:class:`Platform` and its parts, all SI.  The tutorial is ``docs/tutorial.md``;
the data flow ``docs/architecture.md``.
"""

from __future__ import annotations

import importlib

from magman._version import __version__
from magman.kernel_cache import purge_stale as _purge_stale

_purge_stale()  # before any kernel loads from numba's cache (see magman.kernel_cache)

# typing costs 10 ms to import; type checkers read this constant like typing.TYPE_CHECKING.
TYPE_CHECKING = False

# name -> module that defines it; resolved by __getattr__ on first access.
_EXPORTS: dict[str, str] = {
    # scenarios
    "Scenario": "magman.scenario",
    "load_scenario": "magman.scenario",
    "builtin_scenario": "magman.scenario",
    "scenario_from_dict": "magman.scenario",
    "SCENARIO_DIR": "magman.scenario",
    "builtin_scenario_names": "magman.runs",
    # the closed loop and its record
    "simulate": "magman.simulation",
    "SimulationResult": "magman.result",
    "simulate_batch": "magman.batch",
    "BatchResults": "magman.batch",
    "compile": "magman.compiled",
    "Model": "magman.compiled",
    "State": "magman.compiled",
    "save_run": "magman.runs",
    "load_run": "magman.runs",
    "run_record": "magman.runs",
    "Metrics": "magman.metrics",
    "compute_metrics": "magman.metrics",
    "plot_simulation": "magman.plotting",
    # plant models
    "PlantModel": "magman.dynamics",
    "PlantSpec": "magman.dynamics",
    "make_model": "magman.dynamics",
    "SimplifiedModel": "magman.dynamics.simplified",
    "RollingModel": "magman.dynamics.rolling",
    # coils and allocation
    "FieldModel": "magman.coilfield",
    "field_model": "magman.coilfield",
    "Allocator": "magman.allocation",
    "AllocationParams": "magman.allocation",
    "AllocationResult": "magman.allocation",
    # control and estimation
    "Controller": "magman.control",
    "ControlContext": "magman.control",
    "PID": "magman.control",
    "NaturalOscillation": "magman.control",
    "ReferenceTracking": "magman.control",
    "PositionHold": "magman.control",
    "Estimator": "magman.estimation",
    "EstimatorModel": "magman.estimation",
    "DelayCompensatingPredictor": "magman.estimation",
    "LinearObserver": "magman.estimation",
    "ResetEstimator": "magman.estimation",
    "HeldMeasurement": "magman.estimation",
    "register_controller": "magman.scenario",
    "register_estimator": "magman.estimation",
    "load_plugin": "magman.registry",
    "CONTROLLERS": "magman.scenario",
    "ESTIMATORS": "magman.estimation",
    # vision
    "Detector": "magman.vision.detectors",
    "Detection": "magman.vision.detectors",
    "BallSpec": "magman.vision.detectors",
    "ProjectionDetector": "magman.vision.detectors",
    "TrackingDetector": "magman.vision.detectors",
    # the control step and what drives it
    "ControlStep": "magman.step",
    "open_source": "magman.sources",
    "open_driver": "magman.drivers",
    "replay": "magman.recording",
    # loop contracts
    "Measurement": "magman.measurement",
    "Command": "magman.measurement",
    "Source": "magman.sources",
    "Driver": "magman.drivers",
    # parameters and surfaces
    "Platform": "magman.params",
    "BallParams": "magman.params",
    "CoilArrayParams": "magman.params",
    "SurfaceParams": "magman.params",
    "CameraParams": "magman.params",
    "PlantParams": "magman.params",
    "RateParams": "magman.params",
    "PIDGains": "magman.params",
    "ParameterError": "magman.params",
    "Bowl": "magman.surface",
    "design_surface": "magman.surface",
}

__all__ = [
    "__version__", "AllocationParams", "AllocationResult", "Allocator", "BallParams", "BallSpec",
    "BatchResults", "Bowl", "CONTROLLERS", "CameraParams", "CoilArrayParams", "Command",
    "ControlContext",
    "ControlStep", "Controller", "DelayCompensatingPredictor", "Detection", "Detector", "Driver",
    "ESTIMATORS", "Estimator", "EstimatorModel", "FieldModel", "HeldMeasurement",
    "LinearObserver", "Measurement", "Metrics", "Model", "NaturalOscillation", "PID", "PIDGains",
    "ParameterError", "PlantModel", "PlantParams", "PlantSpec", "Platform", "PositionHold",
    "ProjectionDetector", "RateParams", "ReferenceTracking", "ResetEstimator", "RollingModel",
    "SCENARIO_DIR", "Scenario", "SimplifiedModel", "SimulationResult", "Source", "State",
    "SurfaceParams", "TrackingDetector", "builtin_scenario", "builtin_scenario_names", "compile",
    "compute_metrics",
    "design_surface", "field_model", "load_plugin", "load_run", "load_scenario", "make_model",
    "open_driver", "open_source", "plot_simulation", "register_controller", "register_estimator",
    "replay", "run_record", "save_run", "scenario_from_dict", "simulate",
    "simulate_batch"
]
"""Everything ``import magman`` offers (each loaded on first use)."""


def __getattr__(name: str) -> object:
    """Import the module that defines ``name`` on first access (PEP 562)."""
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'magman' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # next access is a plain lookup
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))


if TYPE_CHECKING:  # for type checkers and IDEs; never executed
    from magman.allocation import AllocationParams, AllocationResult, Allocator
    from magman.batch import BatchResults, simulate_batch
    from magman.coilfield import FieldModel, field_model
    from magman.compiled import Model, State, compile
    from magman.control import (
        PID,
        ControlContext,
        Controller,
        NaturalOscillation,
        PositionHold,
        ReferenceTracking,
    )
    from magman.drivers import Driver, open_driver
    from magman.dynamics import PlantModel, PlantSpec, make_model
    from magman.dynamics.rolling import RollingModel
    from magman.dynamics.simplified import SimplifiedModel
    from magman.estimation import (
        ESTIMATORS,
        DelayCompensatingPredictor,
        Estimator,
        EstimatorModel,
        HeldMeasurement,
        LinearObserver,
        ResetEstimator,
        register_estimator,
    )
    from magman.measurement import Command, Measurement
    from magman.metrics import Metrics, compute_metrics
    from magman.params import (
        BallParams,
        CameraParams,
        CoilArrayParams,
        ParameterError,
        PIDGains,
        PlantParams,
        Platform,
        RateParams,
        SurfaceParams,
    )
    from magman.plotting import plot_simulation
    from magman.recording import replay
    from magman.registry import load_plugin
    from magman.result import SimulationResult
    from magman.runs import builtin_scenario_names, load_run, run_record, save_run
    from magman.scenario import (
        CONTROLLERS,
        SCENARIO_DIR,
        Scenario,
        builtin_scenario,
        load_scenario,
        register_controller,
        scenario_from_dict,
    )
    from magman.simulation import simulate
    from magman.sources import Source, open_source
    from magman.step import ControlStep
    from magman.surface import Bowl, design_surface
    from magman.vision.detectors import (
        BallSpec,
        Detection,
        Detector,
        ProjectionDetector,
        TrackingDetector,
    )
