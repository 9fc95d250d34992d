"""The C99 firmware core (``firmware/``) from Python: build, binding, configuration.

The firmware mirrors the Python control step (:mod:`magman.estimation` ->
:mod:`magman.control` -> :mod:`magman.allocation`) in float32.  One module per
concept: :mod:`~magman.firmware.sources` (where the C sources are,
:data:`FIRMWARE_DIR`, and their builds go, :func:`build_dir`);
:mod:`~magman.firmware.layout` (the flat configuration's field table
``firmware/config_fields.toml``, from which ``include/magman_cfg.h`` is generated);
:mod:`~magman.firmware.configuration` (a scenario as that array, read off the
objects the simulation builds: :func:`config_array`); :mod:`~magman.firmware.host`
(the host shared library, built with the system C compiler on first use, and its
:mod:`ctypes` binding); :mod:`~magman.firmware.plant` (the twin's plant in C,
double precision, in the same library); :mod:`~magman.firmware.c_step`
(:class:`CControlStep`, ``[controller] backend = "c"``);
:mod:`~magman.firmware.tolerances` (the float32 error bounds of the test vectors
:mod:`magman.firmware_vectors` generates); :mod:`~magman.firmware.cross` and
:mod:`~magman.firmware.cycles` (the STM32F4 cross build, QEMU, a cycle bound of one
step); :mod:`~magman.firmware.pil` (:class:`PILControlStep`, ``backend = "pil"``).

Every name is importable from ``magman.firmware`` (the vectors' names warn: they
moved to :mod:`magman.firmware_vectors`).  :data:`FIRMWARE_DIR` and :data:`PACKAGED`
here are copies: to move the sources (a test does), set them on
:mod:`magman.firmware.sources`.  Units: SI; the arrays crossing into C are float32.
"""

from __future__ import annotations

from magman.deprecation import moved_names
from magman.firmware import sources
from magman.firmware.c_step import CControlStep
from magman.firmware.configuration import CONTROLLER_KINDS, ESTIMATOR_KINDS, config_array
from magman.firmware.cross import (
    ICOUNT_SHIFT,
    QEMU_MACHINE,
    build_host_runner,
    build_pil_elf,
    build_vectors_elf,
    cross_compiler,
    elf_sizes,
    make_target,
    parse_runner_output,
    qemu_arm,
    run_qemu,
)
from magman.firmware.cycles import instruction_cycles, returns_ok, trace_step
from magman.firmware.host import (
    C_SOURCES,
    FAULT_BITS,
    MAX_MEAS,
    WARNINGS,
    CAllocator,
    CAllocParams,
    CAllocResult,
    CCommand,
    CMeasurement,
    build_host_library,
    compiler,
    gain_matrix_c,
    host_library_path,
    library,
    weights_to_activations_c,
)
from magman.firmware.layout import (
    CONFIG_FIELDS,
    CONFIG_SIZE,
    FIELDS,
    MAX_BALLS,
    MAX_COILS,
    OFFSET,
    ConfigField,
    Layout,
)
from magman.firmware.pil import (
    MSG_CONFIG,
    MSG_MEASUREMENT,
    MSG_STEP,
    PILControlStep,
    decode_step,
    encode_config,
    encode_measurement,
)
from magman.firmware.sources import (
    BUILD_DIR_ENV,
    FIRMWARE_DIR,
    PACKAGED,
    build_dir,
    sources_hash,
)
from magman.firmware.tolerances import (
    U32,
    activation_tolerance,
    allocation_tolerance,
    estimator_memory,
    gain_tolerance,
    step_error_bounds,
)

__all__ = [
    "BUILD_DIR_ENV", "CONFIG_FIELDS", "CONFIG_SIZE", "CONTROLLER_KINDS", "C_SOURCES",
    "CAllocParams", "CAllocResult", "CAllocator", "CCommand", "CControlStep", "CMeasurement",
    "ConfigField", "ESTIMATOR_KINDS", "FAULT_BITS", "FIELDS", "FIRMWARE_DIR", "ICOUNT_SHIFT",
    "Layout", "MAX_BALLS", "MAX_COILS", "MAX_MEAS", "MSG_CONFIG", "MSG_MEASUREMENT",
    "MSG_STEP", "OFFSET", "PACKAGED", "PILControlStep", "QEMU_MACHINE",
    "U32", "WARNINGS", "activation_tolerance",
    "allocation_tolerance", "build_dir", "build_host_library", "build_host_runner",
    "build_pil_elf", "build_vectors_elf", "compiler", "config_array", "cross_compiler",
    "decode_step", "elf_sizes", "encode_config", "encode_measurement", "estimator_memory",
    "gain_matrix_c", "gain_tolerance", "host_library_path", "instruction_cycles",
    "library", "make_target", "parse_runner_output", "qemu_arm",
    "returns_ok", "run_qemu", "sources", "sources_hash",
    "step_error_bounds", "trace_step", "weights_to_activations_c",
]

# the vectors' old names (see magman.firmware_vectors) work for one release and warn
_MOVED = dict.fromkeys(("QUICK_CASES", "STEP_CASES", "_inject_nan", "kernel_vectors",
                        "recorded_inputs", "step_case_scenario", "step_vectors",
                        "write_vectors_c"), "magman.firmware_vectors")
__getattr__ = moved_names(__name__, _MOVED)
