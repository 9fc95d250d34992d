"""Where the firmware's C sources are, and where their builds go.

A wheel installs the C sources as ``magman/_firmware`` (so the C and PIL
backends work from ``pip install``); in a source checkout they are its
``firmware/``.  :data:`FIRMWARE_DIR` is the one that exists, the package's first.

Build outputs (the host shared library, the cross builds) never go into an
installed package, which may be read-only.  :func:`build_dir` is, in order:

1. ``$MAGMAN_FIRMWARE_BUILD``, if set (any writable directory);
2. in a source checkout, ``firmware/build`` (ignored by git; the Makefile's
   default), if the checkout is writable;
3. otherwise a per-user cache, ``$XDG_CACHE_HOME/magman/firmware/<hash>``
   (``~/.cache`` without ``XDG_CACHE_HOME``), where ``<hash>`` is the first 16
   hex digits of the SHA-256 of the sources: two installed versions never share
   a build, and a reinstall of the same sources reuses it.

The other modules read :data:`FIRMWARE_DIR` and :data:`PACKAGED` from here at
call time, so setting them here (a test does) moves every build.
"""

from __future__ import annotations

import functools
import hashlib
import os
from pathlib import Path

from magman.params import ParameterError

# magman/firmware/sources.py: the package is parents[1], a checkout's root parents[3]
_HERE = Path(__file__).resolve()
_PACKAGED_DIR = _HERE.parents[1] / "_firmware"
_CHECKOUT_DIR = _HERE.parents[3] / "firmware"
PACKAGED = _PACKAGED_DIR.is_dir()
"""True when the sources are the installed package's (a wheel), False in a checkout."""
FIRMWARE_DIR = _PACKAGED_DIR if PACKAGED else _CHECKOUT_DIR
"""The firmware sources: ``magman/_firmware`` when installed, else the checkout's ``firmware/``."""
BUILD_DIR_ENV = "MAGMAN_FIRMWARE_BUILD"
"""The environment variable that sets :func:`build_dir`."""


@functools.cache
def sources_hash() -> str:
    """SHA-256 (16 hex digits) of the firmware sources' paths and contents (``build/`` aside)."""
    h = hashlib.sha256()
    for f in sorted(FIRMWARE_DIR.rglob("*")):
        rel = f.relative_to(FIRMWARE_DIR)
        if f.is_file() and rel.parts[0] != "build":
            h.update(rel.as_posix().encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()[:16]


def build_dir() -> Path:
    """The directory the firmware's build outputs go to (see the module docstring)."""
    env = os.environ.get(BUILD_DIR_ENV)
    if env:
        return Path(env).expanduser().resolve()
    if not PACKAGED and os.access(FIRMWARE_DIR, os.W_OK):
        return FIRMWARE_DIR / "build"
    cache = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(cache).expanduser().resolve() / "magman" / "firmware" / sources_hash()


def create_build_dir(d: Path) -> Path:
    """Create the build directory ``d`` (and its parents); ``d``.

    Raises
    ------
    ParameterError
        It cannot be created (the message names it and :data:`BUILD_DIR_ENV`).
    """
    try:
        d.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ParameterError(f"cannot create the firmware build directory {d} "
                             f"({exc.strerror}): set {BUILD_DIR_ENV} to a writable "
                             f"directory") from None
    return d
