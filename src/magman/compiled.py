"""The compiled model of the batched loops: named array layouts, ``Model``, ``State``.

A batched loop (:mod:`magman.batch`, :mod:`magman.envs.vector`) holds M
*members* -- scenarios of one structure -- as arrays with a leading member
dimension.  Constants live in an immutable :class:`Model` built by
:func:`compile`; everything that changes lives in a :class:`State` made by
:meth:`Model.initial_state` and advanced in place by the compiled kernels.

The columns of the per-member parameter and counter arrays are named, as
MuJoCo's ``mjModel``/``mjData`` fields: each layout is a ``namedtuple``
instance of column indices (numba freezes a global namedtuple as compile-time
constants, so ``fp[m, FP.dt]`` costs what ``fp[m, 0]`` costs).  Each layout
is built from one table of ``(field, unit, meaning)`` rows, the place its
fields are documented:

* :data:`FP` (:data:`FP_TABLE`): float parameters, ``Model.fp`` (M, len(FP)).
* :data:`IP` (:data:`IP_TABLE`): integer parameters, ``Model.ip`` (M, len(IP)).
* :data:`IS` (:data:`IS_TABLE`): integer state, ``State.ist`` (M, len(IS)).
* :data:`FS` (:data:`FS_TABLE`): float state, ``State.fst`` (M, len(FS)).

A loop that keeps more per member extends a layout with :func:`layout`
(``IS_ENV = layout("ISEnv", IS_TABLE + ...)``): the base fields keep their
columns, so the shared kernels read them unchanged.
"""

from __future__ import annotations

import math
from collections import namedtuple
from collections.abc import Sequence
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from magman.control import NaturalOscillation
from magman.dynamics import PlantSpec, make_model
from magman.dynamics.simplified import ADVANCE_WORK_SLOTS
from magman.params import ParameterError
from magman.scenario import Scenario
from magman.simulation import build_source
from magman.step import ControlStep
from magman.surface import Bowl

__all__ = ["ENDED", "FALLBACK", "FP", "FP_TABLE", "FS", "FS_TABLE", "IP", "IP_TABLE", "IS",
           "IS_TABLE", "RUNNING", "History", "Model", "State", "batch_structure", "compile",
           "layout", "plant_side_reason", "unsupported_reason"]

Row = tuple[str, str, str]
"""One field of a layout: (name, unit, meaning)."""


def layout(name: str, table: tuple[Row, ...]) -> Any:
    """The namedtuple instance ``(0, 1, 2, ...)`` whose field names are the table's names.

    Parameters
    ----------
    name : str
        The namedtuple type's name.
    table : tuple of (name, unit, meaning)
        The fields in column order.

    Returns
    -------
    namedtuple
        ``L.field`` is the column of ``field``; ``len(L)`` the number of columns.

    Examples
    --------
    >>> L = layout("L", (("a", "s", "first"), ("b", "m", "second")))
    >>> L.b, len(L)
    (1, 2)
    """
    names = [row[0] for row in table]
    return namedtuple(name, names)(*range(len(names)))


