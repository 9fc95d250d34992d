"""The compiled loop's cache marker: a first run never waits for the two-minute compile."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

import magman.batch
from magman import loop_cache
from magman.scenario import builtin_scenario
from magman.simulation import simulate


@pytest.fixture()
def cache_home(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    return tmp_path


def _short():
    return builtin_scenario("natural_oscillation").replace(duration_s=0.2)


def test_auto_runs_tick_by_tick_until_the_kernel_is_marked_then_compiled(cache_home,
                                                                         monkeypatch):
    calls = []
    real = magman.batch.simulate_compiled
    monkeypatch.setattr(magman.batch, "simulate_compiled",
                        lambda *a, **k: calls.append(1) or real(*a, **k))
    assert not loop_cache.ready()
    first = simulate(_short())
    assert calls == [] and not loop_cache.ready()  # tick by tick, nothing marked
    forced = simulate(_short(), engine="compiled")  # compiles (or loads) and marks
    assert calls == [1] and loop_cache.ready()
    assert loop_cache.marker_path().parent.parent.parent == cache_home
    again = simulate(_short())
    assert calls == [1, 1]
    for r in (forced, again):
        assert np.array_equal(r.positions, first.positions)
        assert np.array_equal(r.activations, first.activations)


def test_the_marker_belongs_to_one_environment(cache_home, monkeypatch):
    here = loop_cache.marker_path()
    monkeypatch.setattr(sys, "prefix", sys.prefix + "-other")
    assert loop_cache.marker_path() != here


def test_one_background_compile_at_a_time_and_none_when_turned_off(cache_home, monkeypatch):
    started = []
    real_popen = subprocess.Popen

    def fake_popen(cmd, **kw):  # holds the inherited lock like the real child
        assert cmd[1:] == ["-m", "magman.warmup", "--compiled-loop"] and kw["start_new_session"]
        code = "import time; time.sleep(30)"
        started.append(real_popen([sys.executable, "-c", code], pass_fds=kw["pass_fds"]))
        return started[-1]

    monkeypatch.setattr(loop_cache.subprocess, "Popen", fake_popen)
    monkeypatch.setenv(loop_cache.BACKGROUND_ENV, "0")
    assert not loop_cache.compile_in_background() and not started
    monkeypatch.setenv(loop_cache.BACKGROUND_ENV, "1")
    assert loop_cache.compile_in_background()
    try:
        assert not loop_cache.compile_in_background()  # the first still holds the lock
        assert len(started) == 1
    finally:
        for child in started:
            child.kill()
            child.wait()


def test_a_marker_without_the_kernel_in_numbas_cache_is_not_ready(tmp_path):
    # The marker outlives the cache: another NUMBA_CACHE_DIR (empty here), or the
    # __pycache__ folders deleted.  "auto" must then go tick by tick, not compile the
    # kernel for minutes in the foreground.
    code = ("from magman import loop_cache; loop_cache.mark_ready(); "
            "print(loop_cache.marker_path().is_file(), loop_cache.ready())")
    env = {**os.environ, "XDG_CACHE_HOME": str(tmp_path / "xdg"),
           "NUMBA_CACHE_DIR": str(tmp_path / "numba")}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                         text=True, check=True).stdout.split()
    assert out == ["True", "False"]
