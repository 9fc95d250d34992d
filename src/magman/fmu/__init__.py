"""The twin's plant and the firmware's controller as FMI 2.0 co-simulation FMUs.

One ``.fmu`` file per part, with its C sources and binaries for ``linux64`` and
``win64`` (docs/fmu.md): the **plant** (:func:`magman.fmu.variables.plant_part`,
the simplified ball model of ``firmware/src/plant.c`` and the camera model) and
the **controller** (:func:`magman.fmu.variables.controller_part`, the firmware's
float32 control step, configured by ``config_fields.toml``'s flat array).
Coupled step by step at the control period, the two reproduce ``simulate()`` of
the scenario with ``[controller] backend = "c"`` (tests/test_fmu.py).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any

from magman.fmu.package import PLATFORMS, write_fmu
from magman.fmu.variables import Part, controller_part, plant_part, unsupported_reason
from magman.params import ParameterError

__all__ = ["PARTS", "PLATFORMS", "Part", "build_fmu", "part_of", "unsupported_reason"]

PARTS = ("plant", "controller")
"""The parts an FMU can hold."""


def part_of(scenario: Any, part: str) -> Part:
    """The variables and constants of ``part`` for ``scenario``.

    Raises
    ------
    ParameterError
        An unknown part, or a scenario the FMU cannot represent (named).
    """
    if part not in PARTS:
        raise ParameterError(f"--part must be one of {', '.join(PARTS)}, got {part!r}")
    return plant_part(scenario) if part == "plant" else controller_part(scenario)


def build_fmu(scenario: Any, part: str, out: str | os.PathLike[str],
              platforms: tuple[str, ...] = PLATFORMS,
              say: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Write the FMU of ``part`` for ``scenario`` to ``out``; what was built.

    See :func:`magman.fmu.package.write_fmu` for the result and ``platforms``.
    """
    return write_fmu(part_of(scenario, part), out, platforms, say)
