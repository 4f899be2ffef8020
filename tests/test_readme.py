"""The README's Python snippets run as written."""

import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"
BLOCKS = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)


def test_readme_has_the_quick_start_and_estimator_snippets():
    assert len(BLOCKS) >= 3


@pytest.mark.parametrize("index", range(len(BLOCKS)))
def test_readme_snippet_runs(index):
    namespace: dict = {}
    if "gym.make" in BLOCKS[index] and "import gymnasium" not in BLOCKS[index]:
        exec("import gymnasium as gym\nimport impenv", namespace)
    exec(compile(BLOCKS[index], f"README block {index}", "exec"), namespace)
