"""Mutation testing of the safety and physics core with cosmic-ray (``make mutation``).

For every target of ``tools/mutation.toml`` (a file, the functions in it to
mutate, the tests that guard them) this

1. copies ``src/``, ``tests/`` and ``docs/`` into a scratch tree (the worktree is never
   mutated, so an interrupted run leaves nothing behind);
2. lets ``cosmic-ray init`` enumerate the mutants of the file, then keeps
   only those inside the listed functions and made by the listed operators
   (the others are marked skipped in the session database);
3. runs ``cosmic-ray baseline`` (the tests must pass unmutated) and
   ``cosmic-ray exec``: each mutant is written to the file and the target's
   tests run with ``pytest -x -q -p no:cacheprovider`` under
   ``NUMBA_DISABLE_JIT=1`` (the @njit kernels run as the Python they are
   written in, so a mutant costs a test run, not a numba compile);
4. prints, over all targets, the mutants, killed, survived, timeouts and the
   kill ratio, and every survivor as a one-line diff; survivors listed in the
   ``equivalent`` table of the configuration (argued in docs/testing.md) are
   shown apart and counted in a second ratio.

Run ``python tools/mutation.py --python PY`` with a Python that has cosmic-ray
(``--python`` is the interpreter that runs the tests, with the project's
dependencies); ``--only NAME`` runs one target; ``--list`` only counts mutants.
"""

from __future__ import annotations

import argparse
import ast
import os
import re
import shutil
import subprocess
import sys
import time
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _functions(path: Path, names: list[str]) -> list[tuple[int, int]]:
    """Line ranges (first, last) of the named functions (``Class.method`` or ``func``)."""
    tree = ast.parse(path.read_text())
    found: dict[str, tuple[int, int]] = {}

    def visit(node: ast.AST, prefix: str) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.ClassDef)):
                name = prefix + child.name
                if isinstance(child, ast.FunctionDef):
                    # the body only: decorators and the signature are not mutated
                    found[name] = (child.body[0].lineno, child.end_lineno)
                visit(child, name + ".")

    visit(tree, "")
    missing = [n for n in names if n not in found]
    if missing:
        sys.exit(f"mutation: {path}: no function {', '.join(missing)}")
    return [found[n] for n in names]


def _run(cmd: list[str], cwd: Path, env: dict | None = None, quiet: bool = True) -> None:
    r = subprocess.run(cmd, cwd=cwd, env=env, capture_output=quiet, text=True)
    if r.returncode != 0:
        sys.exit(f"mutation: {' '.join(cmd)} failed:\n{r.stdout}\n{r.stderr}")


def _select(session: Path, ranges: list[tuple[int, int]], ops: re.Pattern,
            only_lines: re.Pattern | None, source: list[str]) -> int:
    """Mark skipped the mutants outside ``ranges``, of other operators, or on lines that
    ``only_lines`` does not match; the number kept."""
    from cosmic_ray.work_db import WorkDB, use_db
    from cosmic_ray.work_item import WorkerOutcome, WorkResult

    keep = 0
    with use_db(str(session), WorkDB.Mode.open) as db:
        drop = []
        for item in db.pending_work_items:
            mut = item.mutations[0]
            line = mut.start_pos[0]
            ok = (any(a <= line <= b for a, b in ranges) and ops.fullmatch(mut.operator_name)
                  and (only_lines is None or only_lines.search(source[line - 1])))
            if ok:
                keep += 1
            else:
                drop.append(item.job_id)
        if drop:
            db.set_multiple_results(drop, WorkResult(output="outside the scope",
                                                     worker_outcome=WorkerOutcome.SKIPPED))
    return keep


def _results(session: Path) -> list[tuple]:
    from cosmic_ray.work_db import WorkDB, use_db
    from cosmic_ray.work_item import WorkerOutcome

    out = []
    with use_db(str(session), WorkDB.Mode.open) as db:
        for item, res in db.completed_work_items:
            if res.worker_outcome == WorkerOutcome.SKIPPED:
                continue
            mut = item.mutations[0]
            out.append((mut, res))
    return out


