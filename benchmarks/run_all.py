"""Every figure of the README, measured in one run: ``make bench``.

Runs each benchmark script of this folder with ``--json`` (one at a time, so that
none disturbs another), the default test suite, and optionally a fresh clone's
``bash .ci/run``; writes ``benchmarks/results.json`` with the date, the machine
(CPU, cores, memory, load), the package versions and each script's JSON as it
printed it.  ``benchmarks/readme.py`` then writes the README's tables from that
file alone, and ``tests/test_readme.py`` fails when the two disagree.

``--only a,b`` re-measures some entries and keeps the others from the existing
file (their own dates stay with them).  Example::

    python benchmarks/run_all.py --out benchmarks/results.json --only closed_loop,startup
"""

from __future__ import annotations

import argparse
import datetime as dt
import importlib.metadata
import json
import os
import platform
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import readme  # noqa: E402  (this folder's README writer)

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent

# id -> the script and its arguments (the README quotes these commands).  Order: the
# throughput-bound first, the timing-sensitive and real-time ones last, on a settled machine.
BENCHMARKS: dict[str, list[str]] = {
    "bad_inputs": ["bad_inputs.py", "--n", "200"],
    "two_balls": ["two_balls.py", "--seeds", "20"],
    "n_balls_4x4": ["n_balls.py", "--balls", "3", "--seeds", "20"],
    "n_balls_8x8": ["n_balls.py", "--balls", "3", "--seeds", "20", "--bowl", "8x8"],
    "vision": ["vision.py"],
    "allocation": ["allocation.py"],
    "rolling": ["rolling.py"],
    "closed_loop": ["closed_loop.py"],
    "startup": ["startup.py"],
    "batched": ["batched.py"],
    "structures": ["structures.py"],
    "c_peer": ["c_peer.py"],
    "compile": ["compile.py"],
    "vector_env": ["vector_env.py"],
    "soak": ["soak.py"],
    "firmware": ["firmware.py"],
    "hil": ["hil.py"],
    "view_overhead": ["view_overhead.py"],
    "startup_stalls": ["startup_stalls.py", "--runs", "30"],
    "identify": ["identify.py"],
}
EXTRA = ("tests", "fresh_demo", "fresh_clone")
"""Not scripts: the default suite in this environment, a fresh clone's first and second
``make demo`` (no pip cache: everything downloaded, as on a new machine), and a fresh
clone's ``bash .ci/run``."""

PACKAGES = ("numpy", "scipy", "matplotlib", "numba", "llvmlite", "opencv-python-headless",
            "trimesh", "manifold3d", "mcap", "pyarrow", "gymnasium", "dask", "distributed",
            "mujoco", "pytest", "hypothesis", "playwright")


def machine() -> dict:
    """What the figures were measured on."""
    cpu = platform.processor() or "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    mem = None
    try:
        kb = int(re.search(r"MemTotal:\s+(\d+)", Path("/proc/meminfo").read_text())[1])
        mem = round(kb / 2**20, 1)
    except (OSError, TypeError):
        pass
    return {"cpu": cpu, "cores": os.cpu_count(), "memory_gib": mem,
            "python": platform.python_version(), "platform": platform.platform(),
            "load_1min_at_start": round(os.getloadavg()[0], 2)}


def versions() -> dict:
    out = {}
    for p in ("magman", *PACKAGES):
        try:
            out[p] = importlib.metadata.version(p)
        except importlib.metadata.PackageNotFoundError:
            out[p] = None
    return out


def _run(cmd: list[str], cwd: Path, timeout_s: float) -> tuple[int, str, str, float]:
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        out, err = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
        return -9, out, err + f"\ntimed out after {timeout_s:.0f} s", time.perf_counter() - t0
    return proc.returncode, out, err, time.perf_counter() - t0


def run_benchmark(name: str, timeout_s: float) -> dict:
    args = BENCHMARKS[name]
    cmd = [sys.executable, str(HERE / args[0]), *args[1:], "--json"]
    rc, out, err, wall = _run(cmd, ROOT, timeout_s)
    entry = {"command": "python benchmarks/" + " ".join(args) + " --json",
             "date": _now(), "wall_s": round(wall, 1), "exit_code": rc}
    try:
        entry["result"] = json.loads(out.strip().splitlines()[-1]) if out.strip() else None
    except (json.JSONDecodeError, IndexError):
        entry["result"] = None
    if rc != 0 or entry["result"] is None:
        entry["error"] = (err.strip().splitlines() or ["no output"])[-1]
    return entry


