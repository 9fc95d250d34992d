"""Many open-loop runs of the compiled plant under recorded activations.

:class:`Shooter` runs windows of a recording in one parallel compiled call:
member m starts at tick ``start[m]`` of the recording's control grid from state
``x0[m]`` and is advanced under the recorded coil weights by
:func:`magman.member_steps.advance_one` (the simplified plant's control period,
as in ``simulate()``), its plant values written into its row of the compiled
model's float parameters (:data:`magman.layouts.FP`), so that the constants
come from the one scenario-to-model mapping.  Between ticks, positions come
from the cubic Hermite interpolant of the tick states: below 1e-9 m off at
270 Hz, and smooth in the instant, so that a time offset can be fitted.
"""

from __future__ import annotations

import dataclasses
import math

import numba as nb
import numpy as np

from magman.coilfield import activation_to_weight
from magman.compiled import compile
from magman.layouts import ENDED, FP, IS
from magman.loop_params import FaultConfig
from magman.member_steps import advance_one, plant_work_size
from magman.params import PlantParams
from magman.scenario import Scenario

__all__ = ["PLANT_COLUMNS", "Shooter", "command_phase", "hermite"]

PLANT_COLUMNS = ("tilt_x_deg", "tilt_y_deg", "coil_coefficient_factor", "friction_b",
                 "rolling_resistance")
"""The columns of :meth:`Shooter.run`'s ``plant``: the tilt as a vector, tilt_deg (cos a,
sin a) with a the azimuth (smooth through zero tilt, where a is undefined), then the rest."""

_N_IS = len(IS)


@nb.njit(cache=True, parallel=True)
def _shoot(model: tuple, kind: int, start: np.ndarray, steps: np.ndarray, x0: np.ndarray,
           weights: np.ndarray, out: np.ndarray) -> None:
    """out[m, k] = state (B, 4) of member m after k ticks from x0[m]; NaN after an event."""
    M, B = x0.shape[0], x0.shape[1]
    K = weights.shape[1]
    xs = x0.copy()
    impacts = np.zeros((M, 1), dtype=np.int64)
    pwork = np.zeros((M, plant_work_size(B, K)))
    wpl = np.zeros((M, K))
    ist = np.zeros((M, _N_IS), dtype=np.int64)
    plant = (xs, impacts, pwork, wpl)
    for m in nb.prange(M):
        out[m, 0] = x0[m]
        for k in range(steps[m]):
            wpl[m, :] = weights[start[m] + k]
            advance_one(m, kind, model, plant, ist)
            if ist[m, IS.status] == ENDED:
                out[m, k + 1:] = np.nan
                break
            out[m, k + 1] = xs[m]


def command_phase(command_t_s: np.ndarray, dt: float) -> float:
    """Where the commands' own grid lies relative to the first command [s].

    The median of each command time's distance from the nearest instant
    ``command_t_s[0] + k dt``, in [-dt/2, dt/2): the runtime's ticks jitter around
    its schedule, and the first tick's jitter should not place the whole grid.
    """
    rel = np.asarray(command_t_s, dtype=float) - command_t_s[0]
    return float(np.median(rel - np.round(rel / dt) * dt))


def hermite(states: np.ndarray, dt: float, t: np.ndarray) -> np.ndarray:
    """Positions (..., B, 2) at times ``t`` [s] after the first of the tick ``states``.

    ``states`` (T + 1, B, 4) are x, y [m], vx, vy [m/s] every ``dt`` [s]; ``t``
    (...) lies in [0, T dt] (outside it is clamped to the ends' intervals).
    """
    T = states.shape[0] - 1
    s = np.asarray(t, dtype=float) / dt
    k = np.clip(np.floor(s).astype(int), 0, T - 1)
    u = (s - k)[..., None, None]
    a, b = states[k], states[k + 1]
    h00 = (1 + 2 * u) * (1 - u) ** 2
    h10 = u * (1 - u) ** 2
    h01 = u**2 * (3 - 2 * u)
    h11 = u**2 * (u - 1)
    return (h00 * a[..., :2] + h10 * dt * a[..., 2:] + h01 * b[..., :2]
            + h11 * dt * b[..., 2:])


