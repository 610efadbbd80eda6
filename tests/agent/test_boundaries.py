"""The agent's boundaries, pure: a learner's output is checked before it is sent, a shared
best before a learner takes it, and an interrupted evaluation is not scored as normal."""

from __future__ import annotations

import math
import timeit
from typing import Any

import numpy as np
import pytest

from robot_agent.core import pso, qtable
from robot_agent.core.learner import (
    EvaluationResult,
    SharedBest,
    StepOutput,
    best_limits,
    best_problem,
    output_problem,
)
from robot_agent.core.pso_agent import PsoAgent
from robot_agent.core.q_agent import q_agent
from swarm_common.rng import generator

FREE = np.zeros(9)
_any_output: Any = StepOutput  # for outputs of the wrong types


def _result(**change) -> EvaluationResult:
    fields = dict(kind="candidate", iteration=0, particle=1, evaluation=1, fitness=0.5,
                  f_v=0.5, f_i=0.1, steps=5, start_step=1, end_step=5, position=np.zeros(20))
    fields.update(change)
    return EvaluationResult(**fields)  # type: ignore[arg-type]


def _best(**change) -> SharedBest:
    fields = dict(particle=0, iteration=1, position=np.zeros(20), fitness=0.5, evaluations=2)
    fields.update(change)
    return SharedBest(**fields)  # type: ignore[arg-type]


# --- the learner's output ----------------------------------------------------------------------
def test_a_good_output_passes_and_numbers_become_floats() -> None:
    assert output_problem(StepOutput(0.25, -1.0, 3)) is None
    out = StepOutput(np.float32(0.5), 1, np.int64(4))  # type: ignore[arg-type]
    assert output_problem(out) is None
    assert (type(out.left), type(out.right), type(out.evaluation)) == (float, float, int)
    assert output_problem(StepOutput(0.0, 0.0, 1, [_result()], [_best()]), {0}, 20) is None


@pytest.mark.parametrize(("out", "expected"), [
    (StepOutput(math.nan, 0.0, 1), "left = nan (expected a finite number in [-1, 1])"),
    (StepOutput(0.0, math.inf, 1), "right = inf (expected a finite number in [-1, 1])"),
    (StepOutput(1.5, 0.0, 1), "left = 1.5 (expected a finite number in [-1, 1])"),
    (_any_output("0.3", 0.0, 1), "left = '0.3' (expected a finite number in [-1, 1])"),
    (StepOutput(True, 0.0, 1), "left = True (expected a finite number in [-1, 1])"),
    (StepOutput(0.0, 0.0, -1), "evaluation = -1 (expected an integer in [0, "),
    (_any_output(0.0, 0.0, 1.0), "evaluation = 1.0 (expected an integer"),
    ((0.1, 0.2, 1), "a tuple (0.1, 0.2, 1) (expected a StepOutput)"),
    (None, "a NoneType None (expected a StepOutput)"),
    (StepOutput(0.0, 0.0, 1, [_result(fitness=math.nan)]),
     "finished[0].fitness = nan (expected a finite number)"),
    (StepOutput(0.0, 0.0, 1, [_result(steps="5")]), "finished[0].steps = '5' (expected an"),
    (StepOutput(0.0, 0.0, 1, [_result(position=[1.0])]), "finished[0].position = a list"),
    (_any_output(0.0, 0.0, 1, ["x"]), "finished[0] = a str 'x' (expected an EvaluationResult)"),
    (StepOutput(0.0, 0.0, 1, [], [_best(particle=5)]),
     "share[0].particle = 5 (expected one of the channels [0])"),
    (StepOutput(0.0, 0.0, 1, [], [_best(position=np.zeros(3))]),
     "share[0].position of 3 values (expected 20)"),
])
def test_a_bad_output_is_named_by_field_and_value(out, expected: str) -> None:
    problem = output_problem(out, {0}, 20)
    assert problem is not None and problem.startswith(expected), problem


def test_the_check_is_cheap() -> None:
    out = StepOutput(0.25, -0.5, 7)
    n = 20000
    seconds = min(timeit.repeat(lambda: output_problem(out, {0}, 20), number=n, repeat=3))
    per_step_us = seconds / n * 1e6
    print(f"output_problem: {per_step_us:.2f} us per step")
    assert per_step_us < 20.0  # of a ~200 us per-step budget