FP_TABLE: tuple[Row, ...] = (
    # plant (magman.dynamics.simplified.simplified_advance_into)
    ("dt", "s", "control period"),
    ("rho_max", "m", "radius of the surface's edge (a ball beyond it is lost)"),
    ("strength", "N m^5", "coil field strength of the plant"),
    ("depth", "m", "depth of the coil points below the flat region (plant)"),
    ("mass", "kg", "ball mass"),
    ("inertance", "kg", "ball inertance (mass + rolling inertia)"),
    ("gx", "m/s^2", "gravity, x"),
    ("gy", "m/s^2", "gravity, y"),
    ("gz", "m/s^2", "gravity, z"),
    ("friction_b", "kg/s", "viscous friction"),
    ("rolling_resistance", "-", "rolling resistance coefficient"),
    ("attraction", "N m^4", "ball-ball attraction coefficient c in c / d^4"),
    ("ball_radius", "m", "ball radius"),
    ("restitution", "-", "ball-ball coefficient of restitution"),
    ("physics_dt", "s", "longest plant substep"),
    ("act_q", "-", "activation map: quadratic coefficient f_quad i_max^2"),
    ("act_c3", "-", "activation map: cubic coefficient f_cubic i_max^3"),
    # camera model
    ("cam_period", "s", "camera frame period"),
    ("cam_delay", "s", "camera delivery delay"),
    # supervisor
    ("gate_speed", "m/s", "motion gate: largest ball speed"),
    ("gate_accel", "m/s^2", "motion gate: largest ball acceleration"),
    ("gate_noise", "m", "motion gate: measurement noise standard deviation"),
    ("bowl_radius", "m", "measurements beyond it are rejected"),
    ("lost_timeout", "s", "a ball unseen this long is lost"),
    ("max_frame_age", "s", "older frames are rejected"),
    ("gate_sigmas", "-", "motion gate width in noise standard deviations"),
    ("divergence_margin", "m", "allowed distance of a measurement from the estimate"),
    # estimator (DelayCompensatingPredictor)
    ("est_inertance", "kg", "estimator model: inertance"),
    ("est_friction_b", "kg/s", "estimator model: viscous friction"),
    ("est_k_grav", "m/s^2", "estimator model: m g / inertance"),
    ("est_r", "m^2", "measurement variance"),
    ("est_force_var", "N^2", "process noise: force variance"),
    ("est_rel_var", "-", "process noise: relative force variance"),
    # controller (NaturalOscillation and its perpendicular PID)
    ("osc_force", "N", "push along the axis"),
    ("osc_mass_scale", "-", "push scale for the ball mass"),
    ("osc_v_max", "m/s", "no push above this speed"),
    ("osc_radius", "m", "no push beyond this radius"),
    ("pid_kp", "-", "PID proportional gain (error in pitches)"),
    ("pid_ki_dt", "-", "PID integral gain times the control period"),
    ("pid_kd", "-", "PID derivative gain"),
    ("pid_n", "-", "PID derivative filter coefficient"),
    ("pid_den", "-", "PID derivative filter denominator 1 + n dt"),
    ("pid_limit", "-", "PID output limit"),
    ("pid_pitch", "m", "PID error scale (coil pitch)"),
    ("pid_scale", "N", "PID output to force"),
    # allocation (magman.allocation)
    ("alloc_strength", "N m^5", "coil field strength of the allocation's model"),
    ("alloc_depth", "m", "depth of the coil points (allocation's model)"),
    ("alloc_lambda", "-", "regularisation"),
    ("alloc_exclusion", "m", "exclusion radius"),
    ("alloc_q", "-", "activation map of the allocation: quadratic coefficient"),
    ("alloc_c3", "-", "activation map of the allocation: cubic coefficient"),
    ("alloc_tiny", "N", "forces below this count as zero"),
)
FP = layout("FP", FP_TABLE)
"""Columns of the float parameters ``fp`` (M, len(FP)); see :data:`FP_TABLE`."""

IP_TABLE: tuple[Row, ...] = (
    ("n_ticks", "-", "control ticks of the run"),
    ("max_iterations", "-", "allocation: most active-set iterations"),
    ("max_segments", "-", "estimator: most force segments kept"),
    ("has_noise", "-", "1: the camera adds the pre-drawn noise"),
    ("slopes", "-", "1: the estimator's model includes the surface slopes"),
)
IP = layout("IP", IP_TABLE)
"""Columns of the integer parameters ``ip`` (M, len(IP)); see :data:`IP_TABLE`."""

IS_TABLE: tuple[Row, ...] = (
    ("frames", "-", "camera: frames due so far (next capture at frames * period)"),
    ("captured", "-", "camera: frames captured (index into the noise)"),
    ("n_pending", "-", "camera: frames captured, not yet delivered"),
    ("n_segments", "-", "estimator: force segments held"),
    ("has_solution", "-", "1: the allocation has a warm start"),
    ("pid_started", "-", "1: the PID has a previous error"),
    ("has_estimate", "-", "1: the supervisor has a previous estimate"),
    ("status", "-", "RUNNING, ENDED or FALLBACK"),
    ("event", "-", "the plant's event code (magman.dynamics.EVENTS)"),
    ("n_done", "-", "control ticks completed"),
    ("has_z", "-", "1: the estimator holds a corrected state"),
)
IS = layout("IS", IS_TABLE)
"""Columns of the integer state ``ist`` (M, len(IS)); see :data:`IS_TABLE`."""

