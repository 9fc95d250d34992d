"""The firmware's control step on the host (software in the loop): :class:`CControlStep`.

The C core (host build, float32, :mod:`magman.firmware.host`) behind the
interface of :class:`magman.step.ControlStep` (``reset``, ``step``, a supervisor
with fault counts, a controller that says whether it has a reference), so every
loop that runs a Python step runs this one with ``[controller] backend = "c"``.
"""

from __future__ import annotations

import ctypes
from typing import Any

import numpy as np

from magman.firmware.configuration import config_array
from magman.firmware.host import (
    FAULT_BITS,
    MAX_MEAS,
    CCommand,
    CMeasurement,
    fptr,
    library,
)
from magman.firmware.layout import CONFIG_SIZE, MAX_BALLS, OFFSET
from magman.measurement import Command
from magman.params import ParameterError


class FaultCounts:
    """The part of :class:`magman.supervisor.Supervisor` that ``simulate()`` reads."""

    def __init__(self) -> None:
        self.counts: dict[str, int] = {}


class ReferenceFlag:
    """The part of the controller ``simulate()`` asks (whether it has a reference)."""

    def __init__(self, has_reference: bool) -> None:
        self.has_reference = has_reference

    def reference_positions(self, t: float) -> np.ndarray | None:
        return np.zeros((1, 2)) if self.has_reference else None


def _balls(a: Any, b: int, width: int) -> np.ndarray:
    """The first ``b`` balls' rows (b, width), float64, of a C per-ball array."""
    return np.ctypeslib.as_array(a)[:width * b].reshape(b, width).astype(float)


class FirmwareStep:
    """What the C and the PIL step share: the configuration, fault counts, positions."""

    def __init__(self, scenario: Any) -> None:
        self.scenario = scenario
        self.config = config_array(scenario)
        self.n_balls = int(self.config[0])
        self.n_coils = int(self.config[1])
        self.supervisor = FaultCounts()
        self.controller = ReferenceFlag(scenario.controller_kind == "reference_tracking")

    def _positions(self, positions_m: np.ndarray | None) -> np.ndarray:
        """``positions_m`` (B, 2) [m], or the scenario's initial positions if None."""
        return self.scenario.initial.arrays()[0] if positions_m is None else \
            np.array(positions_m, dtype=float).reshape(self.n_balls, 2)

    def _count_faults(self, bits: int) -> tuple[str, ...]:
        """The names of the fault bits set in ``bits``, sorted as the Python step's, each
        counted once."""
        faults = tuple(sorted(name for i, name in enumerate(FAULT_BITS) if bits >> i & 1))
        for name in faults:
            self.supervisor.counts[name] = self.supervisor.counts.get(name, 0) + 1
        return faults


class CControlStep(FirmwareStep):
    """The firmware's control step behind :class:`magman.step.ControlStep`'s interface.

    ``step(t_s, measurements, driver_status=None)`` returns a
    :class:`magman.measurement.Command` computed by the C core (host build,
    float32).  ``supervisor.counts`` counts the *ticks* on which each fault was
    active (the Python counts occurrences; two outliers in one tick count once here).

    Parameters
    ----------
    scenario : Scenario
        As for :class:`~magman.step.ControlStep`; the parts the firmware lacks
        raise :class:`~magman.params.ParameterError` naming the key.
    """

    def __init__(self, scenario: Any) -> None:
        self.lib = library()
        super().__init__(scenario)
        self.dt = float(self.config[OFFSET["dt"]])
        self._mem = ctypes.create_string_buffer(self.lib.mm_sizeof_step())
        self._cmd = CCommand()
        self._meas = (CMeasurement * MAX_MEAS)()
        cfg = np.ascontiguousarray(self.config, dtype=np.float64)
        rc = self.lib.mm_configure(self._mem, cfg.ctypes.data_as(
            ctypes.POINTER(ctypes.c_double)), CONFIG_SIZE)
        if rc == -2:
            raise ParameterError("supervisor.lost_timeout_s must be below 62 control periods "
                                 "for the firmware (its force record holds 64)")
        if rc != 0:
            raise ParameterError("the firmware rejected the configuration")
        self.reset()

    def reset(self, t_s: float = 0.0, positions_m: np.ndarray | None = None) -> None:
        """As :meth:`magman.step.ControlStep.reset`."""
        p = np.zeros((MAX_BALLS, 2), np.float32)
        p[:self.n_balls] = self._positions(positions_m)
        self.lib.mm_step_reset(self._mem, float(t_s), fptr(p))
        self.supervisor.counts = {}
        self.ticks = 0

    def step(self, t_s: float, measurements: Any, driver_status: Any = None) -> Any:
        """One control tick at ``t_s`` [s]; see :meth:`magman.step.ControlStep.step`."""
        ms = list(measurements)
        if len(ms) > MAX_MEAS:  # the oldest are stale anyway
            ms = sorted(ms, key=lambda m: m.capture_s)[-MAX_MEAS:]
        b = self.n_balls
        for i, m in enumerate(ms):
            cm = self._meas[i]
            cm.capture_s = float(m.capture_s)
            cm.frame_id = int(m.frame_id)
            pos = np.full(2 * MAX_BALLS, np.nan, np.float32)
            pos[:2 * b] = np.asarray(m.positions_m, dtype=np.float64).reshape(b, 2).ravel()
            ctypes.memmove(cm.positions_m, pos.ctypes.data, pos.nbytes)
        ok, age = -1, 0.0
        if driver_status is not None:
            ok, age = int(bool(driver_status.ok)), float(driver_status.last_ack_age_s)
        c = self._cmd
        self.lib.mm_step(self._mem, float(t_s), self._meas, len(ms), ok, age, ctypes.byref(c))
        faults = self._count_faults(c.faults)
        self.ticks += 1
        u = np.ctypeslib.as_array(c.activations)[:self.n_coils].astype(float)
        return Command(
            t_s=float(t_s), activations=u, estimate=_balls(c.estimate, b, 4),
            force_desired=_balls(c.force_desired, b, 2), force_model=_balls(c.force_model, b, 2),
            all_off=bool(c.all_off), faults=faults,
            reference=_balls(c.reference, b, 2) if self.controller.has_reference else None)
