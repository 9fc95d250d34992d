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

Units: SI throughout, as in the Python; the arrays crossing into C are float32.
"""

from __future__ import annotations

import ctypes
import os
import shutil
import subprocess
import threading
from pathlib import Path
from typing import Any

import numpy as np

from magman.params import ParameterError

FIRMWARE_DIR = Path(__file__).resolve().parents[2] / "firmware"
"""The firmware sources (present in a source checkout)."""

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


def host_library_path() -> Path:
    """Where the host shared library is built."""
    return FIRMWARE_DIR / "build" / "host" / "libmagman_fw.so"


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
        raise ParameterError(f"firmware sources not found at {src} (a source checkout has them)")
    cc = compiler()
    if cc is None:
        raise ParameterError("no C compiler found (set CC or install cc): backend 'c' needs one")
    out = host_library_path()
    deps = [src / s for s in _SOURCES] + [FIRMWARE_DIR / "include" / "magman_fw.h"]
    if not force and out.exists() and all(d.stat().st_mtime <= out.stat().st_mtime
                                          for d in deps):
        return out
    out.parent.mkdir(parents=True, exist_ok=True)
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
