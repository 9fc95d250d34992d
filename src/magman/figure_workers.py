"""Drawing processes started before a run, so that its figures cost little wall time after it.

Drawing a run's figures (:func:`magman.plotting.plot_simulation`) costs about
a second on a 2-core machine, half of it importing matplotlib and loading its
fonts.  :class:`FigureWorkers` forks a process at the start of a command; while
the loop runs on the other core it imports matplotlib, draws one throw-away
figure and forks a second, equally warm process.  :meth:`FigureWorkers.submit`
hands them the finished result (pickled through a pipe); they draw the two
halves of ``plot_simulation``'s figures in parallel, byte for byte the same
(the same functions, in a process like theirs), and :meth:`FigureWorkers.wait`
returns the paths.

This module never imports matplotlib itself; without ``os.fork`` or with one
processor :func:`start_figure_workers` returns None and the caller draws with
``result.plot(out_dir)``.
"""

from __future__ import annotations

import contextlib
import os
import pickle
import sys
import threading
import traceback
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["FigureWorkers", "start_figure_workers", "simulation_figure_names"]

_ORDER = ("top_view", "time_series", "phase_portrait", "activations", "estimate",
          "ball_distance")
# plot_simulation's jobs, in its order; the first half is drawn by the first process
_JOBS = ("estimate", "phase_portrait", "top_view", "activations", "time_series",
         "ball_distance")


def simulation_figure_names(n_balls: int) -> list[str]:
    """Names (without ``.png``) of the figures of a run of ``n_balls`` balls, drawing order."""
    return [n for n in _JOBS if n != "ball_distance" or n_balls > 1]


def _read_exact(fd: int, n: int) -> bytes:
    chunks, got = [], 0
    while got < n:
        b = os.read(fd, min(n - got, 1 << 20))
        if not b:
            raise EOFError("pipe closed")
        chunks.append(b)
        got += len(b)
    return b"".join(chunks)


def _write_all(fd: int, msg: bytes) -> None:
    view = memoryview(msg)
    while view:
        view = view[os.write(fd, view):]


def _send(fd: int, obj: Any) -> None:
    data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    _write_all(fd, len(data).to_bytes(8, "little") + data)


def _recv(fd: int) -> Any:
    n = int.from_bytes(_read_exact(fd, 8), "little")
    return pickle.loads(_read_exact(fd, n))


def _warm(half: int) -> None:
    """Draw one small figure with what the figures of ``half`` of the jobs use.

    Fonts at the sizes they use, a log axis (its mathtext tick labels), legends,
    a secondary axis, patches and text: each is slow the first time in a process
    (font files, parsers, caches), so the first real figure does not pay for it.
    """
    import io

    from matplotlib.patches import Rectangle

    from magman.plotting import Figure

    fig = Figure(figsize=(2, 1.5))
    ax = fig.subplots()
    ax.set_xlabel("x [mm]")
    ax.grid(alpha=0.3)
    if half == 0:  # estimate, phase portrait, top view
        ax.plot(np.arange(1, 5), [1e-4, 1e-3, 1e-2, 1e-1], label="log",
                drawstyle="steps-post")
        ax.set_yscale("log")
        ax.set_title("warm-up", y=1.0)
        ax.legend(fontsize=8)
    else:  # activations, time series (, ball distance)
        ax.plot([0, 1], [0, 1], label="warm-up")
        ax.add_patch(Rectangle((0, 0), 0.5, 0.5, fc="0.8", ec="0.5"))
        ax.text(0.1, 0.9, "0", fontsize=7)
        ax.set_title("warm-up", fontsize=10, y=1.0)
        ax.legend(fontsize=7)
        ax.secondary_yaxis("right", functions=(lambda v: 2 * v, lambda c: c / 2)
                           ).set_ylabel("mA")
    fig.savefig(io.BytesIO(), format="png", dpi=50)


def _draw(job: tuple[Any, str, str], half: int) -> list[str]:
    """Draw one half of ``plot_simulation``'s figures of ``job`` = (result, out_dir, prefix)."""
    from magman.plotting import draw_all, simulation_jobs

    result, out_dir, prefix = job
    jobs = simulation_jobs(result)
    paths = [Path(out_dir) / f"{prefix}{name}.png" for _, name in jobs]
    cut = (len(jobs) + 1) // 2
    sel = slice(0, cut) if half == 0 else slice(cut, None)
    draw_all(result, jobs[sel], paths[sel])
    return [str(p) for p in paths[sel]]


def _serve(job_fd: int, reply_fd: int, half: int) -> None:
    """A worker's life: wait for one job, draw its half, reply (paths or an error)."""
    try:
        job = _recv(job_fd)
    except EOFError:  # closed without a job (no figures wanted, or the caller failed)
        return
    try:
        _send(reply_fd, ("ok", _draw(job, half)))
    except Exception:  # reported to the caller, which raises
        _send(reply_fd, ("error", traceback.format_exc()))


