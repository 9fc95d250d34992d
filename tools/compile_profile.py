"""Where a first run's compile time goes, kernel by kernel (a profile, not a benchmark).

``python tools/compile_profile.py [MAGMAN ARGS ...]`` runs ``magman MAGMAN ARGS``
(default: ``demo --out`` a temporary folder) in this process with numba's compile
events recorded, and prints the seconds each kernel took to compile: ``top``, the
kernels a Python caller compiled (their callees included), and ``own``, the time
spent in each kernel itself, without the callees it compiled separately.  A kernel
inlined (``inline="always"``) is compiled inside each of its callers, once per call
site, so it shows only in their ``own``.

Run it with an empty cache to see a first run (``NUMBA_CACHE_DIR=$(mktemp -d)``);
the background compile of the one-kernel loop is switched off for the run.
"""

from __future__ import annotations

import collections
import os
import sys
import tempfile
import time

from numba.core import event


class _Compiles(event.Listener):
    """Compile events of numba's dispatchers: own and top-level times per kernel."""

    def __init__(self) -> None:
        self.stack: list[tuple[str, float, list[float]]] = []
        self.own: collections.Counter[str] = collections.Counter()
        self.top: collections.Counter[str] = collections.Counter()

    def on_start(self, ev: event.Event) -> None:
        f = ev.data["dispatcher"].py_func
        self.stack.append((f"{f.__module__}.{f.__qualname__}", time.perf_counter(), [0.0]))

    def on_end(self, ev: event.Event) -> None:
        name, t0, children = self.stack.pop()
        dt = time.perf_counter() - t0
        self.own[name] += dt - children[0]
        if self.stack:
            self.stack[-1][2][0] += dt
        else:
            self.top[name] += dt


def main(argv: list[str]) -> int:
    os.environ["MAGMAN_BACKGROUND_COMPILE"] = "0"
    from magman.cli import main as magman_main

    compiles = _Compiles()
    event.register("numba:compile", compiles)
    with tempfile.TemporaryDirectory() as tmp:
        args = argv or ["demo", "--out", os.path.join(tmp, "out")]
        t0 = time.perf_counter()
        try:
            rc = magman_main(args)
        except SystemExit as e:
            rc = e.code
        wall = time.perf_counter() - t0
    print(f"magman {' '.join(args)}: {wall:.1f} s wall, "
          f"{sum(compiles.top.values()):.1f} s compiling", file=sys.stderr)
    print("  top [s]  kernel (what a Python caller compiled, callees included)", file=sys.stderr)
    for name, s in compiles.top.most_common(15):
        print(f"  {s:7.2f}  {name}", file=sys.stderr)
    print("  own [s]  kernel (without the callees compiled separately)", file=sys.stderr)
    for name, s in compiles.own.most_common(15):
        print(f"  {s:7.2f}  {name}", file=sys.stderr)
    return int(rc or 0)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
