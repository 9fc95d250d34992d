"""Does a browser watching the live view slow the control loop?

Side by side in one run of this script, on this machine, each against its own
twin (``magman twin serve``, positions):

* ``without``: ``magman run natural_oscillation --twin ...`` with no view;
* ``with``: the same run with ``--view PORT`` and a headless Chromium (Debian's,
  through Playwright) showing the page for the whole run.

Both report the runtime's own figures (``deadline_miss_frac``,
``step_latency_p50_s``/``p99_s``/``max_s``); the page reports how often it
redrew (``page_updates_per_s``).  The runs alternate (without, with, without,
with, ...) so that a change of the machine's load hits both.  Prints the ratios
and the issue's checks (with a browser: ``deadline_miss_frac`` < 0.01 and
``step_latency_p99_s`` within 10 % of the run without a viewer).

    python benchmarks/view_overhead.py [--duration S] [--pairs N] [--json]
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import statistics
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from hil import finish, magman, start_twin  # noqa: E402
from magman.twin import free_port  # noqa: E402  (hil puts src/ on the path)

ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync"]
KEYS = ("deadline_miss_frac", "step_latency_p50_s", "step_latency_p99_s",
        "step_latency_max_s", "ticks", "time_to_steady_s")


def watch(url: str, stop: threading.Event, out: dict) -> None:
    """Keep a headless Chromium on the page until ``stop``; count its redraws."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=shutil.which("chromium"), args=ARGS)
        page = browser.new_page()
        page.goto(url)
        t0 = time.monotonic()
        u0 = page.evaluate("window.magmanView.updates")
        while not stop.wait(0.5):
            pass
        u1 = page.evaluate("window.magmanView.updates")
        out["page_updates_per_s"] = (u1 - u0) / (time.monotonic() - t0)
        browser.close()


def one(duration: float, view: bool) -> dict:
    twin, port = start_twin("natural_oscillation", duration + 12, "positions")
    args = ["run", "natural_oscillation", "--twin", f"127.0.0.1:{port}", "--duration",
            str(duration), "--json"]
    vport = free_port() if view else None
    if view:
        args += ["--view", str(vport)]
    run = magman(*args)
    page: dict = {}
    stop = threading.Event()
    th = None
    if view:
        while True:  # the page is served before the first tick
            line = run.stderr.readline()
            if re.search(r"live view on http", line) or not line:
                break
        th = threading.Thread(target=watch, args=(f"http://127.0.0.1:{vport}/", stop, page))
        th.start()
    rep = finish(run)
    stop.set()
    if th is not None:
        th.join()
    twin.terminate()
    twin.communicate(timeout=30)
    return {**{k: rep.get(k) for k in KEYS}, **page}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--pairs", type=int, default=2)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    runs: dict[str, list[dict]] = {"without": [], "with": []}
    for _ in range(a.pairs):
        runs["without"].append(one(a.duration, False))
        runs["with"].append(one(a.duration, True))
    med = {k: {f: statistics.median(r[f] for r in v if r.get(f) is not None)
               for f in (*KEYS, "page_updates_per_s") if any(r.get(f) is not None for r in v)}
           for k, v in runs.items()}
    p99_ratio = med["with"]["step_latency_p99_s"] / med["without"]["step_latency_p99_s"]
    res = {"duration_s": a.duration, "pairs": a.pairs, "runs": runs, "median": med,
           "step_latency_p99_ratio_with_over_without": p99_ratio,
           "checks": {"with_view_deadline_miss_frac_lt_0.01":
                      med["with"]["deadline_miss_frac"] < 0.01,
                      "with_view_p99_within_10pct": p99_ratio <= 1.10,
                      "page_updates_ge_20_per_s": med["with"].get("page_updates_per_s", 0) >= 20}}
    if a.json:
        print(json.dumps(res))
    else:
        for k in ("without", "with"):
            m = med[k]
            page = m.get("page_updates_per_s")
            print(f"{k:8} miss {m['deadline_miss_frac']:.4f}  "
                  f"p50 {1e3 * m['step_latency_p50_s']:.3f} ms  "
                  f"p99 {1e3 * m['step_latency_p99_s']:.3f} ms  "
                  f"max {1e3 * m['step_latency_max_s']:.2f} ms"
                  + (f"  page {page:.1f}/s" if page is not None else ""))
        print(f"p99 with/without: {p99_ratio:.3f}   checks: {res['checks']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