FS_TABLE: tuple[Row, ...] = (
    ("last_capture", "s", "supervisor: capture time of the last accepted frame"),
    ("oldest_seen", "s", "supervisor: the earliest of the balls' last sightings"),
    ("z_t", "s", "estimator: time of the corrected state"),
    ("t_last", "s", "estimator: time of the previous update"),
    ("est_t", "s", "supervisor: time of the previous estimate"),
)
FS = layout("FS", FS_TABLE)
"""Columns of the float state ``fst`` (M, len(FS)); see :data:`FS_TABLE`."""

RUNNING, ENDED, FALLBACK = 0, 1, 2
"""Member status codes (``ist[m, IS.status]``): running, ended by a plant event, left
the nominal path (the loop runs the member again through ``simulate()``)."""


# -- the structure ---------------------------------------------------------------------

def plant_side_reason(scenario: Scenario) -> str | None:
    """Why the plant, camera or estimator of ``scenario`` are not the batched ones (None: they are).

    The part of the structure the batched loop and the batched vector env
    (:mod:`magman.envs.vector`) share; names the scenario key and its value.
    """
    if scenario.model != "simplified":
        return f"model = {scenario.model!r} (batched: 'simplified')"
    if scenario.sensor.mode != "model":
        return f"sensor.mode = {scenario.sensor.mode!r} (batched: 'model')"
    if scenario.faults.active:
        return "[faults] are active (batched: no injected faults)"
    if scenario.estimator.kind != "predictor":
        return f"estimator.kind = {scenario.estimator.kind!r} (batched: 'predictor')"
    return None


def unsupported_reason(scenario: Scenario) -> str | None:
    """Why ``scenario`` cannot run in the batched kernel (None: it can)."""
    why = plant_side_reason(scenario)
    if why is not None:
        return why
    if scenario.controller_class is not NaturalOscillation:
        return f"controller.kind = {scenario.controller_kind!r} (batched: " \
               f"'natural_oscillation')"
    if scenario.controller_backend != "python":
        return f"controller.backend = {scenario.controller_backend!r} (batched: 'python')"
    return None


def batch_structure(scenario: Scenario) -> tuple:
    """What members of one model must share: balls, coils, surface kind and size."""
    p = scenario.platform
    s = Bowl(p.surface).centre(p.ball.radius_m)
    return (scenario.initial.n_balls, p.coils.n_coils, s.kind, s.params.size)


# -- one member ------------------------------------------------------------------------

