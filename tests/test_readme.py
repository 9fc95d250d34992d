"""The README's figures are what ``benchmarks/results.json`` holds, and nothing else.

``make bench`` measures every figure into that file and writes the README's
marked blocks from it (``benchmarks/readme.py``); these tests fail when the
committed README and the committed file disagree, when the file lacks what
says where the figures come from, or when a number stands in the measured
sections outside a generated block (a figure typed by hand).
"""

from __future__ import annotations

import importlib.util
import json
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results.json"
README = ROOT / "README.md"


def _readme_module():
    spec = importlib.util.spec_from_file_location("bench_readme", ROOT / "benchmarks" /
                                                  "readme.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def results() -> dict:
    return json.loads(RESULTS.read_text())


def test_results_say_when_where_and_with_what(results):
    assert re.fullmatch(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\dZ", results["date"])
    m = results["machine"]
    assert m["cpu"] and m["cores"] >= 1 and m["python"]
    for pkg in ("magman", "numpy", "scipy", "numba", "matplotlib"):
        assert results["versions"][pkg], pkg
    for name, entry in results["results"].items():
        assert entry["command"] and entry["date"], name


def test_readme_is_what_the_results_give(results):
    text = README.read_text()
    rendered = _readme_module().render(text, results)
    if rendered != text:
        diff = [f"- {a}\n+ {b}" for a, b in zip(text.splitlines(), rendered.splitlines(),
                                                 strict=False) if a != b]
        pytest.fail("README.md differs from what benchmarks/results.json gives (run `make "
                    "readme`, or `make bench` to measure):\n" + "\n".join(diff[:5]))


def test_every_block_is_filled_and_every_template_used(results):
    mod = _readme_module()
    text = README.read_text()
    names = [m["name"] for m in mod.MARKER.finditer(text)]
    assert sorted(names) == sorted(mod.TEMPLATES), "a block without a template or vice versa"
    assert "not measured" not in mod.render(text, results), \
        "an entry of the README is missing from benchmarks/results.json"


def test_no_figure_typed_by_hand_in_the_measured_sections():
    # Outside the generated blocks, the Benchmarks and Tests sections hold no numbers
    # (script names such as n_balls.py and options such as --n excepted).
    text = _readme_module().MARKER.sub("", README.read_text())
    for head in ("## Benchmarks", "## Tests"):
        start = text.index(head)
        end = text.find("\n## ", start + 3)
        section = text[start:end if end > 0 else None]
        prose = re.sub(r"`[^`]*`", "", section)
        assert not re.findall(r"(?<![A-Za-z_])\d", prose), \
            f"{head}: a number outside a generated block"
