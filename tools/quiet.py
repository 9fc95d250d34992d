"""Run a command quietly, but never silently: its elapsed time every few seconds.

``python tools/quiet.py LABEL -- CMD ...`` runs CMD with its output captured;
every 5 s it prints ``LABEL ... N s``, and at the end ``LABEL: done in N s``, or
the command's whole output and its exit code when it failed.  The Makefile's
set-up steps use it, before magman (and its own progress reporting) is installed,
so it needs nothing but the standard library.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time


def main(argv: list[str]) -> int:
    if "--" not in argv or argv.index("--") == 0:
        print("usage: quiet.py LABEL -- CMD ...", file=sys.stderr)
        return 2
    i = argv.index("--")
    label, cmd = " ".join(argv[:i]), argv[i + 1:]
    t0 = time.monotonic()
    with tempfile.TemporaryFile() as log:
        proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT)
        while True:
            try:
                rc = proc.wait(timeout=5.0)
                break
            except subprocess.TimeoutExpired:
                print(f"{label} ... {time.monotonic() - t0:.0f} s", flush=True)
        if rc != 0:
            log.seek(0)
            sys.stdout.write(log.read().decode(errors="replace"))
            print(f"{label}: failed (exit code {rc}) after {time.monotonic() - t0:.0f} s")
            return rc
    print(f"{label}: done in {time.monotonic() - t0:.0f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