def _member(scenario: Scenario) -> dict[str, Any]:
    """One member's constants, read from the very objects ``simulate()`` builds."""
    p = scenario.platform
    spec = PlantSpec.from_platform(p)
    plant = make_model(scenario.model, spec)
    kind, sparams, cxy, st, dep, mass, inert, gv, b, mu, ca = plant._args()
    step = ControlStep(scenario)
    est = step.estimator
    e_inert, e_b, slopes, e_kind, e_params, k_grav = est.model._kernel_consts
    ctrl = step.controller
    pid = ctrl.perp_reg.pid
    gains = pid.gains
    al = step.allocator
    sup = step.supervisor
    lim = sup.limits
    rng = np.random.default_rng(scenario.seed)
    source = build_source(scenario, rng, lambda: (None, None, None))
    cam = source.camera
    dt = 1.0 / p.rates.control_rate_hz
    n_ticks = int(round(scenario.duration_s / dt))
    n_frames = int(n_ticks * dt / cam.period_s) + 3
    pos0, vel0, spin0 = scenario.initial.arrays()
    n_balls = pos0.shape[0]
    std = cam.sensor.noise_std_m
    noise = rng.normal(0.0, std, size=(n_frames, n_balls, 2)) if std > 0 else \
        np.zeros((n_frames, n_balls, 2))
    vals = dict(
        dt=dt, rho_max=spec.surface.rho_max, strength=st, depth=dep, mass=mass,
        inertance=inert, gx=gv[0], gy=gv[1], gz=gv[2], friction_b=b, rolling_resistance=mu,
        attraction=ca, ball_radius=spec.ball.radius_m, restitution=spec.plant.restitution,
        physics_dt=spec.physics_dt_s, act_q=p.coils.f_quad * p.coils.i_max_a**2,
        act_c3=p.coils.f_cubic * p.coils.i_max_a**3, cam_period=cam.period_s,
        cam_delay=cam.delay_s, gate_speed=lim.speed_max_m_s, gate_accel=lim.accel_max_m_s2,
        gate_noise=lim.noise_std_m, bowl_radius=lim.bowl_radius_m,
        lost_timeout=sup.config.lost_timeout_s, max_frame_age=sup.config.max_frame_age_s,
        gate_sigmas=sup.config.gate_sigmas, divergence_margin=sup.config.divergence_margin_m,
        est_inertance=e_inert, est_friction_b=e_b, est_k_grav=k_grav, est_r=est.r,
        est_force_var=est.force_var, est_rel_var=est.rel_var, osc_force=ctrl.config.force_n,
        osc_mass_scale=ctrl.ctx.mass_scale, osc_v_max=ctrl.config.v_max_m_s,
        osc_radius=ctrl.radius, pid_kp=gains.kp, pid_ki_dt=gains.ki * pid.dt, pid_kd=gains.kd,
        pid_n=gains.n, pid_den=1.0 + gains.n * pid.dt, pid_limit=gains.force_limit_n,
        pid_pitch=pid.pitch, pid_scale=pid.scale, alloc_strength=al.model.strength,
        alloc_depth=al.model.depth_m, alloc_lambda=al.params.regularization,
        alloc_exclusion=al.params.exclusion_radius_m, alloc_q=al._q, alloc_c3=al._c3,
        alloc_tiny=al._tiny)
    fp = np.array([vals[name] for name in FP._fields], dtype=float)
    ip = np.zeros(len(IP), dtype=np.int64)
    ip[IP.n_ticks], ip[IP.max_iterations], ip[IP.max_segments] = \
        n_ticks, al.params.max_iterations, est.max_segments
    ip[IP.has_noise], ip[IP.slopes] = int(std > 0), int(bool(slopes))
    if slopes and (e_kind != kind or not np.array_equal(e_params, sparams)):
        raise AssertionError("estimator surface differs from the plant's centre surface")
    axes = np.concatenate([ctrl.axis, ctrl.perp], axis=1)
    x0 = plant.initial_state(pos0, vel0, spin=spin0)
    return dict(fp=fp, ip=ip, sp=np.asarray(sparams, float), kind=int(kind),
                coils=np.stack([np.asarray(cxy, float), np.asarray(al._coil_xy, float)]),
                axes=axes, noise=noise, x0=x0, pos0=np.asarray(pos0, float), n_ticks=n_ticks,
                dt=dt, p_r=est.r, p_v=0.5**2, n_frames=n_frames,
                delay_periods=int(math.ceil(cam.delay_s / cam.period_s)))


