"""Every preset colour found on our own rendered frames (the shipped accuracy set's renderer)."""

from __future__ import annotations

import numpy as np
import pytest

from magman.vision.colour import PAINTS, PRESETS, ColourClassifier
from magman.vision.detectors import ProjectionDetector
from magman.vision.pinhole import PinholeCamera
from magman.vision.render import BallLook, Renderer, sample_scenes


@pytest.mark.parametrize("colours", [("red", "orange", "yellow", "blue"),
                                     ("green", "magenta", "cyan", "purple")])
def test_presets_find_every_ball(colours: tuple[str, ...]) -> None:
    cam = PinholeCamera.overhead()
    ren = Renderer(cam)
    looks = [BallLook(rgb=PAINTS[c], spot_seed=k) for k, c in enumerate(colours)]
    r_px = float(cam.silhouette(np.array([[0.0, 0.0, 0.015]]), 0.015).mean_radius_px[0])
    det = ProjectionDetector(ColourClassifier([PRESETS[c] for c in colours]), r_px)
    missed, seen = 0, 0
    for region in ("flat", "slope"):
        for k, (c, q, v) in enumerate(sample_scenes(6, looks, region, seed=21)):
            fr = ren.render(c, looks, q, v, seed=k)
            # balls whose disc the image border cuts are not expected (the detector
            # needs the whole outline)
            whole = cam.in_image(fr.silhouette_px, margin=1.1 * r_px + 2.0)
            for d, w in zip(det.detect(fr.image), whole, strict=True):
                seen += int(w)
                missed += int(w and not d.found)
    assert seen >= 40 and missed == 0
