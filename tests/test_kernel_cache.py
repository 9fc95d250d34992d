"""numba's cache against edits in other modules: the stale kernel, and the purge that prevents it.

The end-to-end case runs numba itself on a two-module package in a temporary
folder: a cached kernel in ``outer`` calls a compiled function of ``inner``;
after ``inner`` changes, numba alone still returns the old value (its cache
checks the kernel's own file only), and with :func:`magman.kernel_cache.purge_stale`
first it returns the new one.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from magman.kernel_cache import purge_stale

INNER = "import numba\n\n@numba.njit(cache=True)\ndef value():\n    return {v}\n"
OUTER = ("import numba\n\nfrom kpkg.inner import value\n\n"
         "@numba.njit(cache=True)\ndef kernel():\n    return value() + 0\n")
OTHER = "import numba\n\n@numba.njit(cache=True)\ndef other():\n    return 7\n"


def _package(tmp_path: Path, v: int) -> Path:
    root = tmp_path / "kpkg"
    root.mkdir(exist_ok=True)
    (root / "__init__.py").write_text("")
    (root / "inner.py").write_text(INNER.format(v=v))
    (root / "outer.py").write_text(OUTER)
    (root / "other.py").write_text(OTHER)
    return root


def _run(tmp_path: Path, purge: bool, user_cache: bool = False) -> int:
    root = str(tmp_path / "kpkg")
    code = ("import sys; from pathlib import Path\n"
            + (f"from magman.kernel_cache import purge_stale; purge_stale(Path({root!r}))\n"
               if purge else "")
            + "from kpkg.outer import kernel; from kpkg.other import other; other()\n"
              "print(kernel())\n")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path), *sys.path])}
    env.pop("NUMBA_CACHE_DIR", None)
    if user_cache:  # numba's NUMBA_CACHE_DIR instead of __pycache__
        env["NUMBA_CACHE_DIR"] = str(tmp_path / "numba-cache")
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         timeout=300, check=True)
    return int(out.stdout.split()[-1])


def _edit_inner(root: Path, v: int) -> None:
    path = root / "inner.py"
    before = path.stat().st_mtime_ns
    path.write_text(INNER.format(v=v))
    while path.stat().st_mtime_ns == before:  # a coarse clock: make the edit visible
        time.sleep(0.01)
        path.write_text(INNER.format(v=v))


@pytest.mark.parametrize("user_cache", [False, True])
@pytest.mark.parametrize("purge", [False, True])
def test_an_edit_in_a_callee_module_reaches_the_cached_kernel_only_with_the_purge(
        tmp_path, purge, user_cache):
    root = _package(tmp_path, 1)
    assert _run(tmp_path, purge, user_cache) == 1
    _edit_inner(root, 2)
    # numba alone: the kernel's own file did not change, so its cache (with the old
    # inner.value compiled in) is loaded
    assert _run(tmp_path, purge, user_cache) == (2 if purge else 1)
    if user_cache:
        assert not list((root / "__pycache__").glob("*.nbi"))


def test_the_purge_deletes_the_dependents_caches_and_keeps_the_others(tmp_path):
    root = _package(tmp_path, 1)
    assert _run(tmp_path, True) == 1
    cache = root / "__pycache__"
    kept = sorted(p.name for p in cache.glob("other.*.nb[ic]"))
    assert kept and sorted(p.name for p in cache.glob("outer.*.nb[ic]"))
    assert purge_stale(root) == []  # nothing changed: nothing purged
    _edit_inner(root, 3)
    assert purge_stale(root) == ["kpkg.inner", "kpkg.outer"]
    assert not list(cache.glob("outer.*.nb[ic]")) and not list(cache.glob("inner.*.nb[ic]"))
    assert sorted(p.name for p in cache.glob("other.*.nb[ic]")) == kept
    assert purge_stale(root) == []
