"""numpy's default_rng in C (firmware/src/random.c) draws numpy's numbers, bit for bit.

The twin's FMU adds the camera's Gaussian noise in C; it must be the noise the
Python simulation draws (``np.random.default_rng(seed).normal(0, std, (F, B, 2))``).
random.c is built here alone, with the host library's flags, and compared with
numpy itself: the seeding (SeedSequence, PCG64's state and increment), the raw
64-bit stream, the ziggurat's standard normals and normal(loc, scale) drawn one
value at a time.  The standard-normal runs take every path of the ziggurat; a
walk of numpy's raw stream counts them (``pytest -s`` prints them).  Measured:
of the 10^6 draws of seed 0, 991 801 were accepted at once, 266 came from the
tail (beyond r = 3.654) and 7 933 from a wedge, where 6 812 more attempts were
rejected and drawn again; the 20 seeds' 2 x 10^6 draws: 508 tail, 16 053 wedge
accepted, 13 489 wedge rejected.
"""

from __future__ import annotations

import ctypes
import functools
import importlib.util
import math
import subprocess
from pathlib import Path

import numpy as np
import pytest

from magman import firmware as fw
from magman.firmware import host

pytestmark = pytest.mark.skipif(fw.compiler() is None, reason="no C compiler (cc) found")

ROOT = Path(__file__).resolve().parents[1]
SEEDS_RAW = (0, 1, 2, 42, 12345, 2**32 - 1, 2**32, 2**63 + 5)
SEEDS_NORMAL = tuple(range(1, 21))
STD_M = 5e-4
"""The camera noise's standard deviation [m] the FMU draws with."""


class CRng(ctypes.Structure):
    """``mm_rng_t``: PCG64's 128-bit state and increment as 64-bit halves."""

    _fields_ = [("state_hi", ctypes.c_uint64), ("state_lo", ctypes.c_uint64),
                ("inc_hi", ctypes.c_uint64), ("inc_lo", ctypes.c_uint64)]


