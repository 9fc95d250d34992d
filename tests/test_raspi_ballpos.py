"""The lab tracker's sources against a tracker written from its layout.

The shared-memory side is played by ``tests/ballpos_tracker.py`` in its own
process (sysv_ipc + struct "fff"/"ff" per ball, zeroed on creation, one
semaphore at 1 taken around every copy), never by magman's own code; the
HTTP side by a server answering ``GET /centers`` as the tracker's Flask
handler does (a list per ball, ``null`` for a ball not found and for a NaN
rotation).
"""

import itertools
import json
import os
import signal
import subprocess
import sys
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from urllib.parse import parse_qs, urlsplit

import numpy as np
import pytest

from magman.scenario import InitialState, builtin_scenario
from magman.schema import ParameterError
from magman.sources import open_source
from magman.vision.calibration import Homography, save_calibration

# reads the wall clock (deadlines of a real-time loop): make test runs it alone
pytestmark = pytest.mark.realtime

sysv_ipc = pytest.importorskip("sysv_ipc")

SCENARIO = builtin_scenario("natural_oscillation")
SCENARIOS = {n: SCENARIO.replace(initial=InitialState(
    positions_m=tuple((0.04 * i - 0.06, 0.0) for i in range(n)))) for n in (1, 2, 3, 4)}
# 0.1 mm per pixel, image centre (320, 240) over the platform's origin
H = np.array([[1e-4, 0.0, -0.032], [0.0, 1e-4, -0.024], [0.0, 0.0, 1.0]])
# The homography of float32 pixels < 640 in float64: a few roundings of values
# below 0.1 m, each < 1e-17 m; 1e-12 m is far above them and far below a pixel (1e-4 m).
ATOL_M = 1e-12
TRACKER = Path(__file__).with_name("ballpos_tracker.py")
_keys = itertools.count()


def open_src(url):
    """The source for ``url``, with a scenario of as many balls as its ``?balls=`` (1)."""
    n = int(parse_qs(urlsplit(url).query).get("balls", ["1"])[0])
    return open_source(url, SCENARIOS[n])


def to_m(px):
    return np.asarray(px, float) * 1e-4 - np.array([0.032, 0.024])


@pytest.fixture
def calibration(tmp_path):
    return str(save_calibration(tmp_path / "cal.json", Homography(H)))


def poll_until(src, n=1, timeout=5.0):
    out, t_end = [], time.monotonic() + timeout
    while len(out) < n and time.monotonic() < t_end:
        out += src.poll(time.monotonic())
        time.sleep(0.001)
    return out


def wait_for_error(src, timeout=5.0):
    t_end = time.monotonic() + timeout
    while src.error is None and time.monotonic() < t_end:
        time.sleep(0.005)
    return src.error


def fresh_key():
    """A key of this test process (clear of a real tracker's and of other test runs)."""
    key = 0x4D500000 + ((os.getpid() & 0xFFF) << 12) + next(_keys) % 4096
    for kind in (sysv_ipc.SharedMemory, sysv_ipc.Semaphore):  # a leftover of a killed run
        try:
            kind(key).remove()
        except sysv_ipc.ExistentialError:
            pass
    return key


