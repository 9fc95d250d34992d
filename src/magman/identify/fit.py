"""The output-error fit over many short windows (multiple shooting).

The method is docs/identification.md's: the unknowns are the plant values the
platform does not tell (:data:`GLOBAL`), a time offset of the frame stamps and
every window's start state; the residuals, measured minus modelled positions at
every frame of every fit window (:class:`magman.identify.shooting.Shooter`).
``scipy.optimize.least_squares`` (trust-region reflective, bounded, robust loss)
solves it with a central-difference Jacobian (forward differences, 1-5 % off in
the tilt's columns, left the solver stuck), every perturbed member in one
parallel compiled call.  The camera noise is the residuals' robust spread; the
95 % intervals come from the Gauss-Newton covariance, each standard deviation
widened to the cluster-robust one (windows as clusters) where that is wider.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from scipy import optimize, stats

from magman.identify.recordings import Recording
from magman.identify.shooting import Shooter, hermite
from magman.identify.windows import Window

__all__ = ["GLOBAL", "KEYS", "Fit", "Problem", "run_windows", "solve"]

GLOBAL = ("tilt_x", "tilt_y", "coil", "friction", "rolling", "offset")
"""The shared unknowns: tilt vector [deg] (tilt (cos a, sin a)), coil factor [-],
viscous friction [kg/s], rolling resistance [-], frame-stamp offset [s]."""
START = np.array([0.0, 0.0, 1.0, 0.1, 0.0, 0.0])
"""Where the fit starts (the schema's defaults; never the log's own values)."""
LOWER = np.array([-10.0, -10.0, 0.0, 0.0, 0.0, -0.2])
UPPER = np.array([10.0, 10.0, 10.0, 10.0, 0.5, 0.2])
STEP = np.array([1e-3, 1e-3, 1e-4, 1e-4, 1e-4, 1e-4])
"""Central-difference steps of the shared unknowns (units as GLOBAL)."""
HORIZONS_S = (0.3, 1.0)
"""The first passes fit each window over this long from its start [s], then the whole."""
REJECT = 4.0
"""A window whose RMS residual is over this many times the median is left out."""
STATE_STEP = np.array([1e-6, 1e-6, 1e-5, 1e-5])
"""Central-difference steps of a start state: x, y [m], vx, vy [m/s]."""

KEYS = {
    "plant.tilt_deg": ("tilt_x", "tilt_y"),
    "plant.tilt_azimuth_deg": ("tilt_x", "tilt_y"),
    "plant.coil_coefficient_factor": ("coil",),
    "plant.friction_b": ("friction",),
    "plant.rolling_resistance": ("rolling",),
    "camera.noise_std_m": (),
    "camera.delay_samples": ("offset",),
    "camera.latency_s": ("offset",),
}
"""Each identifiable scenario key and the shared unknowns it needs."""


def run_windows(shooters: list[Shooter], members: list[tuple[Window, np.ndarray, np.ndarray]]
                ) -> list[np.ndarray]:
    """Tick states of (window, shared values, start state) members, one call per recording.

    The shared values are all of :data:`GLOBAL` (the plant's are the first five);
    each result is (window.steps + 1, B, 4).
    """
    out: list[np.ndarray] = [np.empty(0)] * len(members)
    for log, sh in enumerate(shooters):
        sel = [i for i, (w, _, _) in enumerate(members) if w.log == log]
        if not sel:
            continue
        ws = [members[i][0] for i in sel]
        res = sh.run(np.stack([members[i][1][:5] for i in sel]),
                     np.array([w.start for w in ws]), np.array([w.steps for w in ws]),
                     np.stack([members[i][2] for i in sel]))
        for j, i in enumerate(sel):
            out[i] = res[j, :ws[j].steps + 1]
    return out


@dataclasses.dataclass
class Problem:
    """The residuals and Jacobian of one fit (see the module docstring).

    Parameters
    ----------
    recs, shooters : list
        The recordings and their :class:`Shooter`.
    windows : list of Window
        The fit windows.
    free : tuple of str
        The shared unknowns fitted (names of :data:`GLOBAL`); the others are held
        at :data:`START`.
    """

    recs: list[Recording]
    shooters: list[Shooter]
    windows: list[Window]
    free: tuple[str, ...]

    def __post_init__(self) -> None:
        self.idx = np.array([GLOBAL.index(n) for n in self.free], dtype=int)
        self.B = self.recs[0].n_balls
        self.n_local = 4 * self.B
        sizes = [2 * self.B * len(w.frames) for w in self.windows]
        self.rows = np.concatenate([[0], np.cumsum(sizes)]).astype(int)
        self.meas = np.concatenate([self.recs[w.log].positions_m[w.frames].ravel()
                                    for w in self.windows])
        self.evaluations = 0
        self._cache: tuple[bytes, list[np.ndarray]] | None = None

    @property
    def n_free(self) -> int:
        """Shared unknowns fitted."""
        return len(self.idx)

    def z0(self) -> np.ndarray:
        """The starting point: :data:`START` and the windows' estimated start states."""
        return np.concatenate([START[self.idx]] + [w.x0.ravel() for w in self.windows])

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper bounds of z (start states unbounded)."""
        n = len(self.windows) * self.n_local
        return (np.concatenate([LOWER[self.idx], np.full(n, -np.inf)]),
                np.concatenate([UPPER[self.idx], np.full(n, np.inf)]))

    def shared(self, z: np.ndarray) -> np.ndarray:
        """All of :data:`GLOBAL` at z (the held ones at :data:`START`)."""
        g = START.copy()
        g[self.idx] = z[:self.n_free]
        return g

    def states(self, z: np.ndarray) -> np.ndarray:
        """(W, B, 4) start states at z."""
        return z[self.n_free:].reshape(len(self.windows), self.B, 4)

    def _simulate(self, members: list[tuple[int, np.ndarray, np.ndarray]]) -> list[np.ndarray]:
        self.evaluations += len(members)
        return run_windows(self.shooters, [(self.windows[w], g, x) for w, g, x in members])

    def _predict(self, w: int, states: np.ndarray, offset: float) -> np.ndarray:
        win = self.windows[w]
        p = hermite(states, self.shooters[win.log].dt, win.t_rel_s + offset)
        # a member that left the bowl: far from every frame, which the robust loss caps
        return np.nan_to_num(p, nan=1.0).ravel()

    def _nominal(self, z: np.ndarray) -> list[np.ndarray]:
        key = z.tobytes()
        if self._cache is None or self._cache[0] != key:
            g, x = self.shared(z), self.states(z)
            self._cache = (key, self._simulate([(w, g, x[w]) for w in range(len(self.windows))]))
        return self._cache[1]

    def residuals(self, z: np.ndarray) -> np.ndarray:
        """Model minus measured positions [m], every fit frame, ball and axis."""
        g = self.shared(z)
        nom = self._nominal(z)
        pred = np.concatenate([self._predict(w, nom[w], g[5]) for w in range(len(nom))])
        return pred - self.meas

    def jacobian(self, z: np.ndarray) -> np.ndarray:
        """d residuals / d z by central differences (all members in one call per log)."""
        g, x = self.shared(z), self.states(z)
        nom = self._nominal(z)
        W = len(self.windows)
        J = np.zeros((self.rows[-1], len(z)))
        members, where = [], []  # each column's two members, x + h then x - h
        for w in range(W):
            for c, i in enumerate(self.idx):
                if GLOBAL[i] == "offset":
                    continue
                for sign in (1.0, -1.0):
                    gp = g.copy()
                    gp[i] += sign * STEP[i]
                    members.append((w, gp, x[w]))
                where.append((w, c, STEP[i]))
            for j in range(self.n_local):
                h = STATE_STEP[j % 4]
                for sign in (1.0, -1.0):
                    xp = x[w].copy().ravel()
                    xp[j] += sign * h
                    members.append((w, g, xp.reshape(self.B, 4)))
                where.append((w, self.n_free + w * self.n_local + j, h))
        runs = self._simulate(members)
        for n, (w, col, h) in enumerate(where):
            J[self.rows[w]:self.rows[w + 1], col] = (self._predict(w, runs[2 * n], g[5])
                                                     - self._predict(w, runs[2 * n + 1], g[5])) \
                / (2.0 * h)
        if "offset" in self.free:
            c = self.free.index("offset")
            h = STEP[5]
            for w in range(W):
                J[self.rows[w]:self.rows[w + 1], c] = \
                    (self._predict(w, nom[w], g[5] + h) - self._predict(w, nom[w], g[5] - h)) \
                    / (2.0 * h)
        return J


@dataclasses.dataclass
class Fit:
    """The solution of a :class:`Problem`.

    Attributes
    ----------
    shared : numpy.ndarray
        All of :data:`GLOBAL` at the solution.
    cov : numpy.ndarray
        (n_free, n_free) covariance of the fitted shared unknowns (start states
        marginalised).
    noise_std_m : float
        Robust standard deviation of the residuals per axis [m].
    noise_ci95 : tuple of float
        Its 95 % interval [m].
    residuals : numpy.ndarray
        Residuals at the solution [m].
    z : numpy.ndarray
        The whole solution (shared unknowns fitted, then the start states).
    result : scipy.optimize.OptimizeResult
        The last solve's.
    simulated_windows : int
        Window runs the solve took (members of all calls).
    rejected : int
        Fit windows left out as fitting far worse than the others.
    """

    shared: np.ndarray
    cov: np.ndarray
    noise_std_m: float
    noise_ci95: tuple[float, float]
    residuals: np.ndarray
    z: np.ndarray
    result: optimize.OptimizeResult
    simulated_windows: int
    rejected: int = 0


def robust_std(r: np.ndarray, n_params: int) -> float:
    """1.4826 MAD of the residuals, corrected for the degrees of freedom used [m]."""
    n = r.size
    s = 1.4826 * float(np.median(np.abs(r - np.median(r))))
    return s * math.sqrt(n / max(n - n_params, 1))


def _truncated(problem: Problem, horizon_s: float) -> Problem:
    """The problem with every window cut to its first ``horizon_s`` [s]."""
    ws = []
    for w in problem.windows:
        keep = w.t_rel_s <= horizon_s
        dt = problem.shooters[w.log].dt
        steps = min(w.steps, int(math.ceil((horizon_s + 0.1) / dt)) + 1)
        ws.append(dataclasses.replace(w, frames=w.frames[keep], t_rel_s=w.t_rel_s[keep],
                                      steps=steps))
    return dataclasses.replace(problem, windows=ws)


def _least_squares(problem: Problem, z: np.ndarray, scale: float,
                   loss: str) -> optimize.OptimizeResult:
    lo, hi = problem.bounds()
    return optimize.least_squares(problem.residuals, np.clip(z, lo, hi), jac=problem.jacobian,
                                  bounds=(lo, hi), loss=loss, f_scale=scale, x_scale="jac",
                                  method="trf", xtol=1e-10, ftol=1e-10, gtol=1e-10,
                                  max_nfev=60)


def window_rms(problem: Problem, r: np.ndarray) -> np.ndarray:
    """RMS residual of each window [m]."""
    return np.array([np.sqrt(np.mean(np.square(r[problem.rows[w]:problem.rows[w + 1]])))
                     for w in range(len(problem.windows))])


def solve(problem: Problem, loss: str = "soft_l1") -> tuple[Fit, Problem]:
    """Fit ``problem``; returns the fit and the problem it solved (without rejected windows).

    The horizon grows: every window is first fitted over its first 0.3 s only,
    where the start states are well determined whatever the plant values, then
    over 1 s (:data:`HORIZONS_S`), then over its whole length (multiple shooting's
    usual continuation, which keeps a window out of a wrong basin -- the ball
    past the wrong side of a coil).  Two passes at the whole length: at a 1 mm
    loss scale, then at 3 noise sigmas.  A window that still fits far worse
    than the others (RMS over :data:`REJECT` times their median: a start the
    continuation did not save, a stretch the model cannot follow) is left out
    and the last pass repeated; :attr:`Fit.rejected` counts them.
    """
    evals = 0
    z = problem.z0()
    longest = max(float(w.t_rel_s[-1]) for w in problem.windows)
    for horizon in HORIZONS_S:
        if horizon < longest:
            short = _truncated(problem, horizon)
            z = _least_squares(short, z, 1e-3, loss).x
            evals += short.evaluations
    res = _least_squares(problem, z, 1e-3, loss)
    scale = 3.0 * robust_std(res.fun, res.x.size)
    res = _least_squares(problem, res.x, scale, loss)
    rms = window_rms(problem, problem.residuals(res.x))
    bad = rms > REJECT * np.median(rms)
    rejected = int(bad.sum())
    if rejected and rejected <= len(rms) // 3:
        keep = np.flatnonzero(~bad)
        n, k = problem.n_free, problem.n_local
        z = np.concatenate([res.x[:n]] + [res.x[n + i * k:n + (i + 1) * k] for i in keep])
        evals += problem.evaluations
        problem = dataclasses.replace(problem, windows=[problem.windows[i] for i in keep])
        res = _least_squares(problem, z, scale, loss)
    else:
        rejected = 0
    z = res.x
    r = problem.residuals(z)
    sigma = robust_std(r, len(z))
    J = problem.jacobian(z)
    inlier = np.abs(r) <= 3.0 * sigma  # the outliers the loss set aside do not inform
    Ji = J[inlier]
    n = problem.n_free
    bread = np.linalg.pinv(Ji.T @ Ji, rcond=1e-14, hermitian=True)
    # Cluster-robust ("sandwich") covariance, the windows as clusters: residuals within
    # a window are not independent when the model misses something (a timing, a bump),
    # and sigma^2 (J^T J)^-1 alone would then be overconfident.
    G = len(problem.windows)
    meat = np.zeros_like(bread)
    rw = np.where(inlier, r, 0.0)
    Jw = np.where(inlier[:, None], J, 0.0)
    for w in range(G):
        sl = slice(problem.rows[w], problem.rows[w + 1])
        g = Jw[sl].T @ rw[sl]
        meat += np.outer(g, g)
    sandwich = (G / max(G - 1, 1) * (bread @ meat @ bread))[:n, :n]
    plain = sigma**2 * bread[:n, :n]
    # each standard deviation the larger of the two (the sandwich of a dozen windows
    # can come out narrower than the noise alone allows), the correlations the plain one's
    d_plain = np.maximum(np.diag(plain), 1e-300)
    up = np.sqrt(np.maximum(np.diag(sandwich), d_plain) / d_plain)
    cov = plain * np.outer(up, up)
    dof = max(int(inlier.sum()) - len(z), 1)
    ci = (sigma * math.sqrt(dof / stats.chi2.ppf(0.975, dof)),
          sigma * math.sqrt(dof / stats.chi2.ppf(0.025, dof)))
    return Fit(shared=problem.shared(z), cov=cov, noise_std_m=sigma, noise_ci95=ci,
               residuals=r, z=z, result=res, simulated_windows=evals + problem.evaluations,
               rejected=rejected), problem
