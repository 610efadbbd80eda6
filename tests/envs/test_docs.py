"""The usage example of docs/envs.md runs as it stands."""

from __future__ import annotations

import re
from pathlib import Path

DOC = Path(__file__).resolve().parents[2] / "docs" / "envs.md"


def test_the_documented_example_runs() -> None:
    blocks = re.findall(r"```python\n(.*?)```", DOC.read_text(), flags=re.DOTALL)
    assert blocks, f"no python example in {DOC}"
    namespace: dict[str, object] = {"__name__": "docs_envs_example"}
    for code in blocks:
        exec(compile(code, str(DOC), "exec"), namespace)
    assert namespace["steps"] == 625  # one episode of the single environment
    assert 0.0 <= float(namespace["total"]) / 625 <= 1.0  # type: ignore[arg-type]
    assert namespace["robots"].agents == []  # type: ignore[attr-defined]
