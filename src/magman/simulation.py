"""The closed loop of a scenario, run the fastest way that gives the same result.

:func:`simulate` runs the multirate closed loop (Sec 5.3, Fig. 5.1-5.2; the
timing and the tick: :mod:`magman.objects_loop`) in one of two engines, bit for
bit the same (``tests/test_batch.py``): compiled, as the batched loop's kernel
with one member (:func:`magman.batch.simulate_compiled`), or tick by tick
through the control-step objects the runtime and replay drive
(:func:`magman.objects_loop.simulate_objects`).  ``SimulationResult``,
``TickHook``, ``build_source``, ``build_sensor``, ``build_estimator`` and
``controller_field`` are re-exported, so that ``from magman.simulation import
...`` keeps working.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from magman import batch, loop_cache
from magman.dynamics import PlantModel
from magman.objects_loop import TickHook, simulate_objects
from magman.params import ParameterError
from magman.result import SimulationResult
from magman.scenario import Scenario
from magman.sources.model import build_sensor, build_source
from magman.step import build_estimator, controller_field

__all__ = ["ENGINES", "SimulationResult", "TickHook", "compiled_reason", "simulate",
           "build_estimator", "build_sensor", "build_source", "controller_field"]


ENGINES = ("auto", "compiled", "objects")
"""How :func:`simulate` runs a loop: ``"compiled"`` in the batched loop's kernel with one
member (:mod:`magman.batch`), ``"objects"`` tick by tick through the Python objects the
runtime drives (:class:`magman.step.ControlStep`), ``"auto"`` compiled where it can."""


def compiled_reason(scenario: Scenario, plant_model: Any = None, recorder: Any = None,
                    on_tick: Any = None, controls: Any = None) -> str | None:
    """Why :func:`simulate` cannot run ``scenario`` compiled (None: it can).

    The compiled loop runs whole chunks of ticks without returning to Python, so
    it takes no per-tick hooks (recorder, ``on_tick``, another plant object) and
    only controls that can do no more than stop (``stop_only``, read between
    chunks); and the scenario must have the batched structure.
    """
    if plant_model is not None:
        return "plant_model is given (the compiled loop has its own plant)"
    if recorder is not None or on_tick is not None:
        return "a recorder or on_tick hook needs every tick in Python"
    if controls is not None and not getattr(controls, "stop_only", False):
        return "controls that can switch the coils off are read every tick in Python"
    return batch.unsupported_reason(scenario)


def simulate(scenario: Scenario, progress: Callable[[float], None] | None = None,
             plant_model: PlantModel | None = None, recorder: Any = None,
             keep_history: bool = True, on_tick: TickHook | None = None,
             controls: Any = None, engine: str = "auto") -> SimulationResult:
    """Run the multirate closed loop of a scenario.

    Compiled where the scenario has the batched structure, nothing needs each
    tick in Python (:func:`compiled_reason`) and the kernel is in the cache
    (:mod:`magman.loop_cache`: ``"auto"`` does not wait two minutes for it);
    otherwise, and whenever the compiled run leaves the loop's nominal path (an
    outlier frame, a lost ball, a failed allocation), tick by tick.

    Parameters
    ----------
    progress : callable, optional
        Called with the completed fraction (0..1) about 50 times.
    plant_model : PlantModel, optional
        Use this plant instead of ``make_model(scenario.model, ...)``.
    recorder : magman.recording.Recorder, optional
        Receives every tick's measurements, driver status, command and truth.
    keep_history : bool
        Keep the histories (False: constant memory for long runs; the result
        then holds no ticks, use ``on_tick`` or the recorder).
    on_tick : callable, optional
        See :data:`TickHook`.
    controls : object, optional
        An operator's controls (the live view's buttons), read before every tick:
        ``all_off`` (bool) switches every coil off through the supervisor from
        that tick on, ``stop`` (bool) ends the run (event ``"stopped"``).  Compiled
        runs take only controls with ``stop_only = True`` (they read ``stop``
        between chunks of ticks, about 1/50 of the run).
    engine : {"auto", "compiled", "objects"}
        See :data:`ENGINES`; ``"compiled"`` compiles the kernel if it is not
        cached yet, and raises ParameterError naming what the run lacks for it.

    Returns
    -------
    SimulationResult
    """
    if engine not in ENGINES:
        raise ParameterError(f"engine = {engine!r}: expected one of {', '.join(ENGINES)}")
    if engine != "objects":
        why = compiled_reason(scenario, plant_model, recorder, on_tick, controls)
        if why is None and (engine == "compiled" or loop_cache.ready()):
            result = batch.simulate_compiled(scenario, progress, keep_history, controls)
            if engine == "compiled":  # "auto" got here because it was marked already
                loop_cache.mark_ready()
            if result is not None:
                return result
        elif why is not None and engine == "compiled":
            raise ParameterError(f"engine = 'compiled': {why}")
    return simulate_objects(scenario, progress, plant_model, recorder, keep_history, on_tick,
                            controls)
