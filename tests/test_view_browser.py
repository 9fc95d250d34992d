"""The live view in a real headless browser (Debian's chromium, driven by Playwright).

Runs ``magman simulate natural_oscillation --view 0 --record LOG`` and checks the
page itself: no console errors, the ball drawn where the recorded simulation
had it at the same tick, coil colours that change, the all-off button
switching the coils off at the tick after the request arrived.  (How often the
page redraws while a loop ticks at 270 Hz is a timing figure: benchmarks/view_overhead.py
measures it.)  A screenshot is kept as an artefact
(``out/test-artifacts/live_view.png``, or ``$MAGMAN_TEST_ARTIFACTS``).
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
try:
    from playwright.sync_api import sync_playwright
except ImportError:  # pragma: no cover - depends on the machine
    sync_playwright = None

pytestmark = [
    pytest.mark.realtime,  # the view's loop and the browser's frames: make test runs it alone
    pytest.mark.skipif(CHROMIUM is None or sync_playwright is None,
                       reason="browser test skipped: needs Debian's chromium and the playwright "
                              "package")]

ROOT = Path(__file__).resolve().parents[1]
ARTIFACTS = Path(os.environ.get("MAGMAN_TEST_ARTIFACTS", ROOT / "out" / "test-artifacts"))
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync"]
SCENARIO = ROOT / "src" / "magman" / "scenarios" / "natural_oscillation.toml"


def _start(tmp_path: Path, duration: float) -> tuple[subprocess.Popen, str, Path]:
    log = tmp_path / "run.mcap"
    cmd = [sys.executable, "-m", "magman.cli", "simulate", str(SCENARIO), "--view", "0",
           "--duration", str(duration), "--record", str(log), "--out", str(tmp_path / "out"),
           "--no-plots", "--json"]
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=env)
    deadline = time.monotonic() + 240  # the first run may compile the kernels
    assert proc.stderr is not None
    while time.monotonic() < deadline:
        line = proc.stderr.readline()
        m = re.search(r"live view on (http://127\.0\.0\.1:\d+/)", line)
        if m:
            return proc, m.group(1), log
        if not line and proc.poll() is not None:
            break
    proc.kill()
    raise AssertionError("the simulation did not announce its view")


def test_live_view_in_a_real_browser(tmp_path):
    from magman.recording import log_arrays

    # Long enough for any machine's pace; the page's stop button ends the run.
    proc, url, log = _start(tmp_path, duration=120.0)
    samples, errors = [], []
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        page = browser.new_page(viewport={"width": 1100, "height": 720})
        page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.goto(url)
        page.wait_for_function("window.magmanView && window.magmanView.updates > 10",
                               timeout=20000)
        js = """() => { const v = window.magmanView; return {tick: v.last.tick,
            t: v.last.t, drawn: v.drawn.balls[0], fills: v.drawn.coilFill, u: v.last.u,
            updates: v.updates, now: performance.now(), rate: v.last.health.tick_rate_hz,
            all_off: v.last.all_off,
            controls: v.last.controls, scale: v.layout.rim_radius_m * 1.08,
            width: document.getElementById('bowl').width}; }"""
        # Sample while 3 s of the run go by (its time, not the wall clock's: a loaded
        # machine slows the run, not what the page must show of it).
        deadline = time.monotonic() + 120
        while (len(samples) < 25 or samples[-1]["t"] - samples[0]["t"] < 3.0) \
                and time.monotonic() < deadline:
            samples.append(page.evaluate(js))
            time.sleep(0.12)
        page.click("#btn-off")
        page.wait_for_function("window.magmanView.last.all_off === true", timeout=5000)
        time.sleep(0.4)
        after = page.evaluate(js)
        ARTIFACTS.mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(ARTIFACTS / "live_view.png"))
        page.click("#btn-stop")
        browser.close()
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    assert errors == []

    rec = log_arrays(log)
    ticks = rec["tick"]
    truth = dict(zip(rec["truth_tick"].tolist(), rec["truth_positions_m"], strict=True))
    # The ball is drawn where the simulation had it at the tick the page shows.
    for s in samples:
        half, w = s["scale"], s["width"]
        x = (s["drawn"]["true_px"][0] - w / 2) / (w / (2 * half))
        y = -(s["drawn"]["true_px"][1] - w / 2) / (w / (2 * half))
        # Snapshots carry metres rounded to 1e-6 m: at most 5e-7 m off, plus float noise.
        np.testing.assert_allclose([x, y], truth[s["tick"]][0, :2], atol=6e-7)
    xs = [s["drawn"]["true_px"][0] for s in samples]
    assert max(xs) - min(xs) > 50  # it moved across the bowl on the page
    assert len({tuple(s["fills"]) for s in samples}) > 5  # the coil colours change
    # All off at the next tick: the request arrived during tick k, tick k+1 is the first off.
    k_req = after["controls"]["all_off_requested_tick"]
    assert k_req >= 0 and after["all_off"] and max(after["u"]) == 0
    faults = rec["faults"]
    first_off = next(int(ticks[i]) for i in range(len(ticks)) if "operator_off" in faults[i])
    assert first_off == k_req + 1
    i_off = int(np.searchsorted(ticks, first_off))
    assert np.all(rec["activations"][i_off:] == 0)
    # ...and before it the coils were driving (or the ball was lost).  Not necessarily
    # at the very tick before: a ball beyond the outer coils, pushed outward by the law,
    # gets every coil off from the allocation (each coil would pull it back), as a CI
    # run recorded (x = -47 mm, moving out, -0.025 N asked; the coils off 7 ticks).
    before = slice(max(0, i_off - 27), i_off)  # the last 0.1 s at 270 Hz
    assert np.any(rec["activations"][before] > 0) or any(
        "ball_lost" in f for f in faults[before])
    assert (ARTIFACTS / "live_view.png").stat().st_size > 10_000


def test_recording_plays_in_the_browser(tmp_path):
    from magman.cli import main

    log = tmp_path / "run.mcap"
    assert main(["demo", "--duration", "4", "--record", str(log), "--out",
                 str(tmp_path / "out"), "--no-plots", "--json"]) == 0
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
    proc = subprocess.Popen([sys.executable, "-m", "magman.cli", "view", str(log), "--port", "0",
                             "--duration", "60"], stdout=subprocess.PIPE, text=True, env=env)
    assert proc.stdout is not None
    m = re.search(r"on (http://127\.0\.0\.1:\d+/)", proc.stdout.readline())
    assert m, "the player did not announce its page"
    errors: list[str] = []
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
            page = browser.new_page()
            page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
            page.on("pageerror", lambda e: errors.append(str(e)))
            # The page's clock is Playwright's (timers, rAF and performance.now): played
            # time is checked against the time the page was given, not the wall clock.
            page.clock.install()
            page.goto(m.group(1))
            page.wait_for_function("window.magmanView.layout && "
                                   "window.magmanView.layout.mode === 'replay' && "
                                   "window.magmanView.updates > 5", timeout=20000)
            n = int(page.evaluate("document.getElementById('slider').max"))

            def scrub(i):
                page.evaluate(f"(() => {{ const s = document.getElementById('slider'); "
                              f"s.value = '{i}'; s.dispatchEvent(new Event('input')); }})()")

            # Pause the page's clock (1 s ahead: Playwright refuses a time already past),
            # then play from the start.
            page.clock.pause_at(page.evaluate("Date.now()") / 1000 + 1.0)
            scrub(0)
            if page.text_content("#btn-play") == "Play":
                page.click("#btn-play")
            page.clock.run_for(100)
            t = "window.magmanView.last.t"
            # The page shows the newest snapshot (30 per s of run time, each on a 270 Hz
            # tick) not after the played time, which advances on a 33 ms timer.
            snap, timer = 1 / 30 + 1 / 270, 0.033
            t0 = page.evaluate(t)
            page.clock.run_for(1000)
            t1 = page.evaluate(t)
            assert t1 - t0 == pytest.approx(1.0, abs=snap + timer)  # plays at 1x
            page.click("#btn-play")  # pause
            page.clock.run_for(100)
            t2 = page.evaluate(t)
            page.clock.run_for(800)
            assert page.evaluate(t) == t2  # paused
            scrub(n // 4)
            page.clock.run_for(100)
            t3 = page.evaluate(t)
            assert t3 == pytest.approx(1.0, abs=0.05)  # scrubbed to a quarter
            page.select_option("#speed", "4")
            page.click("#btn-play")
            page.clock.run_for(500)
            assert page.evaluate(t) - t3 == pytest.approx(4 * 0.5, abs=snap + 4 * timer)  # 4x
            browser.close()
    finally:
        proc.terminate()
        proc.wait(timeout=10)
    assert errors == []
