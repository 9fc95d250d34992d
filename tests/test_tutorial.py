"""docs/tutorial.md works: its Python blocks run, in order, in one namespace."""

import re
from pathlib import Path

import matplotlib

import magman

TUTORIAL = Path(__file__).resolve().parents[1] / "docs" / "tutorial.md"


def python_blocks(text: str) -> list[str]:
    """The ```python fenced blocks of a Markdown text (```text blocks are shown, not run)."""
    return re.findall(r"^```python\n(.*?)^```$", text, flags=re.S | re.M)


def test_tutorial_blocks_run(tmp_path, monkeypatch):
    blocks = python_blocks(TUTORIAL.read_text())
    assert len(blocks) >= 7
    backend = matplotlib.get_backend()
    monkeypatch.chdir(tmp_path)
    namespace: dict = {"__name__": "tutorial"}
    try:
        for i, code in enumerate(blocks, 1):
            try:
                exec(compile(code, f"{TUTORIAL.name}, block {i}", "exec"), namespace)
            except Exception as exc:
                raise AssertionError(f"tutorial block {i} failed: {exc!r}\n{code}") from exc
    finally:
        magman.CONTROLLERS.unregister("spring_to_target")
    # what the blocks say they write is there, and the backend is the caller's still
    assert (tmp_path / "tutorial_out" / "time_series.pdf").is_file()
    assert (tmp_path / "tutorial_out" / "series.npz").is_file()
    assert matplotlib.get_backend() == backend