_SUMMARY = re.compile(r"(\d+) (passed|failed|skipped|deselected|errors?|xfailed|xpassed)")


def _counts(out: str) -> dict:
    """The counts of ``tools/run_tests.py``'s summary line: the last line that has them.

    Not simply the last line: a fresh clone's ``.ci/run`` once ended its output with
    another line, and its counts were read as zeros.
    """
    for line in reversed(out.strip().splitlines()):
        if "passed" in line and "(both runs;" in line:
            return {k if not k.startswith("error") else "errors": int(n)
                    for n, k in _SUMMARY.findall(line)}
    return {}


IN_PROGRESS = "tests/test_readme.py::test_every_block_is_filled_and_every_template_used"
"""The one test a bench in progress cannot pass (its own later entries are not measured
yet): deselected in the suite runs the bench times, and only there."""


def run_tests(timeout_s: float) -> dict:
    """The default suite in this environment, as ``make test`` runs it: counts and wall time."""
    cmd = [sys.executable, "tools/run_tests.py", "-p", "no:cacheprovider",
           "--deselect", IN_PROGRESS]
    rc, out, err, wall = _run(cmd, ROOT, timeout_s)
    counts = _counts(out)
    failures = [ln for ln in out.splitlines() if ln.startswith(("FAILED", "ERROR"))]
    return {"command": "make test", "date": _now(), "wall_s": round(wall, 1), "exit_code": rc,
            "failures": failures[:20],
            "result": {"passed": counts.get("passed", 0), "failed": counts.get("failed", 0),
                       "skipped": counts.get("skipped", 0),
                       "deselected_slow": counts.get("deselected", 0),
                       "suite_wall_s": round(wall, 1)}}


def run_fresh_clone(timeout_s: float, results: Path, readme_path: str) -> dict:
    """``git clone`` of this checkout's HEAD and ``bash .ci/run`` in it (install included),
    with the results file and README as they stand in this bench."""
    with tempfile.TemporaryDirectory() as tmp:
        dest = Path(tmp) / "magman"
        subprocess.run(["git", "clone", "-q", str(ROOT), str(dest)], check=True)
        if results.exists():
            shutil.copy(results, dest / "benchmarks" / "results.json")
        if readme_path:
            shutil.copy(readme_path, dest / "README.md")
        env = {k: v for k, v in os.environ.items() if not k.startswith("VIRTUAL_ENV")}
        env["PYTEST_ADDOPTS"] = f"--deselect {IN_PROGRESS}"
        t0 = time.perf_counter()
        proc = subprocess.run(["bash", ".ci/run"], cwd=dest, capture_output=True, text=True,
                              timeout=timeout_s, env=env)
        wall = time.perf_counter() - t0
        t1 = time.perf_counter()
        demo = subprocess.run(["make", "demo"], cwd=dest, capture_output=True, text=True,
                              timeout=timeout_s, env=env)
        demo_wall = time.perf_counter() - t1
    counts = _counts(proc.stdout)
    failures = [ln for ln in proc.stdout.splitlines() if ln.startswith(("FAILED", "ERROR"))]
    return {"command": "git clone … && bash .ci/run", "date": _now(), "failures": failures[:20],
            "tail": proc.stdout.strip().splitlines()[-3:] + proc.stderr.strip().splitlines()[-3:],
            "wall_s": round(wall, 1), "exit_code": proc.returncode,
            "result": {"ci_wall_s": round(wall, 1), "passed": counts.get("passed", 0),
                       "failed": counts.get("failed", 0), "skipped": counts.get("skipped", 0),
                       "deselected_slow": counts.get("deselected", 0),
                       "demo_after_ci_wall_s": round(demo_wall, 1),
                       "demo_exit_code": demo.returncode}}


