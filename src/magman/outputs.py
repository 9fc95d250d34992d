"""Output paths, checked before any work is done.

Every command that writes files checks its paths first with these functions,
so that a bad ``--out`` fails at once (one line naming the option and the
value) instead of after a long run, and creates folders only when it writes,
so that a failed run leaves nothing behind.

One writer per output: :class:`OutputLock` (an ``flock`` with the holder's PID)
refuses a second process at once; every file is written under a temporary name
and renamed (:func:`atomic_path`), so a reader never sees half a file.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import sys
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

from magman.params import ParameterError


def _nearest_existing(p: Path) -> Path:
    q = p.absolute()
    while not q.exists() and q != q.parent:
        q = q.parent
    return q


def check_output_dir(path: str | os.PathLike[str], option: str = "--out") -> Path:
    """Check that ``path`` is, or can become, a writable folder; create nothing.

    Parameters
    ----------
    path : str or path-like
        The folder the command will write into.
    option : str
        The option or key that gave it (named in the error).

    Raises
    ------
    ParameterError
        Empty, an existing file, under a file, or not writable.
    """
    s = os.fspath(path)
    if not str(s).strip():
        raise ParameterError(f"{option} must name a folder, got {s!r}")
    p = Path(s)
    if p.exists() and not p.is_dir():
        raise ParameterError(f"{option} {s!r} is a file, not a folder")
    base = _nearest_existing(p)
    if not base.is_dir():
        raise ParameterError(f"{option} {s!r} lies under the file {str(base)!r}")
    if not os.access(base, os.W_OK | os.X_OK):
        raise ParameterError(f"{option} {s!r}: {str(base)!r} is not writable")
    return p


def check_output_file(path: str | os.PathLike[str], option: str = "--out",
                      suffixes: Sequence[str] = ()) -> Path:
    """Check that ``path`` can be written as a file (its folder may not exist yet).

    Parameters
    ----------
    path : str or path-like
        The file the command will write.
    option : str
        The option that gave it (named in the error).
    suffixes : sequence of str
        Accepted suffixes (lower case, with the dot); empty accepts any.

    Raises
    ------
    ParameterError
        Empty, a folder, under a file, a wrong suffix, or not writable.
    """
    s = os.fspath(path)
    if not str(s).strip():
        raise ParameterError(f"{option} must name a file, got {s!r}")
    p = Path(s)
    if p.is_dir() or s.endswith(("/", os.sep)):
        raise ParameterError(f"{option} {s!r} is a folder, not a file")
    if suffixes and p.suffix.lower() not in suffixes:
        raise ParameterError(f"{option} {s!r} must end in {' or '.join(suffixes)}")
    check_output_dir(p.parent if str(p.parent) else ".", option=f"{option} (folder of {s!r})")
    if p.exists() and not os.access(p, os.W_OK):
        raise ParameterError(f"{option} {s!r} is not writable")
    return p


def make_output_dir(path: str | os.PathLike[str]) -> Path:
    """Create the (already checked) folder when the command is about to write into it."""
    p = Path(path)
    p.mkdir(parents=True, exist_ok=True)
    return p


# -- one writer per output, and no half-written file in place ---------------------------------

LOCK_NAME = ".magman.lock"
"""The lock file of an output folder (inside it); a file output ``F`` has ``.F.lock`` beside it."""


class OutputInUse(ParameterError):
    """Another live process writes this output (exit 2, naming it and that process)."""


def lock_path(path: str | os.PathLike[str], folder: bool = False) -> Path:
    """The lock file of an output: ``DIR/.magman.lock`` or ``.NAME.lock`` beside a file."""
    p = Path(path)
    return p / LOCK_NAME if folder else p.parent / f".{p.name}.lock"


def _holder_text(fd: int) -> tuple[int | None, str]:
    try:
        os.lseek(fd, 0, os.SEEK_SET)
        info = json.loads(os.read(fd, 4096).decode() or "{}")
    except (OSError, ValueError):
        info = {}
    if not info.get("pid"):
        return None, "another process (it has not written its id yet)"
    return int(info["pid"]), (f"process {info['pid']} ({info.get('command', '?')}, since "
                              f"{info.get('started', '?')})")


def holder(path: str | os.PathLike[str], folder: bool = False) -> str | None:
    """Who holds the output's lock now (``"process 1234 (magman demo ...)"``), or None.

    Takes no lock and creates nothing: a reader uses it to say that a log is still
    being written.  A lock file left by a killed process is not held (the kernel
    released its ``flock``) and gives None.
    """
    lp = lock_path(path, folder)
    try:
        fd = os.open(lp, os.O_RDONLY)
    except OSError:
        return None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            return _holder_text(fd)[1]
        fcntl.flock(fd, fcntl.LOCK_UN)
        return None
    finally:
        os.close(fd)


_HELD: dict[Path, list] = {}  # lock file -> [fd, count, folder created by us or None]


class OutputLock:
    """An exclusive ``flock`` on an output's lock file, with this process's id in it.

    ``flock`` is released by the kernel when its holder dies however it dies, so a
    lock file left behind by a killed run never blocks the next one; the file
    holds the holder's PID, command line and start time so that the refusal can
    name it.  Re-entrant within a process (a command that locks its ``--record``
    early and the recorder that locks it again share one lock).

    Parameters
    ----------
    path : path
        The output (a file, or a folder with ``folder=True``; the folder is
        created, since its lock lives inside it).
    option : str
        The option that named it (for the message).
    folder : bool
        Whether ``path`` is a folder.

    Raises
    ------
    OutputInUse
        Another live process holds it.
    """

    def __init__(self, path: str | os.PathLike[str], option: str = "--out",
                 folder: bool = False) -> None:
        self.path, self.option, self.folder = Path(path), option, folder
        self.lock = lock_path(path, folder).absolute()
        self._released = False
        if self.lock in _HELD:
            _HELD[self.lock][1] += 1
            return
        created = None  # removed on release if still empty: a refused run leaves nothing
        if not self.lock.parent.exists():
            created = self.lock.parent
            created.mkdir(parents=True, exist_ok=True)
        while True:
            fd = os.open(self.lock, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                pid, who = _holder_text(fd)
                os.close(fd)
                if created is not None:
                    _remove_empty(created)
                raise OutputInUse(
                    f"{option} {str(path)!r} is in use by {who}: wait for it to end, stop it "
                    f"(kill -TERM {pid or '<pid>'}), or choose another {option}") from None
            try:  # the holder before us may have unlinked the file it locked: lock the new one
                same = os.fstat(fd).st_ino == os.stat(self.lock).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)
        info = {"pid": os.getpid(), "command": " ".join(["magman", *sys.argv[1:]])
                if Path(sys.argv[0]).name in ("magman", "cli.py", "-c") else " ".join(sys.argv),
                "started": time.strftime("%Y-%m-%d %H:%M:%S %Z")}
        os.ftruncate(fd, 0)
        os.write(fd, json.dumps(info).encode())
        _HELD[self.lock] = [fd, 1, created]

    def release(self) -> None:
        """Release the lock (the last holder in this process removes the lock file)."""
        if self._released:
            return
        self._released = True
        entry = _HELD.get(self.lock)
        if entry is None:
            return
        entry[1] -= 1
        if entry[1] > 0:
            return
        del _HELD[self.lock]
        fd, _, created = entry
        with contextlib.suppress(OSError):
            os.unlink(self.lock)  # while still holding it: a waiter re-checks the inode
        os.close(fd)
        if created is not None:
            _remove_empty(created)

    def __enter__(self) -> OutputLock:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


def _remove_empty(folder: Path) -> None:
    """Remove a folder this process created if nothing was written into it."""
    with contextlib.suppress(OSError):
        folder.rmdir()


def temporary_name(path: str | os.PathLike[str]) -> Path:
    """A hidden name beside ``path`` for writing it before the rename (same suffix)."""
    p = Path(path)
    return p.parent / f".{p.stem}.tmp{os.getpid()}{p.suffix}"


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success fsync it and rename it to ``path``.

    A reader sees the old file or the whole new one, never half of it; a crash
    or an exception leaves the old file (and no temporary one) in place.
    """
    p = Path(path)
    tmp = temporary_name(p)
    try:
        yield tmp
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp, p)
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)


def savefig_atomic(fig: Any, path: str | os.PathLike[str], **kwargs: Any) -> Path:
    """``fig.savefig(path, **kwargs)`` through a temporary file and a rename (format from
    ``path``'s suffix, as savefig would take it)."""
    fmt = kwargs.pop("format", None) or (Path(path).suffix.lstrip(".") or None)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format=fmt, **kwargs)
    return Path(path)


def write_atomic(path: str | os.PathLike[str], data: bytes | str) -> Path:
    """Write ``data`` to ``path`` through a temporary file and a rename (see atomic_path)."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data.encode() if isinstance(data, str) else data)
    return Path(path)
