"""Accuracy on frames of an independent renderer (MuJoCo), and the presets under over-exposure.

Skipped with a one-line reason where mujoco or its off-screen GL (OSMesa) is
missing.  The bounds are the vision requirements (docs/vision.md, benchmarks/
vision.py): flat mean error < 0.1 mm and p95 < 0.3 mm, slopes corrected p95
< 0.5 mm; on our own frames the detector meets them with 0.07 mm and 0.21 mm.
"""

from __future__ import annotations

import pytest

from magman.vision.mujoco_render import mujoco_accuracy, mujoco_available

_OK, _WHY = mujoco_available()
pytestmark = pytest.mark.skipif(not _OK, reason=_WHY)


@pytest.mark.parametrize("gain", [1.0, 1.8])
def test_detector_and_correction_on_mujoco_frames(gain: float) -> None:
    # gain 1.8 over-exposes: the orange ball's median hue is ~40 deg there, as on the
    # reviewer's frames (outside the old preset's 28 +- 12 deg)
    acc = mujoco_accuracy(5, ("red", "orange", "yellow", "blue"), light_gain=gain, seed=5)
    assert acc.missed == {"red": 0, "orange": 0, "yellow": 0, "blue": 0}
    assert acc.flat.n_found == acc.flat.n_truth == 20
    assert acc.flat.mean_norm < 0.1 and acc.flat.p95_norm < 0.3
    assert acc.slope.p95_norm < 0.5


def test_orange_preset_survives_strong_over_exposure() -> None:
    # gain 2.2: the orange ball's median hue is ~52 deg (its red channel clips, green grows);
    # the old preset (28 +- 12 deg) missed it in all 16 frames.  With a yellow ball in the
    # same classifier the nearest hue centre then says yellow, so yellow is left out here.
    acc = mujoco_accuracy(5, ("red", "orange", "green", "blue"), light_gain=2.2, seed=5)
    assert sum(acc.missed.values()) == 0
    assert acc.flat.mean_norm < 0.1 and acc.slope.p95_norm < 0.5


@pytest.mark.slow
def test_other_presets_on_over_exposed_mujoco_frames() -> None:
    acc = mujoco_accuracy(6, ("green", "magenta", "cyan", "purple"), light_gain=1.8, seed=9)
    assert sum(acc.missed.values()) == 0
    assert acc.flat.mean_norm < 0.1 and acc.slope.p95_norm < 0.5
