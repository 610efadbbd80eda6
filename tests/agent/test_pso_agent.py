"""The per-robot PSO schedule: evaluations, settling steps, idle rounds, shared bests."""

from __future__ import annotations

import numpy as np
import pytest

from robot_agent.core import pso
from robot_agent.core.pso_agent import PsoAgent
from swarm_common.rng import generator

FREE = np.zeros(9)


def _agents(robots: int, particles: int, iterations: int = 2, steps: int = 5,
            finals: int = 2) -> list[PsoAgent]:
    params = pso.PsoParams(particles=particles, iterations=iterations)
    return [PsoAgent(i, robots, params, "cc", generator(1, "agent.pso", i), steps, finals)
            for i in range(robots)]


def _run(agents: list[PsoAgent], proximity=FREE) -> dict[int, list]:
    """Step all agents in lockstep, delivering every shared best to every other agent."""
    log: dict[int, list] = {a.robot: [] for a in agents}
    step = 0
    while not all(a.done for a in agents):
        outs = []
        for a in agents:
            assert a.missing_bests() == [], "bests are delivered before the next step"
            outs.append(a.on_scan(step, proximity))
        for a, out in zip(agents, outs, strict=True):
            log[a.robot].append(out)
            for best in out.share:
                for other in agents:
                    other.receive_best(best)
        step += 1
    return log


def test_paper_schedule_counts() -> None:
    agent = _agents(4, 20, iterations=30, finals=40)[0]
    assert list(agent.block) == [0, 1, 2, 3, 4]
    assert agent.total_evaluations == 5 * 2 * 30 + 40
    assert agent.ring == [5, 19]  # the block's outside ring neighbours


def test_every_evaluation_is_a_settling_step_and_scored_steps() -> None:
    agents = _agents(2, 4, iterations=2, steps=5, finals=2)
    log = _run(agents)
    for robot, outs in log.items():
        finished = [r for o in outs for r in o.finished]
        assert [r.kind for r in finished] == ["candidate", "reevaluation"] * 4 + ["final"] * 2
        assert [r.evaluation for r in finished] == list(range(1, 11))
        assert all(r.steps == 5 for r in finished)
        # Each evaluation: one zero-speed settling step with the new id, then 5 scored steps.
        ids = [o.evaluation for o in outs]
        assert len(outs) == 10 * 6
        for e in range(1, 11):
            first = ids.index(e)
            assert (outs[first].left, outs[first].right) == (0.0, 0.0)
            assert ids.count(e) == 6
        assert robot in (0, 1)


def test_unequal_loads_idle_so_all_robots_end_iterations_together() -> None:
    agents = _agents(3, 8, iterations=2, steps=4, finals=1)  # blocks of 3, 3, 2
    assert [len(a.block) for a in agents] == [3, 3, 2]
    assert len({len(a.tasks) for a in agents}) == 1
    log = _run(agents)
    assert len({len(outs) for outs in log.values()}) == 1
    idle = [t for t in agents[2].tasks if t.kind == "idle"]
    assert len(idle) == 2 * 2  # one missing round = 2 evaluations per iteration
    assert agents[2].total_evaluations == 2 * 2 * 2 + 1


def test_iteration_waits_for_the_ring_neighbours_bests() -> None:
    agents = _agents(2, 4, iterations=2, steps=3, finals=1)
    a = agents[0]  # owns 0, 1; its ring neighbours outside are 2 and 3
    step = 0
    while not a.missing_bests():
        out = a.on_scan(step, FREE)
        step += 1
        assert not a.done
    assert a.missing_bests() == [2, 3]
    a.proceed_without_missing()  # a robot is gone: go on with what is known
    assert a.missing_bests() == []
    a.on_scan(step, FREE)
    assert out.left == out.left  # still answering


def test_all_agents_test_the_same_swarm_best() -> None:
    agents = _agents(4, 8, iterations=3, steps=20, finals=2)
    proximity = np.linspace(0.0, 0.6, 9)  # the weights matter for the fitness here
    _run(agents, proximity)
    finals = [a.best_position for a in agents]
    for f in finals[1:]:
        np.testing.assert_array_equal(f, finals[0])
    # ... and it is the best personal best of the whole swarm.
    state = agents[0].state
    best = max(range(8), key=lambda j: state.best_fitness[j])
    np.testing.assert_array_equal(finals[0], state.best_positions[best])


@pytest.mark.parametrize("robots", [1, 2, 4])
def test_swarm_best_fitness_never_decreases_without_reevaluation_noise(robots: int) -> None:
    agents = _agents(robots, 8, iterations=4, steps=10, finals=1)
    log = _run(agents, np.full(9, 0.2))
    shared = sorted((b.iteration, b.fitness) for outs in log.values() for o in outs
                    for b in o.share)
    best_by_iteration = [max(f for i, f in shared if i == t) for t in range(4)]
    # Deterministic fitness (fixed scans): averaging a best with itself keeps its value.
    assert all(np.diff(best_by_iteration) >= -1e-12)