def run_fresh_demo(timeout_s: float) -> dict:
    """``git clone`` of HEAD, then ``make demo``: the first installs (without pip's cache, so
    every package is downloaded), compiles the tick-by-tick loop's kernels and starts the
    one-kernel loop's compile in the background (magman.loop_cache); a second demo at once
    (tick by tick, beside that compile); then, once the kernel is marked ready, three more
    (the median is the second demo of the README: what every later run takes)."""
    walls, rcs = [], []
    with tempfile.TemporaryDirectory() as tmp:
        dest = Path(tmp) / "magman"
        subprocess.run(["git", "clone", "-q", str(ROOT), str(dest)], check=True)
        env = {k: v for k, v in os.environ.items() if not k.startswith("VIRTUAL_ENV")}
        env["PIP_NO_CACHE_DIR"] = "1"
        env["XDG_CACHE_HOME"] = str(Path(tmp) / "cache")  # a new user's caches

        def demo() -> None:
            t0 = time.perf_counter()
            proc = subprocess.run(["make", "demo"], cwd=dest, capture_output=True, text=True,
                                  timeout=timeout_s, env=env)
            walls.append(time.perf_counter() - t0)
            rcs.append(proc.returncode)

        demo()
        first_end = time.perf_counter()
        demo()
        probe = [str(dest / ".venv" / "bin" / "python"), "-c",
                 "from magman.loop_cache import ready; print(ready())"]
        ready_after = None
        while time.perf_counter() - first_end < timeout_s:
            out = subprocess.run(probe, capture_output=True, text=True, env=env, cwd=dest)
            if out.stdout.strip() == "True":
                ready_after = time.perf_counter() - first_end
                break
            time.sleep(2.0)
        for _ in range(3):
            demo()
    later = sorted(walls[2:])
    return {"command": "git clone … && make demo (x5)", "date": _now(),
            "wall_s": round(sum(walls), 1), "exit_code": max(rcs, key=abs),
            "result": {"first_wall_s": round(walls[0], 1),
                       "second_at_once_wall_s": round(walls[1], 2),
                       "fast_loop_ready_after_first_s": None if ready_after is None
                       else round(ready_after, 0),
                       "second_wall_s": round(later[len(later) // 2], 2) if later else None,
                       "later_walls_s": [round(w, 2) for w in walls[2:]]}}


def _now() -> str:
    return dt.datetime.now(dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=str(HERE / "results.json"), help="results file")
    ap.add_argument("--only", default="", help="comma-separated ids to (re-)measure; the "
                    f"others are kept. ids: {', '.join([*BENCHMARKS, *EXTRA])}")
    ap.add_argument("--skip", default="", help="comma-separated ids not to measure")
    ap.add_argument("--readme", default=str(ROOT / "README.md"),
                    help="README to regenerate from the results after each entry ('' for none)")
    ap.add_argument("--timeout", type=float, default=1800.0, help="per entry [s]")
    args = ap.parse_args(argv)
    ids = [*BENCHMARKS, *EXTRA]
    only = [s for s in args.only.split(",") if s]
    skip = {s for s in args.skip.split(",") if s}
    for s in [*only, *skip]:
        if s not in ids:
            print(f"--only/--skip: unknown id {s!r} (ids: {', '.join(ids)})", file=sys.stderr)
            return 2
    todo = [i for i in (only or ids) if i not in skip]
    out = Path(args.out)
    old = json.loads(out.read_text()) if out.exists() else {}
    results = dict(old.get("results", {}))
    report = {"schema": 1, "date": _now(), "machine": machine(), "versions": versions()}
    t_all = time.perf_counter()
    for i, name in enumerate(todo, 1):
        print(f"[{i}/{len(todo)}] {name} (after {time.perf_counter() - t_all:.0f} s) ...",
              file=sys.stderr, flush=True)
        if name == "tests":
            entry = run_tests(args.timeout)
        elif name == "fresh_demo":
            entry = run_fresh_demo(args.timeout)
        elif name == "fresh_clone":
            entry = run_fresh_clone(args.timeout, out, args.readme)
        else:
            entry = run_benchmark(name, args.timeout)
        results[name] = entry
        print(f"    {name}: exit {entry['exit_code']}, {entry['wall_s']:.0f} s"
              + (f" ({entry['error']})" if "error" in entry else ""), file=sys.stderr,
              flush=True)
        report["results"] = {k: results[k] for k in ids if k in results}
        tmp = out.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(report, indent=1, sort_keys=False) + "\n")
        tmp.replace(out)  # a reader never sees half a file
        if args.readme:  # the README follows the file after every entry, so they never disagree
            readme.main([str(out), args.readme])
    failed = [k for k in todo if results[k]["exit_code"] != 0]
    print(f"wrote {out} in {time.perf_counter() - t_all:.0f} s"
          + (f"; failed: {', '.join(failed)}" if failed else ""), file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
