"""Each of the README's Python examples runs on its own, as a newcomer would paste it."""

from __future__ import annotations

import re
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_python_examples_run():
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    assert len(blocks) >= 4
    for i, block in enumerate(blocks):
        try:
            exec(compile(block, f"README.md python block {i + 1}", "exec"), {})  # a fresh namespace each
        except Exception as err:  # name the block, not just the line
            raise AssertionError(f"README python block {i + 1} fails: {type(err).__name__}: {err}\n{block}") from err
