"""Annotation within the bowl's image region: no false circles on the dark floor."""

from __future__ import annotations

import numpy as np

from magman.vision.annotate import annotate_image, bowl_region
from magman.vision.evaluate import error_stats, match_nearest
from magman.vision.pinhole import PinholeCamera
from magman.vision.render import Lighting, Renderer, default_looks, sample_scenes


def test_bowl_region_covers_the_print_and_not_the_floor() -> None:
    cam = PinholeCamera.overhead()
    m = bowl_region(cam, margin_px=0.0)
    # r_build = 103 mm at 0.4 m - 21 mm (the rim's height) is 227 px from the centre
    # (f = 834.8 px); the image centre is in, the corners (floor) are out
    assert m[240, 320] and not m[0, 0] and not m[479, 639]
    r = np.sqrt(m.sum() / np.pi)
    assert 215 < r < 235


def test_default_annotation_finds_only_balls_inside_the_bowl() -> None:
    # the default radius range (15-45 px), balls up to the rim and a dark floor (25 DN):
    # without the region the floor's noisy saturation, S = (max - min) / max of small
    # values, fills the 8 circles allowed with false ones (the reviewer: 5 of 16 found,
    # mean radius 42.6 px for a true 32.6)
    cam = PinholeCamera.overhead()
    ren = Renderer(cam, lighting=Lighting(floor_rgb=(25, 25, 28)))
    looks = default_looks(4)
    mask = bowl_region(cam)
    frames = [ren.render(c, looks, q, v, seed=k)
              for k, (c, q, v) in enumerate(sample_scenes(4, looks, "slope", seed=11))]
    truth = np.stack([np.where(f.visible[:, None], f.silhouette_px, np.nan) for f in frames])
    est = np.full((len(frames), 8, 2), np.nan)
    for i, f in enumerate(frames):
        for j, a in enumerate(annotate_image(f.image, mask=mask)[:8]):
            est[i, j] = a.centre_px
    st = error_stats(match_nearest(est, truth, 3.0), truth)
    assert st.n_found == st.n_truth
    n_circles = int(np.all(np.isfinite(est), axis=-1).sum())
    assert n_circles == st.n_truth  # nothing false
