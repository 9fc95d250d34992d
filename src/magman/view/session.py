"""What the ``view`` and ``animate`` commands do, as library functions."""

from __future__ import annotations

import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any


def serve_recording(log: str | Path, port: int, duration_s: float | None = None,
                    announce: Callable[[str], Any] | None = None) -> dict[str, Any]:
    """Serve a recording for the page's player until ``duration_s`` or Ctrl-C.

    Parameters
    ----------
    log : path
        A recording written by ``--record``.
    port : int
        TCP port on 127.0.0.1 (0: any free port).
    duration_s : float, optional
        Serve this long [s] (None: until interrupted).
    announce : callable, optional
        Called with a one-line message naming the page's URL.

    Returns
    -------
    dict
        ``log``, ``url``, ``snapshots``, ``served_s``.

    Raises
    ------
    ValueError
        The log is not a recording, or the port cannot be listened on.
    """
    from magman.view.replay import write_recording_document
    from magman.view.server import ViewServer

    with tempfile.TemporaryDirectory(prefix="magman-view-") as tmp:
        doc = Path(tmp) / "recording.json"
        n = write_recording_document(log, doc)
        t0 = time.monotonic()
        with ViewServer(port, recording=str(doc)) as server:
            if announce is not None:
                announce(f"playing {log} ({n} snapshots) on {server.url}  (Ctrl-C ends)")
            try:
                while duration_s is None or time.monotonic() - t0 < duration_s:
                    time.sleep(0.1)
            except KeyboardInterrupt:
                pass
            return {**_labels(log), "log": str(log), "url": server.url, "snapshots": n,
                    "served_s": round(time.monotonic() - t0, 3)}


def animate_recording(log: str | Path, out: str | Path, fps: float = 25.0,
                      speed: float = 1.0, progress: Callable[[float], None] | None = None
                      ) -> dict[str, Any]:
    """Write the animation of a recording (:func:`magman.animation.animate`).

    The output path is checked before the log is read.
    """
    from magman.animation import SUFFIXES, animate
    from magman.outputs import check_output_file
    from magman.progress import Progress
    from magman.recording import result_from_log

    check_output_file(out, "--out", suffixes=SUFFIXES)
    run = result_from_log(log)
    info = animate(run, out, fps=fps, speed=speed,
                   progress=progress or Progress(f"animating {Path(log).name}"))
    info["log"] = str(log)
    return {**_labels(log), **info}


def _labels(log: str | Path) -> dict[str, Any]:
    """The recorded run's scenario, seed and model (for the ``--json`` records)."""
    from magman.recording import log_scenario

    sc, _ = log_scenario(log)
    return {"scenario": sc.name, "seed": sc.seed, "model": sc.model}
