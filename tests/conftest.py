"""Test-suite wide hooks: one line naming the tests skipped for tools this machine lacks."""

from __future__ import annotations

import os
from typing import Any

# No detached compile of the one-kernel loop beside the tests (magman.loop_cache): the
# tests that need it compile it in the foreground.
os.environ.setdefault("MAGMAN_BACKGROUND_COMPILE", "0")


def pytest_terminal_summary(terminalreporter: Any) -> None:
    """Print, in one line, which tests were skipped and why (tools missing here)."""
    reasons: dict[str, int] = {}
    for rep in terminalreporter.stats.get("skipped", []):
        longrepr = getattr(rep, "longrepr", None)
        reason = longrepr[2] if isinstance(longrepr, tuple) and len(longrepr) == 3 else str(
            longrepr)
        reason = reason.removeprefix("Skipped: ").strip()
        reasons[reason] = reasons.get(reason, 0) + 1
    if reasons:
        parts = [f"{n} x {r}" for r, n in sorted(reasons.items())]
        terminalreporter.write_line("skipped: " + "; ".join(parts))
