"""The C99 firmware core (``firmware/``) from Python: build, binding, configuration.

The firmware mirrors the Python control step in float32 (estimation ->
control -> allocation, :mod:`magman.estimation`, :mod:`magman.control`,
:mod:`magman.allocation`).  This module

* compiles the host shared library with the system C compiler on first use
  (``firmware/Makefile``'s flags: C99, warnings as errors; no downloads),
* binds it with :mod:`ctypes`,
* turns a :class:`magman.scenario.Scenario` into the firmware's flat
  configuration array (:func:`config_array`; layout ``MM_CFG_*`` in
  ``firmware/include/magman_fw.h``), read off the same Python objects the
  simulation builds, so both sides share every parameter,
* and runs the C step (:class:`CStep`).

Where the sources are and where their builds go
-----------------------------------------------
The C sources ship inside the package: a wheel installs them as
``magman/_firmware`` (``src``, ``include``, ``tests``, ``target``, ``Makefile``,
``vectors/generate.py``), so the C backend (software in the loop) and the PIL
backend (with ``arm-none-eabi-gcc`` and ``qemu-system-arm``) work from
``pip install``.  In a source checkout (an editable install) they are the
checkout's ``firmware/``.  :data:`FIRMWARE_DIR` is the one that exists, the
package's first.

Build outputs (the host shared library, the cross builds) never go into an
installed package, which may be read-only.  :func:`build_dir` is, in order:

1. ``$MAGMAN_FIRMWARE_BUILD``, if set (any writable directory);
2. in a source checkout, ``firmware/build`` (ignored by git; the Makefile's
   default), if the checkout is writable;
3. otherwise a per-user cache, ``$XDG_CACHE_HOME/magman/firmware/<hash>``
   (``~/.cache`` without ``XDG_CACHE_HOME``), where ``<hash>`` is the first 16
   hex digits of the SHA-256 of the sources: two installed versions never share
   a build, and a reinstall of the same sources reuses it.

Units: SI throughout, as in the Python; the arrays crossing into C are float32.
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import hashlib
import math
import os
import shutil
import subprocess
import threading
from pathlib import Path
from typing import Any

import numpy as np

from magman.params import ParameterError

_PACKAGED_DIR = Path(__file__).resolve().parent / "_firmware"
_CHECKOUT_DIR = Path(__file__).resolve().parents[2] / "firmware"
PACKAGED = _PACKAGED_DIR.is_dir()
"""True when the sources are the installed package's (a wheel), False in a checkout."""
FIRMWARE_DIR = _PACKAGED_DIR if PACKAGED else _CHECKOUT_DIR
"""The firmware sources: ``magman/_firmware`` when installed, else the checkout's ``firmware/``."""
BUILD_DIR_ENV = "MAGMAN_FIRMWARE_BUILD"
"""The environment variable that sets :func:`build_dir`."""

MAX_COILS = 64
MAX_BALLS = 4

# Flat configuration layout (magman_fw.h MM_CFG_*), in order; widths > 1 are arrays.
CONFIG_FIELDS: tuple[tuple[str, int], ...] = (
    ("n_balls", 1), ("n_coils", 1), ("dt", 1), ("strength", 1), ("depth", 1), ("q", 1),
    ("c3", 1), ("lam", 1), ("r_excl", 1), ("max_iter", 1), ("surf_kind", 1), ("surf_r", 1),
    ("surf_re", 1), ("est_kind", 1), ("pitch", 1), ("inertance", 1), ("friction", 1),
    ("use_slopes", 1), ("k_grav", 1), ("gain0", 1), ("gain1", 1), ("r_var", 1),
    ("force_var", 1), ("rel_var", 1), ("ctrl_kind", 1), ("mass_scale", 1), ("force_n", 1),
    ("v_max", 1), ("radius", 1), ("ref_speed", 1), ("ref_amp", 1), ("ref_period", 1),
    ("lost_timeout", 1), ("max_frame_age", 1), ("gate_sigmas", 1), ("reacquire", 1),
    ("div_margin", 1), ("driver_timeout", 1), ("speed_limit", 1), ("accel_limit", 1),
    ("noise_std", 1), ("bowl_radius", 1), ("pid_x", 5), ("pid_y", 5),
    ("axis", 2 * MAX_BALLS), ("phase", MAX_BALLS),
    ("target", 2 * MAX_BALLS), ("coil_xy", 2 * MAX_COILS))
_OFFSET: dict[str, int] = {}
_o = 0
for _name, _width in CONFIG_FIELDS:
    _OFFSET[_name] = _o
    _o += _width
CONFIG_SIZE = _o

ESTIMATOR_KINDS = {"predictor": 0, "observer": 1, "reset": 2}
CONTROLLER_KINDS = {"natural_oscillation": 0, "reference_tracking": 1, "position_hold": 2}

_SOURCES = ("coilfield.c", "allocation.c", "surface.c", "estimation.c", "control.c",
            "step.c", "supervisor.c", "configure.c")
MAX_MEAS = 8

FAULT_BITS = ("bad_time", "stale_frame", "late_frame", "off_bowl", "outlier", "reacquired",
              "ball_lost", "estimator_reset", "driver", "controller_nan", "allocation_nan")
"""The firmware's fault bits (MM_FAULT_*), bit i = FAULT_BITS[i]: the supervisor's names."""
WARNINGS = ("-std=c99", "-pedantic", "-Wall", "-Wextra", "-Wconversion", "-Wdouble-promotion",
            "-Wshadow", "-Werror")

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
    """``mm_measurement_t``: one delivered frame."""

    _fields_ = [("capture_s", ctypes.c_double), ("frame_id", ctypes.c_int32),
                ("positions_m", ctypes.c_float * (2 * MAX_BALLS))]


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


