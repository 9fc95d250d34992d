"""Scheduling of a real-time loop's process: SCHED_FIFO, locked memory, one CPU.

What :mod:`magman.runtime`, the twin and the background source ask of the
operating system so that a loop meets its deadlines on a loaded machine; each
function returns what was granted and never raises for a refusal.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import os
import sys


def realtime_priority(priority: int = 10) -> str:
    """Ask for SCHED_FIFO at ``priority`` for the calling thread; returns the policy obtained."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        return f"SCHED_FIFO {priority}"
    except (PermissionError, OSError, AttributeError):
        pass
    try:
        os.nice(-5)
        return "SCHED_OTHER nice -5"
    except (PermissionError, OSError):
        return "SCHED_OTHER"


_MCL_CURRENT, _MCL_FUTURE, _MCL_ONFAULT = 1, 2, 4  # <sys/mman.h> on Linux
_CAP_IPC_LOCK = 14  # <linux/capability.h>


def lock_memory() -> tuple[bool, str]:
    """Keep the process's pages in RAM (``mlockall``); returns (granted, how or why not).

    ``MCL_CURRENT | MCL_FUTURE | MCL_ONFAULT``: every page the process has
    touched, or will touch, stays resident (no swap-out, no reclaim of library
    code under memory pressure, hence no major page fault inside a tick), and
    nothing is populated ahead: without ``MCL_ONFAULT`` the kernel would fault
    in every mapping at once (0.2 s here) and each later allocation whole, in
    the tick that makes it (a new chunk of the tick log: 2-10 ms).  A kernel
    without ``MCL_ONFAULT`` (before 4.4) gets ``MCL_CURRENT`` alone.

    Attempted only where it cannot make a later allocation fail: with the
    ``CAP_IPC_LOCK`` capability or an unlimited ``RLIMIT_MEMLOCK`` (under a
    finite limit, locked future pages would turn the first allocation beyond it
    into an out-of-memory error in the middle of a run).
    """
    if not sys.platform.startswith("linux"):
        return False, f"not on {sys.platform}"
    import resource

    soft = resource.getrlimit(resource.RLIMIT_MEMLOCK)[0]
    if soft != resource.RLIM_INFINITY and not _has_capability(_CAP_IPC_LOCK):
        return False, (f"RLIMIT_MEMLOCK is {soft} bytes and no CAP_IPC_LOCK "
                       "(ulimit -l unlimited, or setcap cap_ipc_lock)")
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE | _MCL_ONFAULT) == 0:
            return True, "mlockall(MCL_CURRENT | MCL_FUTURE | MCL_ONFAULT)"
        err = ctypes.get_errno()
        if err == errno.EINVAL and libc.mlockall(_MCL_CURRENT) == 0:
            return True, "mlockall(MCL_CURRENT) (no MCL_ONFAULT in this kernel)"
        return False, f"mlockall: {os.strerror(ctypes.get_errno() or err)}"
    except (OSError, AttributeError) as exc:
        return False, f"mlockall: {exc}"


def unlock_memory() -> None:
    """Undo :func:`lock_memory` (``munlockall``); never raises."""
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None).munlockall()


def _has_capability(bit: int) -> bool:
    """The calling thread has capability ``bit`` in its effective set (Linux /proc)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("CapEff:"):
                    return bool(int(line.split()[1], 16) >> bit & 1)
    except (OSError, ValueError):
        pass
    return False


def pin_to_cpu(which: str = "last") -> str:
    """Keep the calling thread on one CPU, the ``"first"`` or the ``"last"``; returns it.

    On the hardware-in-the-loop bench the twin (``"first"``) stands in for devices that
    have processors of their own: on a machine with two or more CPUs the control loop
    (``"last"``) then never waits for the plant's integration on its own core.  With
    one CPU, or where affinity cannot be set, nothing changes (returns ``""``).
    """
    try:
        cpus = sorted(os.sched_getaffinity(0))
        if len(cpus) < 2:
            return ""
        cpu = cpus[-1] if which == "last" else cpus[0]
        os.sched_setaffinity(0, {cpu})
        return f"cpu {cpu}"
    except (AttributeError, OSError):
        return ""
