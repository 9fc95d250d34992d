"""The FMUs' variables: one table per part, for both the C and the modelDescription.

Each part's variables are listed once here, in value-reference order per type
(Real, Integer, Boolean: FMI 2.0 numbers each type on its own).  The table
writes the generated C header ``fmu_model.h`` (a ``VR_*`` macro per variable,
the start values and what each may be set as, the scenario's structural
constants) and the ``<ModelVariables>`` of ``modelDescription.xml``
(:mod:`magman.fmu.package`), so the two cannot disagree.

Units are SI; the variables carry the scenario's values as start values.  Arrays
are named as FMI's structured naming convention writes them, 1-based:
``u[1]`` … ``u[K]``, ``x[1]`` … ``x[B]``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from magman.coilfield import f_squared
from magman.compiled import compile as compile_model
from magman.firmware.configuration import config_array
from magman.firmware.host import C_SOURCES
from magman.firmware.layout import FIELDS, MAX_BALLS, MAX_COILS
from magman.firmware.plant import MAX_COILS as PLANT_MAX_COILS
from magman.firmware.plant import MAX_SURFACE
from magman.layouts import FP
from magman.params import ParameterError

__all__ = ["FIXED", "INPUT", "OUTPUT", "TUNABLE", "Part", "Variable", "controller_part",
           "plant_part", "unsupported_reason"]

FIXED, TUNABLE, INPUT, OUTPUT = 0, 1, 2, 3
"""What a variable may be set as (``MM_FMU_*`` of ``fmu_part.h``)."""


@dataclass(frozen=True)
class Variable:
    """One scalar variable of an FMU.

    Attributes
    ----------
    name : str
        Its FMI name (``"u[3]"``).
    type : str
        ``"Real"``, ``"Integer"`` or ``"Boolean"``.
    vr : int
        Value reference (per type, from 0).
    kind : int
        :data:`FIXED`, :data:`TUNABLE`, :data:`INPUT` or :data:`OUTPUT`; a constant
        (structural) value is an :data:`OUTPUT` with causality ``local``.
    start : float
        Start value (inputs and parameters) or the value before the first step.
    unit : str
        SI unit (``"1"`` for a pure number; "" for Integer and Boolean, which have none).
    description : str
        One line for the importing tool.
    macro : str
        ``VR_*`` name of the first element of its array in C ("" for none).
    causality, variability : str
        FMI's.
    """

    name: str
    type: str
    vr: int
    kind: int
    start: float
    unit: str
    description: str
    macro: str = ""
    causality: str = "parameter"
    variability: str = "fixed"


@dataclass
class Part:
    """One FMU's variables and the constants its C code is compiled with.

    Attributes
    ----------
    name : str
        ``"plant"`` or ``"controller"``.
    model_identifier : str
        The FMU's model identifier (its binaries' file name).
    description : str
        The model's description.
    variables : list of Variable
    constants : dict
        C macro name -> value (int, float or a list of floats: an array).
    sources : tuple of str
        The C files (relative to the firmware directory) the FMU is built from.
    step_s : float
        The control period: the communication step [s].
    duration_s : float
        The scenario's duration (the default experiment's stop time) [s].
    """

    name: str
    model_identifier: str
    description: str
    variables: list[Variable] = field(default_factory=list)
    constants: dict[str, Any] = field(default_factory=dict)
    sources: tuple[str, ...] = ()
    step_s: float = 0.0
    duration_s: float = 0.0

    def add(self, name: str, type_: str, kind: int, start: Any, unit: str, description: str,
            macro: str = "", count: int = 0) -> None:
        """Append a scalar (count 0) or an array ``name[1..count]`` of variables.

        ``start`` is one value, or a sequence of ``count`` values.
        """
        causality, variability = {
            FIXED: ("parameter", "fixed"), TUNABLE: ("parameter", "tunable"),
            INPUT: ("input", "continuous" if type_ == "Real" else "discrete"),
            OUTPUT: ("output", "discrete")}[kind]
        if type_ == "Real" and not unit:
            unit = "1"  # dimensionless: a unit all the same, with no base-unit exponent
        n = max(count, 1)
        values = list(start) if np.ndim(start) else [start] * n
        if len(values) != n:
            raise ValueError(f"{name}: {len(values)} start values for {n} elements")
        vr0 = sum(1 for v in self.variables if v.type == type_)
        for i, value in enumerate(values):
            self.variables.append(Variable(
                name=f"{name}[{i + 1}]" if count else name, type=type_, vr=vr0 + i, kind=kind,
                start=value, unit=unit, description=description.replace("{i}", str(i + 1)),
                macro=macro if i == 0 else "", causality=causality,
                variability=variability))

    def constant(self, name: str, type_: str, start: Any, unit: str, description: str,
                 macro: str = "") -> None:
        """Append a structural value: readable, never set (causality ``local``, constant)."""
        vr = sum(1 for v in self.variables if v.type == type_)
        self.variables.append(Variable(name, type_, vr, OUTPUT, start, unit, description,
                                       macro, causality="local", variability="constant"))

    @property
    def exposed(self) -> list[Variable]:
        """The variables modelDescription.xml lists (not the configuration's spare capacity)."""
        return [v for v in self.variables if v.causality != "_hidden"]

    def of_type(self, type_: str) -> list[Variable]:
        """The variables of one type, in value-reference order."""
        return [v for v in self.variables if v.type == type_]


def unsupported_reason(scenario: Any, part: str) -> str | None:
    """Why an FMU of ``part`` cannot represent ``scenario`` (None: it can).

    The plant FMU is the simplified model seen through the camera model, without
    injected faults; the controller FMU is whatever the firmware runs
    (:func:`magman.firmware.config_array` names what it lacks).
    """
    if part != "plant":
        return None
    if scenario.sensor.mode != "model":
        return (f"sensor.mode = {scenario.sensor.mode!r}: the plant FMU's camera is the camera "
                f"model (zero-order hold, delay, Gaussian noise), not rendered frames; use "
                f"sensor.mode = 'model'")
    if scenario.faults.active:
        return ("[faults] are active: the plant FMU injects no faults; remove the [faults] "
                "table (the controller FMU takes such a scenario)")
    if scenario.model != "simplified":
        return (f"model = {scenario.model!r}: the plant FMU is the simplified model "
                f"(firmware/src/plant.c); use model = 'simplified'")
    return None


def _camera(part: Part, scenario: Any, noise: bool) -> None:
    cam = scenario.platform.camera
    if noise:
        part.add("camera_noise_std_m", "Real", FIXED, cam.noise_std_m, "m",
                 "camera: standard deviation of the Gaussian position noise per axis",
                 "VR_NOISE_STD")
    part.add("camera_rate_hz", "Real", FIXED, cam.rate_hz, "Hz", "camera: frame rate f_cam",
             "VR_CAMERA_RATE")
    delay = scenario.sensor.processing_delay_s if scenario.sensor.add_processing_delay else 0.0
    part.add("camera_processing_delay_s", "Real", FIXED, delay, "s",
             "camera: processing delay added to delay_samples periods", "VR_PROCESSING_DELAY")


def _common_constants(part: Part, scenario: Any) -> None:
    p = scenario.platform
    dt = 1.0 / p.rates.control_rate_hz
    part.step_s = dt
    part.duration_s = float(scenario.duration_s)
    part.constants.update(MM_FMU_BALLS=scenario.initial.n_balls, MM_FMU_COILS=p.coils.n_coils,
                          MM_FMU_DT=dt)


def plant_part(scenario: Any) -> Part:
    """The plant FMU's variables and constants for a scenario (SI units).

    Raises
    ------
    ParameterError
        The FMU cannot represent the scenario (:func:`unsupported_reason`).
    """

    why = unsupported_reason(scenario, "plant")
    if why is not None:
        raise ParameterError(why)
    p = scenario.platform
    model = compile_model(scenario, agent="activation")  # the plant side alone
    K, B = p.coils.n_coils, scenario.initial.n_balls
    if K > PLANT_MAX_COILS or np.asarray(model.sp[0]).size > MAX_SURFACE:
        raise ParameterError(f"coils: the plant FMU takes up to {PLANT_MAX_COILS} coils, got {K}")

    fmax = float(f_squared(p.coils.i_max_a, p.coils))
    nominal = p.coils.coefficient * fmax * p.ball.force_scale  # field_model, factor apart
    part = Part("plant", "magman_plant",
                "magman twin: steel balls on the coil platform's surface, seen by its camera "
                f"({B} ball(s), {K} coils; scenario {scenario.name!r})")
    _common_constants(part, scenario)
    pl = p.plant
    pos0, vel0, _ = scenario.initial.arrays()
    part.add("tilt_deg", "Real", FIXED, pl.tilt_deg, "deg",
             "tilt of the platform against the horizontal", "VR_TILT_DEG")
    part.add("tilt_azimuth_deg", "Real", FIXED, pl.tilt_azimuth_deg, "deg",
             "direction in the platform's xy plane in which the surface falls",
             "VR_TILT_AZIMUTH_DEG")
    part.add("gravity_m_s2", "Real", FIXED, pl.gravity_m_s2, "m/s2",
             "gravitational acceleration", "VR_GRAVITY")
    part.add("friction_b", "Real", FIXED, pl.friction_b, "kg/s", "viscous friction b",
             "VR_FRICTION_B")
    part.add("rolling_resistance", "Real", FIXED, pl.rolling_resistance, "",
             "rolling resistance mu_r (a force mu_r N against the motion)",
             "VR_ROLLING_RESISTANCE")
    part.add("restitution", "Real", FIXED, pl.restitution, "",
             "coefficient of restitution of ball-ball impacts", "VR_RESTITUTION")
    part.add("ball_mass_kg", "Real", FIXED, p.ball.mass_kg, "kg", "ball mass m (inertance 7/5 m)",
             "VR_BALL_MASS")
    part.add("attraction_n", "Real", FIXED, pl.attraction_n, "N",
             "ball-ball attraction of two 10 mm balls 25 mm apart (several balls)",
             "VR_ATTRACTION_N")
    part.add("coil_coefficient_factor", "Real", FIXED, pl.coil_coefficient_factor, "",
             "the coils' strength relative to the controller's model", "VR_COIL_FACTOR")
    _camera(part, scenario, noise=True)
    for name, start, unit, what in (("x0", pos0[:, 0], "m", "initial x of ball {i}"),
                                    ("y0", pos0[:, 1], "m", "initial y of ball {i}"),
                                    ("vx0", vel0[:, 0], "m/s", "initial x velocity of ball {i}"),
                                    ("vy0", vel0[:, 1], "m/s", "initial y velocity of ball {i}")):
        part.add(name, "Real", FIXED, start, unit, what, f"VR_{name.upper()}", B)
    part.add("u", "Real", INPUT, 0.0, "", "coil {i}'s activation (0..1; held over the step)",
             "VR_U", K)
    for name, start, unit, what in (("x", pos0[:, 0], "m", "true x of ball {i}'s centre"),
                                    ("y", pos0[:, 1], "m", "true y of ball {i}'s centre"),
                                    ("vx", vel0[:, 0], "m/s", "true x velocity of ball {i}"),
                                    ("vy", vel0[:, 1], "m/s", "true y velocity of ball {i}")):
        part.add(name, "Real", OUTPUT, start, unit, what, f"VR_{name.upper()}", B)
    for name, what in (("x_meas", "camera: ball {i}'s x in the newest delivered frame"),
                       ("y_meas", "camera: ball {i}'s y in the newest delivered frame")):
        part.add(name, "Real", OUTPUT, 0.0, "m", what, f"VR_{name.upper()}", B)
    part.add("seed", "Integer", FIXED, int(scenario.seed), "",
             "camera noise seed (numpy's default_rng(seed), as simulate())", "VR_SEED")
    part.add("camera_delay_samples", "Integer", FIXED, p.camera.delay_samples, "",
             "camera: delivery delay in camera periods", "VR_DELAY_SAMPLES")
    part.add("event", "Integer", OUTPUT, 0, "",
             "0 running; 1 a ball left the surface; 2 a non-finite state (the run ended)",
             "VR_EVENT")
    part.add("impacts", "Integer", OUTPUT, 0, "", "ball-ball impacts so far", "VR_IMPACTS")
    part.add("valid", "Boolean", OUTPUT, False, "",
             "camera: ball {i} was seen in the newest delivered frame", "VR_VALID", B)
    f = model.fp[0]
    sp = np.asarray(model.sp[0], dtype=float).ravel()
    part.constants.update(
        MM_FMU_SURFACE_KIND=int(model.kind), MM_FMU_N_SURFACE=max(sp.size, 1),
        mm_fmu_surface=list(sp) if sp.size else [0.0],
        mm_fmu_coil_xy=[list(map(float, c)) for c in model.coils[0, 0]],
        MM_FMU_STRENGTH_NOMINAL=nominal, MM_FMU_DEPTH=float(f[FP.depth]),
        MM_FMU_BALL_RADIUS=float(f[FP.ball_radius]), MM_FMU_PHYSICS_DT=float(f[FP.physics_dt]),
        MM_FMU_RHO_MAX=float(f[FP.rho_max]), MM_FMU_ACT_Q=float(f[FP.act_q]),
        MM_FMU_ACT_C3=float(f[FP.act_c3]))
    if nominal * pl.coil_coefficient_factor != float(f[FP.strength]):
        raise RuntimeError("the plant's coil strength is not nominal x factor: "
                           "magman.coilfield.field_model changed; update magman.fmu")
    part.sources = ("fmu/fmu_common.c", "fmu/plant_fmu.c", "src/plant.c", "src/random.c")
    return part


def _config_unit(unit: str, i: int) -> str:
    units = [u.strip() for u in unit.split(",")]
    u = units[i] if len(units) > 1 and i < len(units) else units[0]
    return "1" if u in ("1", "-", "") else u.replace("^", "")


def controller_part(scenario: Any) -> Part:
    """The controller FMU's variables and constants for a scenario (SI units).

    Its parameters are the firmware's configuration array
    (:func:`magman.firmware.config_array`, ``config_fields.toml``), element by
    element: value reference = offset.

    Raises
    ------
    ParameterError
        The FMU or the firmware cannot represent the scenario (named).
    """

    why = unsupported_reason(scenario, "controller")
    if why is not None:
        raise ParameterError(why)
    cfg = config_array(scenario)
    p = scenario.platform
    K, B = p.coils.n_coils, scenario.initial.n_balls
    part = Part("controller", "magman_controller",
                f"magman controller: the firmware's control step ({scenario.controller_kind}, "
                f"{scenario.estimator.kind} estimator; {B} ball(s), {K} coils; scenario "
                f"{scenario.name!r})")
    _common_constants(part, scenario)
    structural = {"n_balls", "n_coils", "dt", "surf_kind", "est_kind", "ctrl_kind"}
    for fld in FIELDS:
        used = fld.width
        if "MM_MAX_BALLS" in fld.width_expr:
            used = fld.width // MAX_BALLS * B
        elif "MM_MAX_COILS" in fld.width_expr:
            used = fld.width // MAX_COILS * K
        for i in range(fld.width):
            name = fld.name if fld.width == 1 else f"{fld.name}[{i + 1}]"
            vr = fld.offset + i  # the table's offsets are contiguous (magman.firmware.layout)
            unit = _config_unit(fld.unit, i)
            value = float(cfg[vr])
            if i >= used:  # capacity beyond this scenario's balls or coils: not exposed
                part.variables.append(Variable(name, "Real", vr, OUTPUT, value, unit,
                                               fld.doc, causality="_hidden",
                                               variability="constant"))
            elif fld.name in structural:
                part.constant(name, "Real", value, unit, f"config: {fld.doc}")
            else:
                part.variables.append(Variable(name, "Real", vr, FIXED, value, unit,
                                               f"config: {fld.doc}"))
    _camera(part, scenario, noise=False)
    pos0 = scenario.initial.arrays()[0]
    part.add("x0", "Real", FIXED, pos0[:, 0], "m", "ball {i}'s x at the start (the estimate's)",
             "VR_X0", B)
    part.add("y0", "Real", FIXED, pos0[:, 1], "m", "ball {i}'s y at the start (the estimate's)",
             "VR_Y0", B)
    part.add("x_meas", "Real", INPUT, 0.0, "m", "camera: ball {i}'s x in the newest frame",
             "VR_X_MEAS", B)
    part.add("y_meas", "Real", INPUT, 0.0, "m", "camera: ball {i}'s y in the newest frame",
             "VR_Y_MEAS", B)
    part.add("u", "Real", OUTPUT, 0.0, "", "coil {i}'s activation (0..1)", "VR_U", K)
    for name, unit, what in (("x_est", "m", "estimated x of ball {i}"),
                             ("y_est", "m", "estimated y of ball {i}"),
                             ("vx_est", "m/s", "estimated x velocity of ball {i}"),
                             ("vy_est", "m/s", "estimated y velocity of ball {i}")):
        part.add(name, "Real", OUTPUT, 0.0, unit, what, f"VR_{name.upper()}", B)
    part.add("camera_delay_samples", "Integer", FIXED, p.camera.delay_samples, "",
             "camera: delivery delay in camera periods", "VR_DELAY_SAMPLES")
    part.add("faults", "Integer", OUTPUT, 0, "",
             "supervisor: this tick's fault bits (magman.firmware.FAULT_BITS)", "VR_FAULTS")
    part.add("valid", "Boolean", INPUT, False, "", "camera: ball {i} was seen in the newest frame",
             "VR_VALID", B)
    part.add("all_off", "Boolean", OUTPUT, True, "",
             "supervisor: every coil is off (a fault, or no ball acquired)", "VR_ALL_OFF")
    part.sources = ("fmu/fmu_common.c", "fmu/controller_fmu.c",
                    *(f"src/{s}" for s in C_SOURCES))
    return part
