"""The twin's plant in C (``firmware/src/plant.c``), double precision, from Python.

``plant.c`` is :func:`magman.dynamics.simplified.simplified_advance_into` in C99
with the same IEEE operations in the same order, so it equals the compiled Python
plant to rounding (``tests/test_plant_c.py``).  It is built into the host library
but needs nothing of the core (``magman_plant.h`` and ``plant.c`` are
self-contained).  Its parameters are one C structure (:class:`CPlantParams`),
filled from the numbers a compiled model holds for a member (:func:`plant_params`):
a structure rather than a second field table, since they never cross a serial link
and its C caller (an FMU) sets the members directly; :func:`check_layout` checks it
against the compiled C.  Units: SI; the arrays crossing into C are float64.
"""

from __future__ import annotations

import ctypes
import threading
from typing import TYPE_CHECKING, Any

import numpy as np

from magman.firmware.host import library
from magman.layouts import FP
from magman.params import ParameterError

if TYPE_CHECKING:  # annotations only: magman.compiled sits above this package
    from magman.compiled import Model

__all__ = ["EVENT_CODES", "MAX_COILS", "MAX_SURFACE", "WORK_SLOTS", "CPlant", "CPlantParams",
           "check_layout", "plant_library", "plant_params", "plant_params_of_model"]

MAX_COILS = 64
"""``MM_PLANT_MAX_COILS``: coils the structure holds."""
MAX_SURFACE = 3
"""``MM_PLANT_MAX_SURFACE``: parameters of the largest surface kind."""
WORK_SLOTS = 10
"""``MM_PLANT_WORK_SLOTS``: the scratch is WORK_SLOTS x B x 4 doubles."""
EVENT_CODES = {0: None, 1: "left_surface", 2: "non_finite_state", -1: "bad_input"}
"""``mm_plant_advance``'s return codes (0..2 those of :data:`magman.dynamics.EVENTS`)."""

_D = ctypes.c_double
_DP = ctypes.POINTER(_D)


class CPlantParams(ctypes.Structure):
    """``mm_plant_params_t``: the plant's constants (SI units, see ``magman_plant.h``)."""

    _fields_ = [("kind", ctypes.c_int), ("n_coils", ctypes.c_int),
                ("surface", _D * MAX_SURFACE), ("coil_xy", (_D * 2) * MAX_COILS),
                ("strength", _D), ("depth", _D), ("mass", _D), ("inertance", _D),
                ("gravity", _D * 3), ("friction_b", _D), ("rolling_resistance", _D),
                ("attraction", _D), ("ball_radius", _D), ("restitution", _D),
                ("physics_dt", _D), ("rho_max", _D)]


# FP column -> structure member: the constants advance_one passes the Python plant
_SCALARS = (("strength", FP.strength), ("depth", FP.depth), ("mass", FP.mass),
            ("inertance", FP.inertance), ("friction_b", FP.friction_b),
            ("rolling_resistance", FP.rolling_resistance), ("attraction", FP.attraction),
            ("ball_radius", FP.ball_radius), ("restitution", FP.restitution),
            ("physics_dt", FP.physics_dt), ("rho_max", FP.rho_max))

_lock = threading.Lock()
_bound: ctypes.CDLL | None = None


def plant_library() -> ctypes.CDLL:
    """The host library (built on first use) with the plant's functions bound."""
    global _bound
    with _lock:
        if _bound is None:
            lib = library()
            lib.mm_plant_advance.argtypes = [ctypes.POINTER(CPlantParams), _DP, _DP, ctypes.c_int,
                                             _D, _DP, ctypes.POINTER(ctypes.c_long)]
            lib.mm_plant_advance.restype = ctypes.c_int
            lib.mm_plant_surface_local.argtypes = [ctypes.POINTER(CPlantParams), _D, _D, _DP]
            lib.mm_plant_sizeof_params.restype = ctypes.c_uint
            lib.mm_plant_offsets.argtypes = [ctypes.POINTER(ctypes.c_uint)]
            _bound = lib
        return _bound


def check_layout() -> None:
    """Raise RuntimeError unless :class:`CPlantParams` is the compiled C structure.

    Compares ``sizeof`` and every member's ``offsetof`` (the C reports them,
    ``mm_plant_offsets``) with the binding's.
    """
    lib = plant_library()
    n = len(CPlantParams._fields_)
    offsets = (ctypes.c_uint * n)()
    lib.mm_plant_offsets(offsets)
    ours = [getattr(CPlantParams, name).offset for name, _ in CPlantParams._fields_]
    size = lib.mm_plant_sizeof_params()
    if size != ctypes.sizeof(CPlantParams) or list(offsets) != ours:
        raise RuntimeError(f"mm_plant_params_t (sizeof {size}, offsets {list(offsets)}) "
                           f"differs from CPlantParams (sizeof {ctypes.sizeof(CPlantParams)}, "
                           f"offsets {ours})")