@pytest.fixture(scope="module")
def lib(tmp_path_factory) -> ctypes.CDLL:
    """random.c alone as a shared library (the Makefile's flags), bound."""
    out = tmp_path_factory.mktemp("rng") / "librandom.so"
    fwd = fw.FIRMWARE_DIR
    cmd = [fw.compiler(), *host.WARNINGS, "-O2", "-fPIC", "-shared", f"-I{fwd / 'include'}",
           "-o", str(out), str(fwd / "src" / "random.c"), "-lm"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    c = ctypes.CDLL(str(out))
    p = ctypes.POINTER(CRng)
    c.mm_rng_seed.argtypes = [p, ctypes.c_uint64]
    c.mm_rng_next_uint64.argtypes = [p]
    c.mm_rng_next_uint64.restype = ctypes.c_uint64
    for name in ("mm_rng_next_double", "mm_rng_standard_normal"):
        getattr(c, name).argtypes = [p]
        getattr(c, name).restype = ctypes.c_double
    c.mm_rng_normal.argtypes = [p, ctypes.c_double, ctypes.c_double]
    c.mm_rng_normal.restype = ctypes.c_double
    return c


def _seeded(lib: ctypes.CDLL, seed: int) -> CRng:
    r = CRng()
    lib.mm_rng_seed(ctypes.byref(r), seed)
    return r


@functools.cache
def _generator():
    """firmware/generate_normal_tables.py as a module."""
    spec = importlib.util.spec_from_file_location(
        "generate_normal_tables", ROOT / "firmware" / "generate_normal_tables.py")
    gen = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(gen)
    return gen


def _paths(seed: int, n: int) -> tuple[dict[str, int], int]:
    """The ziggurat's paths for the first ``n`` standard normals of ``seed``, and the
    raw words they take (walked on numpy's raw stream with the header's tables).

    Returns
    -------
    counts : dict
        ``fast`` (under the layer below), ``wedge_accepted``, ``wedge_rejected``, ``tail``.
    used : int
        How many 64-bit words the n draws consume.
    """
    gen = _generator()
    ki, wi, fi = (np.array(t) for t in gen.tables())
    raw = np.random.default_rng(seed).bit_generator.random_raw(int(1.05 * n) + 1000)
    idx = (raw & 0xFF).astype(np.intp)
    rabs = (raw >> np.uint64(9)) & np.uint64(0xFFFFFFFFFFFFF)
    slow = np.flatnonzero(rabs >= ki[idx].astype(np.uint64))
    u = (raw >> np.uint64(11)).astype(float) * 2.0**-53
    counts = dict(fast=0, wedge_accepted=0, wedge_rejected=0, tail=0)
    p = done = 0
    while True:
        s = int(slow[np.searchsorted(slow, p)])
        if done + (s - p) >= n:  # the rest are accepted at once
            counts["fast"] += n - done
            return counts, p + n - done
        counts["fast"] += s - p
        done += s - p
        i = int(idx[s])
        if i == 0:  # tail: pairs of uniforms until one is accepted
            p = s + 1
            while True:
                xx = -(1.0 / gen.R) * math.log1p(-u[p])
                yy = -math.log1p(-u[p + 1])
                p += 2
                if yy + yy > xx * xx:
                    break
            counts["tail"] += 1
            done += 1
            continue
        x = float(rabs[s]) * wi[i]
        accepted = bool((fi[i - 1] - fi[i]) * u[s + 1] + fi[i] < math.exp(-0.5 * x * x))
        counts["wedge_accepted" if accepted else "wedge_rejected"] += 1
        done += accepted
        p = s + 2


@pytest.mark.parametrize("seed", SEEDS_RAW)
def test_seeding_and_the_raw_stream_are_numpys(lib, seed):
    r = _seeded(lib, seed)
    st = np.random.default_rng(seed).bit_generator.state["state"]
    assert (r.state_hi << 64 | r.state_lo, r.inc_hi << 64 | r.inc_lo) == (st["state"], st["inc"])
    want = np.random.default_rng(seed).bit_generator.random_raw(10_000)
    got = np.array([lib.mm_rng_next_uint64(ctypes.byref(r)) for _ in range(10_000)],
                   dtype=np.uint64)
    assert np.array_equal(got, want)


def test_next_double_is_generator_random(lib):
    r = _seeded(lib, 7)
    got = np.array([lib.mm_rng_next_double(ctypes.byref(r)) for _ in range(10_000)])
    assert np.array_equal(got, np.random.default_rng(7).random(10_000))


def _standard_normals(lib, seed: int, n: int) -> np.ndarray:
    r = _seeded(lib, seed)
    return np.array([lib.mm_rng_standard_normal(ctypes.byref(r)) for _ in range(n)])


def test_standard_normal_is_numpys_over_a_million_draws(lib):
    n = 1_000_000
    got = _standard_normals(lib, 0, n)
    assert np.array_equal(got, np.random.default_rng(0).standard_normal(n))
    counts, used = _paths(0, n)
    print(f"seed 0, {n} draws: {counts}")
    assert min(counts["tail"], counts["wedge_accepted"], counts["wedge_rejected"]) > 100
    assert sum(counts.values()) - counts["wedge_rejected"] == n
    # the walk accounts for every raw word the C draws took
    r = _seeded(lib, 0)
    for _ in range(n):
        lib.mm_rng_standard_normal(ctypes.byref(r))
    assert lib.mm_rng_next_uint64(ctypes.byref(r)) == \
        np.random.default_rng(0).bit_generator.random_raw(used + 1)[-1]


def test_standard_normal_is_numpys_for_20_more_seeds(lib):
    n = 100_000
    total = dict(fast=0, wedge_accepted=0, wedge_rejected=0, tail=0)
    for seed in SEEDS_NORMAL:
        got = _standard_normals(lib, seed, n)
        assert np.array_equal(got, np.random.default_rng(seed).standard_normal(n)), seed
        for k, v in _paths(seed, n)[0].items():
            total[k] += v
    print(f"{len(SEEDS_NORMAL)} seeds x {n} draws: {total}")
    assert total["tail"] > 100


@pytest.mark.parametrize("seed", [0, 3, 2**40 + 1])
def test_camera_noise_is_numpys_normal_in_c_order(lib, seed):
    frames, balls = 2000, 3
    r = _seeded(lib, seed)
    got = np.array([lib.mm_rng_normal(ctypes.byref(r), 0.0, STD_M)
                    for _ in range(frames * balls * 2)])
    want = np.random.default_rng(seed).normal(0.0, STD_M, size=(frames, balls, 2)).ravel()
    assert np.array_equal(got, want)
    # loc enters as numpy's loc + scale * z
    r = _seeded(lib, seed)
    got = np.array([lib.mm_rng_normal(ctypes.byref(r), 0.25, 2.0) for _ in range(1000)])
    assert np.array_equal(got, np.random.default_rng(seed).normal(0.25, 2.0, 1000))


def test_committed_tables_are_what_the_generator_computes():
    assert _generator().main(["--check"]) == 0
