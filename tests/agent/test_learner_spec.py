"""`LearnerSpec.batched`: a learner declares its batched form; the lab resolves it when used."""

from __future__ import annotations

import dataclasses
import subprocess
import sys

import pytest

from robot_agent.core.learner import LearnerSpec, learner
from swarm_common.config import ConfigError
from swarmlab import toolchain


@dataclasses.dataclass(frozen=True)
class _Settings:
    n: int = 1


def _spec(batched: object) -> LearnerSpec:
    return LearnerSpec("t", "test", _Settings, lambda c, s: None,  # type: ignore[arg-type,return-value]
                       batched=batched)  # type: ignore[arg-type]


def form(job: object) -> None:
    return None


def test_none_a_function_or_its_import_path() -> None:
    assert _spec(None).batched_form() is None
    assert _spec(form).batched_form() is form
    assert _spec(f"{__name__}:form").batched_form() is form


@pytest.mark.parametrize("path, says", [
    ("no_such_module_here:f", "ModuleNotFoundError"),
    (f"{__name__}:missing", "AttributeError"),
    (f"{__name__}", "package.module:function"),
    (f"{__name__}:_Settings.n", "AttributeError"),
    (f"{__name__}:__doc__", "not a function"),
])
def test_a_form_that_does_not_load_is_one_line_naming_it(path: str, says: str) -> None:
    with pytest.raises(ConfigError) as exc:
        _spec(path).batched_form()
    assert path in str(exc.value) and says in str(exc.value) and "\n" not in str(exc.value)


def test_the_papers_learners_declare_their_table4_rows() -> None:
    from swarm_batch import forms as batch_forms

    forms = {name: learner(name).batched_form() for name in ("pso", "qlearn-table", "qlearn-nn")}
    assert forms == {"pso": batch_forms.table4_pso, "qlearn-table": batch_forms.table4_qtable,
                     "qlearn-nn": batch_forms.table4_qnet}


def test_loading_the_specs_does_not_load_the_forms() -> None:
    # The agent node reads the specs; their batched forms (the orchestration layer's batch
    # engine code) are imported only when the leaderboard asks for them.
    code = ("import sys\n"
            "from robot_agent.core.learner import learners\n"
            "assert {'pso', 'qlearn-table', 'qlearn-nn'} <= set(learners())\n"
            "print('leaked' if 'swarmlab.repro.leaderboard' in sys.modules else 'ok')\n")
    out = subprocess.run([sys.executable, "-c", code], cwd=toolchain.ROOT, capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"


def test_learners_lists_how_each_runs_on_the_batch_engine() -> None:
    out = subprocess.run([sys.executable, "-m", "swarmlab", "learners", "pso"],
                         cwd=toolchain.ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "batched form swarm_batch.forms:table4_pso" in out.stdout
