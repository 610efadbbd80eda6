"""The README's thirty-line learner ("Bring your own learner") works as written."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from robot_agent.core.learner import AgentContext, Learner, LearnerSpec

README = Path(__file__).resolve().parents[2] / "README.md"


def _example() -> dict:
    text = README.read_text()
    section = text[text.index("## Bring your own learner"):]
    code = re.search(r"```python\n(.*?)```", section, re.S)
    assert code is not None, "the README's learner example is gone"
    assert len(code.group(1).splitlines()) <= 40
    namespace: dict = {}
    exec(compile(code.group(1), "README.md", "exec"), namespace)
    return namespace


def test_the_readme_learner_runs_and_reports_its_evaluations() -> None:
    spec = _example()["SPEC"]
    assert isinstance(spec, LearnerSpec) and spec.name == "random-search"
    settings = spec.settings(evaluations=3)
    learner = spec.build(AgentContext(0, 1, 7, 10, np.random.default_rng(7)), settings)
    assert isinstance(learner, Learner)
    finished, step, ids = [], 0, set()
    while not learner.done and step < 1000:
        out = learner.on_scan(step, np.full(9, 0.1))
        ids.add(out.evaluation)
        finished += out.finished
        step += 1
    assert learner.done and len(finished) == learner.total_evaluations == 3
    assert [r.evaluation for r in finished] == [1, 2, 3] and ids == {1, 2, 3}
    assert all(r.end_step - r.start_step + 1 == r.steps == 10 for r in finished)
    assert all(0.0 <= r.fitness <= 1.0 for r in finished)
    final = spec.scoring.final([finished], settings, [3])  # the default rule: the last fifth
    assert final.values == [finished[-1].fitness] and final.expected_n == 1
