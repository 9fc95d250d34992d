"""numba's on-disk cache, kept true to the package's sources across modules.

numba checks a cached kernel against its own file only (numba issue #1833): a
kernel that calls a compiled function of another module, or reads its
constants, is loaded from the cache after that module changed -- with the old
code inside.  Every loop of this package is such a kernel (:mod:`magman.batch`
calls a dozen modules), so an edit to a law would silently not reach
``simulate_batch`` nor the environments.

:func:`purge_stale`, run once per process when the package is imported (about
0.5 ms), compares the size and modification time of every source file with a
manifest kept beside numba's cache files and deletes the cached kernels of
every module whose module-level imports reach a changed one (docs/architecture.md,
Start-up).  A pip install never purges anything; a tree without a manifest
purges every cached kernel it finds (nothing says what they were compiled from).
The caches are ``__pycache__`` beside each module and, with ``NUMBA_CACHE_DIR``,
that directory's copy of each module's folder.  ``MAGMAN_KERNEL_PURGE=0`` turns
this off.
"""

from __future__ import annotations

import ast
import hashlib
import json
import os
from pathlib import Path

__all__ = ["PURGE_ENV", "package_stamp", "purge_stale"]

PURGE_ENV = "MAGMAN_KERNEL_PURGE"
"""Set to ``0`` to never purge cached kernels."""

ROOT = Path(os.path.abspath(__file__)).parent  # as numba names the files (no resolve)
_MANIFEST = "magman-kernel-sources.json"


def _sources(root: Path = ROOT) -> dict[str, tuple[int, int]]:
    """Every module's (size, mtime_ns), by dotted name (os.scandir: pathlib's walk is 5x slower)."""
    out: dict[str, tuple[int, int]] = {}
    stack = [(str(root), root.name)]
    while stack:
        folder, prefix = stack.pop()
        try:
            entries = list(os.scandir(folder))
        except OSError:
            continue
        for e in entries:
            if e.name.endswith(".py") and e.is_file():
                st = e.stat()
                stem = e.name[:-3]
                out[prefix if stem == "__init__" else f"{prefix}.{stem}"] = \
                    (st.st_size, st.st_mtime_ns)
            elif e.is_dir() and e.name != "__pycache__" and not e.name.startswith("."):
                stack.append((e.path, f"{prefix}.{e.name}"))
    return out


def _module(path: Path, root: Path) -> str:
    parts = list(path.relative_to(root.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def package_stamp() -> str:
    """A hash of every source file's size and modification time (20 hex digits)."""
    h = hashlib.sha256()
    for name, (size, mtime) in sorted(_sources().items()):
        h.update(f"{name} {size} {mtime}\n".encode())
    return h.hexdigest()[:20]


def _locations() -> list:
    """Where numba may keep caches: each a map from a source folder to its cache folder."""
    out = [lambda folder: folder / "__pycache__"]  # numba's InTreeCacheLocator
    user = os.environ.get("NUMBA_CACHE_DIR")
    if user:  # numba's UserProvidedCacheLocator: <dir>/<folder name>_<sha1 of its path>
        out.append(lambda folder: Path(user) / f"{folder.name}_"
                   f"{hashlib.sha1(str(folder).encode()).hexdigest()}")
    return out


def _imports(path: Path, names: set[str], package: str) -> set[str]:
    """The package modules that ``path`` imports at module level."""
    try:
        tree = ast.parse(path.read_text())
    except (OSError, SyntaxError, ValueError):
        return set()
    out = set()
    for node in tree.body:
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module)
            out.update(f"{node.module}.{a.name}" for a in node.names)
    found = set()
    for name in out:  # a name or any package above it ("from magman.x import y")
        while name and name not in names:
            name = name.rpartition(".")[0]
        if name.split(".")[0] == package:
            found.add(name)
    return found


def _affected(changed: set[str], paths: dict[str, Path], package: str) -> set[str]:
    """The modules whose module-level imports reach a changed module (and those)."""
    names = set(paths)
    users: dict[str, set[str]] = {n: set() for n in names}
    for name, path in paths.items():
        for dep in _imports(path, names, package):
            users.setdefault(dep, set()).add(name)
    out, stack = set(changed), list(changed)
    while stack:
        for user in users.get(stack.pop(), ()):
            if user not in out:
                out.add(user)
                stack.append(user)
    return out


def purge_stale(root: Path = ROOT) -> list[str]:
    """Delete the cached kernels that may hold code older than the sources; the modules purged.

    ``root`` is the package's folder (this package's by default).  See the
    module docstring.  Never raises: a cache it cannot read or write is left
    to numba.
    """
    if os.environ.get(PURGE_ENV, "1") == "0":
        return []
    try:
        now = _sources(root)
        purged: set[str] = set()
        paths: dict[str, Path] | None = None
        for where in _locations():  # each cache location against its own manifest
            manifest = where(root) / _MANIFEST
            try:
                before = {k: tuple(v) for k, v in json.loads(manifest.read_text()).items()}
            except (OSError, ValueError, AttributeError):
                before = None
            if before == now:
                continue
            if paths is None:
                paths = {_module(p, root): p for p in root.rglob("*.py")}
            if before is None:  # no record of what the caches were compiled from: all may be old
                stale = set(paths)
            else:
                changed = {n for n in set(now) | set(before) if now.get(n) != before.get(n)}
                stale = _affected(changed, paths, root.name)
            for name in stale:
                path = paths.get(name)
                if path is not None:
                    for f in where(path.parent).glob(f"{path.stem}.*.nb[ic]"):
                        f.unlink(missing_ok=True)
            purged |= stale
            manifest.parent.mkdir(parents=True, exist_ok=True)
            tmp = manifest.with_name(f"{_MANIFEST}.{os.getpid()}")  # then rename: atomic
            tmp.write_text(json.dumps(now))
            tmp.replace(manifest)
        return sorted(purged)
    except OSError:
        return []
