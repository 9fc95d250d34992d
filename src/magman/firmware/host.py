"""The firmware's host build: compile ``firmware/src`` into a shared library, bind it.

Compiled with the system C compiler on first use (the Makefile's flags: C99,
warnings as errors) into :func:`magman.firmware.sources.build_dir`; bound with
:mod:`ctypes` (structures whose layouts ``tests/test_firmware_layout.py`` checks
against the compiled C; arrays crossing into C are float32).  The same library
holds the twin's plant (:data:`PLANT_SOURCES`, bound in :mod:`magman.firmware.plant`).
"""

from __future__ import annotations

import ctypes
import os
import shutil
import subprocess
import threading
from pathlib import Path

import numpy as np

from magman.firmware import sources
from magman.firmware.layout import HEADER_NAME, MAX_BALLS, MAX_COILS
from magman.params import ParameterError

C_SOURCES = ("coilfield.c", "allocation.c", "surface.c", "estimation.c", "control.c",
             "step.c", "supervisor.c", "configure.c")
"""The core's C files in ``firmware/src`` (the Makefile's SRCS)."""
PLANT_SOURCES = ("plant.c", "random.c")
"""The twin's plant (the Makefile's PLANT_SRCS): in the host library, never in the device."""
HEADERS = ("magman_fw.h", HEADER_NAME, "magman_plant.h", "magman_random.h",
           "magman_normal_tables.h")
"""The headers in ``firmware/include``."""
MAX_MEAS = 8
"""Measurements per tick the C step takes (``MM_MAX_MEAS``)."""
FAULT_BITS = ("bad_time", "stale_frame", "late_frame", "off_bowl", "outlier", "reacquired",
              "ball_lost", "estimator_reset", "driver", "controller_nan", "allocation_nan")
"""The firmware's fault bits (MM_FAULT_*), bit i = FAULT_BITS[i]: the supervisor's names."""
WARNINGS = ("-std=c99", "-pedantic", "-Wall", "-Wextra", "-Wconversion", "-Wdouble-promotion",
            "-Wshadow", "-Werror")
"""The strict flags of every build (the Makefile's WARN)."""

_lock = threading.Lock()
_lib: ctypes.CDLL | None = None


class CCommand(ctypes.Structure):
    """``mm_command_t``: the C step's output for one tick."""

    _fields_ = [("activations", ctypes.c_float * MAX_COILS),
                ("estimate", ctypes.c_float * (4 * MAX_BALLS)),
                ("force_desired", ctypes.c_float * (2 * MAX_BALLS)),
                ("force_model", ctypes.c_float * (2 * MAX_BALLS)),
                ("residual_n", ctypes.c_float * MAX_BALLS),
                ("reference", ctypes.c_float * (2 * MAX_BALLS)),
                ("flag", ctypes.c_int), ("iterations", ctypes.c_int),
                ("all_off", ctypes.c_int), ("faults", ctypes.c_uint32)]


class CMeasurement(ctypes.Structure):
    """``mm_measurement_t``: one delivered frame.

    ``capture`` (the capture time in the C step's time units) is the supervisor's
    to set; it is here so that an array of these has the C array's stride.
    """

    _fields_ = [("capture_s", ctypes.c_double), ("frame_id", ctypes.c_int32),
                ("positions_m", ctypes.c_float * (2 * MAX_BALLS)),
                ("capture", ctypes.c_int64)]


class CAllocParams(ctypes.Structure):
    """``mm_alloc_params_t``."""

    _fields_ = [("regularization", ctypes.c_float), ("exclusion_radius_m", ctypes.c_float),
                ("max_iterations", ctypes.c_int)]


class CAllocResult(ctypes.Structure):
    """``mm_alloc_result_t``."""

    _fields_ = [("activations", ctypes.c_float * MAX_COILS),
                ("weights", ctypes.c_float * MAX_COILS),
                ("force_n", ctypes.c_float * (2 * MAX_BALLS)),
                ("residual_n", ctypes.c_float * MAX_BALLS),
                ("cost", ctypes.c_float), ("iterations", ctypes.c_int), ("flag", ctypes.c_int)]


def compiler() -> str | None:
    """The host C compiler (``$CC``, else cc/gcc/clang on the PATH), or None."""
    for c in (os.environ.get("CC"), "cc", "gcc", "clang"):
        if c and shutil.which(c):
            return c
    return None


def host_library_path() -> Path:
    """Where the host shared library is built (``build_dir()/host/libmagman_fw.so``)."""
    return sources.build_dir() / "host" / "libmagman_fw.so"


