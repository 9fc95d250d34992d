"""The thesis's model simulations (Sec 3.6, 3.9) with the exact rolling model.

Three experiments on the default dish with the large ball (110 g, r_b = 15 mm),
no friction, coils off, as in the thesis (derivations in docs/rolling_model.md,
sections 7 and 8):

* **release** (Eq. 3.45, Fig. 3.2 left): released at rest from 7 r_c = 87.5 mm,
  the ball oscillates radially through the centre; its period is compared with
  the closed form ``T = 4 R / v0 + 4 sqrt(7 r_e / (5 g)) K(sin^2(alpha0 / 2))``
  (K the complete elliptic integral of the first kind, parameter m = k^2);
* **star** (Eq. 3.46, Fig. 3.3): from (3 r_c, 0) with v = (20, 5) cm/s and no
  spin every flat chord passes the centre at d = |L| / |v| (Routh's constants):
  the inner circle;
* **spin** (Eq. 3.54-3.55, Fig. 3.5): v = (20, 10) cm/s with omega_z0 = 0 and
  +-10 pi rad/s, exact against the simplified model (Sec 3.9).

:func:`compute_model_figures` runs them and returns a :class:`ModelFigures`
with ``to_dict()`` (the numbers) and ``plot(out_dir)`` (the PNG figures).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.special import ellipk

from magman.coilfield import field_model
from magman.dynamics import PlantSpec, make_model
from magman.dynamics.rolling import RollingModel, error_step, simulate_ensemble
from magman.outputs import savefig_atomic
from magman.params import (
    BallParams,
    CoilArrayParams,
    ParameterError,
    PlantParams,
    RateParams,
    SurfaceParams,
)
from magman.surface import FLAT_ARC, Bowl


def thesis_spec(ball: BallParams | None = None, surface: SurfaceParams | None = None
                ) -> PlantSpec:
    """The plant of Ch. 3: default dish, large ball, no friction, no tilt (SI units)."""
    ball = ball or BallParams.large()
    surface = surface or SurfaceParams()
    return PlantSpec(ball, Bowl(surface).centre(ball.radius_m), field_model(CoilArrayParams(),
                     ball), PlantParams(friction_b=0.0), RateParams().physics_dt_s)


def radial_period(spec: PlantSpec, rho0: float) -> float:
    """Closed-form period [s] of the radial oscillation released at rest from ``rho0`` [m].

    Valid for the flat + arc centre surface without friction or coils (see the
    module docstring for the formula).
    """
    s = spec.surface
    if s.kind != FLAT_ARC:
        raise ParameterError(f"radial_period needs a flat + arc surface, got {s.name!r}")
    big_r, r_e = float(s.params[0]), float(s.params[1])
    if not big_r < rho0 < min(s.rho_max, big_r + r_e):
        raise ParameterError(f"rho0 = {rho0!r} m must lie on the slope ({big_r}, {s.rho_max}) m")
    g = float(np.linalg.norm(spec.gravity))
    a0 = math.asin((rho0 - big_r) / r_e)
    v0 = math.sqrt(10.0 / 7.0 * g * r_e * (1.0 - math.cos(a0)))
    quarter = math.sqrt(7.0 * r_e / (5.0 * g)) * float(ellipk(math.sin(0.5 * a0) ** 2))
    return 4.0 * big_r / v0 + 4.0 * quarter


@dataclass(frozen=True, eq=False)
class Run:
    """One simulated trajectory: samples of a model's state.

    Attributes
    ----------
    model : str
        ``"rolling"`` or ``"simplified"``.
    t : ndarray, shape (S,)
        Sample times [s].
    states : ndarray, shape (S, n)
        Model states (rolling: 9 columns, simplified: 4).
    rel_energy_drift : float
        max |E(t) - E(0)| / |E(0)| over the run [-].
    """

    label: str
    model: str
    t: np.ndarray
    states: np.ndarray
    rel_energy_drift: float

    @property
    def xy(self) -> np.ndarray:
        """Centre positions (x, y) [m], shape (S, 2)."""
        return self.states[:, :2]

    @property
    def spin(self) -> np.ndarray:
        """omega_n [rad/s] (zero for the simplified model), shape (S,)."""
        if self.states.shape[1] > 4:
            return self.states[:, 4]
        return np.zeros(self.t.size)


def _rolling_run(spec: PlantSpec, label: str, p0, v0, spin: float, t_end: float,
                 dt: float) -> Run:
    model = RollingModel(spec)
    x0 = model.initial_state([p0], [v0], spin=[spin])
    res = simulate_ensemble(spec, x0, t_end, dt=dt, sample_dt=dt)
    if res.events[0] is not None:
        raise ParameterError(f"{label}: the ball had event {res.events[0]!r}")
    return Run(label, "rolling", res.t, res.states[:, 0], float(res.rel_energy_drift[0]))


def _simplified_run(spec: PlantSpec, label: str, p0, v0, t_end: float, dt: float) -> Run:
    model = make_model("simplified", spec)
    x = model.initial_state([p0], [v0])
    w = np.zeros(spec.field.n_coils)
    n = int(round(t_end / dt))
    out = np.empty((n + 1, model.state_dim))
    out[0] = x[0]
    for k in range(n):
        x, ev = model.advance(x, w, k * dt, dt)
        if ev is not None:
            raise ParameterError(f"{label}: the ball had event {ev!r}")
        out[k + 1] = x[0]
    e = model.energy(out, w)
    return Run(label, "simplified", np.arange(n + 1) * dt, out,
               float(np.max(np.abs(e - e[0])) / abs(e[0])))


def _upward_zero_crossings(t: np.ndarray, x: np.ndarray) -> np.ndarray:
    i = np.nonzero((x[:-1] < 0) & (x[1:] >= 0))[0]
    return t[i] - x[i] * (t[i + 1] - t[i]) / (x[i + 1] - x[i])


def _flat_closest_approaches(run: Run, flat_radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Polar angle [rad] and distance [m] of each flat chord's closest approach.

    Local minima of rho inside the flat region; the distance is that of the
    straight chord through the sample, |x vy - y vx| / |v|, exact on the flat.
    """
    s = run.states
    rho = np.hypot(s[:, 0], s[:, 1])
    i = np.nonzero((rho[1:-1] < rho[:-2]) & (rho[1:-1] <= rho[2:]) & (rho[1:-1] < flat_radius))[0]
    i = i + 1
    lz = s[i, 0] * s[i, 3] - s[i, 1] * s[i, 2]
    d = np.abs(lz) / np.hypot(s[i, 2], s[i, 3])
    return np.arctan2(s[i, 1], s[i, 0]), d


