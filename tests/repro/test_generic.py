"""The generic batch driver: any learner, many instances, one engine; the batched forms' numbers."""

from __future__ import annotations

import numpy as np

from robot_agent.core.learner import learner
from sim_server.world.config import WorldConfig
from swarm_batch.generic import run_learner
from swarm_batch.q_batch import run_q_batch
from swarm_common.rng import generator


def test_one_table_learner_makes_the_batched_runners_numbers() -> None:
    spec = learner("qlearn-table")
    settings = spec.settings(episodes=3)
    seed, steps = 5, 40
    res = run_learner(spec, settings, WorldConfig(robots=1), 1, seed, seed,
                      evaluation_steps=steps, rngs=lambda r, i: generator(seed, "test.learner"))
    batched = run_q_batch("qlearn-table", WorldConfig(robots=1), 1, 3,
                          generator(seed, "test.learner"), seed, params=settings,
                          episode_steps=steps)
    got = [e.fitness for e in res.evaluations[0][0]]
    assert len(got) == 3
    np.testing.assert_allclose(got, batched.reward[0, 0], rtol=0, atol=1e-12)


def test_pso_shares_bests_within_an_arena_and_not_across() -> None:
    spec = learner("pso")
    settings = spec.settings(particles=4, iterations=2, final_evaluations=1)
    res = run_learner(spec, settings, WorldConfig(robots=2), 3, 11, 11, evaluation_steps=20)
    for run in res.evaluations:
        assert [len(evs) for evs in run] == [2 * 2 * 2 + 1] * 2
        finals = [e.position for evs in run for e in evs if e.kind == "final"]
        # Both robots test the swarm's best: the same controller, known only by sharing.
        assert len(finals) == 2 and np.array_equal(finals[0], finals[1])
    bests = [next(e.position for e in run[0] if e.kind == "final") for run in res.evaluations]
    assert not np.array_equal(bests[0], bests[1])  # independent runs
    values = res.final_values()
    assert values.shape == (3,) and np.all((values >= 0) & (values <= 1))


def test_same_seed_same_numbers() -> None:
    spec = learner("qlearn-nn")
    settings = spec.settings(episodes=2, learning_episodes=1)
    a, b, c = (run_learner(spec, settings, WorldConfig(robots=2), 2, s, 3, evaluation_steps=15)
               for s in (1, 1, 2))
    fa, fb, fc = ([e.fitness for run in r.evaluations for evs in run for e in evs]
                  for r in (a, b, c))
    assert fa == fb and fa != fc and a.steps == b.steps == 2 * 16  # settling + 15 each


def test_a_learner_that_never_finishes_is_bounded() -> None:
    spec = learner("qlearn-table")
    res = run_learner(spec, spec.settings(episodes=1000), WorldConfig(robots=1), 1, 1, 1,
                      max_steps=50)
    assert res.steps == 50 and res.evaluations == [[[]]]
    assert np.isnan(res.final_values()[0])
