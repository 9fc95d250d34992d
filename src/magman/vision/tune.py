"""Choose the HSV thresholds that minimise the detection error over a set of frames (Sec 4.5).

The thesis: thresholds trade false positives against false negatives, and a
change is hard to judge from the binary image, so compare the detector with
ground truth (automatic annotations) instead.  For every colour rule this
searches the hue tolerance, minimum saturation and minimum value minimising

    objective = mean error length [px] + miss_penalty_px x (fraction of balls missed)

first by a coarse sweep of every parameter over its range (to leave a start
where every ball is missed, a flat objective), then by a pattern (coordinate)
search with shrinking steps: the objective is piecewise constant in the
thresholds, which defeats gradient methods and stalls Nelder-Mead on plateaus.
Each evaluation rebuilds the lookup tables (13-25 ms) and runs the detector on
every frame: 150 evaluations on 20 frames take about 2.5 s
(``benchmarks/vision.py``, ``tuning``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from magman.params import ParameterError, check_positive
from magman.vision.colour import ColourClassifier, HueRule, rgb_to_hsv
from magman.vision.detectors.base import Detector
from magman.vision.evaluate import _json_num, error_stats, match_nearest, run_detector

# Searched parameters per rule: (name, lower bound, upper bound, initial step).
_PARAMS = (("hue_tol_deg", 4.0, 60.0, 8.0), ("s_min", 0.05, 0.95, 0.1),
           ("v_min", 0.02, 0.9, 0.08))


@dataclass(frozen=True, eq=False)
class TuneResult:
    """Outcome of :func:`tune_thresholds`.

    Attributes
    ----------
    rules, initial_rules : tuple of HueRule
        The tuned and the starting rules.
    initial_objective, objective : float
        Objective of the starting and of the tuned rules [px].
    evaluations : int
        Objective evaluations spent.
    history : list of (dict, float)
        Every improvement: the rules' thresholds and the objective.
    """

    rules: tuple[HueRule, ...]
    objective: float
    initial_rules: tuple[HueRule, ...]
    initial_objective: float
    evaluations: int
    history: list[tuple[list[dict[str, Any]], float]] = field(default_factory=list)
    tuned: tuple[bool, ...] = ()
    held_out: tuple[int, ...] = ()
    held_out_initial_objective: float = float("nan")
    held_out_objective: float = float("nan")
    searched_rules: tuple[HueRule, ...] = ()

    @property
    def improved(self) -> bool:
        """Whether the search found rules better than the starting ones on the tuning
        frames, and no worse on the held-out frames (else ``rules`` are the starting ones)."""
        return self.objective < self.initial_objective - 1e-12 and not self.rejected

    @property
    def rejected(self) -> bool:
        """Whether the searched rules did worse than the starting ones on the held-out
        frames (then ``rules`` are the starting ones)."""
        return bool(self.held_out) and \
            self.held_out_objective > self.held_out_initial_objective + 1e-12

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return {"rules": [r.to_dict() for r in self.rules], "objective_px": self.objective,
                "improved": self.improved,
                "initial_rules": [r.to_dict() for r in self.initial_rules],
                "initial_objective_px": self.initial_objective,
                "tuned_colours": [r.name for r, t in zip(self.initial_rules, self.tuned,
                                                         strict=True) if t],
                "untouched_colours": [r.name for r, t in zip(self.initial_rules, self.tuned,
                                                             strict=True) if not t],
                "held_out": {"frames": list(self.held_out),
                             "initial_objective_px": _json_num(self.held_out_initial_objective),
                             "objective_px": _json_num(self.held_out_objective),
                             "rejected": self.rejected},
                "searched_rules": [r.to_dict() for r in self.searched_rules],
                "evaluations": self.evaluations,
                "history": [{"rules": h, "objective_px": o} for h, o in self.history]}


def held_out_frames(n_frames: int, fraction: float = 0.25) -> tuple[int, ...]:
    """Indices of the frames :func:`tune_thresholds` holds out: every k-th frame
    (k = round(1 / fraction)), starting with the (k-1)-th, at least one; none for one frame
    or ``fraction`` 0."""
    if fraction <= 0 or n_frames < 2:
        return ()
    k = max(2, round(1.0 / fraction))
    idx = tuple(range(k - 1, n_frames, k))
    return idx or (n_frames - 1,)


def colours_shown(images: Sequence[np.ndarray], truth_px: np.ndarray,
                  rules: Sequence[HueRule], patch: int = 2, s_min: float = 0.15,
                  v_min: float = 0.1) -> tuple[bool, ...]:
    """Which rules' colours the frames show: each annotated ball is given to the rule
    whose centre hue is nearest to its own (the circular mean hue of the saturated pixels
    of a (2 patch + 1)^2 patch at its centre); a rule no ball is given to is not shown.

    The annotations (Hough circles) know where balls are, not their colours; without
    this a rule whose colour no frame shows would be tuned to reject the other balls
    (spurious detections), and miss its own balls afterwards.
    """
    hues = np.array([r.hue_deg for r in rules])
    shown = [False] * len(rules)
    tru = np.asarray(truth_px, dtype=float)
    for img, balls in zip(images, tru, strict=True):
        h_img, w_img = img.shape[:2]
        for c in balls:
            if not np.all(np.isfinite(c)):
                continue
            u, v = int(round(c[0])), int(round(c[1]))
            win = img[max(v - patch, 0):min(v + patch + 1, h_img),
                      max(u - patch, 0):min(u + patch + 1, w_img)].reshape(-1, 3)
            hsv = rgb_to_hsv(win)
            ok = (hsv[:, 1] >= s_min) & (hsv[:, 2] >= v_min)
            if not ok.any():
                continue
            a = np.radians(hsv[ok, 0])
            hue = np.degrees(np.arctan2(np.sin(a).mean(), np.cos(a).mean())) % 360.0
            d = np.abs((hues - hue + 180.0) % 360.0 - 180.0)
            shown[int(np.argmin(d))] = True
    return tuple(shown)


def detection_objective(detector: Detector, images: Sequence[np.ndarray], truth_px: np.ndarray,
                        miss_penalty_px: float = 5.0, match: str = "nearest",
                        reset: bool = True) -> float:
    """Mean error length [px] plus ``miss_penalty_px`` x miss fraction plus the same per spurious.

    Parameters
    ----------
    images : sequence of (H, W, 3) uint8 arrays
    truth_px : ndarray, shape (F, T, 2)
        True (or annotated) centres, NaN for absent balls.
    miss_penalty_px : float
        Cost of a missed ball relative to a pixel of error.
    match : {"nearest", "index"}
        How detections are paired with the truth's balls.
    reset : bool
        Judge every frame on its own.
    """
    det = run_detector(detector, images, reset=reset)[..., :2]
    tru = np.asarray(truth_px, dtype=float)
    if match == "nearest":
        est = match_nearest(det, tru)
    else:
        est = np.full(tru.shape, np.nan)
        nb_ = min(det.shape[1], tru.shape[1])
        est[:, :nb_] = det[:, :nb_]
    st = error_stats(est, tru, "px")
    if st.n_truth == 0:
        raise ParameterError("the truth has no balls to tune on")
    n_det = int(np.all(np.isfinite(det), axis=-1).sum())
    spurious = max(n_det - st.n_found, 0)
    mean = st.mean_norm if st.n_found else 0.0
    return mean + miss_penalty_px * ((st.n_truth - st.n_found) + spurious) / st.n_truth


@dataclass(frozen=True)
class TuneSettings:
    """How :func:`tune_thresholds` searches.

    Attributes
    ----------
    bits : int
        Table bits (as the detector will use them).
    miss_penalty_px : float
        See :func:`detection_objective` [px].
    match : {"nearest", "index"}
        Pairing of detections and truth.
    max_evaluations : int
        Budget of objective evaluations.
    min_step_fraction : float
        The search stops when every step has shrunk to this fraction of its
        initial value.
    tune_hue : bool
        Also move each rule's centre hue (initial step 4 deg).
    sweep : int
        Values per parameter in the initial coarse sweep (0: none).
    hold_out : float
        Fraction of the frames held out (0: none; needs at least 2 frames otherwise).
    """

    bits: int = 6
    miss_penalty_px: float = 5.0
    match: str = "nearest"
    max_evaluations: int = 200
    min_step_fraction: float = 1 / 16
    tune_hue: bool = False
    sweep: int = 6
    hold_out: float = 0.25


def tune_thresholds(images: Sequence[np.ndarray], truth_px: np.ndarray,
                    rules: Sequence[HueRule],
                    make_detector: Callable[[ColourClassifier], Detector],
                    settings: TuneSettings | None = None, *,
                    tune_rules: Sequence[bool] | None = None,
                    progress: Callable[[int, int], None] | None = None,
                    **overrides: Any) -> TuneResult:
    """Pattern search over the hue tolerance, s_min and v_min of the rules the frames show.

    The frames of :func:`held_out_frames` are held out: the search sees the others,
    and the starting and the searched rules are both judged on the held-out ones.
    Searched rules that do worse there are rejected (the result's ``rules`` are then
    the starting ones and ``improved`` is False).  Only the rules of the colours the
    tuning frames show (:func:`colours_shown`) are searched; the others are kept.

    Parameters
    ----------
    images : sequence of (H, W, 3) uint8 arrays
    truth_px : ndarray, shape (F, T, 2)
        Their true or annotated ball centres [px], NaN for absent balls.
    rules : sequence of HueRule
        Starting rules (one per colour class).
    make_detector : callable
        Builds the detector for a classifier, e.g.
        ``lambda c: ProjectionDetector(c, radius_px)``.
    settings : TuneSettings, optional
        How to search (default: ``TuneSettings()``).
    **overrides
        Fields of :class:`TuneSettings` replacing those of ``settings``, e.g.
        ``max_evaluations=60`` (an unknown name is a ``TypeError``).
    tune_rules : sequence of bool, optional
        Which rules to search (default: :func:`colours_shown` on the tuning frames).
    progress : callable, optional
        Called as ``progress(evaluations, max_evaluations)`` after every
        evaluation, and once with ``(max_evaluations, max_evaluations)`` at the
        end (the search may stop early, when its steps have shrunk).
    """
    settings = dataclasses.replace(settings or TuneSettings(), **overrides)
    bits, miss_penalty_px, match = settings.bits, settings.miss_penalty_px, settings.match
    max_evaluations, min_step_fraction = settings.max_evaluations, settings.min_step_fraction
    tune_hue, sweep, hold_out = settings.tune_hue, settings.sweep, settings.hold_out
    rules = tuple(rules)
    if not rules:
        raise ParameterError("tune_thresholds needs at least one rule")
    check_positive("miss_penalty_px", miss_penalty_px, allow_zero=True)
    if not images:
        raise ParameterError("tune_thresholds needs at least one frame")
    if hold_out > 0 and len(images) < 2:
        raise ParameterError(f"tuning holds frames out to judge the result: it needs at least "
                             f"2 frames, got {len(images)}")
    all_images, all_truth = list(images), np.asarray(truth_px, dtype=float)
    held = held_out_frames(len(all_images), hold_out)
    keep = [i for i in range(len(all_images)) if i not in held]
    images = [all_images[i] for i in keep]
    truth_px = all_truth[keep]
    tuned = tuple(bool(t) for t in tune_rules) if tune_rules is not None else \
        colours_shown(images, truth_px, rules)
    if len(tuned) != len(rules):
        raise ParameterError(f"tune_rules needs one flag per rule ({len(rules)}), "
                             f"got {len(tuned)}")
    params = list(_PARAMS) + ([("hue_deg", 0.0, 360.0, 4.0)] if tune_hue else [])
    # x[k, p]: parameter p of rule k
    x = np.array([[getattr(r, p[0]) for p in params] for r in rules], dtype=float)
    steps = np.array([[p[3] for p in params] for _ in rules], dtype=float)
    lo = np.array([p[1] for p in params])
    hi = np.array([p[2] for p in params])
    cache: dict[tuple, float] = {}
    evals = 0

    def make_rules(xv: np.ndarray) -> tuple[HueRule, ...]:
        out = []
        for r, row in zip(rules, xv, strict=True):
            ch = {p[0]: float(v) for p, v in zip(params, row, strict=True)}
            if "hue_deg" in ch:
                ch["hue_deg"] = ch["hue_deg"] % 360.0
            out.append(r.replace(**ch))
        return tuple(out)

    def objective(xv: np.ndarray) -> float:
        nonlocal evals
        key = tuple(np.round(xv, 6).ravel())
        if key not in cache:
            evals += 1
            cl = ColourClassifier(make_rules(xv), bits)
            cache[key] = detection_objective(make_detector(cl), images, truth_px,
                                             miss_penalty_px, match)
            if progress is not None:
                progress(evals, max_evaluations)
        return cache[key]

    best = objective(x)
    initial = best
    history = [([r.to_dict() for r in make_rules(x)], best)]
    search = [k for k in range(len(rules)) if tuned[k]]
    steps[[k for k in range(len(rules)) if not tuned[k]]] = 0.0  # kept as they are
    # coarse sweep: `sweep` values of each parameter across its range, others fixed
    for k in search:
        for p in range(len(params)):
            if params[p][0] == "hue_deg":
                continue
            for val in np.linspace(lo[p], hi[p], sweep):
                if evals >= max_evaluations:
                    break
                trial = x.copy()
                trial[k, p] = val
                f = objective(trial)
                if f < best - 1e-12:
                    best, x = f, trial
                    history.append(([r.to_dict() for r in make_rules(x)], best))
    while search and evals < max_evaluations and np.any(steps > min_step_fraction *
                                                        np.array([p[3] for p in params])):
        improved = False
        for k in search:
            for p in range(len(params)):
                if steps[k, p] <= min_step_fraction * params[p][3]:
                    continue
                for sgn in (1.0, -1.0):
                    if evals >= max_evaluations:
                        break
                    trial = x.copy()
                    trial[k, p] = np.clip(x[k, p] + sgn * steps[k, p], lo[p], hi[p])
                    if trial[k, p] == x[k, p]:
                        continue
                    f = objective(trial)
                    if f < best - 1e-12:
                        best, x, improved = f, trial, True
                        history.append(([r.to_dict() for r in make_rules(x)], best))
                        break
        if not improved:
            steps *= 0.5
    if progress is not None and evals < max_evaluations:
        progress(max_evaluations, max_evaluations)
    searched = make_rules(x)
    h0 = h1 = float("nan")
    if held:
        h_img, h_tru = [all_images[i] for i in held], all_truth[list(held)]

        def judge(rs: Sequence[HueRule]) -> float:
            try:
                return detection_objective(make_detector(ColourClassifier(rs, bits)), h_img,
                                           h_tru, miss_penalty_px, match)
            except ParameterError:  # no ball in the held-out frames: nothing to judge by
                return float("nan")

        h0 = judge(rules)
        h1 = h0 if searched == rules else judge(searched)
    res = TuneResult(searched, float(best), rules, float(initial), evals, history, tuned,
                     held, h0, h1, searched)
    # worse on frames it did not see: keep the starting rules
    return dataclasses.replace(res, rules=rules) if res.rejected else res