# -- the model and its state -------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class Model:
    """The constants of M members of one structure, each array with the member dimension first.

    Made by :func:`compile`; not to be written (the kernels read it; a
    :class:`State` made from it changes instead).

    Attributes
    ----------
    scenarios : tuple of Scenario
        The members.
    kind : int
        Surface kind (:mod:`magman.surface`), shared by the members.
    fp : ndarray, (M, len(FP))
        Float parameters, columns :data:`FP` (SI units, see :data:`FP_TABLE`).
    ip : ndarray of int64, (M, len(IP))
        Integer parameters, columns :data:`IP`.
    sp : ndarray, (M, P)
        Surface parameters of the ball centre's surface.
    coils : ndarray, (M, 2, K, 2)
        Coil axes [m]: of the plant's field ``[:, 0]``, of the allocation's ``[:, 1]``.
    axes : ndarray, (M, B, 4)
        Controller axes per ball: the oscillation axis (x, y), its perpendicular (x, y).
    noise : ndarray, (M, F, B, 2)
        Camera noise of each frame [m], drawn with the member's generator in the
        order ``simulate()`` draws it (zeros past a member's own frames).
    x0 : ndarray, (M, B, 4)
        Initial plant state: x, y [m], vx, vy [m/s].
    pos0 : ndarray, (M, B, 2)
        Initial ball positions [m] (the estimator's and supervisor's start).
    pcov0 : ndarray, (M, 2, 2)
        The estimator's initial covariance ([m^2], [m^2/s^2]).
    dt : ndarray, (M,)
        Control period [s].
    n_ticks : ndarray of int64, (M,)
        Control ticks of each member's run.
    n_pend : int
        Camera queue capacity (frames in flight, plus margin).
    n_seg : int
        Force segments the estimator can hold (plus margin).
    """

    scenarios: tuple[Scenario, ...]
    kind: int
    fp: np.ndarray
    ip: np.ndarray
    sp: np.ndarray
    coils: np.ndarray
    axes: np.ndarray
    noise: np.ndarray
    x0: np.ndarray
    pos0: np.ndarray
    pcov0: np.ndarray
    dt: np.ndarray
    n_ticks: np.ndarray
    n_pend: int
    n_seg: int

    @property
    def n_members(self) -> int:
        """M."""
        return int(self.fp.shape[0])

    @property
    def n_balls(self) -> int:
        """Balls per member B."""
        return int(self.x0.shape[1])

    @property
    def n_coils(self) -> int:
        """Coils K."""
        return int(self.coils.shape[2])

    @property
    def arrays(self) -> tuple:
        """``(fp, ip, sp, coils, axes, noise)``: the kernels' ``model`` argument."""
        return (self.fp, self.ip, self.sp, self.coils, self.axes, self.noise)

    def initial_state(self) -> State:
        """A fresh :class:`State` of every member at t = 0 (the plant at ``x0``)."""
        M, B, K = self.n_members, self.n_balls, self.n_coils
        m2 = 2 * B
        n_seg = self.n_seg
        fst = np.zeros((M, len(FS)))
        fst[:, FS.last_capture] = -np.inf
        z = np.zeros
        return State(
            xs=np.ascontiguousarray(self.x0.copy()), impacts=z((M, 1), dtype=np.int64),
            pwork=z((M, ADVANCE_WORK_SLOTS, B, 4)), wpl=z((M, K)),
            ist=z((M, len(IS)), dtype=np.int64), fst=fst,
            pend_t=z((M, self.n_pend, 2)), pend_y=z((M, self.n_pend, B, 2)),
            held=np.full((M, B, 2), np.nan), last_pos=self.pos0.copy(),
            last_seen=z((M, B)), est_prev=z((M, B, 4)),
            e_pos=self.pos0.copy(), e_vel=z((M, B, 2)), z_pos=self.pos0.copy(),
            z_vel=z((M, B, 2)), pcov=self.pcov0.copy(), seg_t=z((M, n_seg, 2)),
            seg_f=z((M, n_seg, B, 2)), scr_f=z((M, n_seg + 2, B, 2)),
            scr_dt=z((M, n_seg + 2)), scr_f2=z((M, n_seg + 2)), applied=z((M, B, 2)),
            est=z((M, B, 4)), direction=z((M, B)), pid=z((M, 3, B)),
            apos=z((M, B, 3)), fdes=z((M, B, 2)), wsG=z((M, m2, K)), wsF=z((M, m2)),
            wsub=np.ones((M, K)), wsstat=z((M, K), dtype=np.int64), wsw=z((M, K)),
            wsM=z((M, m2, m2)), wsr=z((M, m2)), wsy=z((M, m2)), wsws=z((M, K)),
            wsgn=z((M, K)), wse=z((M, m2)), wsout=z((M, 2 * K + 3 * B)))

    def new_history(self, keep: bool = True) -> History:
        """Room for every member's series over its run (``keep=False``: none kept)."""
        M, B, K = self.n_members, self.n_balls, self.n_coils
        kh = int(self.n_ticks.max()) if keep else 0
        # Every kept entry is written by the kernel: no fill (np.empty), so that
        # the pages are first touched where the kernel writes them, in parallel.
        return History(*(np.empty((M, kh) + tail) for tail in (
            (B, 3), (B, 3), (B, 4), (B, 2), (B, 2), (B, 2), (B, 3), (K,))))


