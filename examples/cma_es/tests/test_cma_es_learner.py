"""The CMA-ES plug-in as a pure learner: its schedule, determinism, noise handling, settings."""

from __future__ import annotations

import numpy as np
import pytest
from swarmlab_cma_es import SPEC, CmaEsLearner, CmaEsSettings

from robot_agent.core.check import check_learner
from robot_agent.core.learner import AgentContext, Learner
from swarm_common.config import ConfigError

SMALL = CmaEsSettings(generations=3, population=4, final_evaluations=2)


def _run(settings: CmaEsSettings, seed: int, steps: int = 10) -> tuple[CmaEsLearner, list]:
    learner = SPEC.build(AgentContext(0, 1, seed, steps, np.random.default_rng(seed)), settings)
    world = np.random.default_rng(99)
    finished, step = [], 0
    while not learner.done:
        out = learner.on_scan(step, world.random(9) ** 3)
        assert -1.0 <= out.left <= 1.0 and -1.0 <= out.right <= 1.0
        finished += out.finished
        step += 1
    return learner, finished


def test_it_speaks_the_learner_protocol() -> None:
    learner, _ = _run(SMALL, 1)
    assert isinstance(learner, Learner)
    assert SPEC.name == "cma-es" and SPEC.settings is CmaEsSettings


def test_schedule_generations_then_finals() -> None:
    learner, finished = _run(SMALL, 1)
    kinds = [r.kind for r in finished]
    assert len(finished) == learner.total_evaluations == 3 * (4 + 1) + 2
    assert kinds == (["candidate"] * 4 + ["reevaluation"]) * 3 + ["final"] * 2
    assert all(r.steps == 10 and r.end_step - r.start_step + 1 == 10 for r in finished)
    assert [r.evaluation for r in finished] == list(range(1, len(finished) + 1))
    # The finals test the incumbent: one controller, the one with the best mean.
    finals = [r.position for r in finished if r.kind == "final"]
    assert np.array_equal(finals[0], finals[1])


def test_same_seed_same_numbers() -> None:
    a = [(r.kind, r.fitness, r.position.tolist()) for r in _run(SMALL, 3)[1]]
    b = [(r.kind, r.fitness, r.position.tolist()) for r in _run(SMALL, 3)[1]]
    c = [(r.kind, r.fitness, r.position.tolist()) for r in _run(SMALL, 4)[1]]
    assert a == b and a != c


def test_numpys_global_random_state_is_untouched() -> None:
    before = np.random.get_state()[1].copy()  # noqa: NPY002 - the legacy global state itself
    _run(SMALL, 5)
    assert np.array_equal(np.random.get_state()[1], before)  # noqa: NPY002


def test_incumbent_changes_only_on_a_better_single_evaluation() -> None:
    learner, finished = _run(SMALL, 6)
    incumbent_mean = np.mean(learner.incumbent_fitness)
    # The incumbent's evaluations are all of the same controller: its own fitness list.
    assert learner.incumbent_fitness and np.isfinite(incumbent_mean)
    best_candidate = max(r.fitness for r in finished if r.kind == "candidate")
    assert best_candidate >= learner.incumbent_fitness[0]


@pytest.mark.parametrize("key, value", [("population", 1), ("sigma0", 0.0),
                                        ("generations", 0), ("control", "xx")])
def test_bad_settings_are_refused_in_one_line(key: str, value: object) -> None:
    with pytest.raises(ConfigError) as exc:
        CmaEsSettings(**{key: value})  # type: ignore[arg-type]
    assert key in str(exc.value) and "\n" not in str(exc.value)


def test_the_labs_learner_check_passes() -> None:
    # What `./swarm learners --check cma-es` runs: a short run with random scans, every
    # protocol rule, determinism, its settings as ROS parameters; no checkpoints (a note).
    report = check_learner(SPEC)
    assert report.ok, "\n".join(report.lines())
    assert report.lines()[0].startswith("cma-es: ok (")
    assert report.settings == {"generations": 3, "population": 4, "final_evaluations": 2}
    assert report.evaluations == 3 * (4 + 1) + 2
