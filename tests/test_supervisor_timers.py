"""The supervisor's ball-lost timer across repeated losses.

The healthy tick checks the timers with one comparison against the oldest
last-seen time of the acquired balls (kept by the supervisor); this guards that
the kept value follows every loss and re-acquisition, so that a ball lost a
second time switches the coils off exactly as the first time.
"""

import numpy as np

from magman.measurement import Measurement
from magman.scenario import builtin_scenario
from magman.step import ControlStep

SC = builtin_scenario("natural_oscillation")
DT = 1 / 270
P0 = np.array([[0.02, 0.015]])
GONE = np.full((1, 2), np.nan)


def test_ball_lost_twice_switches_off_twice_on_time():
    # frames every 6 ticks, delivered 6 ticks after capture (the camera model);
    # no valid frame captured in [90, 300) and again in [504, 700) (captures at multiples of 6)
    def seen(k):
        return not (90 <= k < 300 or 504 <= k < 700)

    step = ControlStep(SC)
    off = []
    for k in range(820):
        ms = []
        if k >= 6 and (k - 6) % 6 == 0:
            kc = k - 6
            ms.append(Measurement(kc * DT, k * DT, P0 if seen(kc) else GONE, frame_id=kc // 6))
        off.append(step.step(k * DT, ms).all_off)
    off = np.array(off)
    starts = np.flatnonzero(off[1:] & ~off[:-1]) + 1  # ticks where all-off begins
    assert len(starts) == 2
    for k_off, lost_from in zip(starts, (90, 504), strict=True):
        last_seen = (lost_from - 6) * DT  # capture time of the last valid frame
        # off once 0.2 s have passed since then, within one tick (the timer's resolution)
        assert 0.2 <= k_off * DT - last_seen <= 0.2 + DT + 1e-12