def _leader(job_fd: int, reply_fd: int) -> None:
    """First worker: import matplotlib and warm up for both halves, then fork the second
    worker (warm by inheritance: two processes beside the caller's would share its two
    cores while it is busiest), then draw."""
    for half in (0, 1):  # imports magman.plotting once, for both processes
        with contextlib.suppress(Exception):  # an error that persists is reported when drawing
            _warm(half)
    j2r, j2w = os.pipe()
    r2r, r2w = os.pipe()
    pid = os.fork()
    if pid == 0:  # the second worker
        os.close(j2w)
        os.close(r2r)
        os.close(job_fd)
        os.close(reply_fd)
        _child_main(lambda: _serve(j2r, r2w, 1))
    os.close(j2r)
    os.close(r2w)
    try:
        job = _recv(job_fd)
    except EOFError:
        os.close(j2w)
        os.waitpid(pid, 0)
        return
    _send(j2w, job)
    os.close(j2w)
    try:
        mine: tuple[str, Any] = ("ok", _draw(job, 0))
    except Exception:
        mine = ("error", traceback.format_exc())
    try:
        theirs = _recv(r2r)
    except EOFError:
        theirs = ("error", "the second drawing process ended without a reply")
    os.waitpid(pid, 0)
    if mine[0] != "ok":
        _send(reply_fd, mine)
    elif theirs[0] != "ok":
        _send(reply_fd, theirs)
    else:
        _send(reply_fd, ("ok", mine[1] + theirs[1]))


def _child_main(body: Any) -> None:
    """Run ``body`` in a forked child and leave without the parent's exit handlers."""
    code = 0
    try:
        body()
    except BaseException:
        code = 1
    finally:
        try:
            sys.stderr.flush()
        finally:
            os._exit(code)


class FigureWorkers:
    """Two warm drawing processes (see the module docstring); one :meth:`submit` each.

    Use :func:`start_figure_workers`.  :meth:`close` (or a ``with`` block) ends
    them without drawing when the caller does not need them after all.
    """

    def __init__(self) -> None:
        sys.stdout.flush()
        sys.stderr.flush()
        job_r, job_w = os.pipe()
        rep_r, rep_w = os.pipe()
        try:
            pid = os.fork()
        except OSError:
            for fd in (job_r, job_w, rep_r, rep_w):
                os.close(fd)
            raise
        if pid == 0:
            os.close(job_w)
            os.close(rep_r)
            _child_main(lambda: _leader(job_r, rep_w))
        os.close(job_r)
        os.close(rep_w)
        self._pid: int | None = pid
        self._job_fd: int | None = job_w
        self._reply_fd: int | None = rep_r
        self._names: list[str] = []
        self._sender: threading.Thread | None = None

    def submit(self, result: Any, out_dir: str | os.PathLike[str], prefix: str = "") -> None:
        """Hand over a run's :class:`~magman.result.SimulationResult`; returns at once.

        ``out_dir`` is created.  The result's metrics are computed here first
        (so that the workers need not), as ``plot_simulation`` does.
        """
        if self._job_fd is None:
            raise RuntimeError("these figure workers already have their job")
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        result.metrics()
        self._names = simulation_figure_names(result.positions.shape[1])
        fd, self._job_fd = self._job_fd, None
        data = pickle.dumps((result, str(out), prefix), protocol=pickle.HIGHEST_PROTOCOL)

        def send() -> None:  # blocks until the worker, still warming up, reads it all
            try:
                _write_all(fd, len(data).to_bytes(8, "little") + data)
            except BrokenPipeError:  # the worker is gone: wait() says so
                pass
            finally:
                os.close(fd)
        self._sender = threading.Thread(target=send, name="figure-job", daemon=True)
        self._sender.start()
        self._out, self._prefix = out, prefix

    def paths(self) -> list[str]:
        """The files :meth:`wait` will return (known at :meth:`submit`), in plot order."""
        return [str(self._out / f"{self._prefix}{n}.png") for n in _ORDER if n in self._names]

    def wait(self) -> list[str]:
        """Wait for the figures; returns their paths as ``plot_simulation`` does.

        Raises
        ------
        RuntimeError
            A worker failed (its traceback is in the message).
        """
        if self._reply_fd is None or self._job_fd is not None:
            raise RuntimeError("submit a result before waiting for its figures")
        try:
            status, value = _recv(self._reply_fd)
        except EOFError:
            status, value = "error", "the drawing process ended without a reply"
        finally:
            self.close()
        if status != "ok":
            raise RuntimeError(f"drawing the figures failed in a worker process:\n{value}")
        return self.paths()

    def close(self) -> None:
        """End the workers (without drawing, if nothing was submitted)."""
        for attr in ("_job_fd", "_reply_fd"):
            fd = getattr(self, attr)
            if fd is not None:
                os.close(fd)
                setattr(self, attr, None)
        if self._pid is not None:
            os.waitpid(self._pid, 0)
            self._pid = None
        if self._sender is not None:  # done: the worker read the job, or is gone
            self._sender.join()
            self._sender = None

    def __enter__(self) -> FigureWorkers:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def start_figure_workers() -> FigureWorkers | None:
    """Fork the warm drawing processes, or None where that does not pay (no fork, one CPU)."""
    if not hasattr(os, "fork") or (os.cpu_count() or 1) < 2:
        return None
    try:
        return FigureWorkers()
    except OSError:  # no process or pipe to spare: the caller draws in-process
        return None
