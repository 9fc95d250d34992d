"""Whether the compiled closed loop is in numba's cache, and compiling it in the background.

:func:`magman.simulation.simulate` runs the batched kernel with one member where
it can (``engine="auto"``): the whole closed loop in one compiled function, about
two minutes of compiling on a 2-core machine.  Until it is in the cache,
``"auto"`` runs tick by tick (the same results, bit for bit) and the command
line starts :func:`compile_in_background`, a detached, niced ``python -m
magman.warmup --compiled-loop`` that compiles it and leaves a marker
(:func:`ready`) for every later run (docs/architecture.md, Start-up).

The marker is a file under ``$XDG_CACHE_HOME/magman/loop/`` (default
``~/.cache``) named by a hash of what numba's cache depends on: the Python and
numba versions, ``sys.prefix`` and every source file's size and modification
time (:func:`magman.kernel_cache.package_stamp`).  A run that compiles the
kernel in the foreground (``engine="compiled"``,
:func:`magman.batch.simulate_batch`) marks it too.  ``MAGMAN_BACKGROUND_COMPILE=0``
turns the background process off (the test suite does).
"""

from __future__ import annotations

import fcntl
import hashlib
import os
import subprocess
import sys
from pathlib import Path

import numba

from magman import batch
from magman.kernel_cache import package_stamp

__all__ = ["BACKGROUND_ENV", "compile_in_background", "mark_ready", "marker_path", "ready"]

BACKGROUND_ENV = "MAGMAN_BACKGROUND_COMPILE"
"""Set to ``0`` to never start the background compile."""

def _key() -> str:
    # numba's cache of the kernel holds what its sources were (magman.kernel_cache purges
    # kernels older than any module they reach): a marker per state of the package
    h = hashlib.sha256()
    h.update(f"{sys.version} {sys.prefix} numba {numba.__version__} "
             f"{package_stamp()}".encode())
    return h.hexdigest()[:20]


def marker_path() -> Path:
    """The marker file of this environment's compiled loop (it may not exist)."""
    cache = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(cache).expanduser() / "magman" / "loop" / f"{_key()}.ready"


def ready() -> bool:
    """Whether the one-member kernel has been compiled into the cache for these sources.

    The marker says so, and numba's cache still holds the kernel's index
    (:func:`magman.batch.serial_kernel_cached`: the marker outlives a deleted cache).
    """
    try:
        return marker_path().is_file() and batch.serial_kernel_cached()
    except OSError:
        return False


def mark_ready() -> None:
    """Record that the kernel is compiled and cached (after a run that used it)."""
    path = marker_path()
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.touch()
    except OSError:  # a read-only home: later runs compile in the background again
        pass


def compile_in_background() -> bool:
    """Start the detached compile unless it runs already or is not wanted; True if started.

    The lock file beside the marker is held by the compiling process for its
    whole life, so concurrent commands start one compile, not several.
    """
    if os.environ.get(BACKGROUND_ENV, "1") == "0" or ready():
        return False
    lock = marker_path().with_suffix(".lock")
    try:
        lock.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError:
        return False
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:  # another process compiles it now
            return False
        # the child inherits the locked file description and holds it until it ends
        subprocess.Popen([sys.executable, "-m", "magman.warmup", "--compiled-loop"],
                         stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                         stderr=subprocess.DEVNULL, start_new_session=True,
                         pass_fds=(fd,), env={**os.environ, "NUMBA_NUM_THREADS": "1"})
        return True
    except OSError:
        return False
    finally:
        os.close(fd)
