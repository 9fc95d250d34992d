"""The camera model's timing rules (magman.camera_timing): the objects and the compiled twin."""

import numpy as np

from magman import member_steps
from magman.camera import CameraModel, ModelSensor
from magman.camera_timing import delivered, frame_due, frame_instant, frames_after
from magman.params import CameraParams
from magman.sources.model import ModelSource

# 200 Hz ticks and a 40 Hz camera: the tick 15 * (1/200) = 0.075 lands one rounding
# error before the instant 3 * (1/40) = 0.07500000000000001 (the tolerance's reason)
DT, RATE = 1 / 200, 40.0
P = 1 / RATE


def test_a_tick_a_rounding_error_early_takes_the_frame_and_the_delivery():
    assert 15 * DT < frame_instant(0.0, 3, P)
    assert frame_due(15 * DT, frame_instant(0.0, 3, P), P)
    assert not frame_due(3 * P - 2e-9 * P, 3 * P, P)  # a real tick early is not due
    assert frames_after(15 * DT, 0.0, 3, P) == 4
    assert frames_after(15 * DT + 1.5 * P, 0.0, 3, P) == 5  # a late capture skips instant 4
    assert delivered(4 * P, 20 * DT, P) and not delivered(4 * P + 2e-9 * P, 4 * P, P)


def test_model_source_takes_every_frame_on_its_tick_and_delivers_a_period_later():
    cam = CameraModel(CameraParams(rate_hz=RATE, delay_samples=1), ModelSensor(0.0, None))
    centres = np.zeros((1, 3))
    src = ModelSource(cam, lambda: (centres, np.zeros((1, 3)), None))
    got = {}
    for k in range(200):
        centres[0, 0] = k
        for m in src.poll(k * DT):
            got[k] = m
    assert sorted(got) == list(range(5, 200, 5))  # one period (5 ticks) after each capture
    assert all(m.positions_m[0, 0] == k - 5 and m.frame_id == (k - 5) // 5
               for k, m in got.items())


def test_the_compiled_rules_equal_the_plain_ones_bit_for_bit():
    """What camera_tick calls (t0 = 0) against what CameraModel and ModelSource call."""
    for k in range(0, 2000, 7):
        t = k * DT
        for n in range(max(0, k // 5 - 1), k // 5 + 2):
            inst = frame_instant(0.0, n, P)
            assert member_steps._frame_instant(0.0, np.int64(n), P) == inst == n * P
            assert member_steps._frame_due(t, inst, P) == frame_due(t, inst, P)
            assert member_steps._frames_after(t, 0.0, np.int64(n), P) == frames_after(t, 0.0, n, P)
            assert member_steps._delivered(inst, t, P) == delivered(inst, t, P)