def _tip_radius(spec: PlantSpec, run: Run) -> float:
    """Smallest radius of curvature of the top-view path [m]: how pointed the star's tips are.

    kappa = |vx ay - vy ax| / |v_xy|^3 with the accelerations from the model's
    right-hand side at the samples.  Each sample is evaluated as a ball of its
    own: passed together, the samples would be B balls attracting each other.
    """
    model = RollingModel(spec)
    w = np.zeros(spec.field.n_coils)
    d = np.array([model.rhs(0.0, s[None, :], w)[0] for s in run.states])
    vx, vy, ax, ay = run.states[:, 2], run.states[:, 3], d[:, 2], d[:, 3]
    speed = np.hypot(vx, vy)
    ok = speed > 1e-6
    kappa = np.abs(vx[ok] * ay[ok] - vy[ok] * ax[ok]) / speed[ok] ** 3
    return float(1.0 / np.max(kappa))


@dataclass(frozen=True, eq=False)
class ModelFigures:
    """The three experiments of Sec 3.6/3.9 and what they show.

    Attributes
    ----------
    release : Run
        Release at rest from 7 r_c (Eq. 3.45).
    period_s, period_exact_s : float
        Simulated (mean of the zero-crossing intervals) and closed-form period [s].
    star : Run
        Eq. 3.46, 30 s.
    inner_radius_invariant_m : float
        |L| / |v| from the initial state [m].
    inner_radius_simulated_m : float
        Smallest sampled rho of the star run [m].
    inner_radius_chords_m : ndarray
        Closest approach of every flat chord of the star run [m].
    spin_runs : dict
        Label -> (exact Run, simplified Run) for Eq. 3.54-3.55.
    """

    spec: PlantSpec
    release: Run
    period_s: float
    period_exact_s: float
    star: Run
    inner_radius_invariant_m: float
    inner_radius_simulated_m: float
    inner_radius_chords_m: np.ndarray
    spin_runs: dict = field(default_factory=dict)

    def spin_summary(self) -> dict:
        """Per Eq. 3.54/3.55 case: deviation from the simplified model, star rotation."""
        big_r = float(self.spec.surface.params[0])
        out = {}
        for label, (ex, si) in self.spin_runs.items():
            dev = np.hypot(*(ex.xy - si.xy).T)
            ang, dist = _flat_closest_approaches(ex, big_r)
            step = np.angle(np.exp(1j * np.diff(ang)))
            out[label] = {
                "omega_n0_rad_s": float(ex.spin[0]),
                "max_deviation_from_simplified_m": float(np.max(dev)),
                "deviation_at_1s_m": float(dev[np.searchsorted(ex.t, 1.0)]),
                "inner_radius_m": float(np.mean(dist)) if dist.size else math.nan,
                "mean_angle_between_chords_deg": float(np.degrees(np.mean(np.abs(step))))
                if step.size else math.nan,
                "tip_radius_of_curvature_m": _tip_radius(self.spec, ex),
                "omega_n_range_rad_s": [float(ex.spin.min()), float(ex.spin.max())],
                "rel_energy_drift": ex.rel_energy_drift,
                "simplified_rel_energy_drift": si.rel_energy_drift}
        return out

    def to_dict(self) -> dict:
        """The numbers, SI units."""
        ch = self.inner_radius_chords_m
        return {
            "plant": {"ball_mass_kg": self.spec.ball.mass_kg,
                      "ball_radius_m": self.spec.ball.radius_m,
                      "surface": self.spec.surface.name, "friction_b": self.spec.plant.friction_b},
            "release": {"rho0_m": float(self.release.states[0, 0]),
                        "period_s": self.period_s, "period_closed_form_s": self.period_exact_s,
                        "period_rel_difference": abs(self.period_s - self.period_exact_s)
                        / self.period_exact_s,
                        "rel_energy_drift": self.release.rel_energy_drift},
            "star": {"t_end_s": float(self.star.t[-1]),
                     "inner_radius_from_invariants_m": self.inner_radius_invariant_m,
                     "inner_radius_min_sampled_m": self.inner_radius_simulated_m,
                     "inner_radius_chords_min_m": float(ch.min()),
                     "inner_radius_chords_max_m": float(ch.max()),
                     "n_flat_chords": int(ch.size),
                     "rel_energy_drift": self.star.rel_energy_drift},
            "spin": self.spin_summary()}

    def plot(self, out_dir: str | Path) -> list[Path]:
        """Write fig_3_2_release.png, fig_3_3_star.png, fig_3_5_spin.png into ``out_dir``.

        Uses :class:`matplotlib.figure.Figure` objects (no pyplot): the
        caller's matplotlib backend is left alone.
        """
        from matplotlib.figure import Figure

        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        paths = []
        big_r = float(self.spec.surface.params[0])
        rim = self.spec.surface.rho_max
        rc = CoilArrayParams().coil_radius_m

        # Fig. 3.2: responses of the two experiments (first seconds).  One legend
        # per row, outside the axes on the right: the columns show the same curves.
        fig = Figure(figsize=(12, 10.5), layout="constrained")
        ax = fig.subplots(4, 2, sharex="col")
        for col, (run, t_max) in enumerate(((self.release, 2.0), (self.star, 10.0))):
            k = run.t <= t_max
            t, s = run.t[k], run.states[k]
            ax[0, col].plot(t, s[:, 0] * 1e3, label="x")
            ax[0, col].plot(t, s[:, 1] * 1e3, label="y")
            ax[0, col].set_ylabel("position [mm]")
            ax[1, col].plot(t, s[:, 2] * 1e2, label="$v_x$")
            ax[1, col].plot(t, s[:, 3] * 1e2, label="$v_y$")
            ax[1, col].set_ylabel("velocity [cm/s]")
            ax[2, col].plot(t, s[:, 4], label=r"$\omega_n$" "\n" r"(= $\omega_z$ on the flat part)")
            ax[2, col].set_ylabel(r"$\omega_n$ [rad/s]")
            for j, name in enumerate("wxyz"):
                ax[3, col].plot(t, s[:, 5 + j], label=f"$q_{name}$")
            # ZXZ theta = arccos(R_zz): where the thesis's model is singular (0, pi).
            theta = np.arccos(np.clip(1.0 - 2.0 * (s[:, 6] ** 2 + s[:, 7] ** 2), -1, 1))
            ax[3, col].plot(t, theta / math.pi, "k:",
                            label=r"ZXZ $\theta/\pi$" "\n" "(thesis singular at 0, 1)")
            ax[3, col].set(ylabel="orientation quaternion", xlabel="t [s]")
            for a in ax[:, col]:
                a.grid(alpha=0.3)
        for row in ax:
            row[1].legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.02, 1.0),
                          borderaxespad=0.0)
        ax[0, 0].set_title(f"release at rest from {self.release.states[0, 0] * 1e3:.1f} mm "
                           f"(7 $r_c$): period {self.period_s:.4f} s", fontsize=10)
        ax[0, 1].set_title(f"Eq. 3.46: from (3 $r_c$, 0) = ({3 * rc * 1e3:.1f}, 0) mm, "
                           "v = (20, 5) cm/s", fontsize=10)
        fig.suptitle(f"Fig. 3.2, exact rolling model, {self.spec.ball.mass_kg * 1e3:.0f} g ball, "
                     f"no friction, coils off ($r_c$ = {rc * 1e3:.1f} mm, the coil radius)",
                     fontsize=11)
        paths.append(out / "fig_3_2_release.png")
        savefig_atomic(fig, paths[-1], dpi=110)

        # Fig. 3.3: the star and its inner circle.
        fig = Figure(figsize=(6.5, 6.5), layout="constrained")
        axs = fig.subplots()
        phi = np.linspace(0, 2 * math.pi, 400)
        axs.plot(self.star.xy[:, 0] * 1e3, self.star.xy[:, 1] * 1e3, lw=0.4, color="C0")
        for r, style, lab in ((big_r, "k--", f"flat region R = {big_r * 1e3:.0f} mm"),
                              (rim, "k-", f"rim: farthest centre on the surface, "
                                          f"{rim * 1e3:.1f} mm"),
                              (self.inner_radius_invariant_m, "r-",
                               f"inner circle |L|/|v| = {self.inner_radius_invariant_m * 1e3:.3f}"
                               " mm (L = x $v_y$ - y $v_x$)")):
            axs.plot(r * 1e3 * np.cos(phi), r * 1e3 * np.sin(phi), style, lw=1.0, label=lab)
        axs.set(aspect="equal", xlabel="x [mm]", ylabel="y [mm]")
        axs.set_title(f"Fig. 3.3 (Eq. 3.46), {self.star.t[-1]:.0f} s: smallest $\\rho$ = "
                      f"{self.inner_radius_simulated_m * 1e3:.3f} mm", fontsize=10)
        axs.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.1))
        paths.append(out / "fig_3_3_star.png")
        savefig_atomic(fig, paths[-1], dpi=110)

        # Fig. 3.5: exact against simplified, three spins.
        n = len(self.spin_runs)
        fig = Figure(figsize=(4.5 * n, 8.5), layout="constrained")
        ax = fig.subplots(2, n, squeeze=False)
        for j, (label, (ex, si)) in enumerate(self.spin_runs.items()):
            a = ax[0, j]
            a.plot(si.xy[:, 0] * 1e3, si.xy[:, 1] * 1e3, lw=0.6, color="C1", label="simplified")
            a.plot(ex.xy[:, 0] * 1e3, ex.xy[:, 1] * 1e3, lw=0.6, color="C0", label="exact")
            a.plot(big_r * 1e3 * np.cos(phi), big_r * 1e3 * np.sin(phi), "k--", lw=0.8)
            a.set_title(label.replace("omega_z0", r"$\omega_{z0}$").replace(" pi ", r" $\pi$ "),
                        fontsize=9)
            a.set(aspect="equal", xlabel="x [mm]", ylabel="y [mm]")
            a.legend(fontsize=7, loc="upper right")
            b = ax[1, j]
            b.plot(ex.t, ex.spin, color="C0")
            b.set(xlabel="t [s]", ylabel=r"$\omega_n$ [rad/s] (exact)")
            b.grid(alpha=0.3)
        paths.append(out / "fig_3_5_spin.png")
        savefig_atomic(fig, paths[-1], dpi=110)
        return paths


