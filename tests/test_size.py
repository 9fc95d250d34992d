"""Size limits of the package's code (issue 21): short parameter lists, modules of one concept.

* no function or method of ``src/magman`` takes more than :data:`MAX_PARAMS`
  parameters (``self`` / ``cls`` not counted; ``*args`` and ``**kwargs`` count
  one each): parameters that belong together travel as one argument -- a tuple
  of arrays for a compiled kernel (numba passes it at no cost), a frozen
  dataclass for Python code;
* no module is longer than :data:`MAX_LINES` lines (as ``wc -l`` counts them):
  a longer one holds more than one concept and is split by concept.
"""

from __future__ import annotations

import ast
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src" / "magman"
MAX_PARAMS = 10
MAX_LINES = 800


def parameter_count(args: ast.arguments) -> int:
    """Parameters of a signature: self/cls not counted, *args and **kwargs one each."""
    names = [a.arg for a in args.posonlyargs + args.args + args.kwonlyargs]
    n = len(names) - (1 if names and names[0] in ("self", "cls") else 0)
    return n + (args.vararg is not None) + (args.kwarg is not None)


def long_signatures(source: str, where: str) -> list[str]:
    """``where:line name (n parameters)`` for every function of ``source`` over the limit."""
    out = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
            n = parameter_count(node.args)
            if n > MAX_PARAMS:
                name = getattr(node, "name", "<lambda>")
                out.append(f"{where}:{node.lineno} {name} ({n} parameters)")
    return out


def modules() -> list[tuple[str, str]]:
    return [(str(p.relative_to(SRC.parent)), p.read_text(encoding="utf-8"))
            for p in sorted(SRC.rglob("*.py"))]


def test_no_function_takes_more_than_ten_parameters():
    bad = [s for where, text in modules() for s in long_signatures(text, where)]
    assert not bad, (f"{len(bad)} function(s) take more than {MAX_PARAMS} parameters; group "
                     "those that belong together (a tuple for a numba kernel, a frozen "
                     "dataclass otherwise):\n  " + "\n  ".join(bad))


def test_no_module_is_longer_than_800_lines():
    bad = [f"{where} ({text.count(chr(10))} lines)" for where, text in modules()
           if text.count("\n") > MAX_LINES]
    assert not bad, (f"{len(bad)} module(s) over {MAX_LINES} lines; split them by concept:\n  "
                     + "\n  ".join(bad))


def test_the_walk_counts_what_the_limit_means():
    # The counting rule on hand-made signatures, and that the walk reaches the package.
    src = ("def f(a, b, c, d, e, f, g, h, i, j): pass\n"              # 10: allowed
           "def g(a, b, c, d, e, f, g, h, i, *args, **kw): pass\n"   # 11
           "class C:\n"
           "    def m(self, a, b, c, d, e, f, g, h, i, j): pass\n"   # 10 + self: allowed
           "    def k(self, a, b, c, d, e, f, g, h, i, j, *, x=1): pass\n"  # 11
           "h = lambda a, b, c, d, e, f, g, h, i, j, k: 0\n")        # 11
    assert [s.split(" ", 1)[1] for s in long_signatures(src, "x.py")] == [
        "g (11 parameters)", "k (11 parameters)", "<lambda> (11 parameters)"]
    names = {where for where, _ in modules()}
    assert {"magman/dynamics/rolling.py", "magman/vision/detectors/tracking.py"} <= names
