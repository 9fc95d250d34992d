"""Starting ``magman twin serve`` and ``magman run`` as separate processes for the tests."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

from magman.twin import free_port

SRC = str(Path(__file__).resolve().parents[1] / "src")


def magman(*args: str, **kw) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=SRC + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.Popen([sys.executable, "-m", "magman.cli", *args], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


class TwinProcess:
    """``magman twin serve`` in its own process; waits until it listens."""

    def __init__(self, *args: str, duration: float = 10.0, camera: str = "positions",
                 scenario: str = "natural_oscillation") -> None:
        self.port = free_port()
        self.proc = magman("twin", "serve", scenario, "--port", str(self.port), "--duration",
                           str(duration), "--camera", camera, "--json", *args)
        line = self.proc.stderr.readline()
        if "serving" not in line:
            self.proc.kill()
            raise RuntimeError(f"twin did not start: {line}{self.proc.stderr.read()}")

    def report(self, timeout: float = 60.0) -> dict:
        out, err = self.proc.communicate(timeout=timeout)
        assert self.proc.returncode == 0, err
        return json.loads(out)

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.communicate()


def wait_json(proc: subprocess.Popen, timeout: float = 120.0) -> tuple[int, dict | None, str]:
    out, err = proc.communicate(timeout=timeout)
    try:
        return proc.returncode, json.loads(out) if out.strip() else None, err
    except json.JSONDecodeError:
        return proc.returncode, None, err + out


def wait_until(cond, timeout: float = 10.0) -> bool:
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if cond():
            return True
        time.sleep(0.01)
    return False