def compute_model_figures(spec: PlantSpec | None = None, star_t_end: float = 30.0,
                          spin_t_end: float = 5.0) -> ModelFigures:
    """Run the release, star and spin experiments of Sec 3.6 and 3.9.

    Parameters
    ----------
    spec : PlantSpec, optional
        The plant; default :func:`thesis_spec`.  Needs a flat + arc surface.
    star_t_end, spin_t_end : float
        Durations of the star run (Fig. 3.3) and of each spin run (Fig. 3.5) [s].
    """
    spec = spec or thesis_spec()
    rc = CoilArrayParams().coil_radius_m
    big_r = float(spec.surface.params[0])
    # Sample every step of 1 ms (4 x finer than the error step needs): dense
    # enough to locate zero crossings and the closest approaches.
    dt = min(1e-3, error_step(spec))
    rho0 = 7 * rc
    release = _rolling_run(spec, "Eq. 3.45: release at rest from 7 r_c", (rho0, 0.0),
                           (0.0, 0.0), 0.0, 10.0, dt)
    tc = _upward_zero_crossings(release.t, release.states[:, 0])
    period = float(np.mean(np.diff(tc)))
    p_star, v_star = (3 * rc, 0.0), (0.20, 0.05)
    star = _rolling_run(spec, "Eq. 3.46", p_star, v_star, 0.0, star_t_end, dt)
    d_inv = abs(p_star[0] * v_star[1] - p_star[1] * v_star[0]) / math.hypot(*v_star)
    _, chords = _flat_closest_approaches(star, big_r)
    runs = {}
    for w0, name in ((0.0, "Eq. 3.54: omega_z0 = 0"),
                     (10 * math.pi, "Eq. 3.55: omega_z0 = +10 pi rad/s"),
                     (-10 * math.pi, "Eq. 3.55: omega_z0 = -10 pi rad/s")):
        p0, v0 = (3 * rc, 0.0), (0.20, 0.10)
        runs[name] = (_rolling_run(spec, name, p0, v0, w0, spin_t_end, dt),
                      _simplified_run(spec, name, p0, v0, spin_t_end, dt))
    return ModelFigures(spec=spec, release=release, period_s=period,
                        period_exact_s=radial_period(spec, rho0), star=star,
                        inner_radius_invariant_m=d_inv,
                        inner_radius_simulated_m=float(np.min(np.hypot(*star.xy.T))),
                        inner_radius_chords_m=chords, spin_runs=runs)
