"""An independent check of the bad-input contract: fresh bad inputs through the CLI.

The cases are not taken from :mod:`magman.schema` (that would check the schema
against itself): scenario files are the shipped ones with one entry spoiled by a
rule that reads only the TOML (a number as a string, millimetres for metres, a
negative length, a boolean, NaN, a table for a value, a value for a table, a
list for a value, a typo in a key, a wrong list length, a broken or binary
file), and command lines are the owned commands (``simulate``, ``demo``,
``surface design|export``, ``connector export``, ``figures model``) with one
option spoiled (not a number, non-finite, out of its domain, an output path
under a file, empty, or of the wrong kind, an unknown scenario name).

Every case must end with exit code 2, exactly one line on stderr that names the
option or key (``--thickness`` or ``thickness``) and shows the spoiled value,
no traceback, and nothing written into the output folder.  The cases are drawn from a seeded
generator (``--seed``), so that each seed gives new ones.

Usage::

    python benchmarks/bad_inputs.py [--n 200] [--seed 1] [--json]
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import math
import random
import re
import sys
import tempfile
import time
import tomllib
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

from magman.cli import main
from magman.scenario import SCENARIO_DIR

# -- scenario files ---------------------------------------------------------------------------


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(v)


def _toml(data: dict) -> str:
    return "".join(f"{k} = {_toml_value(v)}\n" for k, v in data.items())


def _leaves(d: dict, path: tuple[str, ...] = ()) -> list[tuple[tuple[str, ...], Any]]:
    out = []
    for k, v in d.items():
        if isinstance(v, dict):
            out.append(((*path, k), v))
            out.extend(_leaves(v, (*path, k)))
        else:
            out.append(((*path, k), v))
    return out


def _set(d: dict, path: tuple[str, ...], value: Any) -> None:
    for p in path[:-1]:
        d = d[p]
    d[path[-1]] = value


def _spoil(rng: random.Random, path: tuple[str, ...], v: Any) -> tuple[str, Any] | None:
    """(rule, a value that must be refused in place of ``v``), or None if no rule applies."""
    name = path[-1]
    rules: list[tuple[str, Callable[[], Any]]] = []
    if isinstance(v, dict):
        rules += [("value for a table", lambda: rng.choice([0, 1.5, "x", True, [1, 2]]))]
    elif isinstance(v, bool):
        rules += [("string for a boolean", lambda: rng.choice(["yes", "true", "1", "on"])),
                  ("number for a boolean", lambda: rng.choice([0, 1, 0.5]))]
    elif isinstance(v, (int, float)):
        rules += [("number as a string", lambda: str(v)),
                  ("word for a number", lambda: rng.choice(["x", "fast", "", "1,5"])),
                  ("boolean for a number", lambda: rng.choice([True, False])),
                  ("non-finite", lambda: rng.choice([math.nan, math.inf, -math.inf])),
                  ("table for a value", lambda: {"value": v}),
                  ("list for a value", lambda: [v, v])]
        if name.endswith("_m") and name not in ("tilt_azimuth_deg",):
            rules.append(("millimetres for metres", lambda: 1000.0 * max(abs(v), 0.001) * 1.7))
        if name.endswith(("_kg", "_hz", "radius_m", "_n")) or name in ("rows", "cols"):
            rules.append(("negative", lambda: -abs(v) - rng.choice([0.5, 1, 3])))
    elif isinstance(v, str):
        if name in ("name", "description"):
            rules += [("number for a name", lambda: rng.choice([5, 2.5, True]))]
        else:
            rules += [("unknown choice", lambda: v + rng.choice(["x", "_2", "s"])),
                      ("number for a choice", lambda: rng.choice([0, 1.0, False]))]
    elif isinstance(v, list):
        rules += [("string for a list", lambda: rng.choice(["x", "[1, 2]"])),
                  ("table for a list", lambda: {"a": 1})]
        if v and isinstance(v[0], list):
            rules += [("short pair", lambda: [[v[0][0]]]),
                      ("word in a pair", lambda: [[v[0][0], "x"]]),
                      ("millimetres for metres", lambda: [[x * 1000 + 30 for x in v[0]]])]
        elif v and isinstance(v[0], (int, float)):
            rules += [("word in a list", lambda: [*v[:-1], "x"]),
                      ("NaN in a list", lambda: [*v[:-1], math.nan])]
    if not rules:
        return None
    rule, make = rng.choice(rules)
    return rule, make()


def scenario_cases(rng: random.Random, n: int) -> list[dict[str, Any]]:
    """``n`` spoiled scenario files (contents, the key to be named, the rule)."""
    shipped = sorted(SCENARIO_DIR.glob("*.toml"))
    cases: list[dict[str, Any]] = []
    while len(cases) < n:
        f = rng.choice(shipped)
        data = tomllib.loads(f.read_text())
        r = rng.random()
        if r < 0.06:  # a typo in a key
            path, _ = rng.choice([x for x in _leaves(data) if len(x[0]) == 2])
            table = data[path[0]]
            typo = path[1][:-1] + "x" if not path[1].endswith("x") else path[1] + "x"
            table[typo] = table.pop(path[1])
            cases.append({"text": _toml(data), "needle": typo, "rule": "typo in a key",
                          "base": f.stem})
            continue
        if r < 0.09:
            text = f.read_text()
            cut = rng.randrange(10, len(text) // 2)
            bad = text[:cut] + "\n" + rng.choice(['= "', "[[", "a = = 1", "\x00"]) + "\n"
            cases.append({"text": bad, "needle": "s.toml", "rule": "broken TOML",
                          "base": f.stem})
            continue
        if r < 0.11:
            cases.append({"bytes": bytes(rng.randrange(256) for _ in range(64)) + b"\xff",
                          "needle": "s.toml", "rule": "binary file", "base": f.stem})
            continue
        path, v = rng.choice(_leaves(data))
        spoiled = _spoil(rng, path, v)
        if spoiled is None:
            continue
        rule, value = spoiled
        _set(data, path, value)
        cases.append({"text": _toml(data), "needle": ".".join(path), "rule": rule,
                      "base": f.stem, "value": value})
    return cases


# -- command lines ----------------------------------------------------------------------------

_NOT_NUMBERS = ["abc", "1,5", "", "0x", "--", "one"]
_NON_FINITE = ["nan", "inf", "-inf", "1e400"]


def cli_cases(rng: random.Random, n: int) -> list[dict[str, Any]]:
    """``n`` command lines with one spoiled option ({afile} and {tmp} filled in later)."""
    numeric = {
        ("surface", "design"): {"--alpha-max": [-5, 0, 90, 135], "--flat-radius": [-0.05, 0, 0.2],
                                "--build-radius": [-0.1, 0, 0.04], "--ball-radius": [-0.01, 0],
                                "--parabola-a": [-3, 0]},
        ("surface", "export"): {"--thickness": [-0.002, 0], "--chord-tol": [0, -1e-5, 1e-9, 0.01],
                                "--hole-diameter": [-0.008, 0, 0.2], "--samples": [0, 5, -3],
                                "--density": [-1240, 0], "--min-wall": [-0.001, 0],
                                "--base-radius": [-0.1]},
        ("connector", "export"): {"--link-length": [-0.03, 0], "--peg-diameter": [-0.008, 0, 0.01],
                                  "--peg-length": [-0.004, 0, 0.02],
                                  "--link-width": [-0.012, 0, 0.005], "--density": [-1, 0]},
        ("demo",): {"--seed": [-1, -100], "--duration": [0, -1, 1e9]},
        ("simulate", "{scenario}"): {"--seed": [-7], "--duration": [0, -0.5, 5e8]},
    }
    outputs = [
        (["surface", "design", "--plot"], ["{afile}/x.png", "{tmp}/x.txt", "", "{tmp}/"],
         "--plot"),
        (["surface", "export", "--out"], ["{afile}/b.stl", "{tmp}/b.obj", "", "{tmp}/d/"],
         "--out"),
        (["surface", "export", "--pictures"], ["{afile}", "{afile}/p", ""], "--pictures"),
        (["connector", "export", "--out"], ["{afile}/c.stl", "{tmp}/c.ply", ""], "--out"),
        (["connector", "export", "--pictures"], ["{afile}", "{afile}/q"], "--pictures"),
        (["figures", "model", "--out"], ["{afile}", "{afile}/f", ""], "--out"),
        (["demo", "--out"], ["{afile}", "{afile}/o", "", "  "], "--out"),
        (["simulate", "{scenario}", "--out"], ["{afile}", "{afile}/z", ""], "--out"),
    ]
    names = ["../../x", "/etc/passwd", "natural_oscilation", "NATURAL_OSCILLATION", "x.toml",
             "natural_oscillation.toml", "../scenarios/natural_oscillation", ".", ""]
    cases: list[dict[str, Any]] = []
    while len(cases) < n:
        r = rng.random()
        if r < 0.55:
            cmd = rng.choice(list(numeric))
            opt = rng.choice(list(numeric[cmd]))
            pick = rng.random()
            if pick < 0.3:
                val = rng.choice(_NOT_NUMBERS)
            elif pick < 0.5 and opt not in ("--seed", "--samples"):
                val = rng.choice(_NON_FINITE)
            elif pick < 0.6 and opt in ("--seed", "--samples"):
                val = rng.choice(["1.5", "1e3", "two"])
            else:
                val = repr(rng.choice(numeric[cmd][opt]))
            args = [*cmd, f"{opt}={val}", *_default_out(cmd)]
            needle = opt
        elif r < 0.85:
            base, vals, opt = rng.choice(outputs)
            val = rng.choice(vals)
            args = [*base, val]
            if opt != "--out":
                args += _default_out(tuple(base[:2]))
            needle = opt
        else:
            val = rng.choice(names)
            args = ["demo", val, "--out", "{tmp}/out"]
            needle = "scenario"
        cases.append({"args": args, "needle": needle, "value": val})
    return cases


def _default_out(cmd: tuple[str, ...]) -> list[str]:
    if cmd[0] in ("surface", "connector"):
        return ["--out", "{tmp}/out/part.stl"] if cmd[1] == "export" else []
    return ["--out", "{tmp}/out"]


# -- the contract -----------------------------------------------------------------------------

def _run(args: list[str]) -> tuple[int | None, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc: int | None = main(args)
        except SystemExit as exc:
            rc = int(exc.code or 0)
        except BaseException:  # noqa: BLE001 - an escaped exception breaks the contract
            traceback.print_exc()
            rc = None
    return rc, out.getvalue(), err.getvalue()


def _names(msg: str, needle: str) -> bool:
    if needle in msg:
        return True
    # An option may be named by its key: --alpha-max -> alpha_max (alpha_max_deg).
    return needle.startswith("--") and needle[2:].replace("-", "_") in msg


def _shows_value(msg: str, value: Any) -> bool:
    """Whether the message shows the spoiled value (or, for a list or table, a part of it)."""
    if isinstance(value, (list, dict)):
        parts = list(value.values()) if isinstance(value, dict) else value
        flat = [x for p in parts for x in (p if isinstance(p, list) else [p])]
        return any(_shows_value(msg, x) for x in flat) or not flat
    if isinstance(value, float) and math.isfinite(value):
        return any(t in msg for t in (repr(value), f"{value:g}", str(value)))
    if isinstance(value, float):
        return "nan" in msg or "inf" in msg
    if isinstance(value, str):
        if not value:
            return "''" in msg or '""' in msg
        try:  # a number given as text may be shown as a number (1e9 -> 1e+09)
            v = float(value)
            if math.isfinite(v) and _shows_value(msg, v):
                return True
        except ValueError:
            pass
        return repr(value) in msg or value in msg
    return str(value) in msg


def check(case: dict[str, Any], tmp: Path) -> list[str]:
    """The contract's broken clauses for one case (empty: it holds)."""
    afile = tmp / "afile"
    afile.write_text("x")
    subs = {}
    if "args" in case:
        subs = {"afile": str(afile), "tmp": str(tmp),
                "scenario": str(SCENARIO_DIR / "natural_oscillation.toml")}
        args = [re.sub(r"\{(\w+)\}", lambda m: subs[m.group(1)], a) for a in case["args"]]
    else:
        f = tmp / "s.toml"
        if "bytes" in case:
            f.write_bytes(case["bytes"])
        else:
            f.write_text(case["text"])
        args = ["simulate", str(f), "--out", str(tmp / "out"), "--no-plots"]
    t0 = time.perf_counter()
    rc, _, err = _run(args)
    broken = []
    if rc != 2:
        broken.append(f"exit code {rc}")
    lines = err.strip().splitlines()
    if len(lines) != 1:
        broken.append(f"{len(lines)} lines on stderr")
    if "Traceback" in err:
        broken.append("traceback")
    if lines and not _names(lines[-1], case["needle"]):
        broken.append(f"does not name {case['needle']!r}")
    value = case.get("value")
    if isinstance(value, str) and "args" in case:
        value = re.sub(r"\{(\w+)\}", lambda m: subs[m.group(1)], value)
    if lines and "value" in case and not _shows_value(lines[-1], value):
        broken.append(f"does not show the value {value!r}")
    left = sorted(str(p.relative_to(tmp)) for p in tmp.rglob("*")
                  if p.name not in ("afile", "s.toml"))
    if left:
        broken.append(f"wrote {left}")
    case["seconds"] = time.perf_counter() - t0
    case["stderr"] = lines[-1] if lines else ""
    case["argv"] = args if "args" in case else ["simulate", "FILE"]
    return broken


