"""Output paths, checked before any work is done.

Every command that writes files checks its paths first with these functions,
so that a bad ``--out`` fails at once (one line naming the option and the
value) instead of after a long run, and creates folders only when it writes,
so that a failed run leaves nothing behind.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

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

    Returns
    -------
    Path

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
