"""Every ```python block of the README runs, so the documented API cannot drift from the code."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from tests.test_docs import deprecations_as_errors

README = Path(__file__).resolve().parents[1] / "README.md"
_BLOCK = re.compile(r"^```python\n(.*?)^```", re.S | re.M)


def _python_blocks() -> list[str]:
    return _BLOCK.findall(README.read_text(encoding="utf-8"))


def test_readme_has_examples() -> None:
    assert len(_python_blocks()) >= 1, "README.md lost its runnable examples"


@pytest.mark.parametrize("index", range(len(_python_blocks())))
def test_readme_block_runs(index: int, tmp_path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    code = _python_blocks()[index]
    with deprecations_as_errors():  # the README shows today's API, not a deprecated name
        exec(compile(code, f"README.md[python block {index}]", "exec"), {"__name__": f"readme_block_{index}"})