@dataclass(eq=False)
class State:
    """What changes in M members, each array with the member dimension first; advanced in place.

    Made by :meth:`Model.initial_state`.  Groups (the kernels' tuples, see
    :attr:`arrays` and :mod:`magman.member_steps`):

    * counters ``ist`` (M, len(IS)) int64 and ``fst`` (M, len(FS)) [s], columns
      :data:`IS` and :data:`FS`;
    * plant ``xs`` (M, B, 4) [m, m/s], ``impacts`` (M, 1), ``pwork`` (integrator
      work), ``wpl`` (M, K) coil weights [-];
    * camera queue ``pend_t`` (M, Q, 2) capture and delivery times [s],
      ``pend_y`` (M, Q, B, 2) frames [m];
    * supervisor ``held`` (M, B, 2) newest measurement [m], ``last_pos``
      (M, B, 2) [m] and ``last_seen`` (M, B) [s] per ball, ``est_prev`` (M, B, 4)
      previous estimate;
    * estimator ``e_pos``, ``e_vel``, ``z_pos``, ``z_vel`` (M, B, 2) [m, m/s],
      ``pcov`` (M, 2, 2), force segments ``seg_t`` [s], ``seg_f`` [N], scratch
      ``scr_*``, ``applied`` (M, B, 2) the model force held [N];
    * controller ``est`` (M, B, 4) estimate, ``direction`` (M, B) push sign,
      ``pid`` (M, 3, B) integral, filtered derivative, previous error;
    * allocation ``apos`` (M, B, 3) [m], ``fdes`` (M, B, 2) desired forces [N],
      the solver's work and warm start ``ws*``, its output ``wsout``.
    """

    xs: np.ndarray
    impacts: np.ndarray
    pwork: np.ndarray
    wpl: np.ndarray
    ist: np.ndarray
    fst: np.ndarray
    pend_t: np.ndarray
    pend_y: np.ndarray
    held: np.ndarray
    last_pos: np.ndarray
    last_seen: np.ndarray
    est_prev: np.ndarray
    e_pos: np.ndarray
    e_vel: np.ndarray
    z_pos: np.ndarray
    z_vel: np.ndarray
    pcov: np.ndarray
    seg_t: np.ndarray
    seg_f: np.ndarray
    scr_f: np.ndarray
    scr_dt: np.ndarray
    scr_f2: np.ndarray
    applied: np.ndarray
    est: np.ndarray
    direction: np.ndarray
    pid: np.ndarray
    apos: np.ndarray
    fdes: np.ndarray
    wsG: np.ndarray
    wsF: np.ndarray
    wsub: np.ndarray
    wsstat: np.ndarray
    wsw: np.ndarray
    wsM: np.ndarray
    wsr: np.ndarray
    wsy: np.ndarray
    wsws: np.ndarray
    wsgn: np.ndarray
    wse: np.ndarray
    wsout: np.ndarray

    @property
    def arrays(self) -> tuple:
        """``(ist, fst, plant, cam, pred, alloc, sup, ctrl)``: the kernels' ``state`` argument.

        ``plant = (xs, impacts, pwork, wpl)``, ``cam = (pend_t, pend_y)``,
        ``pred = (e_pos, e_vel, z_pos, z_vel, pcov, seg_t, seg_f, scr_f, scr_dt,
        scr_f2, applied)``, ``alloc = (apos, fdes, wsG, ..., wsout)``,
        ``sup = (held, last_pos, last_seen, est_prev)``, ``ctrl = (est, direction, pid)``.
        """
        return (self.ist, self.fst, (self.xs, self.impacts, self.pwork, self.wpl),
                (self.pend_t, self.pend_y),
                (self.e_pos, self.e_vel, self.z_pos, self.z_vel, self.pcov, self.seg_t,
                 self.seg_f, self.scr_f, self.scr_dt, self.scr_f2, self.applied),
                self.alloc,
                (self.held, self.last_pos, self.last_seen, self.est_prev),
                (self.est, self.direction, self.pid))

    @property
    def alloc(self) -> tuple:
        """``(apos, fdes, wsG, wsF, wsub, wsstat, wsw, wsM, wsr, wsy, wsws, wsgn, wse, wsout)``."""
        return (self.apos, self.fdes, self.wsG, self.wsF, self.wsub, self.wsstat, self.wsw,
                self.wsM, self.wsr, self.wsy, self.wsws, self.wsgn, self.wse, self.wsout)


