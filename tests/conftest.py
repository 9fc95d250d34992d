"""Test-suite wide hooks: one line naming the tests skipped for tools this machine lacks.

Under ``tools/run_tests.py`` (``make test``: two pytest runs, ``MAGMAN_TEST_REPORT``
set) each run writes its counts and skip reasons to that file instead, and the
script prints the one line for both.
"""

from __future__ import annotations

import json
import os
from typing import Any

# No detached compile of the one-kernel loop beside the tests (magman.loop_cache): the
# tests that need it compile it in the foreground.
os.environ.setdefault("MAGMAN_BACKGROUND_COMPILE", "0")

_SLOW_DESELECTED = [0]


def pytest_deselected(items: list[Any]) -> None:
    """Count the slow tests left out (the serial run collects every test, so it sees all)."""
    _SLOW_DESELECTED[0] += sum(1 for it in items if it.get_closest_marker("slow") is not None)


def pytest_terminal_summary(terminalreporter: Any) -> None:
    """Print, in one line, which tests were skipped and why (tools missing here)."""
    reasons: dict[str, int] = {}
    for rep in terminalreporter.stats.get("skipped", []):
        longrepr = getattr(rep, "longrepr", None)
        reason = longrepr[2] if isinstance(longrepr, tuple) and len(longrepr) == 3 else str(
            longrepr)
        reason = reason.removeprefix("Skipped: ").strip()
        reasons[reason] = reasons.get(reason, 0) + 1
    report = os.environ.get("MAGMAN_TEST_REPORT")
    if report:
        n = {k: len(terminalreporter.stats.get(k, [])) for k in ("passed", "failed", "error")}
        with open(report, "w", encoding="utf-8") as f:
            json.dump({"passed": n["passed"], "failed": n["failed"], "errors": n["error"],
                       "skipped": sum(reasons.values()), "skip_reasons": reasons,
                       "slow_deselected": _SLOW_DESELECTED[0]}, f)
        return
    if reasons:
        parts = [f"{n} x {r}" for r, n in sorted(reasons.items())]
        terminalreporter.write_line("skipped: " + "; ".join(parts))
