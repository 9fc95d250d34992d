"""The one place that builds detectors: colour rules from words, a detector for the balls.

Used by the CLI (``magman vision detect|tune``), by the closed loop's
:class:`magman.vision.loop.RenderedSensor` and by the synthetic calibration,
so that all of them detect the same way.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from magman.params import ParameterError
from magman.vision.colour import ColourClassifier, HueRule, parse_rule

if TYPE_CHECKING:
    from magman.vision.detectors.base import Detector
    from magman.vision.pinhole import PinholeCamera

DETECTORS = ("tracking", "projection")
"""Detector kinds :func:`make_detector` builds."""


def load_rules(path: str | Path, option: str = "--rules") -> dict[str, HueRule]:
    """Colour rules by name from a JSON file with a ``rules`` list (``vision tune --out``)."""
    p = Path(path)
    try:
        d = json.loads(p.read_text())
    except FileNotFoundError:
        raise ParameterError(f"{option} {str(path)!r}: no such file") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ParameterError(f"{option} {str(path)!r}: not a JSON rules file ({exc})") from None
    rules = d.get("rules") if isinstance(d, dict) else None
    if not isinstance(rules, list):
        raise ParameterError(f"{option} {str(path)!r}: no 'rules' list")
    out = {}
    for r in rules:
        try:
            rule = HueRule.from_dict(r)
        except (KeyError, TypeError, ValueError) as exc:
            raise ParameterError(f"{option} {str(path)!r}: bad rule {r!r} ({exc})") from None
        out[rule.name] = rule
    return out


def colour_rules(words: Sequence[str] | None, tuned: dict[str, HueRule] | None = None
                 ) -> tuple[list[HueRule], list[int]]:
    """The distinct colour rules and, per ball, its rule index.

    Parameters
    ----------
    words : sequence of str, optional
        One word per ball (a preset or ``name:hue[:tol[:s_min[:v_min]]]``,
        :func:`~magman.vision.colour.parse_rule`); commas also separate.
        Default: one red ball.
    tuned : dict, optional
        Rules by name that replace the thresholds of words of the same name.
    """
    split: list[str] = []
    for w in words or ["red"]:
        split.extend(x for x in str(w).split(",") if x)
    if not split:
        raise ParameterError(f"--colours: no colour given in {list(words or [])!r}")
    rules: list[HueRule] = []
    names: list[str] = []
    balls: list[int] = []
    for w in split:
        try:
            rule = parse_rule(w)
        except ParameterError as exc:
            raise ParameterError(f"--colours {w!r}: {exc}") from None
        rule = (tuned or {}).get(rule.name, rule)
        if rule.name not in names:
            names.append(rule.name)
            rules.append(rule)
        balls.append(names.index(rule.name))
    return rules, balls


def make_detector(kind: str, classifier: ColourClassifier, balls: Sequence[int],
                  radius_px: float) -> Detector:
    """A detector for the balls: ``"projection"`` (the thesis's, one ball per colour) or
    ``"tracking"`` (several balls, also of one colour).

    Parameters
    ----------
    kind : {"tracking", "projection"}
    balls : sequence of int
        Class index of each ball.
    radius_px : float
        Apparent ball radius [px].
    """
    from magman.vision.detectors import ProjectionDetector, TrackingDetector

    if kind not in DETECTORS:
        raise ParameterError(f"detector must be one of {DETECTORS}, got {kind!r}")
    if not (isinstance(radius_px, int | float) and math.isfinite(radius_px) and radius_px > 0):
        raise ParameterError(f"radius_px must be a finite number > 0, got {radius_px!r}")
    if kind == "projection":
        if len(set(balls)) != len(balls):
            raise ParameterError("detector 'projection' finds one ball per colour; colours "
                                 "repeat (use 'tracking')")
        return ProjectionDetector(classifier, float(radius_px), colours=list(balls))
    return TrackingDetector.for_colours(classifier, list(balls), float(radius_px))


def radius_from_camera(camera: PinholeCamera, ball_radius: float) -> float:
    """Apparent radius [px] of a ball of ``ball_radius`` [m] on the flat region below the camera."""
    c = camera.centre_world
    sil = camera.silhouette(np.array([[c[0], c[1], ball_radius]]), ball_radius)
    r = float(sil.mean_radius_px[0])
    if not math.isfinite(r):
        raise ParameterError("cannot derive the ball's radius in pixels from the camera; "
                             "give --radius-px")
    return r


def detector_for_paints(kind: str, paints: Sequence[Sequence[int]], radius_px: float,
                        bits: int = 6) -> Detector:
    """A detector for balls of known paints: one rule per ball from its colour
    (:meth:`HueRule.from_rgb`), ball k of class k (the closed loop's sensor)."""
    rules = [HueRule.from_rgb(f"ball{k}", rgb) for k, rgb in enumerate(paints)]
    return make_detector(kind, ColourClassifier(rules, bits), list(range(len(rules))),
                         radius_px)