def plant_params(fp: np.ndarray, sp: np.ndarray, coil_xy: np.ndarray, kind: int
                 ) -> CPlantParams:
    """The C plant's constants from one member's row of a compiled model.

    Parameters
    ----------
    fp : ndarray, (>= len(FP),)
        The member's float parameters (columns :data:`magman.layouts.FP`, SI units).
    sp : ndarray, (P,)
        The centre surface's parameters [m or 1/m], P <= :data:`MAX_SURFACE`.
    coil_xy : ndarray, (K, 2)
        The plant's coil axes [m], K <= :data:`MAX_COILS`.
    kind : int
        The surface kind (:mod:`magman.surface`).

    Raises
    ------
    ParameterError
        Too many coils or surface parameters, or an fp row shorter than the layout.
    """
    f = np.asarray(fp, dtype=float)
    s = np.asarray(sp, dtype=float).ravel()
    c = np.asarray(coil_xy, dtype=float)
    if f.ndim != 1 or f.size < len(FP):
        raise ParameterError(f"fp must be one member's row of >= {len(FP)} columns, "
                             f"got shape {f.shape}")
    if s.size > MAX_SURFACE:
        raise ParameterError(f"sp has {s.size} surface parameters, the C plant holds "
                             f"{MAX_SURFACE}")
    if c.ndim != 2 or c.shape[1] != 2 or c.shape[0] > MAX_COILS:
        raise ParameterError(f"coil_xy must be (K, 2) with K <= {MAX_COILS}, got {c.shape}")
    p = CPlantParams()
    p.kind = int(kind)
    p.n_coils = c.shape[0]
    np.ctypeslib.as_array(p.surface)[:s.size] = s
    np.ctypeslib.as_array(p.coil_xy)[:c.shape[0]] = c
    for name, col in _SCALARS:
        setattr(p, name, float(f[col]))
    np.ctypeslib.as_array(p.gravity)[:] = f[FP.gx:FP.gx + 3]
    return p


def plant_params_of_model(model: Model, m: int = 0) -> CPlantParams:
    """:func:`plant_params` of member ``m`` of a compiled model (:func:`magman.compile`)."""
    return plant_params(model.fp[m], model.sp[m], model.coils[m, 0], model.kind)


class CPlant:
    """The C plant of B balls with its scratch: advance a state a period at a time.

    ``params`` are the constants (:func:`plant_params`), ``n_balls`` B.
    """

    def __init__(self, params: CPlantParams, n_balls: int) -> None:
        if not (isinstance(n_balls, int | np.integer) and n_balls >= 1):
            raise ParameterError(f"n_balls must be an integer >= 1, got {n_balls!r}")
        self.lib = plant_library()
        self.params = params
        self.n_balls = int(n_balls)
        self.work = np.zeros((WORK_SLOTS, self.n_balls, 4))
        self.impacts = ctypes.c_long(0)

    def advance(self, x: np.ndarray, w: np.ndarray, dt: float) -> tuple[np.ndarray, Any]:
        """The state (B, 4) [m, m/s] after dt [s] with the coil weights ``w`` (K,) held.

        Returns (new state, event): the event as :meth:`magman.dynamics.PlantModel.advance`
        (None, ``"left_surface"``, ``"non_finite_state"``), or ``"bad_input"``.
        ``x`` is not changed; ball-ball impacts accumulate in ``self.impacts``.
        """
        xs = np.array(x, dtype=float, order="C")
        if xs.shape != (self.n_balls, 4):
            raise ParameterError(f"state must have shape ({self.n_balls}, 4), got {xs.shape}")
        wa = np.ascontiguousarray(w, dtype=float)
        if wa.shape != (self.params.n_coils,):
            raise ParameterError(f"weights must have shape ({self.params.n_coils},), "
                                 f"got {wa.shape}")
        code = self.lib.mm_plant_advance(ctypes.byref(self.params), xs.ctypes.data_as(_DP),
                                         wa.ctypes.data_as(_DP), self.n_balls, float(dt),
                                         self.work.ctypes.data_as(_DP), ctypes.byref(self.impacts))
        return xs, EVENT_CODES.get(code, f"code {code}")

    def surface_local(self, x: float, y: float) -> np.ndarray:
        """h [m], hx, hy [-], hxx, hxy, hyy [1/m] of the centre surface at (x, y) [m]."""
        out = np.zeros(6)
        self.lib.mm_plant_surface_local(ctypes.byref(self.params), float(x), float(y),
                                        out.ctypes.data_as(_DP))
        return out