@functools.cache
def sources_hash() -> str:
    """SHA-256 (16 hex digits) of the firmware sources' paths and contents (``build/`` aside)."""
    h = hashlib.sha256()
    for f in sorted(FIRMWARE_DIR.rglob("*")):
        rel = f.relative_to(FIRMWARE_DIR)
        if f.is_file() and rel.parts[0] != "build":
            h.update(rel.as_posix().encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()[:16]


def build_dir() -> Path:
    """The directory the firmware's build outputs go to (see the module docstring).

    ``$MAGMAN_FIRMWARE_BUILD`` if set; else a writable checkout's ``firmware/build``;
    else ``$XDG_CACHE_HOME/magman/firmware/<sources_hash()>`` (default ``~/.cache``),
    never the installed package's directory.
    """
    env = os.environ.get(BUILD_DIR_ENV)
    if env:
        return Path(env).expanduser().resolve()
    if not PACKAGED and os.access(FIRMWARE_DIR, os.W_OK):
        return FIRMWARE_DIR / "build"
    cache = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(cache).expanduser().resolve() / "magman" / "firmware" / sources_hash()


def _make_dir(d: Path) -> Path:
    try:
        d.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ParameterError(f"cannot create the firmware build directory {d} "
                             f"({exc.strerror}): set {BUILD_DIR_ENV} to a writable "
                             f"directory") from None
    return d


def host_library_path() -> Path:
    """Where the host shared library is built (``build_dir()/host/libmagman_fw.so``)."""
    return build_dir() / "host" / "libmagman_fw.so"


def build_host_library(force: bool = False) -> Path:
    """Compile ``firmware/src`` into a shared library (when a source is newer); its path.

    Raises
    ------
    ParameterError
        No firmware sources or no C compiler (the message says which).
    RuntimeError
        The compiler failed (its output attached).
    """
    src = FIRMWARE_DIR / "src"
    if not src.is_dir():
        raise ParameterError(f"firmware sources not found at {src}: a wheel installs them as "
                             f"magman/_firmware, a source checkout has them in firmware/")
    cc = compiler()
    if cc is None:
        raise ParameterError("no C compiler found (set CC or install cc): backend 'c' needs one")
    out = host_library_path()
    deps = [src / s for s in _SOURCES] + [FIRMWARE_DIR / "include" / "magman_fw.h"]
    if not force and out.exists() and all(d.stat().st_mtime <= out.stat().st_mtime
                                          for d in deps):
        return out
    _make_dir(out.parent)
    tmp = out.with_suffix(f".{os.getpid()}.tmp")
    cmd = [cc, *WARNINGS, "-O2", "-fPIC", "-shared", f"-I{FIRMWARE_DIR / 'include'}",
           "-o", str(tmp), *[str(src / s) for s in _SOURCES], "-lm"]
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
            fp = ctypes.POINTER(ctypes.c_float)
            vp = ctypes.c_void_p
            ci, cf = ctypes.c_int, ctypes.c_float
            dp = ctypes.POINTER(ctypes.c_double)
            lib.mm_configure.argtypes = [vp, dp, ci]
            lib.mm_configure.restype = ci
            for name in ("mm_sizeof_step", "mm_sizeof_alloc_ws", "mm_sizeof_command"):
                getattr(lib, name).restype = ctypes.c_uint
            cd = ctypes.c_double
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


def _f32(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float32)


def _ptr(a: np.ndarray) -> ctypes._Pointer:
    return a.ctypes.data_as(ctypes.POINTER(ctypes.c_float))


# -- kernels (for the tests) ----------------------------------------------------------

def gain_matrix_c(coil_xy: np.ndarray, strength: float, depth: float,
                  position: np.ndarray) -> np.ndarray:
    """The C gain kernel's G (2, K) [N] for one ball at (x, y, h) [m]."""
    lib = library()
    xy = _f32(coil_xy)
    k = xy.shape[0]
    gx = np.zeros(k, np.float32)
    gy = np.zeros(k, np.float32)
    x, y, h = (float(v) for v in position)
    lib.mm_gain_kernel(x, y, h, _ptr(xy), k, strength, depth, _ptr(gx), _ptr(gy))
    return np.stack([gx, gy])


def weights_to_activations_c(w: np.ndarray, q: float, c3: float) -> np.ndarray:
    """The C inverse of the f^2 map (u in [0, 1])."""
    wa = _f32(np.ravel(w))
    out = np.zeros_like(wa)
    library().mm_weights_to_activations(_ptr(wa), wa.size, q, c3, _ptr(out))
    return out


class CAllocator:
    """The C allocation with its warm start (mirrors :class:`magman.allocation.Allocator`)."""

    def __init__(self, coil_xy: np.ndarray, strength: float, depth: float, q: float, c3: float,
                 regularization: float, exclusion_radius_m: float, max_iterations: int) -> None:
        self.lib = library()
        self.ws = ctypes.create_string_buffer(self.lib.mm_sizeof_alloc_ws())
        self.coil_xy = _f32(coil_xy)
        self.args = (float(strength), float(depth), float(q), float(c3))
        self.params = CAllocParams(regularization, exclusion_radius_m, max_iterations)

    def solve(self, positions: np.ndarray, forces: np.ndarray,
              warm_start: bool = True) -> CAllocResult:
        """Allocate for B balls at positions (B, 3) [m] and forces (B, 2) [N]."""
        p = _f32(np.atleast_2d(positions))
        f = _f32(np.atleast_2d(forces))
        res = CAllocResult()
        self.lib.mm_allocate(self.ws, ctypes.byref(self.params), _ptr(self.coil_xy),
                             self.coil_xy.shape[0], *self.args, _ptr(p), _ptr(f), p.shape[0],
                             int(warm_start), ctypes.byref(res))
        return res


# -- configuration ----------------------------------------------------------------------

def config_array(scenario: Any) -> np.ndarray:
    """The firmware's flat configuration (float64, CONFIG_SIZE) for a scenario.

    Read off a Python :class:`magman.step.ControlStep` of the same scenario
    (estimator, controller, allocation, supervisor and its motion limits), so
    both steps share every number.

    Raises
    ------
    ParameterError
        A part of the scenario the firmware does not implement (named).
    """
    from magman.estimation import DelayCompensatingPredictor, LinearObserver
    from magman.step import ControlStep, controller_field
    from magman.surface import FLAT_ARC, PLANE

    p = scenario.platform
    b = scenario.initial.n_balls
    k = p.coils.n_coils
    if not 1 <= b <= MAX_BALLS:
        raise ParameterError(f"initial.positions_m: the firmware takes 1..{MAX_BALLS} balls, "
                             f"got {b}")
    if k > MAX_COILS:
        raise ParameterError(f"coils: the firmware takes up to {MAX_COILS} coils, got {k}")
    est_kind = scenario.estimator.kind
    if est_kind not in ESTIMATOR_KINDS:
        raise ParameterError(f"estimator.kind = {est_kind!r} is not in the firmware "
                             f"(it has {sorted(ESTIMATOR_KINDS)})")
    ctrl_kind = scenario.controller_kind
    if ctrl_kind not in CONTROLLER_KINDS:
        raise ParameterError(f"controller.kind = {ctrl_kind!r} is not in the firmware "
                             f"(it has {sorted(CONTROLLER_KINDS)})")
    ref = ControlStep(scenario)
    surface_c = ref.surface
    if surface_c.kind not in (PLANE, FLAT_ARC):
        raise ParameterError(f"surface.profile = {p.surface.profile!r}: the firmware has "
                             f"the arc profile only")
    field = controller_field(scenario)
    alloc = scenario.allocation
    c = np.zeros(CONFIG_SIZE)

    def put(name: str, value: Any) -> None:
        v = np.ravel(np.asarray(value, dtype=float))
        c[_OFFSET[name]:_OFFSET[name] + v.size] = v

    put("n_balls", b)
    put("n_coils", k)
    put("dt", ref.dt)
    put("strength", field.strength)
    put("depth", field.depth_m)
    put("q", p.coils.f_quad * p.coils.i_max_a**2)
    put("c3", p.coils.f_cubic * p.coils.i_max_a**3)
    put("lam", alloc.regularization)
    put("r_excl", alloc.exclusion_radius_m)
    put("max_iter", alloc.max_iterations)
    put("surf_kind", 1 if surface_c.kind == FLAT_ARC else 0)
    if surface_c.kind == FLAT_ARC:
        put("surf_r", surface_c.params[0])
        put("surf_re", surface_c.params[1])
    est = ref.estimator
    m = est.model
    put("est_kind", ESTIMATOR_KINDS[est_kind])
    put("pitch", m.pitch_m)
    put("inertance", m.inertance_kg)
    put("friction", m.friction_b)
    put("use_slopes", 1 if m.surface is not None else 0)
    put("k_grav", m.mass_kg * m.gravity_m_s2 / m.inertance_kg)
    if isinstance(est, DelayCompensatingPredictor):
        put("r_var", est.r)
        put("force_var", est.force_var)
        put("rel_var", est.rel_var)
    else:
        obs = est if isinstance(est, LinearObserver) else est.observer
        put("gain0", obs.gain[0])
        put("gain1", obs.gain[1])
    ctrl = ref.controller
    cfg = scenario.controller
    put("ctrl_kind", CONTROLLER_KINDS[ctrl_kind])
    put("mass_scale", ctrl.ctx.mass_scale)

    def gains(g: Any) -> list[float]:
        return [g.kp, g.ki, g.kd, g.n, g.force_limit_n]

    if ctrl_kind == "position_hold":
        put("pid_y", gains(cfg.pid))
        put("target", ctrl.target)
    else:
        put("axis", ctrl.axis)
        put("pid_y", gains(cfg.pid_y))
        if ctrl_kind == "natural_oscillation":
            put("force_n", cfg.force_n)
            put("v_max", cfg.v_max_m_s)
            put("radius", ctrl.radius)
        else:
            put("pid_x", gains(cfg.pid_x))
            put("ref_speed", ctrl.reference.speed_m_s)
            put("ref_amp", ctrl.reference.amplitude_m)
            put("ref_period", ctrl.reference.period_s)
            put("phase", ctrl.phase)
    sv, lim = ref.supervisor.config, ref.supervisor.limits
    put("lost_timeout", sv.lost_timeout_s)
    put("max_frame_age", sv.max_frame_age_s)
    put("gate_sigmas", sv.gate_sigmas)
    put("reacquire", sv.reacquire_frames)
    put("div_margin", sv.divergence_margin_m)
    put("driver_timeout", sv.driver_timeout_s)
    put("speed_limit", lim.speed_max_m_s)
    put("accel_limit", lim.accel_max_m_s2)
    put("noise_std", lim.noise_std_m)
    put("bowl_radius", lim.bowl_radius_m)
    put("coil_xy", field.coil_xy)
    return c


class _Counts:
    """The part of :class:`magman.supervisor.Supervisor` that ``simulate()`` reads."""

    def __init__(self) -> None:
        self.counts: dict[str, int] = {}


class _Reference:
    """The part of the controller ``simulate()`` asks (whether it has a reference)."""

    def __init__(self, has_reference: bool) -> None:
        self.has_reference = has_reference

    def reference_positions(self, t: float) -> np.ndarray | None:
        return np.zeros((1, 2)) if self.has_reference else None


class CControlStep:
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
        self.scenario = scenario
        self.config = config_array(scenario)
        self.n_balls = int(self.config[0])
        self.n_coils = int(self.config[1])
        self.dt = float(self.config[_OFFSET["dt"]])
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
        self.supervisor = _Counts()
        self.controller = _Reference(scenario.controller_kind == "reference_tracking")
        self.reset()

    def reset(self, t_s: float = 0.0, positions_m: np.ndarray | None = None) -> None:
        """As :meth:`magman.step.ControlStep.reset`."""
        pos = self.scenario.initial.arrays()[0] if positions_m is None else \
            np.array(positions_m, dtype=float).reshape(self.n_balls, 2)
        p = np.zeros((MAX_BALLS, 2), np.float32)
        p[:self.n_balls] = pos
        self.lib.mm_step_reset(self._mem, float(t_s), _ptr(p))
        self.supervisor.counts = {}
        self.ticks = 0

    def step(self, t_s: float, measurements: Any, driver_status: Any = None) -> Any:
        """One control tick at ``t_s`` [s]; see :meth:`magman.step.ControlStep.step`."""
        from magman.measurement import Command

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
        self.lib.mm_step(self._mem, float(t_s), self._meas, len(ms), ok, age,
                         ctypes.byref(self._cmd))
        c, k = self._cmd, self.n_coils
        faults = tuple(name for i, name in enumerate(FAULT_BITS) if c.faults >> i & 1)
        for name in faults:
            self.supervisor.counts[name] = self.supervisor.counts.get(name, 0) + 1
        self.ticks += 1
        ref = np.ctypeslib.as_array(c.reference)[:2 * b].reshape(b, 2).astype(float)
        return Command(
            t_s=float(t_s),
            activations=np.ctypeslib.as_array(c.activations)[:k].astype(float),
            estimate=np.ctypeslib.as_array(c.estimate)[:4 * b].reshape(b, 4).astype(float),
            force_desired=np.ctypeslib.as_array(c.force_desired)[:2 * b].reshape(b, 2)
            .astype(float),
            force_model=np.ctypeslib.as_array(c.force_model)[:2 * b].reshape(b, 2)
            .astype(float),
            all_off=bool(c.all_off), faults=tuple(sorted(faults)),
            reference=ref if self.controller.has_reference else None)


# -- test vectors ---------------------------------------------------------------------
#
# Every vector is an input of the C code, the output the Python reference (float64)
# computes for it, and a tolerance derived from float32 rounding and the
# conditioning of that very problem.  u32 = 2^-24 is float32's unit roundoff.

U32 = 2.0**-24
"""Unit roundoff of float32 [-]."""


def _inverse_weight(w: np.ndarray, coils: Any) -> np.ndarray:
    from magman.coilfield import weight_to_activation

    return weight_to_activation(np.clip(w, 0.0, 1.0), coils)


def activation_tolerance(w: np.ndarray, dw: np.ndarray, coils: Any) -> np.ndarray:
    """Tolerance on u = f^-1(w) for weights known to +-dw.

    The interval [f^-1(w - dw), f^-1(w + dw)] (f^-1 is monotone), plus 4 u32
    for the C Newton iteration, which stops at one float32 ulp of 1 (2 u32) and
    rounds once more.  Near w = 0, where u ~ sqrt(w), a small dw is a large du:
    the interval captures that exactly.
    """
    u = _inverse_weight(w, coils)
    hi = _inverse_weight(w + dw, coils)
    lo = _inverse_weight(w - dw, coils)
    return np.maximum(hi - u, u - lo) + 4 * U32


def gain_tolerance(coil_xy: np.ndarray, pos: np.ndarray, strength: float, depth: float
                   ) -> np.ndarray:
    """Bound on |G_c - G| (2, K) of the float32 gain kernel at one position.

    Inputs are rounded to float32: |d(dx)| <= u (|x_k| + |x| + |dx|) (two
    roundings and the difference).  G_x = s dx / r2^3 with r2 = dx^2 + dy^2 + dz^2:
    first order, |dG_x| <= (s / r2^3) (|d dx| + 6 |dx| (|dx| |d dx| + |dy| |d dy|
    + |dz| |d dz|) / r2) plus the kernel's own 9 roundings (r2: 5, r2^3: 2,
    division and product: 2) on |G_x|, 9 u |G_x|; a factor 2 covers the second
    order terms.
    """
    x, y, h = (float(v) for v in pos)
    dz = depth + h
    dx = coil_xy[:, 0] - x
    dy = coil_xy[:, 1] - y
    r2 = dx * dx + dy * dy + dz * dz
    g = strength / r2**3
    ddx = U32 * (np.abs(coil_xy[:, 0]) + abs(x) + np.abs(dx))
    ddy = U32 * (np.abs(coil_xy[:, 1]) + abs(y) + np.abs(dy))
    ddz = U32 * (depth + abs(h) + abs(dz))
    rad = (np.abs(dx) * ddx + np.abs(dy) * ddy + abs(dz) * ddz) / r2
    tx = g * (ddx + 6 * np.abs(dx) * rad) + 9 * U32 * g * np.abs(dx)
    ty = g * (ddy + 6 * np.abs(dy) * rad) + 9 * U32 * g * np.abs(dy)
    return 2.0 * np.stack([tx, ty])


def allocation_tolerance(G: np.ndarray, F: np.ndarray, w: np.ndarray, ub: np.ndarray,
                         lam: float, dG: np.ndarray, dF: float) -> np.ndarray:
    """Bound on |w_c - w| (K,) of the allocation, from the conditioning of its solution.

    On the free set S (0 < w_k < ub_k) the minimiser is
    w_S = H^-1 G_S^T r = G_S^T M^-1 r, H = G_S^T G_S + lam I, M = lam I + G_S G_S^T,
    r = F - G_U ub_U.  Perturbing G by dG (|dG| elementwise, Frobenius norms
    below) and F by dF (per component; |dr| <= sqrt(m) dF + |dG_U ub_U|) gives,
    to first order, with |S| <= m (H has the problem's conditioning)
    |dw| <= |H^-1| (|G_S| |dr| + |dG_S| |e| + 2 |G_S| |dG_S| |w|), e = G w - F,
    and with |S| > m (H is singular up to lam, M is not)
    |dw| <= |dG_S| |M^-1| |r| + |G_S| |M^-1| (2 |G_S| |dG_S| |M^-1| |r| + |dr|);
    the float32 solve adds c u32 cond times the solution's scale, c = K + m + 2
    roundings in each accumulated sum.  Coils fixed at a bound whose multiplier
    is within 5 % of switching are counted into S (the solution map is
    Lipschitz across a change of the working set, with the larger set's
    constant).  A factor 2 covers the second-order terms.  Excluded coils
    (ub = 0) are exactly 0 in both.
    """
    m, K = G.shape
    e = G @ w - F
    v = G.T @ (-e / lam)  # the bound multipliers' dual values G_k . y
    free = (w > 0) & (w < ub)
    near = (ub > 0) & ~free & (np.abs(np.where(w <= 0, v, ub - v)) <=
                               0.05 * np.maximum(np.abs(v), 1e-12))
    S = free | near
    tol = np.zeros(K)
    if not np.any(S):
        return tol
    Gs = G[:, S]
    dGs = dG[:, S]
    ns = int(S.sum())
    ngs = float(np.linalg.norm(Gs, 2))
    ndgs = float(np.linalg.norm(dGs))
    nw = float(np.linalg.norm(w))
    up = (w >= ub) & (ub > 0) & ~S
    r = F - G[:, up] @ ub[up]
    dr = math.sqrt(m) * dF + float(np.linalg.norm(dG[:, up] @ ub[up]))
    c = K + m + 2
    if ns <= m:
        # primal: H = G_S^T G_S + lam I has the problem's own conditioning
        H = Gs.T @ Gs + lam * np.eye(ns)
        ev = np.linalg.eigvalsh(H)
        hinv = 1.0 / float(ev[0])
        bound = hinv * (ngs * dr + ndgs * float(np.linalg.norm(e)) + 2 * ngs * ndgs * nw) + \
            c * U32 * float(ev[-1]) * hinv * nw
    else:
        # dual: w_S = G_S^T M^-1 r, M = lam I + G_S G_S^T (m x m, full rank here):
        # |dw| <= |dG_S| |M^-1| |r| + |G_S| |M^-1| (2 |G_S| |dG_S| |M^-1| |r| + |dr|)
        M = lam * np.eye(m) + Gs @ Gs.T
        ev = np.linalg.eigvalsh(M)
        minv = 1.0 / float(ev[0])
        nr = float(np.linalg.norm(r))
        bound = ndgs * minv * nr + ngs * minv * (2 * ngs * ndgs * minv * nr + dr) + \
            c * U32 * float(ev[-1]) * minv * ngs * minv * nr
    tol[S] = 2.0 * bound
    return tol


def _ill_posed_natural(est: np.ndarray, ctrl: Any, dx: float, dv: float) -> bool:
    """A natural-oscillation branch (direction, speed limit, active radius) within reach."""
    pos, vel = est[:, :2], est[:, 2:4]
    along_v = np.abs(vel @ np.asarray(ctrl.axis).T).diagonal() if est.shape[0] > 1 else \
        np.abs(vel[:, 0] * ctrl.axis[:, 0] + vel[:, 1] * ctrl.axis[:, 1])
    speed = np.hypot(vel[:, 0], vel[:, 1])
    rho = np.hypot(pos[:, 0], pos[:, 1])
    return bool(np.any(np.abs(along_v - 5e-3) <= dv) or
                np.any(np.abs(speed - ctrl.config.v_max_m_s) <= dv) or
                np.any(np.abs(rho - ctrl.radius) <= dx))


def _memory(a: np.ndarray, t_scale: float) -> float:
    """sum_k ||A^k|| in the scaled state (x, T v) (units made commensurate by T)."""
    d = np.diag([1.0, t_scale])
    a_s = d @ a @ np.linalg.inv(d)
    total, ak = 0.0, np.eye(2)
    for _ in range(20000):
        n = float(np.linalg.norm(ak, 2))
        total += n
        if n < 1e-12:
            break
        ak = a_s @ ak
    return total


def estimator_memory(scenario: Any, estimator: Any) -> tuple[float, int]:
    """(sum of ||A^k||, ticks per step of A): how much earlier roundings add up.

    The estimation error of every linear estimator here evolves as
    e_{k+1} = A e_k + (rounding of step k); so |e| <= sum_k ||A^k|| max|rounding|.
    Observer (Eq. 5.5): A = Phi - L C per tick.  Predictor: per camera frame,
    A = (I - K C) Phi^n (n ticks per frame) with the steady-state Kalman gain K
    (the covariance recursion iterated to convergence at zero force).  Reset
    estimator: its velocity is the observer's.  Norms in the state (x, T_c v).
    """
    from magman.estimation import DelayCompensatingPredictor, LinearObserver

    p = scenario.platform
    dt = 1.0 / p.rates.control_rate_hz
    n = p.control_per_camera
    phi = np.array([[1.0, dt], [0.0, 1.0]])
    t_c = 1.0 / p.camera.rate_hz
    if isinstance(estimator, DelayCompensatingPredictor):
        pm = np.diag([estimator.r, 0.25])
        q = estimator.q_unit * estimator.force_var
        for _ in range(2000):
            for _ in range(n):
                pm = phi @ pm @ phi.T + q
            k = pm[:, 0] / (pm[0, 0] + estimator.r)
            pm = pm - np.outer(k, pm[0, :])
        a = (np.eye(2) - np.outer(k, [1.0, 0.0])) @ np.linalg.matrix_power(phi, n)
        return _memory(a, t_c), n
    obs = estimator if isinstance(estimator, LinearObserver) else estimator.observer
    a = phi - np.outer(obs.gain, [1.0 / p.coils.pitch_m, 0.0])
    return _memory(a, t_c), 1


def step_error_bounds(scenario: Any, estimator: Any, rho_max: float, v_max: float
                      ) -> tuple[float, float, float]:
    """(dx [m], dv [m/s], dF [N]): float32 error bounds of the C step's estimate and force.

    Rounding per tick and coordinate: x += dt v + dt^2 a / 2 and the
    correction round 6 times relative to |x| <= rho_max (the bowl), and
    v += dt a (+ correction) 4 times relative to |v| <= v_max; in the scaled
    state (x, T_c v) one tick contributes r = u32 (6 rho_max + 4 T_c v_max).
    The estimator adds them up with its memory S = sum ||A^k||
    (:func:`estimator_memory`, per step of A of n ticks: n r per step), and the
    prediction across the camera delay (<= 2 frames = 12 ticks) adds 12 r:
    |(dx, T_c dv)| <= (S n + 12) r.  Force: the PID's sensitivity to the
    position error, (K_P + K_D N / (1 + N dt) + K_I dt) / d_c per metre and
    axis (both PIDs for the tracking), times the mass scale, plus 10 u32 of
    the force limit for the PID's own roundings.
    """
    p = scenario.platform
    dt = 1.0 / p.rates.control_rate_hz
    t_c = 1.0 / p.camera.rate_hz
    mem, n = estimator_memory(scenario, estimator)
    r = U32 * (6.0 * rho_max + 4.0 * t_c * v_max)
    e = (mem * n + 12.0) * r
    dx, dv = e, e / t_c
    cfg = scenario.controller
    gains = [g for g in (getattr(cfg, "pid_x", None), getattr(cfg, "pid_y", None),
                         getattr(cfg, "pid", None)) if g is not None]
    sens = sum(g.kp + g.kd * g.n / (1.0 + g.n * dt) + g.ki * dt for g in gains)
    scale = p.ball.mass_kg / 0.110
    lim = max(g.force_limit_n for g in gains)
    df = scale * (sens / p.coils.pitch_m * dx + 10 * U32 * lim)
    return dx, dv, df


def step_vectors(scenario: Any, inputs: list[tuple[float, list, Any]]) -> dict[str, Any]:
    """Run the Python ControlStep on recorded inputs; the expected outputs and tolerances.

    ``inputs``: per tick (t_s, delivered measurements, driver status or None).
    Returns arrays: ``t`` (N,), ``expected`` (N, K) activations, ``tol`` (N, K),
    ``all_off`` (N,), ``ill_posed`` (N,) (a branch of the control law within the
    error bounds: tolerance 1, see :func:`step_error_bounds`), and the inputs.
    """
    from magman.coilfield import activation_to_weight
    from magman.step import ControlStep

    ref = ControlStep(scenario)
    p = scenario.platform
    lam = scenario.allocation.regularization
    coil_xy = ref.allocator.model.coil_xy
    strength, depth = ref.allocator.model.strength, ref.allocator.model.depth_m
    rho_max = float(ref.supervisor.limits.bowl_radius_m)
    dx, dv, df = step_error_bounds(scenario, ref.estimator, rho_max,
                                   ref.supervisor.limits.speed_max_m_s)
    natural = scenario.controller_kind == "natural_oscillation"
    n, k = len(inputs), ref.n_coils
    expected = np.zeros((n, k))
    tol = np.zeros((n, k))
    all_off = np.zeros(n, dtype=bool)
    ill = np.zeros(n, dtype=bool)
    ambiguous = False
    for i, (t, meas, status) in enumerate(inputs):
        cmd = ref.step(t, meas, driver_status=status)
        expected[i] = cmd.activations
        all_off[i] = cmd.all_off
        if cmd.all_off:
            continue
        est = cmd.estimate
        if natural:
            if _ill_posed_natural(est, ref.controller, dx, dv):
                ambiguous = True
            elif np.all(np.abs(est[:, 2] * ref.controller.axis[:, 0] + est[:, 3] *
                               ref.controller.axis[:, 1]) > 5e-3 + dv):
                ambiguous = False  # both steps take the direction of motion again
            if ambiguous:
                ill[i] = True
                tol[i] = 1.0
                continue
        pos = np.column_stack([est[:, :2], ref.surface.height(est[:, 0], est[:, 1])])
        G = ref.allocator.gain_matrix(pos)
        ub = ref.allocator.upper_bounds(pos)
        w = activation_to_weight(cmd.activations, p.coils)
        # the gains move with the estimate: |dG/dx| <= 7 |G| / d per metre (G ~ 1/|Delta|^5)
        dG = np.vstack([gain_tolerance(coil_xy, q, strength, depth) for q in pos]) + \
            7.0 * np.abs(G) * dx / depth
        dw = allocation_tolerance(G, cmd.force_desired.ravel(), w, ub, lam, dG, df)
        tol[i] = np.where(ub > 0, activation_tolerance(w, dw, p.coils), 4 * U32)
    return {"t": np.array([x[0] for x in inputs]), "expected": expected, "tol": tol,
            "all_off": all_off, "ill_posed": ill, "inputs": inputs,
            "bounds": {"dx_m": dx, "dv_m_s": dv, "df_n": df}}


def recorded_inputs(scenario: Any) -> list[tuple[float, list, Any]]:
    """Per-tick (t_s, delivered measurements, driver status) of a Python simulation."""
    from magman.simulation import simulate

    class _Rec:
        def __init__(self) -> None:
            self.ticks: list[tuple[float, list, Any]] = []

        def tick(self, k: int, t: float, delivered: list, status: Any, cmd: Any,
                 *truth: Any) -> None:
            self.ticks.append((t, list(delivered), status))

    rec = _Rec()
    simulate(scenario, recorder=rec)
    return rec.ticks


def kernel_vectors(scenario: Any, seed: int = 11, loop_s: float = 1.2,
                   n_cold: int = 30) -> dict[str, Any]:
    """Inputs, Python outputs and tolerances of the kernels: gain, f^-1, allocation.

    Positions cover the array and its surroundings (heights up to 1 cm); the
    allocation problems are a 270 Hz sequence (warm starts as in the loop) of a
    simulated run's estimates and desired forces, then cold single-ball and
    two-ball problems with forces up to 0.3 N (partly out of reach).  The
    tolerances come from float32 input rounding alone (the C code gets the
    float32-rounded inputs): :func:`gain_tolerance`, :func:`activation_tolerance`
    with dw = u32 w, :func:`allocation_tolerance` with dG from
    :func:`gain_tolerance` and dF = u32 |F|.
    """
    from magman.allocation import Allocator
    from magman.coilfield import activation_to_weight, weight_to_activation
    from magman.simulation import simulate
    from magman.step import controller_field
    from magman.surface import Bowl

    rng = np.random.default_rng(seed)
    p = scenario.platform
    fm = controller_field(scenario)
    xy = fm.coil_xy
    ext = float(np.max(np.abs(xy))) + p.coils.pitch_m
    f32 = lambda a: np.asarray(a, np.float32).astype(float)  # noqa: E731
    gpos = f32(np.column_stack([rng.uniform(-ext, ext, (64, 2)), rng.uniform(0, 0.01, 64)]))
    gexp = np.stack([np.vstack([fm.strength * (xy[:, 0] - q[0]), fm.strength *
                                (xy[:, 1] - q[1])]) /
                     (((xy[:, 0] - q[0])**2 + (xy[:, 1] - q[1])**2 + (fm.depth_m + q[2])**2)
                      ** 3)[None, :] for q in gpos])
    gtol = np.stack([gain_tolerance(xy, q, fm.strength, fm.depth_m) for q in gpos])
    w_in = np.concatenate([[0.0, -0.1, 1.0, 1.5, np.nan, 1e-12, 1e-6, 0.999999],
                           rng.uniform(0, 1, 56)])
    w_in = f32(w_in)
    u_exp = weight_to_activation(np.nan_to_num(w_in, nan=0.0), p.coils)
    u_tol = activation_tolerance(np.clip(np.nan_to_num(w_in, nan=0.0), 0, 1),
                                 U32 * np.abs(np.nan_to_num(w_in, nan=0.0)), p.coils)
    # allocation: a loop's sequence, then cold problems
    res = simulate(scenario.replace(duration_s=loop_s))
    surf = Bowl(p.surface).centre(p.ball.radius_m)
    problems = []
    for k in range(0, res.t.size, 1):
        est = res.estimates[k]
        problems.append((True, np.column_stack([est[:, :2], surf.height(est[:, 0], est[:, 1])]),
                         res.force_desired[k]))
    for b in (1, 1, 2):
        for _ in range(n_cold):
            pos = np.column_stack([rng.uniform(-0.05, 0.05, (b, 2)), np.zeros(b)])
            problems.append((False, pos, rng.uniform(-0.3, 0.3, (b, 2))))
    alloc = scenario.allocation
    allocators = {}
    rows = []
    for warm, pos, f in problems:
        pos, f = f32(pos), f32(f)
        b = pos.shape[0]
        a = allocators.setdefault(b, Allocator(fm, p.coils, alloc))
        r = a.solve(pos, f, warm_start=warm)
        G = a.gain_matrix(pos)
        ub = a.upper_bounds(pos)
        w = activation_to_weight(r.activations, p.coils)
        dG = np.vstack([gain_tolerance(xy, q, fm.strength, fm.depth_m) for q in pos])
        dw = allocation_tolerance(G, f.ravel(), w, ub, alloc.regularization, dG,
                                  U32 * float(np.max(np.abs(f))))
        tol = np.where(ub > 0, activation_tolerance(w, dw, p.coils), 4 * U32)
        rows.append((warm, pos, f, r.activations, tol))
    return {"coil_xy": xy, "strength": fm.strength, "depth": fm.depth_m,
            "q": p.coils.f_quad * p.coils.i_max_a**2, "c3": p.coils.f_cubic * p.coils.i_max_a**3,
            "gain_pos": gpos, "gain_expected": gexp, "gain_tol": gtol,
            "w_in": w_in, "u_expected": u_exp, "u_tol": u_tol,
            "alloc": rows, "alloc_params": (alloc.regularization, alloc.exclusion_radius_m,
                                            alloc.max_iterations)}


def _f(v: float) -> str:
    """A C float literal (NAN/INFINITY for the non-finite)."""
    v = float(v)
    if math.isnan(v):
        return "NAN"
    if math.isinf(v):
        return "INFINITY" if v > 0 else "-INFINITY"
    s = f"{np.float32(v):.9g}"
    if "e" not in s and "." not in s:
        s += ".0"
    return s + "f"


def _d(v: float) -> str:
    v = float(v)
    if math.isnan(v):
        return "(double)NAN"
    if math.isinf(v):
        return "(double)INFINITY" if v > 0 else "-(double)INFINITY"
    return repr(v)


def _arr(vals: Any, fmt: Any = _f, per_line: int = 8) -> str:
    vals = [fmt(v) for v in np.ravel(np.asarray(vals, dtype=float))]
    lines = [", ".join(vals[i:i + per_line]) for i in range(0, len(vals), per_line)]
    return "{\n    " + ",\n    ".join(lines) + "}" if vals else "{0}"


STEP_CASES: tuple[tuple[str, str, dict, float], ...] = (
    ("natural_oscillation", "natural_oscillation", {}, 1.2),
    ("reference_tracking", "reference_tracking", {}, 1.2),
    ("thesis_observer", "thesis_observer", {}, 1.2),
    ("reset_estimator", "natural_oscillation", {"estimator": {"kind": "reset"}}, 1.0),
    ("faults_frames", "natural_oscillation",
     {"faults": {"outlier_rate": 0.2, "duplicate_rate": 0.1, "out_of_order_rate": 0.1,
                 "late_rate": 0.1, "frame_loss_rate": 0.1}}, 2.0),
    ("faults_ball_lost", "natural_oscillation",
     {"faults": {"ball_removed_s": 0.6, "ball_returned_s": 1.2}}, 2.0),
    ("faults_driver_stall", "natural_oscillation",
     {"faults": {"driver_stall_windows_s": [[0.4, 0.5]]}}, 1.0),
    ("faults_nan", "natural_oscillation", {}, 1.2),
)
"""Whole-step vector cases: (name, base scenario, table overrides, duration [s])."""


def step_case_scenario(base: str, overrides: dict, duration_s: float) -> Any:
    """The scenario of a step case (a shipped scenario with tables overridden)."""
    import tomllib

    from magman.scenario import SCENARIO_DIR, scenario_from_dict

    d = tomllib.loads((SCENARIO_DIR / f"{base}.toml").read_text())
    for key, table in overrides.items():
        d[key] = {**d.get(key, {}), **table}
    d["duration_s"] = duration_s
    return scenario_from_dict(d)


def _inject_nan(inputs: list[tuple[float, list, Any]]) -> list[tuple[float, list, Any]]:
    """NaN, inf and absurd positions and a NaN capture time at a few ticks (case faults_nan)."""
    from dataclasses import replace

    out = list(inputs)
    bad = [np.nan, np.inf, 1e30, -1e30]
    j = 0
    for i, (t, ms, st) in enumerate(out):
        if ms and i > 30 and i % 37 == 0:
            m = ms[0]
            if j % 5 == 4:
                ms = [replace(m, capture_s=float("nan"))]
            else:
                pos = np.array(m.positions_m, dtype=float)
                pos[0, j % 2] = bad[j % 4]
                ms = [replace(m, positions_m=pos)]
            out[i] = (t, ms, st)
            j += 1
    return out


QUICK_CASES: tuple[tuple[str, str, dict, float], ...] = (
    ("natural_oscillation", "natural_oscillation", {}, 0.6),
    ("faults_ball_lost", "natural_oscillation",
     {"faults": {"ball_removed_s": 0.25, "ball_returned_s": 0.5}}, 0.9),
    ("faults_nan", "natural_oscillation", {}, 0.6),
)
"""A short subset of :data:`STEP_CASES` for the default test suite."""


def write_vectors_c(path: str | Path, cases: tuple = STEP_CASES, loop_s: float = 1.2,
                    n_cold: int = 30) -> dict[str, int]:
    """Generate the C test vectors (kernels and whole steps) into ``path`` (a .c file).

    Returns the vector counts per group.  The file includes ``vectors.h``
    (``firmware/tests``) and is compiled with the runner for the host and
    the target.
    """
    from magman.scenario import builtin_scenario

    base = builtin_scenario("natural_oscillation")
    kv = kernel_vectors(base, loop_s=loop_s, n_cold=n_cold)
    k = kv["coil_xy"].shape[0]
    o = ['/* Generated by magman.firmware.write_vectors_c from the Python reference. */',
         '#pragma GCC diagnostic ignored "-Wmissing-braces" /* flat initialisers */',
         '#include <math.h>', '#include "vectors.h"', '']
    o.append(f"const float vk_coil_xy[{k}][2] = {_arr(kv['coil_xy'])};")
    o.append(f"const float vk_strength = {_f(kv['strength'])}, vk_depth = {_f(kv['depth'])}, "
             f"vk_q = {_f(kv['q'])}, vk_c3 = {_f(kv['c3'])};")
    o.append(f"const int vk_n_coils = {k};")
    ng = len(kv["gain_pos"])
    o.append(f"const int vk_n_gain = {ng};")
    o.append(f"const float vk_gain_pos[{ng}][3] = {_arr(kv['gain_pos'])};")
    o.append(f"const float vk_gain_exp[{ng}][2][{k}] = {_arr(kv['gain_expected'])};")
    o.append(f"const float vk_gain_tol[{ng}][2][{k}] = {_arr(kv['gain_tol'])};")
    nw = len(kv["w_in"])
    o.append(f"const int vk_n_w = {nw};")
    o.append(f"const float vk_w_in[{nw}] = {_arr(kv['w_in'])};")
    o.append(f"const float vk_u_exp[{nw}] = {_arr(kv['u_expected'])};")
    o.append(f"const float vk_u_tol[{nw}] = {_arr(kv['u_tol'])};")
    rows = kv["alloc"]
    na = len(rows)
    lam, rex, mit = kv["alloc_params"]
    o.append(f"const float vk_alloc_lam = {_f(lam)}, vk_alloc_rexcl = {_f(rex)};")
    o.append(f"const int vk_alloc_maxit = {mit}, vk_n_alloc = {na};")
    recs = []
    for warm, pos, f, u, tol in rows:
        b = pos.shape[0]
        pp = np.zeros((MAX_BALLS, 3))
        pp[:b] = pos
        ff = np.zeros((MAX_BALLS, 2))
        ff[:b] = f
        recs.append(f"{{{b}, {int(warm)}, {_arr(pp)}, {_arr(ff)}, {_arr(u)}, {_arr(tol)}}}")
    o.append(f"const vec_alloc_t vk_alloc[{na}] = {{\n" + ",\n".join(recs) + "};")
    counts = {"gain": ng, "inverse": nw, "allocation": na}
    names = []
    for name, scen, over, dur in cases:
        sc = step_case_scenario(scen, over, dur)
        inputs = recorded_inputs(sc)
        if name == "faults_nan":
            inputs = _inject_nan(inputs)
        v = step_vectors(sc, inputs)
        cfg = config_array(sc)
        b = sc.initial.n_balls
        init = np.zeros((MAX_BALLS, 2))
        init[:b] = sc.initial.arrays()[0]
        meas, ticks = [], []
        est_exp = []
        ref_est = _python_estimates(sc, inputs)
        for (t, ms, st), off, ill, e in zip(inputs, v["all_off"], v["ill_posed"], ref_est,
                                            strict=True):
            first = len(meas)
            for m in ms[:MAX_MEAS]:
                pos = np.full((MAX_BALLS, 2), np.nan)
                pos[:b] = np.asarray(m.positions_m, dtype=float).reshape(b, 2)
                meas.append(f"{{{_d(m.capture_s)}, {int(m.frame_id)}, {_arr(pos)}, 0}}")
            ok, age = (-1, 0.0) if st is None else (int(bool(st.ok)),
                                                     float(st.last_ack_age_s))
            ticks.append(f"{{{_d(t)}, {_d(age)}, {first}, {min(len(ms), MAX_MEAS)}, {ok}, "
                         f"{int(off)}, {int(ill)}}}")
            ee = np.zeros((MAX_BALLS, 4))
            ee[:b] = e
            est_exp.append(ee)
        n = len(ticks)
        o.append(f"static const double c_{name}_cfg[{cfg.size}] = {_arr(cfg, _d, 4)};")
        o.append(f"static const float c_{name}_init[{MAX_BALLS}][2] = {_arr(init)};")
        o.append(f"static const vec_tick_t c_{name}_ticks[{n}] = {{\n" + ",\n".join(ticks) +
                 "};")
        o.append(f"static const mm_measurement_t c_{name}_meas[{max(len(meas), 1)}] = {{\n" +
                 (",\n".join(meas) if meas else "{0}") + "};")
        o.append(f"static const float c_{name}_exp[{n}][{k}] = {_arr(v['expected'])};")
        o.append(f"static const float c_{name}_tol[{n}][{k}] = {_arr(v['tol'])};")
        o.append(f"static const float c_{name}_est[{n}][{MAX_BALLS}][4] = "
                 f"{_arr(np.array(est_exp))};")
        bd = v["bounds"]
        names.append(f'{{"{name}", c_{name}_cfg, {cfg.size}, c_{name}_init, {n}, '
                     f'c_{name}_ticks, c_{name}_meas, &c_{name}_exp[0][0], &c_{name}_tol[0][0], '
                     f'&c_{name}_est[0][0][0], {_f(bd["dx_m"])}, {_f(bd["dv_m_s"])}}}')
        counts[name] = n
    o.append(f"const int v_n_cases = {len(names)};")
    o.append(f"const vec_case_t v_cases[{len(names)}] = {{\n" + ",\n".join(names) + "};")
    Path(path).write_text("\n".join(o) + "\n")
    return counts


def _python_estimates(scenario: Any, inputs: list[tuple[float, list, Any]]) -> np.ndarray:
    """The Python ControlStep's estimate (N, B, 4) on the recorded inputs."""
    from magman.step import ControlStep

    ref = ControlStep(scenario)
    return np.array([ref.step(t, ms, driver_status=st).estimate for t, ms, st in inputs])


# -- cross build and emulation -------------------------------------------------------

QEMU_MACHINE = "netduinoplus2"
"""QEMU's STM32F405 board (Cortex-M4F, the STM32F407 Discovery's flash and SRAM map)."""

ICOUNT_SHIFT = 9
"""QEMU -icount shift: every instruction advances the virtual clock by 2^9 ns."""


def cross_compiler() -> str | None:
    """arm-none-eabi-gcc, if installed."""
    return shutil.which("arm-none-eabi-gcc")


def qemu_arm() -> str | None:
    """qemu-system-arm, if installed."""
    return shutil.which("qemu-system-arm")


def _make(target: str, build: Path, extra: str = "") -> Path:
    cmd = ["make", "-s", "-C", str(FIRMWARE_DIR), target, f"BUILD={build}"]
    if extra:
        cmd.append(f"EXTRA={extra}")
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{proc.stdout}\n{proc.stderr}")
    return build


def build_vectors_elf(vectors_c: Path, build: Path, extra: str = "") -> Path:
    """Cross-compile the vector runner with ``vectors_c`` into ``build/vectors.elf``."""
    _make_dir(build)
    target = build / "vectors.c"
    if Path(vectors_c).resolve() != target.resolve():
        shutil.copyfile(vectors_c, target)
    elf = build / "vectors.elf"
    elf.unlink(missing_ok=True)
    _make("cross-vectors", build, extra)
    return elf


def build_host_runner(vectors_c: Path, out: Path) -> Path:
    """Compile the vector runner for the host with the strict flags."""
    cc = compiler()
    if cc is None:
        raise ParameterError("no C compiler found (set CC or install cc)")
    src = FIRMWARE_DIR / "src"
    cmd = [cc, *WARNINGS, "-O2", f"-I{FIRMWARE_DIR / 'include'}", f"-I{FIRMWARE_DIR / 'tests'}",
           "-o", str(out), str(FIRMWARE_DIR / "tests" / "runner.c"),
           str(FIRMWARE_DIR / "tests" / "run_host.c"), str(vectors_c),
           *[str(src / s) for s in _SOURCES], "-lm"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"host runner build failed:\n{proc.stderr[:4000]}")
    return out


def parse_runner_output(text: str) -> dict[str, Any]:
    """Groups ``{name: (passed, total)}``, totals and (under QEMU) instruction counts."""
    groups: dict[str, tuple[int, int]] = {}
    out: dict[str, Any] = {"groups": groups, "max_step_ticks": {}, "max_step_at": {}}
    for line in text.splitlines():
        parts = line.split()
        if not parts:
            continue
        if parts[0].startswith("calib_"):
            k, v = parts[0].split("=")
            out[k] = int(v)
        elif parts[0] == "max_step_count":
            out["max_step_ticks"][parts[1]] = int(parts[2])
            out["max_step_at"][parts[1]] = int(parts[4])
        elif parts[0] == "PASS":
            p, t = parts[1].split("/")
            out["passed"], out["total"] = int(p), int(t)
        elif len(parts) >= 2 and "/" in parts[1]:
            p, t = parts[1].split("/")
            groups[parts[0]] = (int(p), int(t))
    if "calib_spin_ticks" in out:
        per = (out["calib_spin_ticks"] - out["calib_overhead_ticks"]) / \
            out["calib_spin_instructions"]
        out["ticks_per_instruction"] = per
        out["max_step_instructions"] = {k: int(round(v / per))
                                        for k, v in out["max_step_ticks"].items()}
    return out


def run_qemu(elf: Path, timeout_s: float = 600.0) -> str:
    """Run a semihosting ELF under qemu-system-arm with -icount; its output."""
    q = qemu_arm()
    if q is None:
        raise ParameterError("qemu-system-arm not found")
    cmd = [q, "-M", QEMU_MACHINE, "-nographic", "-monitor", "none", "-serial", "none",
           "-semihosting-config", "enable=on,target=native",
           "-icount", f"shift={ICOUNT_SHIFT},align=off,sleep=off", "-kernel", str(elf)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s)
    return proc.stdout + proc.stderr


def elf_sizes(elf: Path) -> dict[str, int]:
    """Flash (text + data initialisers) and RAM (data + bss + stack) of an ELF [bytes]."""
    proc = subprocess.run(["arm-none-eabi-size", "-A", str(elf)], capture_output=True,
                          text=True, check=True)
    sec: dict[str, int] = {}
    for line in proc.stdout.splitlines():
        parts = line.split()
        if len(parts) == 3 and parts[0].startswith("."):
            sec[parts[0]] = int(parts[1])
    flash = sum(sec.get(s, 0) for s in (".isr_vector", ".text", ".ARM.exidx", ".data"))
    ram = sum(sec.get(s, 0) for s in (".data", ".bss", ".stack"))
    return {"flash_bytes": flash, "ram_bytes": ram, **{f"section{k}": v for k, v in sec.items()}}


# Cortex-M4 instruction timings (ARM Cortex-M4 TRM r0p1, Table 3-1; FPU: Table 7-1),
# the upper end of each range, zero-wait-state memory (the STM32F4's ART accelerator
# hitting; flash wait states on a miss are not included).
_BRANCH = 4  # 1 + P, pipeline refill P <= 3
_TIMING = {
    "vdiv": 14, "vsqrt": 14, "vmla": 3, "vmls": 3, "vnmla": 3, "vnmls": 3, "vfma": 3,
    "vfms": 3, "vfnma": 3, "vfnms": 3, "vldr": 2, "vstr": 2, "ldr": 2, "ldrb": 2,
    "ldrh": 2, "ldrsb": 2, "ldrsh": 2, "str": 2, "strb": 2, "strh": 2, "ldrd": 3,
    "strd": 3, "mla": 2, "mls": 2, "sdiv": 12, "udiv": 12, "mrs": 2, "dsb": 4, "isb": 4,
}


def _reg_count(args: str) -> int:
    """Registers in a {..} list, ranges and D registers (two words) included."""
    inner = args[args.find("{") + 1:args.find("}")]
    n = 0
    for part in inner.split(","):
        part = part.strip()
        if "-" in part:
            a, b = part.split("-")
            k = int(b.strip()[1:]) - int(a.strip()[1:]) + 1
        else:
            k = 1
        n += 2 * k if part.startswith("d") else k
    return n


def instruction_cycles(text: str) -> int:
    """Upper bound of one instruction's cycles from its disassembly (mnemonic args)."""
    parts = text.split(None, 1)
    mnem = parts[0].split(".")[0].lower()
    args = parts[1] if len(parts) > 1 else ""
    base = mnem
    # strip condition codes and the s suffix for the lookup
    for suffix in ("eq", "ne", "cs", "cc", "mi", "pl", "vs", "vc", "hi", "ls", "ge", "lt",
                   "gt", "le", "al"):
        if base.endswith(suffix) and base[:-2] in _TIMING:
            base = base[:-2]
    if mnem in ("push", "pop", "ldm", "ldmia", "ldmdb", "stm", "stmia", "stmdb", "vpush",
                "vpop", "vldmia", "vstmia", "vldmdb", "vstmdb", "vldm", "vstm"):
        n = 1 + _reg_count(args)
        return n + (_BRANCH - 1 if "pc" in args else 0)
    if mnem.startswith(("b", "cb")) and mnem not in ("bic", "bics", "bfi", "bfc"):
        return _BRANCH
    if mnem in ("ldr",) and args.split(",")[0].strip() == "pc":
        return 2 + _BRANCH - 1
    if mnem.startswith(("mov", "add")) and args.split(",")[0].strip() == "pc":
        return _BRANCH
    return _TIMING.get(base, _TIMING.get(mnem, 1))


def returns_ok(addr: dict[str, int]) -> bool:
    """The symbols trace_step needs are there."""
    return "mm_step" in addr


def trace_step(elf: Path, timeout_s: float = 600.0) -> dict[str, Any]:
    """Exact instructions and a cycle bound of the one mm_step the runner brackets.

    Runs a runner built with ``VEC_TRACE_CASE``/``VEC_TRACE_TICK`` under QEMU with
    one instruction per translation block and the execution log (``-d
    exec,nochain``) streamed through a pipe; every executed PC between the
    markers is counted, and each is charged the documented worst-case cycles of
    its instruction (:func:`instruction_cycles`).
    """
    import bisect
    import collections
    import re
    import tempfile

    nm = subprocess.run(["arm-none-eabi-nm", "-n", str(elf)], capture_output=True, text=True,
                        check=True).stdout
    syms = []
    for line in nm.splitlines():
        p = line.split()
        if len(p) >= 3 and p[1] in "tTwW":
            syms.append((int(p[0], 16) & ~1, p[2]))
    addr = {n: a for a, n in syms}
    begin, end = addr["vec_marker_begin"], addr["vec_marker_end"]
    if not returns_ok(addr):
        raise RuntimeError("the ELF has no mm_step")
    dis = subprocess.run(["arm-none-eabi-objdump", "-d", "--no-show-raw-insn", str(elf)],
                         capture_output=True, text=True, check=True).stdout
    ins = {}
    for line in dis.splitlines():
        m = re.match(r"\s*([0-9a-f]+):\s+(\S.*)$", line)
        if m:
            ins[int(m.group(1), 16)] = m.group(2).split(";")[0].split("@")[0].strip()
    # exactly mm_step: from its entry to the return into the runner (the address
    # after a "bl <mm_step>")
    step_pc = addr["mm_step"]
    order = sorted(ins)
    returns = {order[i + 1] for i, a in enumerate(order[:-1])
               if ins[a].startswith("bl") and f"{step_pc:x} <mm_step>" in ins[a]}
    hist: collections.Counter = collections.Counter()
    with tempfile.TemporaryDirectory() as d:
        fifo = os.path.join(d, "trace")
        os.mkfifo(fifo)
        q = subprocess.Popen([qemu_arm() or "qemu-system-arm", "-M", QEMU_MACHINE,
                              "-nographic", "-monitor", "none", "-serial", "none",
                              "-semihosting-config", "enable=on,target=native",
                              "-singlestep", "-d", "exec,nochain", "-D", fifo,
                              "-kernel", str(elf)],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        inside = armed = False
        try:
            with open(fifo) as f:
                for line in f:
                    i = line.find("[")
                    if i < 0:
                        continue
                    pc = int(line[i + 10:i + 18], 16)
                    if pc == begin:
                        armed = True
                    elif armed and not inside and pc == step_pc:
                        inside = True
                    if inside and pc in returns:
                        break
                    if pc == end:
                        break
                    if inside:
                        hist[pc] += 1
        finally:
            q.kill()
            q.wait(timeout=timeout_s)
    starts = [a for a, _ in syms]
    by_fn: collections.Counter = collections.Counter()
    cycles = 0
    for pc, c in hist.items():
        by_fn[syms[bisect.bisect_right(starts, pc) - 1][1]] += c
        cycles += c * instruction_cycles(ins.get(pc, "nop"))
    return {"instructions": int(sum(hist.values())), "cycles_bound": int(cycles),
            "by_function": dict(by_fn.most_common())}


# -- processor in the loop ----------------------------------------------------------------
#
# The controller device's serial messages (docs/protocol.md, "Controller device"):
# frames as every magman frame (magic, version, type, flags, seq, payload, CRC-32),
# COBS-encoded and 0x00-delimited on the serial line.

MSG_MEASUREMENT = 0x05
MSG_CONFIG = 0x06
MSG_STEP = 0x07


def encode_config(seq: int, config: np.ndarray, t0_s: float, positions_m: np.ndarray) -> bytes:
    """CONFIG frame: the flat configuration (f64) and the balls' positions at ``t0_s``."""
    import struct

    from magman.protocol import _frame

    cfg = np.ascontiguousarray(config, dtype="<f8")
    pos = np.ascontiguousarray(positions_m, dtype="<f4").reshape(-1, 2)
    payload = struct.pack("<HBBd", cfg.size, pos.shape[0], 0, float(t0_s)) + cfg.tobytes() + \
        pos.tobytes()
    return _frame(MSG_CONFIG, 0, seq, payload)


def encode_measurement(seq: int, t_s: float, measurements: Any, n_balls: int,
                       driver_status: Any = None) -> bytes:
    """MEASUREMENT frame: the tick time and the frames delivered since the last tick."""
    import struct

    from magman.protocol import _frame

    ms = list(measurements)[-MAX_MEAS:]
    drv, age = 0, 0.0
    if driver_status is not None:
        drv = 1 if driver_status.ok else 2
        age = float(driver_status.last_ack_age_s)
    body = [struct.pack("<dBBBBf", float(t_s), n_balls, len(ms), drv, 0, age)]
    for m in ms:
        pos = np.asarray(m.positions_m, dtype="<f4").reshape(n_balls, 2)
        body.append(struct.pack("<di", float(m.capture_s), int(m.frame_id)) + pos.tobytes())
    return _frame(MSG_MEASUREMENT, 0, seq, b"".join(body))


def decode_step(frame: bytes) -> dict[str, Any]:
    """A STEP frame's fields (CRC checked): activations, estimate, forces, faults."""
    import struct

    from magman.protocol import ProtocolError, crc32

    if len(frame) < 24 or frame[0] != 0x4D or frame[2] != MSG_STEP:
        raise ProtocolError("not a STEP frame")
    if crc32(frame[:-4]) != struct.unpack("<I", frame[-4:])[0]:
        raise ProtocolError("STEP frame fails its CRC")
    answered, faults, k, b, flag = struct.unpack("<IIHBB", frame[8:20])
    codes = np.frombuffer(frame, "<u2", k, 20)
    rest = np.frombuffer(frame, "<f4", 8 * b, 20 + 2 * k).reshape(b, 8) if b else \
        np.zeros((0, 8), np.float32)
    return {"answered": answered, "faults": faults, "all_off": bool(frame[3] & 1),
            "flag": flag, "activations": codes.astype(float) / 65535.0,
            "estimate": rest[:, :4].astype(float), "force_desired": rest[:, 4:6].astype(float),
            "force_model": rest[:, 6:8].astype(float)}


def build_pil_elf(build: Path | None = None) -> Path:
    """Cross-compile the controller device firmware (``pil.elf`` in ``build`` or build_dir())."""
    build = _make_dir(build or build_dir())
    _make("cross-pil", build)
    return build / "pil.elf"


class PILControlStep:
    """The control step in the emulated microcontroller (processor in the loop).

    Starts ``qemu-system-arm`` with the controller device firmware
    (:func:`build_pil_elf`), its USART on a loopback TCP socket, configures it
    with the scenario (CONFIG) and then runs every tick over the serial link:
    MEASUREMENT out, STEP back.  Same interface as
    :class:`magman.step.ControlStep` (``reset``, ``step``, ``surface``).  The
    emulator runs free (no -icount); the round trip (~160 bytes on the emulated
    serial line per tick) measured 0.7 ms median here, with TCP_NODELAY on both
    ends (without it, Nagle and delayed ACKs add 40 ms).

    Parameters
    ----------
    scenario : Scenario
        As for :class:`CControlStep`.
    timeout_s : float
        Longest wait for a STEP reply before the step gives all-off [s].
    """

    def __init__(self, scenario: Any, timeout_s: float = 0.05) -> None:
        import socket
        import time

        from magman.protocol import CobsStream
        from magman.surface import Bowl

        if qemu_arm() is None or cross_compiler() is None:
            raise ParameterError("controller.backend = 'pil' needs qemu-system-arm and "
                                 "arm-none-eabi-gcc")
        self.scenario = scenario
        self.config = config_array(scenario)
        self.n_balls = int(self.config[0])
        self.n_coils = int(self.config[1])
        self.timeout_s = float(timeout_s)
        p = scenario.platform
        self.surface = Bowl(p.surface).centre(p.ball.radius_m)
        self.supervisor = _Counts()
        self.controller = _Reference(scenario.controller_kind == "reference_tracking")
        self.elf = build_pil_elf()
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        self.proc = subprocess.Popen(
            [qemu_arm() or "qemu-system-arm", "-M", QEMU_MACHINE, "-nographic", "-monitor",
             "none", "-serial", f"tcp:127.0.0.1:{port},server=on,wait=on,nodelay=on", "-kernel",
             str(self.elf)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        deadline = time.monotonic() + 10.0
        while True:
            try:
                self.sock = socket.create_connection(("127.0.0.1", port), timeout=1.0)
                break
            except OSError:
                if time.monotonic() > deadline or self.proc.poll() is not None:
                    self.close()
                    raise RuntimeError("the emulated controller did not come up") from None
                time.sleep(0.05)
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.stream = CobsStream(max_frame=8192)
        self.seq = 0
        self.timeouts = 0
        self.reset()

    def _send(self, frame: bytes) -> int:
        from magman.protocol import cobs_encode_frame

        seq = self.seq
        self.sock.sendall(cobs_encode_frame(frame))
        self.seq = (self.seq + 1) & 0xFFFFFFFF
        return seq

    def _reply(self, seq: int, timeout_s: float) -> dict[str, Any] | None:
        import time

        end = time.monotonic() + timeout_s
        while True:
            left = end - time.monotonic()
            if left <= 0:
                return None
            self.sock.settimeout(left)
            try:
                data = self.sock.recv(4096)
            except TimeoutError:
                return None
            if not data:
                raise RuntimeError("the emulated controller closed its serial port")
            for f in self.stream.feed(data):
                try:
                    r = decode_step(bytes(f))
                except ValueError:
                    continue
                if r["answered"] == seq:
                    return r

    def reset(self, t_s: float = 0.0, positions_m: np.ndarray | None = None) -> None:
        """Configure and reset the device (CONFIG); as :meth:`ControlStep.reset`."""
        pos = self.scenario.initial.arrays()[0] if positions_m is None else \
            np.array(positions_m, dtype=float).reshape(self.n_balls, 2)
        # Bytes that reach the emulated UART before the firmware has enabled its receiver
        # are lost, so the first CONFIG may go unanswered: send it again (a CONFIG is
        # idempotent: it configures and resets), for at most 5 s.
        r = None
        for _ in range(10):
            seq = self._send(encode_config(self.seq, self.config, t_s, pos))
            r = self._reply(seq, 0.5)
            if r is not None:
                break
        if r is None or r["faults"] != 0:
            raise RuntimeError("the emulated controller did not accept its configuration")
        self.supervisor.counts = {}

    def step(self, t_s: float, measurements: Any, driver_status: Any = None) -> Any:
        """One tick on the device; a missing or bad reply gives all coils off."""
        from magman.measurement import Command

        b = self.n_balls
        seq = self._send(encode_measurement(self.seq, t_s, measurements, b, driver_status))
        r = self._reply(seq, self.timeout_s)
        if r is None:
            self.timeouts += 1
            z = np.zeros((b, 2))
            return Command(t_s=float(t_s), activations=np.zeros(self.n_coils),
                           estimate=np.full((b, 4), np.nan), force_desired=z, force_model=z,
                           all_off=True, faults=("controller_timeout",))
        faults = tuple(n for i, n in enumerate(FAULT_BITS) if r["faults"] >> i & 1)
        for n in faults:
            self.supervisor.counts[n] = self.supervisor.counts.get(n, 0) + 1
        return Command(t_s=float(t_s), activations=r["activations"], estimate=r["estimate"],
                       force_desired=r["force_desired"], force_model=r["force_model"],
                       all_off=r["all_off"], faults=faults, reference=None)

    def close(self) -> None:
        """Stop the emulator."""
        with contextlib.suppress(Exception):
            self.sock.close()
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(timeout=5)

    def __del__(self) -> None:
        with contextlib.suppress(Exception):
            self.close()