@dataclass(eq=False)
class History:
    """Every member's series, (M, ticks, ...) each, written by the kernel tick by tick.

    ``pos`` (B, 3) ball centres [m], ``vel`` (B, 3) [m/s], ``est`` (B, 4) estimates
    [m, m/s], ``meas`` (B, 2) the held measurement [m], ``fdes`` (B, 2) desired,
    ``fmod`` (B, 2) model and ``fpl`` (B, 3) plant forces [N], ``u`` (K,) activations.
    """

    pos: np.ndarray
    vel: np.ndarray
    est: np.ndarray
    meas: np.ndarray
    fdes: np.ndarray
    fmod: np.ndarray
    fpl: np.ndarray
    u: np.ndarray

    @property
    def arrays(self) -> tuple:
        """The kernels' ``hist`` argument (the fields in order)."""
        return tuple(getattr(self, f.name) for f in fields(self))

    @property
    def keep(self) -> bool:
        """Whether the series are kept (room for at least one tick)."""
        return self.pos.shape[1] > 0


def compile(scenarios: Scenario | Sequence[Scenario]) -> Model:  # noqa: A001 - the concept
    """Compile scenarios of one structure into a :class:`Model` (M = len(scenarios)).

    Parameters
    ----------
    scenarios : Scenario or sequence of Scenario
        The members (one scenario: M = 1).  They must share the batched
        structure (:func:`unsupported_reason`) and the numbers of balls and
        coils and the surface kind (:func:`batch_structure`); parameters and
        seeds may differ.

    Returns
    -------
    Model
        The members' constants; ``model.initial_state()`` makes their state.

    Raises
    ------
    ParameterError
        No scenarios, a member that is not a Scenario or not of the batched
        structure (naming the key and value), or members of different structures.

    Examples
    --------
    >>> import magman
    >>> base = magman.builtin_scenario("natural_oscillation")
    >>> model = magman.compile([base.replace(seed=s) for s in range(4)])
    >>> model.n_members, model.fp[:, magman.compiled.FP.dt]
    (4, array([0.0037037, 0.0037037, 0.0037037, 0.0037037]))
    >>> state = model.initial_state()   # advanced by magman.batch.run(model, state, 0, k)
    """
    if isinstance(scenarios, Scenario):
        scenarios = [scenarios]
    scenarios = list(scenarios)
    if not scenarios:
        raise ParameterError("scenarios: compile needs at least one scenario, got none")
    structure = None
    for i, s in enumerate(scenarios):
        if not isinstance(s, Scenario):
            raise ParameterError(f"scenarios[{i}] must be a Scenario, got {type(s).__name__}")
        why = unsupported_reason(s)
        if why is not None:
            raise ParameterError(f"scenarios[{i}]: {why}")
        st = batch_structure(s)
        if structure is None:
            structure = st
        elif st != structure:
            raise ParameterError(f"scenarios[{i}]: (balls, coils, surface kind, size) = {st}, "
                                 f"scenarios[0] has {structure}: one structure per model")
    q = [_member(s) for s in scenarios]
    M = len(q)
    B = q[0]["x0"].shape[0]
    noise = np.zeros((M, max(r["n_frames"] for r in q), B, 2))
    for i, r in enumerate(q):
        noise[i, :r["n_frames"]] = r["noise"]
    pcov0 = np.zeros((M, 2, 2))
    pcov0[:, 0, 0] = [r["p_r"] for r in q]
    pcov0[:, 1, 1] = [r["p_v"] for r in q]
    ip = np.stack([r["ip"] for r in q])
    return Model(
        scenarios=tuple(scenarios), kind=q[0]["kind"], fp=np.stack([r["fp"] for r in q]),
        ip=ip, sp=np.stack([r["sp"] for r in q]),
        coils=np.ascontiguousarray(np.stack([r["coils"] for r in q])),
        axes=np.ascontiguousarray(np.stack([r["axes"] for r in q])), noise=noise,
        x0=np.ascontiguousarray(np.stack([r["x0"] for r in q])),
        pos0=np.stack([r["pos0"] for r in q]), pcov0=pcov0,
        dt=np.array([r["dt"] for r in q]), n_ticks=ip[:, IP.n_ticks].copy(),
        n_pend=max(r["delay_periods"] for r in q) + 3,
        n_seg=int(ip[:, IP.max_segments].max()) + 2)
