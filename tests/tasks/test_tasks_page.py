"""docs/tasks.md runs as written: its python blocks, in order, in one namespace, and each
expression followed by a ``# value`` comment line evaluates to that value."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import matplotlib

PAGE = Path(__file__).resolve().parents[2] / "docs" / "tasks.md"


def test_the_task_models_page_runs_and_shows_what_it_computes():
    matplotlib.use("Agg")
    blocks = re.findall(r"```python\n(.*?)```", PAGE.read_text(), flags=re.S)
    assert len(blocks) == 3
    namespace: dict = {}
    shown = 0
    for block in blocks:
        lines = block.splitlines()
        for index, line in enumerate(lines):
            if line.startswith("# ") and index > 0:  # the value of the line above
                exec("\n".join(lines[: index - 1]), namespace)  # noqa: S102
                value = eval(lines[index - 1], namespace)  # noqa: S307
                assert value == ast.literal_eval(line[2:]), lines[index - 1]
                shown += 1
        exec(block, namespace)  # noqa: S102
    assert shown == 2