def build_host_library(force: bool = False) -> Path:
    """Compile ``firmware/src`` into a shared library (when a source is newer); its path.

    Raises
    ------
    ParameterError
        No firmware sources or no C compiler (the message says which).
    RuntimeError
        The compiler failed (its output attached).
    """
    src = sources.FIRMWARE_DIR / "src"
    if not src.is_dir():
        raise ParameterError(f"firmware sources not found at {src}: a wheel installs them as "
                             f"magman/_firmware, a source checkout has them in firmware/")
    cc = compiler()
    if cc is None:
        raise ParameterError("no C compiler found (set CC or install cc): backend 'c' needs one")
    out = host_library_path()
    include = sources.FIRMWARE_DIR / "include"
    files = C_SOURCES + PLANT_SOURCES
    deps = [src / s for s in files] + [include / h for h in HEADERS]
    if not force and out.exists() and all(d.stat().st_mtime <= out.stat().st_mtime
                                          for d in deps):
        return out
    sources.create_build_dir(out.parent)
    tmp = out.with_suffix(f".{os.getpid()}.tmp")
    cmd = [cc, *WARNINGS, "-O2", "-fPIC", "-shared", f"-I{include}",
           "-o", str(tmp), *[str(src / s) for s in files], "-lm"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"firmware host build failed:\n{' '.join(cmd)}\n{proc.stderr}")
    os.replace(tmp, out)
    return out


def library() -> ctypes.CDLL:
    """The loaded host library (built on first use)."""
    global _lib
    with _lock:
        if _lib is None:
            lib = ctypes.CDLL(str(build_host_library()))
            fp, dp = ctypes.POINTER(ctypes.c_float), ctypes.POINTER(ctypes.c_double)
            vp, ci, cf, cd = ctypes.c_void_p, ctypes.c_int, ctypes.c_float, ctypes.c_double
            lib.mm_configure.argtypes = [vp, dp, ci]
            lib.mm_configure.restype = ci
            for name in ("mm_sizeof_step", "mm_sizeof_alloc_ws", "mm_sizeof_command"):
                getattr(lib, name).restype = ctypes.c_uint
            lib.mm_step_reset.argtypes = [vp, cd, fp]
            lib.mm_step.argtypes = [vp, cd, ctypes.POINTER(CMeasurement), ci, ci, cd,
                                    ctypes.POINTER(CCommand)]
            lib.mm_gain_kernel.argtypes = [cf, cf, cf, fp, ci, cf, cf, fp, fp]
            lib.mm_weights_to_activations.argtypes = [fp, ci, cf, cf, fp]
            lib.mm_activations_to_weights.argtypes = [fp, ci, cf, cf, fp]
            lib.mm_allocate.argtypes = [vp, ctypes.POINTER(CAllocParams), fp, ci, cf, cf, cf,
                                        cf, fp, fp, ci, ci, ctypes.POINTER(CAllocResult)]
            lib.mm_allocate.restype = ci
            if lib.mm_sizeof_command() != ctypes.sizeof(CCommand):
                raise RuntimeError("mm_command_t layout differs from the binding")
            _lib = lib
        return _lib


def as_f32(a: np.ndarray) -> np.ndarray:
    """``a`` as a C-contiguous float32 array (a copy only when needed)."""
    return np.ascontiguousarray(a, dtype=np.float32)


def fptr(a: np.ndarray) -> ctypes._Pointer:
    """A ``float *`` to a float32 array's data (the array must outlive the call)."""
    return a.ctypes.data_as(ctypes.POINTER(ctypes.c_float))


def gain_matrix_c(coil_xy: np.ndarray, strength: float, depth: float,
                  position: np.ndarray) -> np.ndarray:
    """The C gain kernel's G (2, K) [N] for one ball at (x, y, h) [m]."""
    lib = library()
    xy = as_f32(coil_xy)
    k = xy.shape[0]
    gx = np.zeros(k, np.float32)
    gy = np.zeros(k, np.float32)
    x, y, h = (float(v) for v in position)
    lib.mm_gain_kernel(x, y, h, fptr(xy), k, strength, depth, fptr(gx), fptr(gy))
    return np.stack([gx, gy])


def weights_to_activations_c(w: np.ndarray, q: float, c3: float) -> np.ndarray:
    """The C inverse of the f^2 map (u in [0, 1])."""
    wa = as_f32(np.ravel(w))
    out = np.zeros_like(wa)
    library().mm_weights_to_activations(fptr(wa), wa.size, q, c3, fptr(out))
    return out


class CAllocator:
    """The C allocation with its warm start (mirrors :class:`magman.allocation.Allocator`)."""

    def __init__(self, coil_xy: np.ndarray, strength: float, depth: float, q: float, c3: float,
                 regularization: float, exclusion_radius_m: float, max_iterations: int) -> None:
        self.lib = library()
        self.ws = ctypes.create_string_buffer(self.lib.mm_sizeof_alloc_ws())
        self.coil_xy = as_f32(coil_xy)
        self.args = (float(strength), float(depth), float(q), float(c3))
        self.params = CAllocParams(regularization, exclusion_radius_m, max_iterations)

    def solve(self, positions: np.ndarray, forces: np.ndarray,
              warm_start: bool = True) -> CAllocResult:
        """Allocate for B balls at positions (B, 3) [m] and forces (B, 2) [N]."""
        p = as_f32(np.atleast_2d(positions))
        f = as_f32(np.atleast_2d(forces))
        res = CAllocResult()
        self.lib.mm_allocate(self.ws, ctypes.byref(self.params), fptr(self.coil_xy),
                             self.coil_xy.shape[0], *self.args, fptr(p), fptr(f), p.shape[0],
                             int(warm_start), ctypes.byref(res))
        return res