def _one_line_diff(diff: str | None) -> str:
    if not diff:
        return "?"
    minus = [ln[1:].strip() for ln in diff.splitlines()
             if ln.startswith("-") and not ln.startswith("---")]
    plus = [ln[1:].strip() for ln in diff.splitlines()
            if ln.startswith("+") and not ln.startswith("+++")]
    return f"{' / '.join(minus)}  ->  {' / '.join(plus)}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(ROOT / "tools" / "mutation.toml"))
    ap.add_argument("--python", default=sys.executable,
                    help="interpreter that runs the tests (has the project's dependencies)")
    ap.add_argument("--work", default=str(ROOT / "build" / "mutation"))
    ap.add_argument("--only", action="append", help="run only this target (repeatable)")
    ap.add_argument("--list", action="store_true", help="count the mutants, run nothing")
    ap.add_argument("--report", action="store_true",
                    help="only report the last run's sessions (after editing `equivalent`)")
    args = ap.parse_args(argv)
    cfg = tomllib.loads(Path(args.config).read_text())
    ops = re.compile("|".join(f"(?:{o})" for o in cfg["operators"]))
    equivalent = cfg.get("equivalent", [])
    targets = [t for t in cfg["target"] if not args.only or t["name"] in args.only]
    if not targets:
        sys.exit(f"mutation: no target named {args.only}")
    cr = Path(sys.executable).with_name("cosmic-ray")
    work = Path(args.work)
    t0 = time.monotonic()
    rows, survivors = [], []
    # one scratch copy for all targets (cosmic-ray restores each file after its mutants)
    tree = work / "tree"
    if not args.report:
        shutil.rmtree(tree, ignore_errors=True)
        tree.mkdir(parents=True)
        for d in ("src", "tests", "docs"):  # docs: the protocol's tests read its examples
            shutil.copytree(ROOT / d, tree / d, ignore=shutil.ignore_patterns(
                "__pycache__", "*.nbi", "*.nbc", "api"))
        shutil.copy(ROOT / "pyproject.toml", tree / "pyproject.toml")
    for t in targets:
        module = t["file"]
        src = (tree / module).read_text().splitlines()
        ranges = _functions(tree / module, t["functions"])
        tests = " ".join(t["tests"])
        kexpr = f" -k '{t['k']}'" if t.get("k") else ""
        test_cmd = (f"{args.python} -m pytest -x -q -p no:cacheprovider {tests}{kexpr}")
        (tree / "cr.toml").write_text(
            "[cosmic-ray]\n"
            f"module-path = \"{module}\"\n"
            f"timeout = {float(t.get('timeout_s', cfg.get('timeout_s', 60)))}\n"
            "excluded-modules = []\n"
            f"test-command = \"{test_cmd}\"\n"
            "[cosmic-ray.distributor]\nname = \"local\"\n")
        env = dict(os.environ, NUMBA_DISABLE_JIT="1", PYTHONPATH=str(tree / "src"),
                   PYTHONDONTWRITEBYTECODE="1")
        session = work / f"{t['name']}.sqlite"
        ts = time.monotonic()
        if not args.report:
            session.unlink(missing_ok=True)
            _run([str(cr), "init", "cr.toml", str(session)], tree, env)
            only = re.compile(t["only_lines"]) if t.get("only_lines") else None
            n = _select(session, ranges, ops, only, src)
            print(f"{t['name']}: {n} mutants in {module} ({', '.join(t['functions'])})",
                  flush=True)
            if args.list:
                rows.append((t["name"], n, 0, 0, 0, 0.0))
                continue
            _run([str(cr), "baseline", "cr.toml"], tree, env)
            _run([str(cr), "exec", "cr.toml", str(session)], tree, env)
        res = _results(session)
        killed = survived = timeouts = 0
        for mut, r in res:
            if r.worker_outcome == "timeout":
                timeouts += 1
            elif r.is_killed:
                killed += 1
            else:
                survived += 1
                line = src[mut.start_pos[0] - 1].strip()
                eq = any(e["file"] == module and e["line"] in line and
                         re.fullmatch(e["operator"], mut.operator_name) for e in equivalent)
                survivors.append((module, mut.start_pos[0], mut.operator_name, mut.occurrence,
                                  _one_line_diff(r.diff), eq))
        rows.append((t["name"], len(res), killed, survived, timeouts, time.monotonic() - ts))
        print(f"  killed {killed}, survived {survived}, timeouts {timeouts} "
              f"in {time.monotonic() - ts:.0f} s", flush=True)
    if args.list:
        print(f"total: {sum(r[1] for r in rows)} mutants")
        return 0
    total = sum(r[1] for r in rows)
    dead = sum(r[2] + r[4] for r in rows)  # a timeout is a mutant the tests stopped
    n_eq = sum(1 for s in survivors if s[5])
    print("\ntarget                mutants  killed  survived  timeouts   time")
    for name, n, k, s, to, dt in rows:
        print(f"{name:<20} {n:>8} {k:>7} {s:>9} {to:>9} {dt:>6.0f} s")
    ratio = dead / total if total else 1.0
    print(f"\nkill ratio: {dead}/{total} = {100 * ratio:.1f} %"
          + (f"; {100 * (dead + n_eq) / total:.1f} % counting the {n_eq} argued equivalent"
             if n_eq else ""))
    for label, flag in (("survivors", False), ("survivors argued equivalent (docs/testing.md)",
                                               True)):
        rows_ = [s for s in survivors if s[5] == flag]
        if rows_:
            print(f"\n{label}:")
            for module, line, op, occ, diff, _ in rows_:
                print(f"  {module}:{line}  {op}#{occ}:  {diff}")
    print(f"\nwall time {time.monotonic() - t0:.0f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
