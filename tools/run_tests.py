"""``make test``: the default suite, with the tests that read the wall clock alone on the machine.

Two pytest runs, so that the suite uses every core without a deadline test
sharing them:

1. every default test that is not marked ``realtime``, on every core
   (pytest-xdist, at most 4 workers, one test file per worker so that a file's
   fixtures are built once); most of this part's time is numba compiling the
   kernels the tests call, and the workers compile different ones side by side;
2. the tests marked ``realtime`` (the runtime, hardware in the loop, the twin,
   the drivers and sources, the view: loops with deadlines of milliseconds), one
   at a time with nothing else running.

It prints one line naming the tests skipped for tools this machine lacks, and
one summary line of both runs; the exit status is 0 only when both pass.
Arguments go to both runs (``python tools/run_tests.py -x -k allocation``).
Without pytest-xdist the first part runs one test at a time, and says so.

    python tools/run_tests.py [PYTEST_ARG ...]
"""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
MAX_WORKERS = 4
"""Workers of the parallel part at most: each holds numba and the package (~0.4 GB)."""


def main(argv: list[str]) -> int:
    parallel = importlib.util.find_spec("xdist") is not None
    spread = ["-n", "auto", "--maxprocesses", str(MAX_WORKERS), "--dist", "loadfile"] \
        if parallel else []
    if not parallel:
        print("pytest-xdist is not installed: the whole suite runs one test at a time")
    runs = [("not slow and not realtime", spread), ("realtime and not slow", [])]
    t0 = time.perf_counter()
    codes, reports = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for i, (marks, extra) in enumerate(runs):
            report = Path(tmp) / f"run{i}.json"
            env = dict(os.environ, MAGMAN_TEST_REPORT=str(report))
            cmd = [sys.executable, "-m", "pytest", "-q", "-rs", "-m", marks, *extra, *argv]
            codes.append(subprocess.call(cmd, cwd=ROOT, env=env))
            reports.append(json.loads(report.read_text()) if report.exists() else {})
    wall = time.perf_counter() - t0
    total = {k: sum(r.get(k, 0) for r in reports)
             for k in ("passed", "failed", "errors", "skipped")}
    reasons: dict[str, int] = {}
    for r in reports:
        for why, n in r.get("skip_reasons", {}).items():
            reasons[why] = reasons.get(why, 0) + n
    if reasons:
        print("skipped: " + "; ".join(f"{n} x {why}" for why, n in sorted(reasons.items())))
    slow = max((r.get("slow_deselected", 0) for r in reports), default=0)
    counts = ", ".join(f"{total[k]} {k}" for k in ("passed", "failed", "errors", "skipped")
                       if total[k] or k == "passed")
    print(f"{counts}, {slow} deselected (slow: make test-all) in {wall:.1f}s "
          f"(both runs; exit codes {codes[0]} and {codes[1]})")
    # pytest's 5 (no test collected) is no failure of either run: -k may select none
    return 0 if all(c in (0, 5) for c in codes) and any(c == 0 for c in codes) else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
