"""The compiled model of the batched loops: named array layouts, ``Model``, ``State``.

A batched loop (:mod:`magman.batch`, :mod:`magman.envs.vector`) holds M
*members* -- scenarios of one structure -- as arrays with a leading member
dimension.  Constants live in an immutable :class:`Model` built by
:func:`compile`; everything that changes lives in a :class:`State` made by
:meth:`Model.initial_state` and advanced in place by the compiled kernels.

The columns of the per-member parameter and counter arrays are named by the
layouts of :mod:`magman.layouts` (``FP``, ``IP``, ``IS``, ``FS``, re-exported
here), one table of ``(field, unit, meaning)`` rows each.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from magman.control import NaturalOscillation, PositionHold, ReferenceTracking
from magman.dynamics import PlantSpec, make_model
from magman.exit_velocity import ExitVelocity
from magman.faults import compiled_reason as faults_reason
from magman.layouts import (
    AGENT_KINDS,
    CTRL_KINDS,
    ENDED,
    EST_KINDS,
    FALLBACK,
    FP,
    FP_TABLE,
    FS,
    FS_TABLE,
    IP,
    IP_TABLE,
    IS,
    IS_TABLE,
    RUNNING,
    layout,
)
from magman.member_steps import plant_work_size
from magman.params import ParameterError
from magman.scenario import Scenario
from magman.sources.model import build_source
from magman.step import ControlStep
from magman.supervisor import SB, SS, C, supervisor_reset
from magman.surface import Bowl
from magman.sync import SyncOscillation
from magman.tasks import TrajectoryTracking

__all__ = ["ENDED", "FALLBACK", "FP", "FP_TABLE", "FS", "FS_TABLE", "IP", "IP_TABLE", "IS",
           "IS_TABLE", "RUNNING", "History", "Model", "State", "batch_structure", "compile",
           "layout", "member_draws", "plant_side_reason", "unsupported_reason"]

# -- the structure ---------------------------------------------------------------------

# the controllers whose compiled law the kernel dispatches on (batch._control)
# (natural oscillation, reference tracking, trajectory tracking, position hold, and the
# tasks' synchronised oscillation of 2 to 4 balls and exit velocity)
BATCHED_LAWS = (NaturalOscillation, ReferenceTracking, TrajectoryTracking, PositionHold,
                SyncOscillation, ExitVelocity)


def _plant_camera_reason(scenario: Scenario, faults: bool = False) -> str | None:
    # the plant and camera part of the structure, shared by every batched loop;
    # ``faults``: the caller's camera injects what the compiled camera model injects
    # (magman.faults.compiled_reason: the batched loop), else no faults at all
    if scenario.model != "simplified":
        return f"model = {scenario.model!r} (batched: 'simplified')"
    if scenario.sensor.mode != "model":
        return f"sensor.mode = {scenario.sensor.mode!r} (batched: 'model')"
    if faults:
        why = faults_reason(scenario.faults)
        if why is not None:
            return why
    elif scenario.faults.active:
        return "[faults] are active (batched: no injected faults)"
    return None


def plant_side_reason(scenario: Scenario) -> str | None:
    """Why the plant, camera or estimator of ``scenario`` are not compiled (None: they are).

    Everything but the controller: what an agent's loop needs (``compile(...,
    agent=...)``, the environments of :mod:`magman.envs`); names the scenario
    key and its value.
    """
    why = _plant_camera_reason(scenario, faults=True)
    if why is not None:
        return why
    if scenario.estimator.kind not in EST_KINDS:
        return f"estimator.kind = {scenario.estimator.kind!r} (batched: " \
               f"{', '.join(repr(k) for k in EST_KINDS)})"
    return None


def unsupported_reason(scenario: Scenario) -> str | None:
    """Why ``scenario`` cannot run in the batched kernel (None: it can)."""
    why = plant_side_reason(scenario)
    if why is not None:
        return why
    cls = scenario.controller_class
    if cls not in BATCHED_LAWS:
        # a registered controller runs in simulate() through its Python object; the
        # kernel dispatches on the package's compiled laws only
        return f"controller.kind = {scenario.controller_kind!r}: {cls.__name__} has no " \
               f"compiled law in the batched kernel (batched: " \
               f"{', '.join(repr(c.name) for c in BATCHED_LAWS)}); simulate() runs it " \
               f"tick by tick"
    if scenario.controller_backend != "python":
        return f"controller.backend = {scenario.controller_backend!r} (batched: 'python')"
    return None


def batch_structure(scenario: Scenario) -> tuple:
    """What members of one model must share: balls, coils, surface kind and size."""
    p = scenario.platform
    s = Bowl(p.surface).centre(p.ball.radius_m)
    return (scenario.initial.n_balls, p.coils.n_coils, s.kind, s.params.size)


# -- one member ------------------------------------------------------------------------

def member_draws(scenario: Scenario, duration_s: float) -> tuple[Any, np.ndarray]:
    """A member's camera source and every random draw of its run, (F, B + 3, 2).

    The camera noise of each of the F frames of ``duration_s`` [s] (plus three)
    [m], drawn with the scenario's seed in the order ``simulate()`` draws it
    (``[:, :B]``), then the injected faults of each frame from the fault
    injector's own generator (``[:, B:]``: :meth:`magman.faults.FaultInjector.predraw`;
    zeros without faults).  :func:`magman.member_steps.camera_tick` reads them.
    """
    rng = np.random.default_rng(scenario.seed)
    source = build_source(scenario, rng, lambda: (None, None, None))
    cam = source.camera
    n_frames = int(duration_s / cam.period_s) + 3
    n_balls = scenario.initial.n_balls
    std = cam.sensor.noise_std_m
    noise = rng.normal(0.0, std, size=(n_frames, n_balls, 2)) if std > 0 else \
        np.zeros((n_frames, n_balls, 2))
    faults = source.faults.predraw(n_frames, n_balls) if source.faults is not None else \
        np.zeros((n_frames, 3, 2))
    return source, np.concatenate([noise, faults], axis=1)


def _member(scenario: Scenario, agent: str | None = None) -> dict[str, Any]:
    """One member's constants, read from the very objects ``simulate()`` builds."""
    p = scenario.platform
    spec = PlantSpec.from_platform(p)
    plant = make_model(scenario.model, spec)
    kind, sparams, cxy, st, dep, mass, inert, gv, b, mu, ca = plant._args()
    step = ControlStep(scenario)
    est = step.estimator
    e_inert, e_b, slopes, e_kind, e_params, k_grav = est.model._kernel_consts
    # the observer's gain (LinearObserver, or ResetEstimator's observer; none: zeros)
    gain = getattr(getattr(est, "observer", est), "gain", np.zeros(2))
    ctrl = step.controller
    al = step.allocator
    sup = step.supervisor
    lim = sup.limits
    dt = 1.0 / p.rates.control_rate_hz
    n_ticks = int(round(scenario.duration_s / dt))
    source, noise = member_draws(scenario, n_ticks * dt)
    cam = source.camera
    n_frames = noise.shape[0]
    pos0, vel0, spin0 = scenario.initial.arrays()
    n_balls = pos0.shape[0]
    std = cam.sensor.noise_std_m
    fc = scenario.faults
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
        reacquire_frames=sup.config.reacquire_frames, driver_timeout=sup.config.driver_timeout_s,
        fault_removed=fc.ball_removed_s, fault_returned=fc.ball_returned_s,
        est_inertance=e_inert, est_friction_b=e_b, est_k_grav=k_grav,
        est_r=getattr(est, "r", 0.0), est_force_var=getattr(est, "force_var", 0.0),
        est_rel_var=getattr(est, "rel_var", 0.0), est_gain_pos=gain[0], est_gain_vel=gain[1],
        est_pitch=est.model.pitch_m, alloc_strength=al.model.strength,
        alloc_depth=al.model.depth_m, alloc_lambda=al.params.regularization,
        alloc_exclusion=al.params.exclusion_radius_m, alloc_q=al._q, alloc_c3=al._c3,
        alloc_tiny=al._tiny)
    fp = np.array([vals[name] for name in FP._fields], dtype=float)
    ip = np.zeros(len(IP), dtype=np.int64)
    ip[IP.n_ticks], ip[IP.max_iterations], ip[IP.max_segments] = \
        n_ticks, al.params.max_iterations, getattr(est, "max_segments", 0)
    ip[IP.has_noise], ip[IP.slopes] = int(std > 0), int(bool(slopes))
    ip[IP.ctrl_kind] = CTRL_KINDS.index(AGENT_KINDS[agent] if agent is not None
                                        else scenario.controller_kind)
    ip[IP.est_kind] = EST_KINDS.index(scenario.estimator.kind)
    ip[IP.has_faults] = int(source.faults is not None)
    # the law's own parameters (after the base columns of fp) and initial state
    cp = np.asarray(getattr(ctrl, "law_params", lambda: np.zeros(0))(), float)
    cs0 = np.asarray(getattr(ctrl, "law_state", lambda: np.zeros(0))(), float)
    if slopes and (e_kind != kind or not np.array_equal(e_params, sparams)):
        raise AssertionError("estimator surface differs from the plant's centre surface")
    # the laws keep their axes in their own parameters; these are for readers of the model
    axis, perp = getattr(ctrl, "axis", None), getattr(ctrl, "perp", None)
    axes = np.concatenate([axis, perp], axis=1) if np.ndim(axis) == 2 and np.ndim(perp) == 2 \
        else np.zeros((n_balls, 4))
    x0 = plant.initial_state(pos0, vel0, spin=spin0)
    return dict(fp=np.concatenate([fp, cp]), cs0=cs0, ip=ip, sp=np.asarray(sparams, float),
                kind=int(kind),
                coils=np.stack([np.asarray(cxy, float), np.asarray(al._coil_xy, float)]),
                axes=axes, noise=noise, x0=x0, pos0=np.asarray(pos0, float), n_ticks=n_ticks,
                dt=dt, p_r=getattr(est, "r", 0.0), p_v=0.5**2, n_frames=n_frames,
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
    noise : ndarray, (M, F, B + 3, 2)
        Camera noise of each frame [m] (``[:, :, :B]``), drawn with the member's
        generator in the order ``simulate()`` draws it (zeros past a member's own
        frames), and the injected faults of each frame (``[:, :, B:]``, drawn from
        the fault injector's generator: :meth:`magman.faults.FaultInjector.predraw`).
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
    cs0 : ndarray, (M, NCS)
        The controller law's initial state (its own layout, see
        :data:`magman.layouts.CTRL_KINDS`); ``fp[:, len(FP):]`` holds the law's
        own parameters.
    n_pend : int
        Camera queue capacity (frames in flight, plus margin).
    n_seg : int
        Force segments the estimator can hold (plus margin).
    agent : str or None
        ``"force"`` or ``"activation"``: an agent is the controller and gives its
        action each tick in ``State.ctrl_in`` (:data:`magman.layouts.AGENT_KINDS`);
        None: the scenarios' controllers.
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
    cs0: np.ndarray
    n_pend: int
    n_seg: int
    agent: str | None = None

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
        z = np.zeros
        # the supervisor of each member, reset as ControlStep.reset resets it
        sb, ss, sc = z((M, B, len(SB))), z((M, len(SS))), z((M, len(C)), dtype=np.int64)
        for i in range(M):
            supervisor_reset(0.0, self.pos0[i], sb[i], ss[i], sc[i])
        ist = z((M, len(IS)), dtype=np.int64)
        ist[:, IS.was_off] = ~np.all(np.isfinite(self.pos0), axis=(1, 2))
        return State(
            xs=np.ascontiguousarray(self.x0.copy()), impacts=z((M, 1), dtype=np.int64),
            pwork=z((M, plant_work_size(B, K))), wpl=z((M, K)),
            ist=ist, fst=fst,
            pend_t=z((M, self.n_pend, 2)), pend_y=z((M, self.n_pend, B, 2)),
            held=np.full((M, B, 2), np.nan), sb=sb, ss=ss, sc=sc,
            sidx=z((M, self.n_pend), dtype=np.int64), est_prev=z((M, B, 4)),
            e_pos=self.pos0.copy(), e_vel=z((M, B, 2)), z_pos=self.pos0.copy(),
            z_vel=z((M, B, 2)), pcov=self.pcov0.copy(), seg_t=z((M, n_seg, 2)),
            seg_f=z((M, n_seg, B, 2)), scr_f=z((M, n_seg + 2, B, 2)),
            scr_dt=z((M, n_seg + 2)), scr_f2=z((M, n_seg + 2)), applied=z((M, B, 2)),
            est=z((M, B, 4)), cs0=self.cs0.copy(), pid=z((M, 3, 2 * B)), cs=self.cs0.copy(),
            ctrl_in=z((M, {"force": m2, "activation": K}.get(self.agent, 0))),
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
    * plant ``xs`` (M, B, 4) [m, m/s], ``impacts`` (M, 1), ``pwork`` (the plant's
      work, :func:`magman.member_steps.plant_work_size`), ``wpl`` (M, K) coil weights [-];
    * camera queue ``pend_t`` (M, Q, 2) capture and delivery times [s],
      ``pend_y`` (M, Q, B, 2) frames [m];
    * supervisor ``held`` (M, B, 2) newest measurement [m], the compiled
      supervisor's state (:mod:`magman.supervisor`) per ball ``sb`` (M, B,
      len(SB)), scalar ``ss`` (M, len(SS)) and counters ``sc`` (M, len(C)) int64,
      its work ``sidx`` (M, Q) int64, ``est_prev`` (M, B, 4) previous estimate;
    * estimator ``e_pos``, ``e_vel``, ``z_pos``, ``z_vel`` (M, B, 2) [m, m/s]
      (the other estimators' use of them: :func:`magman.batch._estimate`),
      ``pcov`` (M, 2, 2), force segments ``seg_t`` [s], ``seg_f`` [N], scratch
      ``scr_*``, ``applied`` (M, B, 2) the model force held [N];
    * controller ``est`` (M, B, 4) estimate, ``cs0`` (M, NCS) the law's initial
      state (a restart after all-off returns to it), ``pid`` (M, 3, 2B) the law's
      PID channels (integral, filtered derivative, previous error;
      :func:`magman.control.pid_channel`), ``cs``
      (M, NCS) the law's own state (its layout is the controller module's),
      ``ctrl_in`` (M, A) an agent's action of the tick (MuJoCo's ``data.ctrl``;
      A = 0 without an agent, see :attr:`Model.agent`);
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
    sb: np.ndarray
    ss: np.ndarray
    sc: np.ndarray
    sidx: np.ndarray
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
    cs0: np.ndarray
    pid: np.ndarray
    cs: np.ndarray
    ctrl_in: np.ndarray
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
        ``sup = (held, sb, ss, sc, sidx, est_prev)``, ``ctrl = (est, cs0, pid, cs, ctrl_in)``.
        """
        return (self.ist, self.fst, (self.xs, self.impacts, self.pwork, self.wpl),
                (self.pend_t, self.pend_y),
                (self.e_pos, self.e_vel, self.z_pos, self.z_vel, self.pcov, self.seg_t,
                 self.seg_f, self.scr_f, self.scr_dt, self.scr_f2, self.applied),
                self.alloc,
                (self.held, self.sb, self.ss, self.sc, self.sidx, self.est_prev),
                (self.est, self.cs0, self.pid, self.cs, self.ctrl_in))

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


def compile(scenarios: Scenario | Sequence[Scenario],  # noqa: A001 - the concept
            agent: str | None = None) -> Model:
    """Compile scenarios of one structure into a :class:`Model` (M = len(scenarios)).

    Parameters
    ----------
    scenarios : Scenario or sequence of Scenario
        The members (one scenario: M = 1).  They must share the batched
        structure (:func:`unsupported_reason`) and the numbers of balls and
        coils and the surface kind (:func:`batch_structure`); parameters and
        seeds may differ.
    agent : {None, "force", "activation"}
        An agent instead of the scenarios' controllers (the environments of
        :mod:`magman.envs`): each tick's action in ``State.ctrl_in`` is the
        desired forces (B, 2) [N] (the allocation runs at the estimate) or the
        K coil activations [-].  The controller is then not part of the
        structure (:func:`plant_side_reason`).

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
    if agent is not None and agent not in AGENT_KINDS:
        raise ParameterError(f"agent must be None, 'force' or 'activation', got {agent!r}")
    if isinstance(scenarios, Scenario):
        scenarios = [scenarios]
    scenarios = list(scenarios)
    if not scenarios:
        raise ParameterError("scenarios: compile needs at least one scenario, got none")
    structure = None
    for i, s in enumerate(scenarios):
        if not isinstance(s, Scenario):
            raise ParameterError(f"scenarios[{i}] must be a Scenario, got {type(s).__name__}")
        why = unsupported_reason(s) if agent is None else plant_side_reason(s)
        if why is not None:
            raise ParameterError(f"scenarios[{i}]: {why}")
        st = batch_structure(s)
        if structure is None:
            structure = st
        elif st != structure:
            raise ParameterError(f"scenarios[{i}]: (balls, coils, surface kind, size) = {st}, "
                                 f"scenarios[0] has {structure}: one structure per model")
    # members that differ in their seed alone (a batch of draws) share every constant but
    # their draws: build the objects once per distinct scenario, draw per member
    memo: dict[tuple, dict[str, Any]] = {}
    q = []
    for s in scenarios:
        # every field but the seed (not s.replace(seed=0): that validates the scenario anew)
        key: tuple | None = tuple(getattr(s, f.name) for f in fields(s) if f.name != "seed")
        try:
            shared = memo.get(key)
        except TypeError:  # a field that cannot be a key: this member's objects its own
            key, shared = None, None
        if shared is None:
            q.append(_member(s, agent))
            if key is not None:
                memo[key] = q[-1]
        else:
            q.append({**shared, "noise": member_draws(s, shared["n_ticks"] * shared["dt"])[1]})
    M = len(q)
    B = q[0]["x0"].shape[0]
    noise = np.zeros((M, max(r["n_frames"] for r in q), B + 3, 2))
    for i, r in enumerate(q):
        noise[i, :r["n_frames"]] = r["noise"]
    pcov0 = np.zeros((M, 2, 2))
    pcov0[:, 0, 0] = [r["p_r"] for r in q]
    pcov0[:, 1, 1] = [r["p_v"] for r in q]
    ip = np.stack([r["ip"] for r in q])
    # members of one structure share the law, so its parameter and state sizes
    width, ncs = max(len(r["fp"]) for r in q), max(len(r["cs0"]) for r in q)
    fp = np.zeros((M, width))
    cs0 = np.zeros((M, ncs))
    for i, r in enumerate(q):
        fp[i, :len(r["fp"])] = r["fp"]
        cs0[i, :len(r["cs0"])] = r["cs0"]
    return Model(
        scenarios=tuple(scenarios), kind=q[0]["kind"], fp=fp, cs0=cs0,
        ip=ip, sp=np.stack([r["sp"] for r in q]),
        coils=np.ascontiguousarray(np.stack([r["coils"] for r in q])),
        axes=np.ascontiguousarray(np.stack([r["axes"] for r in q])), noise=noise,
        x0=np.ascontiguousarray(np.stack([r["x0"] for r in q])),
        pos0=np.stack([r["pos0"] for r in q]), pcov0=pcov0,
        dt=np.array([r["dt"] for r in q]), n_ticks=ip[:, IP.n_ticks].copy(),
        n_pend=max(r["delay_periods"] for r in q) + 3,
        n_seg=int(ip[:, IP.max_segments].max()) + 2, agent=agent)
