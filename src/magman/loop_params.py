"""Parameters of the loop's parts that are not the platform: allocation, supervisor, faults.

The ``[allocation]``, ``[supervisor]`` and ``[faults]`` tables of a scenario
(:mod:`magman.scenario`), as frozen dataclasses checked on construction (SI units).
They live here, below the modules that use them (:mod:`magman.allocation`,
:mod:`magman.supervisor`, :mod:`magman.faults`, which re-export them), so that a
scenario is parameters only and imports none of the loop's code.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from magman.params import ParameterError, check_positive
from magman.schema import Spec, declare, key, validate

WARM_UP_TICKS = 12
"""Control ticks of a warm-up run (:mod:`magman.warmup`, also used by
:func:`magman.simulation.simulate`): two camera frames at 270/45 Hz, so that the
estimator sees a delivered measurement and every kernel of the loop is called."""


DEFAULT_REGULARIZATION = 1e-7
"""Default ridge weight lam [N^2 per unit weight^2]; see :class:`AllocationParams`."""

REGULARIZATION_MIN = 1e-12
REGULARIZATION_MAX = 1e-2
"""Range of the ridge weight lam [N^2] that :class:`AllocationParams` accepts."""


@dataclass(frozen=True)
class AllocationParams:
    """Parameters of the feedback linearisation.

    Attributes
    ----------
    regularization : float
        Ridge weight lam > 0 [N^2 per unit weight^2] on ||w||^2; default 1e-7.
        Why this value:

        * Force error.  For a reachable force F = G w* (w* in the box), J(w) <= J(w*)
          gives the rigorous bound ||G w - F||^2 <= lam (||w*||^2 - ||w||^2) <= lam K,
          i.e. at most sqrt(lam K) = 1.3 mN for K = 16 in the worst case.  The typical
          bias is much smaller, ~lam |F| / sigma^2 with sigma ~ 0.1-1 N the singular
          values of the free coils' gains: for random reachable forces scaled into the
          controller's range |F| <= 0.2 N the measured error is median 0.54 uN,
          99.9th percentile 54 uN, max 0.14 mN over 20 000 problems
          (``benchmarks/allocation.py --sweep 20000``), negligible against 0.2 N and
          the model's own accuracy.  lam = 1e-6 gives 5 uN median but 0.5 mN max;
          1e-4 gives 0.5 mN median.
        * Low activations.  Among the many weight vectors that produce F (K = 16
          unknowns, 2 equations per ball) the ridge picks, as lam -> 0, the one of
          minimum norm; w ~ (u i_max)^2 is roughly the coil's power.  Lowering lam
          (1e-10) changes the mean ||w|| by 0.1 % only, while raising it
          buys lower activations only by giving up force (1e-4: -4 % in ||w||).
        * Conditioning.  The (m x m) matrix lam I + G_S G_S^T has condition number
          <= 1 + |G|^2 / lam ~ 1e7, so the solve keeps ~9 significant digits in y
          and the returned w is KKT-optimal to ~1e-16 N^2 in the gradient.

        Must lie in [REGULARIZATION_MIN, REGULARIZATION_MAX] = [1e-12, 1e-2]:
        below, lam I + G_S G_S^T (|G|^2 ~ 1 N^2) has a condition number beyond
        1e12 and the dual y loses its last digits (at 1e-300 the ridge is lost in
        rounding and valid problems come back with the wrong coils); above, the
        ridge outweighs the force term for the weaker free coils (sigma^2 ~
        1e-2 N^2) and the allocation gives up most of the force.
    exclusion_radius_m : float
        Coils whose axis is horizontally closer than this to any ball centre are
        switched off [m]; default the coil radius r_c = 12.5 mm (Sec 5.6).  Use
        r_c/5 with several balls (Sec 5.7); 0 disables the exclusion.
    max_iterations : int
        Cap on active-set iterations per attempt (warm, then cold restart).
    """

    regularization: float = DEFAULT_REGULARIZATION
    exclusion_radius_m: float = 0.0125
    max_iterations: int = 100

    def __post_init__(self) -> None:
        lam = check_positive("allocation.regularization", self.regularization)
        if not REGULARIZATION_MIN <= lam <= REGULARIZATION_MAX:
            raise ParameterError(
                f"allocation.regularization must be in [{REGULARIZATION_MIN:g}, "
                f"{REGULARIZATION_MAX:g}] N^2, got {self.regularization!r}")
        check_positive("allocation.exclusion_radius_m", self.exclusion_radius_m,
                       allow_zero=True)
        mi = self.max_iterations
        if isinstance(mi, bool) or not isinstance(mi, (int, np.integer)) or mi < 1:
            raise ParameterError(
                f"allocation.max_iterations must be an integer >= 1, got {mi!r}")


# ranges of the fields that set no key() of their own
declare(AllocationParams,
        regularization=Spec("N^2", gt=0, plausible=(1e-15, 1.0)),
        exclusion_radius_m=Spec("m", ge=0, plausible=(0, 0.1)),
        max_iterations=Spec(ge=1, plausible=(1, 100_000)))


@dataclass(frozen=True)
class SupervisorConfig:
    """The ``[supervisor]`` table (times in s, lengths in m).

    Attributes
    ----------
    lost_timeout_s : float
        A ball not seen for this long is lost: all coils off [s].
    max_frame_age_s : float
        Frames older than this when they arrive are dropped as late [s].
    gate_sigmas : float
        Noise allowance of the outlier gate in standard deviations [-].
    reacquire_frames : int
        Consecutive consistent frames that re-acquire a lost ball.
    divergence_margin_m : float
        Estimator error allowed beyond the physical bound before a reset [m].
    driver_timeout_s : float
        No driver acknowledgement for this long: all coils off [s].
    """

    lost_timeout_s: float = key(0.2, unit="s", gt=0, plausible=(0, 10.0))
    max_frame_age_s: float = key(0.1, unit="s", gt=0, plausible=(0, 1.0))
    gate_sigmas: float = key(5.0, unit="-", gt=0, plausible=(0, 100.0))
    reacquire_frames: int = key(2, ge=1, plausible=(1, 1000))
    divergence_margin_m: float = key(0.005, unit="m", gt=0, plausible=(0, 0.1))
    driver_timeout_s: float = key(0.05, unit="s", gt=0, plausible=(0, 1.0))

    def __post_init__(self) -> None:
        validate(self, "supervisor")


def _windows(name: str, value: Any) -> tuple[tuple[float, float], ...]:
    try:
        w = tuple((float(a), float(b)) for a, b in value)
    except (TypeError, ValueError):
        raise ParameterError(f"faults.{name} must be a list of [start_s, end_s] pairs, "
                             f"got {value!r}") from None
    for a, b in w:
        if not (math.isfinite(a) and math.isfinite(b) and 0 <= a < b):
            raise ParameterError(f"faults.{name} needs 0 <= start_s < end_s, got {value!r}")
    return w


@dataclass(frozen=True)
class FaultConfig:
    """The ``[faults]`` table: faults to inject (all off by default; times in s).

    Attributes
    ----------
    dropout_windows_s : tuple of (start, end)
        No frames delivered in [start, end) [s].
    stall_windows_s : tuple of (start, end)
        The source repeats its last frame in [start, end) [s].
    frame_loss_rate : float
        Probability that a frame is lost [-].
    outlier_rate : float
        Probability that a frame carries an absurd position [-].
    outlier_offset_m : float
        Size of the finite outliers [m].
    duplicate_rate, out_of_order_rate, late_rate : float
        Probabilities that a frame is delivered twice, after its successor, or
        ``late_delay_s`` late [-].
    late_delay_s : float
        Extra delay of a late frame [s].
    ball_removed_s : float
        When the ball is taken off the platform [s]; negative: never.
    ball_returned_s : float
        When it is put back [s]; negative: never.
    driver_stall_windows_s : tuple of (start, end)
        No command reaches the coils in [start, end) [s].
    device_watchdog_s : float
        The device switches its coils off after this long without a command [s].
    """

    dropout_windows_s: tuple[tuple[float, float], ...] = key((), unit="s", ge=0,
                                                            plausible=(0, 1e5))
    stall_windows_s: tuple[tuple[float, float], ...] = key((), unit="s", ge=0,
                                                          plausible=(0, 1e5))
    frame_loss_rate: float = key(0.0, unit="-", ge=0, le=1)
    outlier_rate: float = key(0.0, unit="-", ge=0, le=1)
    outlier_offset_m: float = key(0.2, unit="m", gt=0, plausible=(0, 10.0))
    duplicate_rate: float = key(0.0, unit="-", ge=0, le=1)
    out_of_order_rate: float = key(0.0, unit="-", ge=0, le=1)
    late_rate: float = key(0.0, unit="-", ge=0, le=1)
    late_delay_s: float = key(0.15, unit="s", gt=0, plausible=(0, 10.0))
    ball_removed_s: float = key(-1.0, unit="s", ge=-1, plausible=(-1, 1e5))
    ball_returned_s: float = key(-1.0, unit="s", ge=-1, plausible=(-1, 1e5))
    driver_stall_windows_s: tuple[tuple[float, float], ...] = key((), unit="s", ge=0,
                                                                 plausible=(0, 1e5))
    device_watchdog_s: float = key(0.05, unit="s", gt=0, plausible=(0, 1.0))

    def __post_init__(self) -> None:
        # Windows first: they are normalised to float pairs (and their order checked),
        # then every field against its key(); then what relates two fields.
        for name in ("dropout_windows_s", "stall_windows_s", "driver_stall_windows_s"):
            object.__setattr__(self, name, _windows(name, getattr(self, name)))
        validate(self, "faults")
        if 0 <= self.ball_returned_s <= self.ball_removed_s:
            raise ParameterError(f"faults.ball_returned_s = {self.ball_returned_s} must come "
                                 f"after ball_removed_s = {self.ball_removed_s}")
        if self.ball_returned_s >= 0 and self.ball_removed_s < 0:
            raise ParameterError("faults.ball_returned_s needs ball_removed_s")

    @property
    def active(self) -> bool:
        """Whether any fault is configured."""
        return self != _no_faults()

    def ball_present(self, t_s: float) -> bool:
        """Whether the ball is on the platform (visible) at ``t_s``."""
        if self.ball_removed_s < 0 or t_s < self.ball_removed_s:
            return True
        return 0 <= self.ball_returned_s <= t_s

    def driver_stalled(self, t_s: float) -> bool:
        """Whether the coil link delivers nothing at ``t_s``."""
        return any(a <= t_s < b for a, b in self.driver_stall_windows_s)


@functools.cache
def _no_faults() -> FaultConfig:
    # the defaults, validated once (FaultConfig is frozen: one instance serves every test)
    return FaultConfig()
