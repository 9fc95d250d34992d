"""The named column layouts of the compiled model (``FP``, ``IP``, ``IS``, ``FS``).

A batched loop holds M members as arrays with a leading member dimension
(:mod:`magman.compiled`); the columns of its per-member parameter and counter
arrays are named, as MuJoCo's ``mjModel``/``mjData`` fields: each layout is a
``namedtuple`` instance of column indices (numba freezes a global namedtuple
as compile-time constants, so ``fp[m, FP.dt]`` costs what ``fp[m, 0]``
costs), built from one table of ``(field, unit, meaning)`` rows, the place
its fields are documented.

The layouts sit at the bottom of the layers (parameters and infrastructure)
so that the compiled step of each part -- the supervisor, an estimator, a
controller law, in the module of its concept -- reads its own columns
without importing the loops that drive it.

* :data:`FP` (:data:`FP_TABLE`): float parameters, ``Model.fp`` (M, len(FP)).
* :data:`IP` (:data:`IP_TABLE`): integer parameters, ``Model.ip`` (M, len(IP)).
* :data:`IS` (:data:`IS_TABLE`): integer state, ``State.ist`` (M, len(IS)).
* :data:`FS` (:data:`FS_TABLE`): float state, ``State.fst`` (M, len(FS)).

A loop that keeps more per member extends a layout with :func:`layout`
(``IS_ENV = layout("ISEnv", IS_TABLE + ...)``): the base fields keep their
columns, so the shared kernels read them unchanged.
"""

from __future__ import annotations

from collections import namedtuple
from typing import Any

__all__ = ["AGENT_KINDS", "CTRL_KINDS", "ENDED", "EST_KINDS", "FALLBACK", "FP", "FP_TABLE", "FS",
           "FS_TABLE", "IP", "IP_TABLE", "IS", "IS_TABLE", "RUNNING", "Row", "layout"]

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
    # supervisor (helper sup): the rest of magman.supervisor.SP, which reads these
    # columns as one vector from gate_speed on
    ("reacquire_frames", "-", "consistent frames that re-acquire a lost ball"),
    ("driver_timeout", "s", "no driver acknowledgement this long: all coils off"),
    # injected faults (helper sup; magman.faults, applied by member_steps.camera_tick)
    ("fault_removed", "s", "the ball is taken off the platform then (negative: never)"),
    ("fault_returned", "s", "and put back then (negative: never)"),
    # estimator (DelayCompensatingPredictor)
    ("est_inertance", "kg", "estimator model: inertance"),
    ("est_friction_b", "kg/s", "estimator model: viscous friction"),
    ("est_k_grav", "m/s^2", "estimator model: m g / inertance"),
    ("est_r", "m^2", "measurement variance"),
    ("est_force_var", "N^2", "process noise: force variance"),
    ("est_rel_var", "-", "process noise: relative force variance"),
    # estimator (LinearObserver, ResetEstimator's observer) -- laws
    ("est_gain_pos", "m/d_c", "observer gain L, position"),
    ("est_gain_vel", "m/(s d_c)", "observer gain L, velocity"),
    ("est_pitch", "m", "observer output scale: the coil diameter d_c"),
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
    ("ctrl_kind", "-", "the controller law: index into CTRL_KINDS"),
    ("est_kind", "-", "the estimator: index into EST_KINDS"),
    # supervisor and faults (helper sup)
    ("has_faults", "-", "1: the camera applies the pre-drawn faults (magman.faults)"),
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
    # control step (helper sup)
    ("was_off", "-", "1: the previous tick's coils were all off (the controller restarts)"),
)
IS = layout("IS", IS_TABLE)
"""Columns of the integer state ``ist`` (M, len(IS)); see :data:`IS_TABLE`."""

FS_TABLE: tuple[Row, ...] = (
    ("z_t", "s", "estimator: time of the corrected state"),
    ("t_last", "s", "estimator: time of the previous update"),
    ("est_t", "s", "supervisor: time of the previous estimate"),
)
FS = layout("FS", FS_TABLE)
"""Columns of the float state ``fst`` (M, len(FS)); see :data:`FS_TABLE`."""

CTRL_KINDS: tuple[str, ...] = ("natural_oscillation", "reference_tracking",
                               "trajectory_tracking", "position_hold", "sync_oscillation",
                               "exit_velocity", "agent_force", "agent_activation")
"""The controller laws of the compiled loop, by scenario ``controller.kind``;
``ip[m, IP.ctrl_kind]`` is the index.  A law's own float parameters are the
columns of ``fp`` after the base layout (``fp[m, len(FP):]``, laid out by the
controller's module) and its own state is ``State.cs[m]`` (see
:mod:`magman.compiled`).  The last two are no law: an agent (the environments
of :mod:`magman.envs`) is the controller, and its action of the tick is the
state's input ``State.ctrl_in[m]`` -- the desired forces (B, 2) [N] that the
allocation turns into activations, or the K activations [-] themselves."""

AGENT_KINDS: dict[str, str] = {"force": "agent_force", "activation": "agent_activation"}
"""An agent's action kind -> its entry of :data:`CTRL_KINDS`."""

EST_KINDS: tuple[str, ...] = ("predictor", "observer", "none", "reset")
"""The estimators of the compiled loop, by scenario ``estimator.kind``;
``ip[m, IP.est_kind]`` is the index."""

RUNNING, ENDED, FALLBACK = 0, 1, 2
"""Member status codes (``ist[m, IS.status]``): running, ended by a plant event, left
the nominal path (the loop runs the member again through ``simulate()``)."""