@dataclasses.dataclass
class Shooter:
    """Windows of one recording through the compiled plant, many members per call.

    Parameters
    ----------
    scenario : Scenario
        The platform (geometry, ball, coils, rates); its plant values are
        replaced per member by :meth:`run`.
    command_t_s : numpy.ndarray
        (n,) times of the recorded commands [s] (empty: coils off throughout).
    activations : numpy.ndarray
        (n, K) activations from each command on [-].
    t0_s, t1_s : float
        The span to cover [s]: the control grid runs from ``t0_s`` in control
        periods past ``t1_s``; with commands, ``t0_s`` moves onto their grid
        (:func:`command_phase`, at most half a period) and each command takes the
        grid instant nearest to it.
    """

    scenario: Scenario
    command_t_s: np.ndarray
    activations: np.ndarray
    t0_s: float
    t1_s: float

    def __post_init__(self) -> None:
        s = self.scenario
        p = s.platform
        # The plant side only, coils driven by the recorded activations (an agent's
        # structure): the controller and the camera's faults play no part here.
        plant_only = s.replace(model="simplified", faults=FaultConfig(), duration_s=0.05,
                               platform=dataclasses.replace(p, plant=dataclasses.replace(
                                   p.plant, coil_coefficient_factor=1.0)))
        m = compile(plant_only, agent="activation")
        self.kind = m.kind
        self.row = m.fp[0].copy()
        self.strength_1 = float(m.fp[0, FP.strength])  # coil factor 1; linear in it
        self.sp, self.coils = m.sp[0], m.coils[0]
        self.axes, self.noise = m.axes[0], m.noise[0, :1]
        self.dt = float(m.fp[0, FP.dt])
        self.gravity = p.plant.gravity_m_s2
        if len(self.command_t_s):
            self.t0_s = self.t0_s + command_phase(self.command_t_s, self.dt)
        n = int(math.ceil((self.t1_s - self.t0_s) / self.dt)) + 2
        self.grid_t = self.t0_s + self.dt * np.arange(n)
        K = p.coils.n_coils
        if len(self.command_t_s):
            # each command from the grid instant nearest to it, held until the next
            # (docs/identification.md: a runtime's ticks jitter about k dt)
            i = np.searchsorted(self.command_t_s, self.grid_t + 0.5 * self.dt, side="right") - 1
            u = np.where((i >= 0)[:, None], self.activations[np.clip(i, 0, None)], 0.0)
        else:
            u = np.zeros((n, K))
        self.weights = np.ascontiguousarray(activation_to_weight(u, p.coils))

    def tick_of(self, t_s: np.ndarray | float) -> np.ndarray:
        """The grid tick at or before each time [s]."""
        return np.floor((np.asarray(t_s) - self.t0_s) / self.dt + 1e-9).astype(np.int64)

    def _rows(self, plant: np.ndarray) -> np.ndarray:
        M = plant.shape[0]
        fp = np.tile(self.row, (M, 1))
        tx, ty = np.radians(plant[:, 0]), np.radians(plant[:, 1])
        tilt = np.hypot(tx, ty)
        with np.errstate(invalid="ignore", divide="ignore"):
            sx = np.where(tilt > 0, np.sin(tilt) * tx / np.where(tilt > 0, tilt, 1.0), tx)
            sy = np.where(tilt > 0, np.sin(tilt) * ty / np.where(tilt > 0, tilt, 1.0), ty)
        g = self.gravity
        # PlantParams.gravity_vector, for the tilt vector: g (sin b cos a, sin b sin a, -cos b)
        fp[:, FP.gx], fp[:, FP.gy], fp[:, FP.gz] = g * sx, g * sy, -g * np.cos(tilt)
        fp[:, FP.strength] = self.strength_1 * plant[:, 2]
        fp[:, FP.friction_b] = plant[:, 3]
        fp[:, FP.rolling_resistance] = plant[:, 4]
        return fp

    def run(self, plant: np.ndarray, start: np.ndarray, steps: np.ndarray,
            x0: np.ndarray) -> np.ndarray:
        """States (M, max(steps) + 1, B, 4) of M members at every tick of their windows.

        Parameters
        ----------
        plant : numpy.ndarray
            (M, 5) each member's plant values, :data:`PLANT_COLUMNS`.
        start, steps : numpy.ndarray
            (M,) first grid tick and number of ticks of each member.
        x0 : numpy.ndarray
            (M, B, 4) state at the first tick: x, y [m], vx, vy [m/s].
        """
        plant = np.atleast_2d(np.asarray(plant, dtype=float))
        M = plant.shape[0]
        start = np.ascontiguousarray(start, dtype=np.int64)
        steps = np.ascontiguousarray(steps, dtype=np.int64)
        if start.min() < 0 or (start + steps).max() >= len(self.grid_t):
            raise ValueError("a window reaches beyond the recording's control grid")
        model = (self._rows(plant), np.zeros((M, 1), dtype=np.int64),
                 *(np.ascontiguousarray(np.broadcast_to(a, (M, *a.shape)))
                   for a in (self.sp, self.coils, self.axes, self.noise)))
        out = np.empty((M, int(steps.max()) + 1, x0.shape[1], 4))
        _shoot(model, self.kind, start, steps, np.ascontiguousarray(x0, dtype=float),
               self.weights, out)
        return out


def plant_values(p: PlantParams) -> np.ndarray:
    """:data:`PLANT_COLUMNS` of a plant's parameters."""
    a = math.radians(p.tilt_azimuth_deg)
    return np.array([p.tilt_deg * math.cos(a), p.tilt_deg * math.sin(a),
                     p.coil_coefficient_factor, p.friction_b, p.rolling_resistance])