class Tracker:
    """The tracker's process (see ballpos_tracker.py)."""

    def __init__(self, key, count, fmt="fff", undo=False):
        self.key, self.count, self.fmt = key, count, fmt
        self.proc = subprocess.Popen(
            [sys.executable, str(TRACKER), str(key), str(count), fmt, "1" if undo else "0"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        line = self.proc.stdout.readline()
        assert line.startswith("ready"), line
        self.pid = int(line.split()[1])

    def cmd(self, *words):
        self.proc.stdin.write(" ".join(str(w) for w in words) + "\n")
        self.proc.stdin.flush()
        assert self.proc.stdout.readline().strip() == "ok"

    def write(self, items):
        self.cmd("w", *np.asarray(items, float).ravel().tolist())

    def kill(self):
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(5)  # reaped: no zombie left

    def close(self):
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(5)
        for kind in (sysv_ipc.SharedMemory, sysv_ipc.Semaphore):
            try:
                kind(self.key).remove()
            except sysv_ipc.ExistentialError:
                pass


@pytest.fixture
def trackers():
    made = []

    def make(*args, **kw):
        made.append(Tracker(*args, **kw))
        return made[-1]

    yield make
    for t in made:
        t.close()


def items_for(rng, n, fmt):
    """n items of ``fmt``: pixels inside a 640 x 480 image, rotation in [-pi, pi]."""
    xy = rng.uniform([20, 20], [620, 460], (n, 2))
    if fmt == "ff":
        return xy
    return np.column_stack([xy, rng.uniform(-np.pi, np.pi, n)])


@pytest.mark.parametrize("fmt", ["fff", "ff"])
@pytest.mark.parametrize("n", [1, 2, 3, 4])
def test_shm_reads_every_frame_of_1_to_4_balls_in_both_layouts(trackers, calibration, n, fmt):
    tr = trackers(fresh_key(), n, fmt)
    rng = np.random.default_rng(10 * n + len(fmt))
    opt = "" if fmt == "fff" else "&format=ff"  # "fff" is the default
    url = f"raspi-ballpos-shm://{tr.key}?balls={n}&calibration={calibration}{opt}"
    items = items_for(rng, n, fmt)
    tr.write(items)  # the first frame is there before the source opens
    with open_src(url) as src:
        for k in range(8):
            if k:
                items = items_for(rng, n, fmt)
                if k in (3, 6):
                    items[k % n, :2] = np.nan  # a ball not found
                if k == 5 and fmt == "fff":
                    items[:, 2] = np.nan  # the RANSAC detector writes no rotation
                tr.write(items)
            got = poll_until(src)
            assert len(got) == 1 and got[0].frame_id == k, f"frame {k}"
            expect = to_m(items[:, :2].astype(np.float32))
            found = np.all(np.isfinite(expect), axis=1)
            assert (got[0].valid == found).all()
            np.testing.assert_allclose(got[0].positions_m[found], expect[found], atol=ATOL_M)


def test_zeroed_items_are_not_a_ball_in_the_image_corner(trackers, calibration):
    tr = trackers(fresh_key(), 2)
    tr.write([[0, 0, 0], [300, 200, 0.1]])
    url = f"raspi-ballpos-shm://{tr.key}?balls=2&calibration={calibration}"
    with open_src(url) as src:
        m = poll_until(src)[0]
    assert m.valid.tolist() == [False, True]


@pytest.mark.parametrize("count, fmt, query, needle", [
    (2, "fff", "balls=3", "balls=3 needs 36 bytes (3 x 12, format=fff), the segment has 24"),
    (3, "ff", "balls=3", "balls=3 needs 36 bytes (3 x 12, format=fff), the segment has 24"),
    (1, "fff", "balls=1&format=ff", "format=ff has 8 bytes per ball, but the segment has 12 "
                                    "bytes, not a multiple (it is for format=fff?)"),
    (1, "ff", "balls=1", "format=fff has 12 bytes per ball, but the segment has 8 bytes, "
                         "not a multiple (it is for format=ff?)"),
])
def test_segment_size_is_checked_against_the_balls(trackers, calibration, count, fmt, query,
                                                   needle):
    tr = trackers(fresh_key(), count, fmt)
    src = open_src(f"raspi-ballpos-shm://{tr.key}?{query}&calibration={calibration}")
    with pytest.raises(ParameterError, match=needle.replace("(", r"\(").replace(")", r"\)")
                       .replace("?", r"\?")):
        src.configure()


@pytest.mark.parametrize("query, needle", [
    ("format=fdf", "format must be one of fff, ff .* got 'fdf'"),
    ("format=", "format must be one of fff, ff .* got ''"),
    ("balls=2.5", "balls must be a whole number, got '2.5'"),
    ("balls=inf", "balls must be a whole number, got 'inf'"),
    ("balls=2", "balls=2 but scenario 'natural_oscillation' has 1 ball "),
    ("stale_s=0", "stale_s must be positive, got '0'"),
])
def test_bad_tracker_options_name_the_option(calibration, query, needle):
    with pytest.raises(ValueError, match=needle) as e:
        open_source(f"raspi-ballpos-shm://3145914?{query}&calibration={calibration}", SCENARIO)
    if "stale_s" not in query:
        assert isinstance(e.value, ParameterError)


def test_http_takes_no_format(calibration):
    with pytest.raises(ValueError, match="unknown option 'format'"):
        open_source(f"raspi-ballpos-http://127.0.0.1:5001?format=ff&calibration={calibration}",
                    SCENARIO)


def test_a_still_ball_under_a_noise_free_tracker_stays_seen(trackers, calibration):
    """Identical bytes every frame: each frame the tracker takes the semaphore is delivered."""
    tr = trackers(fresh_key(), 2)
    url = f"raspi-ballpos-shm://{tr.key}?balls=2&calibration={calibration}&stale_s=60"
    tr.write([[320, 240, 0.5], [100, 50, 0.0]])
    with open_src(url) as src:
        assert len(poll_until(src)) == 1
        tr.cmd("run", 50, 320, 240, 0.5, 100, 50, 0.0)
        got = poll_until(src, 10)
        tr.cmd("stop")
        assert len(got) == 10  # the supervisor keeps seeing the ball (it has no other clue)
        assert [m.frame_id for m in got] == list(range(1, 11))
        for m in got:
            np.testing.assert_allclose(m.positions_m, to_m([[320, 240], [100, 50]]),
                                       atol=ATOL_M)
        assert np.all(np.diff([m.capture_s for m in got]) > 0)
        # The tracker stops writing: the same bytes are no longer frames.
        time.sleep(0.1)
        src.poll(time.monotonic())
        time.sleep(0.2)
        assert src.poll(time.monotonic()) == []
        assert src.error is None


def test_a_still_ball_stays_seen_beyond_stale_s_when_only_the_tracker_is_attached(
        trackers, calibration):
    """Only the tracker and the source on the segment: the semaphore's takers are the tracker."""
    tr = trackers(fresh_key(), 1)
    url = f"raspi-ballpos-shm://{tr.key}?balls=1&calibration={calibration}&stale_s=0.1"
    tr.cmd("run", 50, 320, 240, 0.0)
    with open_src(url) as src:
        got, t_end = [], time.monotonic() + 0.6  # six times stale_s
        while time.monotonic() < t_end:
            got += src.poll(time.monotonic())
            time.sleep(0.005)
        assert src.error is None
        assert len(got) >= 2 and got[-1].capture_s - got[0].capture_s > 0.1
    tr.cmd("stop")


OTHER_READER = """
import sys, time, sysv_ipc
seg, sem = sysv_ipc.SharedMemory(int(sys.argv[1])), sysv_ipc.Semaphore(int(sys.argv[1]))
sem.undo = True  # killed at the end of a test: never leave the semaphore taken
print("attached", flush=True)
while sys.argv[2:] == ["idle"]:  # attached, never reading
    time.sleep(1)
while True:
    sem.acquire()
    seg.read(12, 0)
    sem.release()
    time.sleep(0.01)
"""


class OtherReader:
    """A second reader of the segment (say sharepos.py's monitor), in its own process."""

    def __init__(self, key, *args):
        self.proc = subprocess.Popen([sys.executable, "-c", OTHER_READER, str(key), *args],
                                     stdout=subprocess.PIPE, text=True)
        assert self.proc.stdout.readline().strip() == "attached"

    def close(self):
        self.proc.kill()
        self.proc.wait(5)


def test_a_still_ball_beyond_stale_s_with_another_reader_ends_with_a_message(
        trackers, calibration):
    tr = trackers(fresh_key(), 1)
    url = f"raspi-ballpos-shm://{tr.key}?balls=1&calibration={calibration}&stale_s=0.3"
    tr.cmd("run", 50, 320, 240, 0.0)
    other = OtherReader(tr.key)
    try:
        with open_src(url) as src:
            err = wait_for_error(src)
    finally:
        other.close()
        tr.cmd("stop")
    assert err is not None and "have not changed for" in err
    assert "another process keeps taking the semaphore" in err
    assert "up to 3 processes were attached to the segment" in err
    assert "raise ?stale_s=" in err


def test_a_dead_tracker_with_another_reader_left_is_not_a_still_ball(trackers, calibration):
    """The reader's semaphore operations go on: unchanged positions are trusted for stale_s."""
    tr = trackers(fresh_key(), 1)
    url = f"raspi-ballpos-shm://{tr.key}?balls=1&calibration={calibration}&stale_s=0.3"
    tr.write([[320, 240, 0.0]])
    other = OtherReader(tr.key)
    try:
        with open_src(url) as src:
            assert len(poll_until(src)) == 1
            tr.kill()  # the reader stays: two processes still attached
            err = wait_for_error(src)
            delivered = poll_until(src, 1000, timeout=0.1)
    finally:
        other.close()
    assert "have not changed for" in err and "another reader remains" in err
    # Delivered as a still ball only within stale_s (at most one per 100 Hz read).
    assert len(delivered) <= 0.3 * 100 + 2


def test_a_tracker_that_stops_writing_is_reported(trackers, calibration):
    tr = trackers(fresh_key(), 1)
    tr.write([[320, 240, 0.0]])
    url = f"raspi-ballpos-shm://{tr.key}?balls=1&calibration={calibration}&stale_s=0.3"
    with open_src(url) as src:
        err = wait_for_error(src)
        got = src.poll(time.monotonic())
    assert len(got) == 1  # the first read, then nothing: the bytes never changed
    assert "no other process takes the semaphore: raspi-ballpos stopped writing" in err
    assert f"pid {tr.pid}, the last other process to take the semaphore, is still running" in err


def test_the_source_waits_for_a_writer_in_its_copy(trackers, calibration):
    tr = trackers(fresh_key(), 2)
    tr.write([[320, 240, 0], [330, 250, 0]])
    url = f"raspi-ballpos-shm://{tr.key}?balls=2&calibration={calibration}"
    with open_src(url) as src:
        assert len(poll_until(src)) == 1
        tr.cmd("hold")  # in the middle of its copy
        seg = sysv_ipc.SharedMemory(tr.key)
        seg.write(np.array([400, 240, 0], np.float32).tobytes(), 0)
        time.sleep(0.15)
        assert src.poll(time.monotonic()) == []  # never read under the writer's lock
        busy = src.busy
        assert busy > 0
        tr.cmd("release")
        got = poll_until(src)
        seg.detach()
        np.testing.assert_allclose(got[0].positions_m[0], to_m([400, 240]), atol=ATOL_M)
        assert src.error is None


def test_a_writer_holding_the_semaphore_for_stale_s_is_reported(trackers, calibration):
    tr = trackers(fresh_key(), 1)
    tr.write([[320, 240, 0]])
    url = f"raspi-ballpos-shm://{tr.key}?balls=1&calibration={calibration}&stale_s=0.3"
    with open_src(url) as src:
        assert len(poll_until(src)) == 1
        tr.cmd("hold")
        err = wait_for_error(src)
    assert f"stays held by pid {tr.pid} (running)" in err


def test_a_tracker_killed_holding_the_semaphore_without_undo_cannot_freeze_the_reader(
        trackers, calibration):
    """sharemem.c takes the semaphore without SEM_UNDO: after a SIGKILL it stays taken."""
    tr = trackers(fresh_key(), 2, undo=False)
    tr.write([[320, 240, 0], [330, 250, 0]])
    url = f"raspi-ballpos-shm://{tr.key}?balls=2&calibration={calibration}&stale_s=30"
    with open_src(url) as src:
        assert len(poll_until(src)) == 1
        tr.cmd("hold")
        tr.kill()
        assert sysv_ipc.Semaphore(tr.key).value == 0  # nobody gave it back
        err = wait_for_error(src)  # long before stale_s: the holder is known to be gone
        assert err is not None
        assert f"is held by pid {tr.pid}, which is no longer running" in err
        src._thread.join(2.0)
        assert not src._thread.is_alive()  # the reader ended, it does not hang
        assert src.poll(time.monotonic()) == []


def test_a_tracker_killed_with_undo_is_reported_as_gone(trackers, calibration):
    tr = trackers(fresh_key(), 1, undo=True)
    tr.write([[320, 240, 0]])
    url = f"raspi-ballpos-shm://{tr.key}?balls=1&calibration={calibration}&stale_s=30"
    with open_src(url) as src:
        assert len(poll_until(src)) == 1
        tr.cmd("hold")
        tr.kill()
        assert sysv_ipc.Semaphore(tr.key).value == 1  # the kernel undid its -1
        err = wait_for_error(src)  # long before stale_s: the tracker has detached
        assert src.poll(time.monotonic()) == []  # the dead writer's pid is not a frame
    assert f"no other process is attached to the segment of key {tr.key}: raspi-ballpos " \
        "is not running" in err


def test_the_kernels_undo_for_a_killed_tracker_is_not_a_frame(trackers, calibration):
    """The undo leaves the dead tracker's pid as the semaphore's last: not a sign of life."""
    tr = trackers(fresh_key(), 1, undo=True)
    tr.write([[320, 240, 0]])
    other = OtherReader(tr.key, "idle")  # keeps the segment attached, takes nothing
    url = f"raspi-ballpos-shm://{tr.key}?balls=1&calibration={calibration}&stale_s=0.3"
    try:
        with open_src(url) as src:
            assert len(poll_until(src)) == 1
            tr.cmd("hold")
            tr.kill()
            assert sysv_ipc.Semaphore(tr.key).last_pid == tr.pid
            err = wait_for_error(src)
            assert src.poll(time.monotonic()) == []
    finally:
        other.close()
    assert "no other process takes the semaphore: raspi-ballpos stopped writing" in err
    assert (f"pid {tr.pid}, the last other process to take the semaphore, is no longer "
            "running") in err


def test_a_segment_without_its_tracker_is_refused(trackers, calibration):
    tr = trackers(fresh_key(), 1)
    tr.kill()  # the segment stays, nobody attached
    src = open_source(f"raspi-ballpos-shm://{tr.key}?calibration={calibration}", SCENARIO)
    with pytest.raises(ValueError, match=f"raspi-ballpos is not running .* ipcrm -M {tr.key}"):
        src.configure()


def test_a_tracker_that_exits_and_restarts_is_reported(trackers, calibration):
    tr = trackers(fresh_key(), 1)
    tr.write([[320, 240, 0]])
    url = f"raspi-ballpos-shm://{tr.key}?balls=1&calibration={calibration}"
    with open_src(url) as src:
        assert len(poll_until(src)) == 1
        tr.cmd("exit")  # removes the segment and the semaphore, as sharemem.c does
        trackers(tr.key, 1).write([[330, 240, 0]])  # a new one under the same key
        err = wait_for_error(src)
        assert src.poll(time.monotonic()) == []  # nothing of the new tracker is taken
    assert f"the semaphore of key {tr.key} was removed: raspi-ballpos exited or restarted" \
        in err


def test_a_tracker_started_again_on_its_segment_is_reported(trackers, calibration):
    tr = trackers(fresh_key(), 1)
    tr.write([[320, 240, 0]])
    url = f"raspi-ballpos-shm://{tr.key}?balls=1&calibration={calibration}"
    with open_src(url) as src:
        assert len(poll_until(src)) == 1
        trackers(tr.key, 1)  # a second one reuses the segment and zeroes it
        err = wait_for_error(src)
        assert src.poll(time.monotonic()) == []
    assert "was zeroed after it held positions: raspi-ballpos restarted" in err


def test_a_tracker_killed_and_restarted_is_reported(trackers, calibration):
    tr = trackers(fresh_key(), 1)
    tr.write([[320, 240, 0]])
    url = f"raspi-ballpos-shm://{tr.key}?balls=1&calibration={calibration}"
    with open_src(url) as src:
        assert len(poll_until(src)) == 1
        tr.kill()  # the segment stays; the next tracker reuses and zeroes it
        trackers(tr.key, 1).write([[330, 240, 0]])
        err = wait_for_error(src)
        assert src.poll(time.monotonic()) == []  # nothing of the new tracker is taken
    # Whichever the source saw first: the tracker detached, or the segment zeroed.
    assert "raspi-ballpos is not running" in err or "raspi-ballpos restarted" in err


READER_DIES_MID_COPY = """
import sys, time
from magman.sources.raspi_ballpos import ShmSource
src = ShmSource(int(sys.argv[1]), 1, lambda px: px)
src._open()
class Stuck:  # the copy never ends: the reader dies holding the semaphore
    def read(self, *a):
        print("copying", flush=True)
        time.sleep(60)
src._shm = Stuck()
src._read_frame()
"""


def test_a_reader_killed_in_its_copy_leaves_the_semaphore_free(trackers):
    """Our side takes it with SEM_UNDO: the kernel gives it back, the tracker goes on."""
    tr = trackers(fresh_key(), 1)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
    reader = subprocess.Popen([sys.executable, "-c", READER_DIES_MID_COPY, str(tr.key)],
                              stdout=subprocess.PIPE, text=True, env=env)
    try:
        assert reader.stdout.readline().strip() == "copying"
        assert sysv_ipc.Semaphore(tr.key).value == 0  # held by the reader
    finally:
        reader.kill()
        reader.wait(5)
    assert sysv_ipc.Semaphore(tr.key).value == 1
    tr.write([[1, 2, 3]])  # would block for ever without the kernel's undo


def test_missing_segment_is_a_clear_error(calibration):
    src = open_source(f"raspi-ballpos-shm://987654321?calibration={calibration}", SCENARIO)
    with pytest.raises(ValueError, match="no shared-memory segment with key 987654321"):
        src.configure()


@pytest.mark.slow
def test_a_restart_during_a_run_ends_in_coils_off_with_the_reason(trackers, calibration):
    """`magman run` on the tracker; the tracker restarts: coils off, the report says why."""
    from magman.runtime import run_session

    tr = trackers(fresh_key(), 1)
    url = f"raspi-ballpos-shm://{tr.key}?balls=1&calibration={calibration}"
    ticks = []

    class Rec:
        def tick(self, i, t, meas, status, cmd, stamps=None):
            ticks.append((t, cmd.all_off, float(np.max(cmd.activations))))

        def close(self):
            return None

    stop = threading.Event()

    def life():
        k = 0
        while not stop.is_set() and k < 45:  # one second of a ball moving across the image
            tr.write([[320 + 100 * np.sin(k / 10), 240, 0.0]])
            k += 1
            time.sleep(1 / 45)
        tr.kill()
        trackers(tr.key, 1)  # restarted: the segment is zeroed

    th = threading.Thread(target=life, daemon=True)
    rep = run_session(SCENARIO, url, "null://", duration_s=2.5, realtime=True,
                      recorder=Rec, ready=th.start)
    stop.set()
    th.join(5)
    err = rep["source_stats"]["source_error"]
    assert err is not None
    assert "raspi-ballpos restarted" in err or "raspi-ballpos is not running" in err
    assert rep["measurements"] >= 10
    # The last 0.5 s: every coil off (the ball is lost 0.2 s after the last frame).
    tail = [(off, a) for t, off, a in ticks if t > ticks[-1][0] - 0.5]
    assert tail and all(off and a == 0.0 for off, a in tail)


@pytest.mark.slow
def test_runtime_reads_the_tracker_at_the_camera_rate(trackers, calibration):
    """`magman run` against the shared memory written at 45 Hz: every frame is read."""
    from magman.runtime import run_session

    tr = trackers(fresh_key(), 2)
    url = f"raspi-ballpos-shm://{tr.key}?balls=1&calibration={calibration}"
    state = {"run": False, "writes": 0, "stop": False}

    def writer():
        k = 0
        while not state["stop"]:
            x = 320 + 150 * np.sin(2 * np.pi * k / 95)  # the ball oscillates across the image
            tr.write([[x, 240.0, 0.0], [np.nan, np.nan, np.nan]])
            if state["run"]:
                state["writes"] += 1
            k += 1
            time.sleep(1 / 45)

    th = threading.Thread(target=writer, daemon=True)
    th.start()
    try:
        rep = run_session(SCENARIO, url, "null://", duration_s=3.0, realtime=True,
                          ready=lambda: state.update(run=True))
    finally:
        state["stop"] = True
        th.join(1)
    # Polling at 100 Hz misses a 45 Hz frame only if a read is delayed by a whole frame.
    assert rep["measurements"] >= 0.9 * state["writes"] - 2
    # Age at a tick = latency (0.026 s) + time since the newest delivery: half a frame
    # period (11.1 ms) on average, plus the polling lag, on average half the 10 ms poll.
    assert 0.026 + 0.0111 - 0.002 <= rep["frame_age_mean_s"] <= 0.026 + 0.0111 + 0.010


class Centres(BaseHTTPRequestHandler):
    """``GET /centers`` as the tracker answers it: per ball null or [x, y, rotation]."""

    centers = ()  # what the tracker holds: None or a tuple per ball (NaN allowed)
    fail = False

    def do_GET(self):  # noqa: N802 - http.server API
        if self.path != "/centers" or type(self).fail:
            self.send_error(404 if self.path != "/centers" else 500)
            return
        data = [None if c is None else [None if v != v else v for v in c]
                for c in type(self).centers]
        body = json.dumps(data).encode()
        self.send_response(200)
        self.send_header("Content-Type", "application/json")
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        self.wfile.write(body)

    def log_message(self, *args):
        pass


@pytest.fixture
def http_tracker():
    handler = type("H", (Centres,), {"centers": ()})
    srv = ThreadingHTTPServer(("127.0.0.1", 0), handler)
    th = threading.Thread(target=srv.serve_forever, daemon=True)
    th.start()
    yield srv.server_address[1], handler
    srv.shutdown()
    srv.server_close()


@pytest.mark.parametrize("n", [1, 2, 3, 4])
def test_http_reads_centers_of_1_to_4_balls(http_tracker, calibration, n):
    port, handler = http_tracker
    rng = np.random.default_rng(n)
    url = f"raspi-ballpos-http://127.0.0.1:{port}?balls={n}&calibration={calibration}"
    def expected(centers):
        return np.array([to_m(c[:2]) if c is not None else (np.nan, np.nan) for c in centers])

    def same(m, want):
        return bool(np.all((np.abs(m.positions_m - want) <= ATOL_M)
                           | (np.isnan(m.positions_m) & np.isnan(want))))

    centers = [None] * n
    handler.centers = tuple(centers)
    seen = []
    with open_src(url) as src:
        for k in range(6):
            before = expected(centers)
            centers = [tuple(c) for c in items_for(rng, n, "fff")]
            if k in (2, 4):
                centers[k % n] = None  # not found
            if k == 3:
                centers = [(x, y, float("nan")) for x, y, _ in centers]  # no rotation
            handler.centers = tuple(centers)
            want, hit = expected(centers), False
            t_end = time.monotonic() + 5
            while not hit and time.monotonic() < t_end:
                for m in src.poll(time.monotonic()):
                    seen.append(m)
                    # Every answer is a frame (a still ball stays seen): the previous
                    # frame repeats until the new one comes, and nothing else.
                    hit = hit or same(m, want)
                    assert hit or same(m, before), f"frame {k}: {m.positions_m}"
                time.sleep(0.001)
            assert hit, f"frame {k}"
    assert [m.frame_id for m in seen] == list(range(len(seen)))


def test_http_still_ball_stays_seen_and_failing_gets_are_reported(http_tracker, calibration):
    port, handler = http_tracker
    handler.centers = ((320.0, 240.0, float("nan")),)
    url = (f"raspi-ballpos-http://127.0.0.1:{port}?balls=1&calibration={calibration}"
           "&stale_s=60")
    with open_src(url) as src:
        got = poll_until(src, 5)
        assert len(got) == 5  # each answer is a frame: the tracker's process is running
        assert {tuple(m.positions_m[0]) for m in got} == {tuple(to_m([320, 240]))}
        src.stale_s = 0.3
        handler.fail = True
        err = wait_for_error(src)
    assert f"GET http://127.0.0.1:{port}/centers has failed for" in err


def test_http_unchanged_beyond_stale_s_is_reported(http_tracker, calibration):
    port, handler = http_tracker
    handler.centers = ((320.0, 240.0, 0.0), None)
    url = (f"raspi-ballpos-http://127.0.0.1:{port}?balls=2&calibration={calibration}"
           "&stale_s=0.3")
    with open_src(url) as src:
        err = wait_for_error(src)
    assert "has answered the same positions for" in err


def test_http_without_a_tracker_is_a_clear_error(calibration):
    src = open_source(f"raspi-ballpos-http://127.0.0.1:9?calibration={calibration}", SCENARIO)
    with pytest.raises(ValueError, match="GET http://127.0.0.1:9/centers failed"):
        src.configure()
