"""The control step's backends: which implementation runs a scenario's controller side.

``[controller] backend`` chooses one of three objects with the interface of
:class:`magman.step.ControlStep` (``reset``, ``step``): the Python step itself,
the firmware's C99 core on the host (:class:`magman.firmware.CControlStep`), or
the firmware in the emulated microcontroller over its serial link
(:class:`magman.firmware.PILControlStep`).  The firmware's backends build on the
Python step (its configuration, its estimator models), so the choice lives
here, above both, and the loops that run a step (:mod:`magman.objects_loop`,
:mod:`magman.runtime`) ask this module for it.
"""

from __future__ import annotations

from typing import Any

from magman.step import ControlStep

__all__ = ["make_control_step"]


def make_control_step(scenario: Any) -> Any:
    """The scenario's control step by ``[controller] backend``: "python", "c" or "pil"."""
    backend = getattr(scenario, "controller_backend", "python")
    # the firmware package (its layout table, ctypes bindings, the serial protocol) is
    # imported only by the runs that use it
    if backend == "c":
        from magman.firmware import CControlStep

        return CControlStep(scenario)
    if backend == "pil":
        from magman.firmware import PILControlStep

        return PILControlStep(scenario)
    return ControlStep(scenario)