# --- shared bests ------------------------------------------------------------------------------
@pytest.mark.parametrize(("best", "expected"), [
    (_best(position=np.zeros(3)), "position of 3 values (expected 20)"),
    (_best(position=np.full(20, np.nan)), "position with non-finite values"),
    (_best(position=np.zeros((4, 5))), "position = a ndarray of shape (4, 5)"),
    (_best(fitness=math.inf), "fitness = inf (expected a finite number)"),
    (_best(particle=1), "particle = 1 (expected one of the channels [0])"),
    (_best(iteration=10**6), "iteration = 1000000 (expected an integer in [0, 2])"),
    (_best(evaluations=10**6), "evaluations = 1000000 (expected an integer in [0, 6])"),
    ("garbage", "a str 'garbage' (expected a SharedBest)"),
])
def test_a_malformed_best_is_named(best, expected: str) -> None:
    settings = pso.PsoParams(particles=4, iterations=3)
    limits = best_limits(settings)
    assert limits == {"dimension": 20, "iterations": 2, "evaluations": 6}
    assert best_problem(_best(), [0], **limits) is None
    problem = best_problem(best, [0], **limits)
    assert problem is not None and problem.startswith(expected), problem


def _agents(robots: int = 2, particles: int = 4, iterations: int = 2, steps: int = 5,
            finals: int = 1) -> list[PsoAgent]:
    params = pso.PsoParams(particles=particles, iterations=iterations)
    return [PsoAgent(i, robots, params, "cc", generator(1, "agent.pso", i), steps, finals)
            for i in range(robots)]


def test_pso_refuses_a_malformed_best_and_still_checkpoints() -> None:
    agent = _agents()[1]  # owns particles 2, 3; hears 0, 1
    with pytest.raises(ValueError, match="position of 3 values"):
        agent.receive_best(_best(position=np.zeros(3)))
    with pytest.raises(ValueError, match="particle = 9"):
        agent.receive_best(_best(particle=9))
    assert agent.received == {}
    agent.receive_best(_best())  # a good one is taken
    agent.receive_best(_best(particle=2, position=np.zeros(3)))  # its own: ignored, as before
    assert list(agent.received) == [0]
    _, _, lists = agent.checkpoint_state()  # failed with "inhomogeneous shape" before
    assert lists["received_position"].shape == (1, 20)


# --- an evaluation across a gap in the scans ---------------------------------------------------
def _drive(agent, steps: list[int], interrupt_at: set[int] | None = None) -> list[StepOutput]:
    outs = []
    for step in steps:
        if interrupt_at and step in interrupt_at:
            agent.interrupt(step)
        outs.append(agent.on_scan(step, FREE))
    return outs


def test_pso_runs_an_interrupted_evaluation_again_under_a_new_id() -> None:
    healthy, broken = _agents(1, 2, iterations=1, steps=5)[0], _agents(1, 2, iterations=1,
                                                                        steps=5)[0]
    ref = [r for o in _drive(healthy, list(range(40))) for r in o.finished]
    # Steps 0..3: settling + 3 scored steps of evaluation 1; then 100 steps are missed.
    steps = [0, 1, 2, 3, *range(104, 140)]
    outs = _drive(broken, steps, {104})
    finished = [r for o in outs for r in o.finished]
    assert outs[4].evaluation == 2 and (outs[4].left, outs[4].right) == (0.0, 0.0)
    assert broken.interrupted == 1
    # The same schedule, ids shifted by one, each evaluation fully scored after the gap.
    assert [(r.kind, r.particle) for r in finished] == [(r.kind, r.particle) for r in ref]
    assert [r.evaluation for r in finished] == [r.evaluation + 1 for r in ref]
    assert all(r.steps == 5 and r.end_step - r.start_step + 1 == 5 for r in finished)
    assert finished[0].start_step == 105
    # Not moved twice: the rerun candidate evaluates the same position as the healthy one.
    np.testing.assert_array_equal(finished[0].position, ref[0].position)
    assert finished[0].fitness == ref[0].fitness


def test_pso_not_interrupted_is_unchanged() -> None:
    a, b = _agents(1, 2, iterations=1, steps=5)[0], _agents(1, 2, iterations=1, steps=5)[0]
    b.interrupt(0)  # before anything began: nothing to discard
    outs_a, outs_b = _drive(a, list(range(40))), _drive(b, list(range(40)))
    assert [(o.left, o.right, o.evaluation) for o in outs_a] == \
        [(o.left, o.right, o.evaluation) for o in outs_b]
    assert b.interrupted == 0


def test_q_learner_does_not_learn_across_the_gap() -> None:
    def agent():
        return q_agent("qlearn-table", qtable.QTableParams(), generator(2, "agent.q"), 2, 10)

    healthy, broken = agent(), agent()
    ref = [r for o in _drive(healthy, list(range(30))) for r in o.finished]
    steps = [0, 1, 2, 3, *range(54, 80)]
    finished = [r for o in _drive(broken, steps, {54}) for r in o.finished]
    assert ref[0].steps == ref[0].end_step - ref[0].start_step + 1 == 10
    assert broken.interrupted == 1
    first = finished[0]  # one transition fewer, marked by its steps against its span
    assert first.steps == 9 and first.end_step - first.start_step + 1 == 60