def run(n: int, seed: int) -> dict[str, Any]:
    """Draw ``n`` cases (about half scenario files, half command lines) and check each."""
    rng = random.Random(seed)
    cases = scenario_cases(rng, n // 2) + cli_cases(rng, n - n // 2)
    failures = []
    times = []
    t0 = time.perf_counter()
    for i, case in enumerate(cases):
        with tempfile.TemporaryDirectory() as tmp:
            broken = check(case, Path(tmp))
        times.append((case["seconds"], " ".join(case["argv"])))
        if broken:
            failures.append({"case": i, "rule": case.get("rule", "option"),
                             "needle": case["needle"], "argv": case["argv"],
                             "value": repr(case.get("value")), "broken": broken,
                             "stderr": case["stderr"][:300]})
    return {"n_cases": len(cases), "seed": seed, "n_scenario_files": n // 2,
            "n_command_lines": n - n // 2, "n_broken": len(failures),
            "wall_s": time.perf_counter() - t0,
            "slowest": [{"seconds": t, "argv": a} for t, a in sorted(times, reverse=True)[:3]],
            "failures": failures}


def main_(argv: list[str] | None = None) -> int:
    """Run the check; print a summary (or ``--json``); exit 1 if any case broke the contract."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=200, help="number of cases (default 200)")
    ap.add_argument("--seed", type=int, default=1, help="seed of the case generator")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    a = ap.parse_args(argv)
    res = run(a.n, a.seed)
    if a.json:
        print(json.dumps(res))
    else:
        print(f"{res['n_cases']} bad inputs ({res['n_scenario_files']} scenario files, "
              f"{res['n_command_lines']} command lines), seed {res['seed']}: "
              f"{res['n_broken']} broke the contract ({res['wall_s']:.1f} s)")
        for t in res["slowest"]:
            print(f"  slowest: {t['seconds']:.2f} s  {t['argv'][:150]}")
        for f in res["failures"]:
            print(f"  case {f['case']} [{f['rule']}] {f['needle']}: {', '.join(f['broken'])}"
                  f" | {f['stderr'][:160]}")
    return 1 if res["n_broken"] else 0


if __name__ == "__main__":
    sys.exit(main_())
