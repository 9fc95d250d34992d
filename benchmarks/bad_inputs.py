"""An independent check of the bad-input contract: fresh bad inputs through the CLI.

The cases are not taken from :mod:`magman.schema` (that would check the schema
against itself): scenario files are the shipped ones with one entry spoiled by a
rule that reads only the TOML (a number as a string, millimetres for metres, a
negative length, a boolean, NaN, a table for a value, a value for a table, a
list for a value, a typo in a key, a wrong list length, a broken or binary
file, an odd number of coil rows or columns), sweep specs are the shipped ones
(``docs/sweeps/*.toml``) spoiled the same way (a typo in a metric name, in
``success.metric``, in a ``marks`` key or in a swept key, an emptied ``[grid]``,
a word among the grid values, swapped uniform bounds, an unknown top-level key),
and command lines are the owned commands (``simulate``, ``demo``, ``surface
design|export``, ``connector export``, ``figures model``, ``vision calibrate |
detect | render``, ``run --twin``) with one option spoiled (not a number,
non-finite, out of its domain, millimetres for metres, an output path under a
file or where no folder can be made, empty, or of the wrong kind, an unknown
scenario name, an option without the one it goes with, a malformed image size or
URL, marker rows in another order than the stated one).

Every case must end with exit code 2, exactly one line on stderr that names the
option or key as the user typed it (``--thickness``, not ``thickness_m``) and
shows the spoiled value, no traceback, and nothing written into the output
folder.  The cases are drawn from a seeded generator (``--seed``), so that each
seed gives new ones.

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
        if name in ("rows", "cols"):  # the platform is built of 2 x 2 modules
            rules += [("odd array", lambda: rng.choice([1, 3, 5, 7, 9]))] * 3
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
        if r < 0.16:  # an array no set of 2 x 2 modules makes
            key = rng.choice(["rows", "cols"])
            odd = rng.choice([1, 3, 5, 7, 9, 11])
            data.setdefault("coils", {})[key] = odd
            cases.append({"text": _toml(data), "needle": f"coils.{key}", "rule": "odd array",
                          "base": f.stem, "value": odd})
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


# -- sweep specs ------------------------------------------------------------------------------

SWEEP_DIR = Path(__file__).resolve().parents[1] / "docs" / "sweeps"


def _typo(rng: random.Random, word: str) -> str:
    i = rng.randrange(len(word))
    return rng.choice([word[:i] + word[i + 1:], word[:i] + "x" + word[i:], word + "s"])


def _sweep_toml(data: dict) -> str:
    def val(v: Any) -> str:
        if isinstance(v, dict):
            return "{" + ", ".join(f"{json.dumps(k)} = {val(x)}" for k, x in v.items()) + "}"
        return _toml_value(v)

    lines = [f"{k} = {val(v)}" for k, v in data.items() if k not in ("grid", "random")]
    for table in ("grid", "random"):
        if table in data:
            lines.append(f"[{table}]")
            lines += [f"{json.dumps(k)} = {val(v)}" for k, v in data[table].items()]
    return "\n".join(lines) + "\n"


def sweep_cases(rng: random.Random, n: int) -> list[dict[str, Any]]:
    """``n`` shipped sweep specs with one entry spoiled (the TOML alone decides the rule)."""
    shipped = sorted(SWEEP_DIR.glob("*.toml"))
    cases: list[dict[str, Any]] = []
    while len(cases) < n:
        f = rng.choice(shipped)
        data = tomllib.loads(f.read_text())
        data["duration_s"] = 0.3
        rule = rng.choice(["metric", "success", "marks", "empty grid", "grid key", "grid word",
                           "uniform order", "top key", "grid not a list"])
        grid = data.get("grid", {})
        rnd = {k: v for k, v in data.get("random", {}).items() if isinstance(v, dict)}
        if rule == "metric":
            i = rng.randrange(len(data["metrics"]))
            bad = _typo(rng, data["metrics"][i])
            data["metrics"][i] = bad
            needle, value = "metrics", bad
        elif rule == "success" and "success" in data:
            bad = _typo(rng, data["success"]["metric"])
            data["success"]["metric"] = bad
            needle, value = "success.metric", bad
        elif rule == "marks" and data.get("marks"):
            k = rng.choice(sorted(data["marks"]))
            bad = _typo(rng, k)
            data["marks"][bad] = data["marks"].pop(k)
            needle, value = "marks", bad
        elif rule == "empty grid" and grid:
            data["grid"] = {}
            needle, value = "grid", "[grid]"
        elif rule == "grid key" and grid:
            k = rng.choice(sorted(grid))
            bad = _typo(rng, k)
            grid[bad] = grid.pop(k)
            data.pop("marks", None)
            needle, value = bad, bad
        elif rule == "grid word" and grid:
            k = rng.choice(sorted(grid))
            word = rng.choice(["x", "0,1", "fast", ""])
            grid[k] = [*grid[k][:-1], word]
            needle, value = k, word
        elif rule == "uniform order" and any("uniform" in v for v in rnd.values()):
            k = rng.choice(sorted(k for k, v in rnd.items() if "uniform" in v))
            a, b = rnd[k]["uniform"]
            data["random"][k] = {"uniform": [b, a]}
            needle, value = k, b
        elif rule == "top key":
            k = rng.choice(sorted(data))
            bad = _typo(rng, k)
            data[bad] = data.pop(k)
            needle, value = bad, bad
        elif rule == "grid not a list" and grid:
            k = rng.choice(sorted(grid))
            grid[k] = grid[k][0]
            needle, value = k, grid[k]
        else:
            continue
        cases.append({"spec": _sweep_toml(data), "needle": needle, "rule": f"sweep {rule}",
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
    # options the run would have ignored, malformed sizes and URLs, mm for m, marker order
    ignored = [
        (["vision", "calibrate", "--synthetic", "--out", "{tmp}/c.json", "--image-size"],
         ["0x0", "abc", "640", "-1x480", "640x0", "x", "640x480x3", "1e3x480", "640x480"],
         "--image-size"),
        (["vision", "calibrate", "--points", "{markers}", "--camera-matrix", "{k}", "--out",
          "{tmp}/c.json", "--image-size"], ["0x0", "abc", "0x480", "640x", ""], "--image-size"),
        (["demo", "--out", "{tmp}/out", "--speed"], ["2", "0.5", "10"], "--speed"),
        (["simulate", "{scenario}", "--out", "{tmp}/out", "--speed"], ["3", "1"], "--speed"),
        (["surface", "export", "--out", "{tmp}/out/b.stl", "--pictures"],
         ["/proc/nope", "/proc/nope/deeper", "/proc/1/x"], "--pictures"),
        (["connector", "export", "--out", "{tmp}/out/c.stl", "--pictures"],
         ["/proc/nope", "/proc/nope/q"], "--pictures"),
        (["run", "natural_oscillation", "--duration", "1", "--twin"],
         ["[::1:7700", "[::1", "localhost", "127.0.0.1:", "127.0.0.1:x"], "--twin"),
        (["vision", "detect", "{tmp}", "--calibration", "{afile}", "--ball-radius"],
         ["15", "10", "20", "0.0001", "50"], "--ball-radius"),
        (["vision", "render", "--out", "{tmp}/out", "--ball-radius"], ["15", "12.5", "0.0002"],
         "--ball-radius"),
        (["vision", "calibrate", "--synthetic", "--out", "{tmp}/c.json", "--ball-radius"],
         ["15", "10"], "--ball-radius"),
    ]
    orders = ["column-major", "turned 90 deg", "turned 180 deg", "shuffled", "two swapped",
              "upside down"]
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
        elif r < 0.6:
            base, vals, opt = rng.choice(ignored)
            val = rng.choice(vals)
            args = [*base, val]
            needle = opt
        elif r < 0.65:
            order = rng.choice(orders)
            args = ["vision", "calibrate", "--points", "{markers}", "--camera-matrix", "{k}",
                    "--out", "{tmp}/out/c.json"]
            cases.append({"args": args, "needle": "--points", "value": "{markers}",
                          "markers_order": order, "rule": f"marker rows {order}"})
            continue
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


# The simulated overhead camera (PinholeCamera.overhead(): 0.4 m above the board, f = 834.8 px,
# 640 x 480) written out here, and the 16 coil markers on its 25 mm grid, so that the marker
# rows do not come from the code under test.
_F, _CX, _CY, _Z = 0.5 * 480 * 0.40 / 0.115, 319.5, 239.5, 0.40
_K = f"{_F},{_F},{_CX},{_CY}"


def _marker_rows(order: str) -> str:
    """The 16 coil markers as plain u,v rows, in the stated order or another one."""
    pitch = 0.025
    pts = []
    for r in range(4):
        for c in range(4):
            x, y = (c - 1.5) * pitch, (r - 1.5) * pitch
            pts.append((_CX + _F * x / _Z, _CY - _F * y / _Z))  # +x right, +y up in the image
    idx = [[4 * r + c for c in range(4)] for r in range(4)]
    perm = {"row-major": [i for row in idx for i in row],
            "column-major": [idx[r][c] for c in range(4) for r in range(4)],
            "turned 90 deg": [idx[r][c] for c in range(4) for r in range(3, -1, -1)],
            "turned 180 deg": list(range(15, -1, -1)),
            "shuffled": random.Random(len(order)).sample(range(16), 16),
            "two swapped": [1, 0, *range(2, 16)],
            "upside down": [i for row in idx[::-1] for i in row]}[order]
    return "".join(f"{pts[i][0]:.3f},{pts[i][1]:.3f}\n" for i in perm)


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
    # As the user typed it: --thickness, not thickness_m or fabrication.thickness_m.
    return needle in msg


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
                "scenario": str(SCENARIO_DIR / "natural_oscillation.toml"),
                "markers": str(tmp / "markers.csv"), "k": _K}
        (tmp / "markers.csv").write_text(_marker_rows(case.get("markers_order", "row-major")))
        args = [re.sub(r"\{(\w+)\}", lambda m: subs[m.group(1)], a) for a in case["args"]]
    elif "spec" in case:
        f = tmp / "spec.toml"
        f.write_text(case["spec"])
        args = ["sweep", str(f), "--out", str(tmp / "out"), "--scheduler", "local"]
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
                  if p.name not in ("afile", "s.toml", "spec.toml", "markers.csv"))
    if left:
        broken.append(f"wrote {left}")
    case["seconds"] = time.perf_counter() - t0
    case["stderr"] = lines[-1] if lines else ""
    case["argv"] = args if "args" in case else (["sweep", "SPEC"] if "spec" in case
                                                else ["simulate", "FILE"])
    return broken


def run(n: int, seed: int) -> dict[str, Any]:
    """Draw ``n`` cases (about half scenario files, half command lines) and check each."""
    rng = random.Random(seed)
    n_sweep = n // 8
    cases = scenario_cases(rng, n // 2 - n_sweep) + sweep_cases(rng, n_sweep) + \
        cli_cases(rng, n - n // 2)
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
    return {"n_cases": len(cases), "seed": seed, "n_scenario_files": n // 2 - n_sweep,
            "n_sweep_specs": n_sweep, "n_command_lines": n - n // 2,
            "n_broken": len(failures),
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
              f"{res['n_sweep_specs']} sweep specs, "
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
