"""Noise-resistant PSO: Eq. 5-6, the ring, re-evaluation, the split among robots, learning."""

from __future__ import annotations

import copy
from typing import cast

import numpy as np
import pytest

from robot_agent.core import pso
from robot_agent.core.pso import PsoParams


class _Replay:
    """Stands in for a Generator: `random` returns the given arrays, in order."""

    def __init__(self, *draws: np.ndarray) -> None:
        self.draws = list(draws)

    def random(self, shape):
        out = self.draws.pop(0)
        assert out.shape == tuple(shape)
        return out


def replay_rng(*draws: np.ndarray) -> np.random.Generator:
    return cast(np.random.Generator, _Replay(*draws))


def _state(positions, velocities, best_positions, best_fitness) -> pso.PsoState:
    best_fitness = np.asarray(best_fitness, dtype=float)
    return pso.PsoState(
        positions=np.array(positions, dtype=float),
        velocities=np.array(velocities, dtype=float),
        best_positions=np.array(best_positions, dtype=float),
        best_fitness=best_fitness,
        best_count=np.full(best_fitness.shape, 2),
        candidate_fitness=np.full(best_fitness.shape, -np.inf),
        awaiting=np.zeros(best_fitness.shape, dtype=int),
    )


def test_velocity_update_by_hand() -> None:
    params = PsoParams(particles=2, dimensions=2)
    st = _state([[1.0, -2.0], [0.0, 5.0]], [[3.0, 1.0], [-19.0, 0.0]],
                [[2.0, -2.0], [0.0, 0.0]], [0.5, 0.7])
    nb = np.array([[4.0, 0.0], [0.0, 30.0]])
    r1 = np.array([[0.5, 0.25], [0.1, 0.9]])
    r2 = np.array([[0.2, 1.0], [0.3, 0.4]])
    v = pso.velocity_update(st, params, nb, r1, r2)
    expected = [
        [0.8 * 3 + 2 * 0.5 * (2 - 1) + 2 * 0.2 * (4 - 1), 0.8 * 1 + 0 + 2 * 1.0 * (0 + 2)],
        [max(-20.0, 0.8 * -19 + 0 + 0), min(20.0, 0 + 2 * 0.9 * (0 - 5) + 2 * 0.4 * (30 - 5))],
    ]
    np.testing.assert_allclose(v, expected)
    assert v[1, 0] == pytest.approx(-15.2) and v[1, 1] == pytest.approx(11.0)


def test_move_uses_one_draw_per_dimension_and_term_and_clamps() -> None:
    params = PsoParams(particles=3, dimensions=4)
    st = pso.init(np.random.default_rng(5), params)
    st.best_count[:] = 2
    st.best_positions += 30.0  # far away: some velocities hit the clamp
    before = copy.deepcopy(st)
    nb = pso.neighbourhood_best(st.best_positions, st.best_fitness)
    mask = np.array([True, False, True])
    pso.move(np.random.default_rng(42), st, params, nb, mask)
    u = np.random.default_rng(42).random((2, 3, 4))
    v = (0.8 * before.velocities + 2 * u[0] * (before.best_positions - before.positions)
         + 2 * u[1] * (nb - before.positions))
    v = np.clip(v, -20, 20)
    assert (np.abs(v) == 20).any()
    np.testing.assert_allclose(st.velocities[mask], v[mask])
    np.testing.assert_allclose(st.positions[mask], before.positions[mask] + v[mask])
    np.testing.assert_array_equal(st.velocities[1], before.velocities[1])  # not owned
    np.testing.assert_array_equal(st.positions[1], before.positions[1])


def test_ring_neighbours_wrap_around() -> None:
    assert pso.ring_neighbours(0, 20) == (19, 1)
    assert pso.ring_neighbours(19, 20) == (18, 0)
    assert pso.ring_neighbours(7, 20) == (6, 8)
    assert pso.ring_neighbours(0, 1) == (0, 0)
    assert pso.ring_neighbours(1, 2) == (0, 0)
    with pytest.raises(ValueError):
        pso.ring_neighbours(20, 20)


def test_neighbourhood_best_ends_ties_and_nan() -> None:
    f = np.array([0.9, 0.1, 0.5, 0.5, 0.2, np.nan, 0.95])
    # 0: {6, 0, 1} -> 6 (wrap); 2: {1, 2, 3} tie self/right -> self; 3: {2, 3, 4} tie left/self
    # -> self; 4: {3, 4, 5} -> 3; 5: {4, nan, 6} -> 6; 6: {5, 6, 0} -> 6
    np.testing.assert_array_equal(pso.neighbourhood_best_index(f), [6, 0, 2, 3, 3, 6, 6])
    g = np.array([0.3, 0.1, 0.3])  # 1: left (0) and right (2) tie -> left; 2: self vs 0 -> self
    np.testing.assert_array_equal(pso.neighbourhood_best_index(g), [0, 0, 2])
    pos = np.arange(14.0).reshape(7, 2)
    np.testing.assert_array_equal(pso.neighbourhood_best(pos, f)[0], pos[6])


def test_reevaluation_averaging_and_replacement() -> None:
    params = PsoParams(particles=2, dimensions=3)
    st = pso.init(np.random.default_rng(0), params)
    x0 = st.positions.copy()
    # iteration 0: candidates become the bests, then one re-evaluation each
    pso.record_candidate(st, params, np.array([0.4, 0.6]))
    np.testing.assert_array_equal(st.best_count, [1, 1])
    pso.record_reevaluation(st, params, np.array([0.2, 0.8]))
    np.testing.assert_allclose(st.best_fitness, [0.3, 0.7])
    np.testing.assert_array_equal(st.best_count, [2, 2])
    np.testing.assert_array_equal(st.best_positions, x0)
    # iteration 1: particle 0's candidate loses, particle 1's wins
    st.positions += 1.0
    pso.record_candidate(st, params, np.array([0.33, 0.75]))
    np.testing.assert_allclose(st.best_fitness, [0.3, 0.7])  # nothing decided yet
    pso.record_reevaluation(st, params, np.array([0.6, 0.4]))
    # 0: mean (0.3 * 2 + 0.6) / 3 = 0.4 > 0.33: kept, n = 3
    # 1: mean (0.7 * 2 + 0.4) / 3 = 0.6 < 0.75: replaced, fitness 0.75, n = 1
    np.testing.assert_allclose(st.best_fitness, [0.4, 0.75])
    np.testing.assert_array_equal(st.best_count, [3, 1])
    np.testing.assert_array_equal(st.best_positions[0], x0[0])
    np.testing.assert_array_equal(st.best_positions[1], x0[1] + 1.0)
    with pytest.raises(ValueError, match="no re-evaluation is due"):
        pso.record_reevaluation(st, params, np.array([0.5, 0.5]))


def test_candidate_equal_to_mean_does_not_replace() -> None:
    params = PsoParams(particles=1, dimensions=1)
    st = pso.init(np.random.default_rng(0), params)
    pso.record_candidate(st, params, 0.5)
    pso.record_reevaluation(st, params, 0.5)
    st.positions += 1
    pso.record_candidate(st, params, 0.5)
    pso.record_reevaluation(st, params, 0.5)
    assert st.best_count[0] == 3


def test_several_reevaluations_and_none() -> None:
    params = PsoParams(particles=1, dimensions=1, reevaluations=2)
    st = pso.init(np.random.default_rng(0), params)
    pso.record_candidate(st, params, 0.3)
    pso.record_reevaluation(st, params, 0.6)
    pso.record_reevaluation(st, params, 0.9)
    assert st.best_fitness[0] == pytest.approx(0.6) and st.best_count[0] == 3
    st.positions += 1
    pso.record_candidate(st, params, 0.55)
    pso.record_reevaluation(st, params, 0.2)  # mean 0.5 < 0.55, but one more is due
    assert st.best_count[0] == 4
    pso.record_reevaluation(st, params, 0.9)  # mean 0.58 > 0.55: kept
    assert st.best_fitness[0] == pytest.approx(0.58) and st.best_count[0] == 5
    params0 = PsoParams(particles=1, dimensions=1, reevaluations=0)
    st = pso.init(np.random.default_rng(0), params0)
    pso.record_candidate(st, params0, 0.3)
    st.positions += 1
    pso.record_candidate(st, params0, 0.4)  # compared at once with the stale 0.3
    assert st.best_fitness[0] == 0.4 and st.best_positions[0, 0] == st.positions[0, 0]


def test_nan_fitness_never_becomes_a_best() -> None:
    params = PsoParams(particles=2, dimensions=2)
    st = pso.init(np.random.default_rng(0), params)
    pso.record_candidate(st, params, np.array([0.5, np.nan]))
    pso.record_reevaluation(st, params, np.array([0.5, 0.5]))
    assert st.best_fitness[1] == -np.inf  # NaN -> -inf, and the mean stays -inf
    _, best = pso.swarm_best(st)
    assert best == 0.5
    # a NaN candidate loses against any finite best
    pso.record_candidate(st, params, np.array([np.nan, 0.1]))
    pso.record_reevaluation(st, params, np.array([0.5, 0.5]))
    assert st.best_fitness[0] == 0.5 and st.best_count[0] == 3
    assert st.best_fitness[1] == 0.1 and st.best_count[1] == 1  # replaced the -inf best
    # a NaN re-evaluation makes the best the worst, so the next candidate replaces it
    pso.record_candidate(st, params, np.array([0.01, 0.0]))
    pso.record_reevaluation(st, params, np.array([np.nan, 0.1]))
    assert st.best_fitness[0] == 0.01 and st.best_count[0] == 1
    assert not np.isnan(st.best_fitness).any()


def test_move_before_any_best_is_refused() -> None:
    params = PsoParams(particles=2, dimensions=2)
    st = pso.init(np.random.default_rng(0), params)
    with pytest.raises(ValueError, match="no personal best"):
        pso.move(np.random.default_rng(0), st, params, st.positions)


def test_swarm_best_and_ties() -> None:
    params = PsoParams(particles=3, dimensions=2)
    st = pso.init(np.random.default_rng(0), (params), (2,))
    st.best_fitness[:] = [[0.1, 0.7, 0.7], [np.nan, 0.2, -1.0]]
    pos, f = pso.swarm_best(st)
    np.testing.assert_array_equal(f, [0.7, 0.2])
    np.testing.assert_array_equal(pos, st.best_positions[[0, 1], [1, 1]])


@pytest.mark.parametrize("robots", [1, 2, 3, 4, 5, 10, 20])
def test_particle_block_splits_twenty(robots) -> None:
    blocks = [pso.particle_block(r, robots, 20) for r in range(robots)]
    size = -(-20 // robots)
    assert [i for b in blocks for i in b] == list(range(20))  # contiguous, disjoint, complete
    assert all(len(b) <= size for b in blocks)
    assert len(blocks[0]) == size
    if robots == 3:
        assert [len(b) for b in blocks] == [7, 7, 6]


def test_particle_block_more_robots_than_particles() -> None:
    assert [len(pso.particle_block(r, 5, 3)) for r in range(5)] == [1, 1, 1, 0, 0]
    assert [len(pso.particle_block(r, 6, 20)) for r in range(6)] == [4, 4, 4, 4, 4, 0]
    with pytest.raises(ValueError):
        pso.particle_block(4, 4, 20)
    np.testing.assert_array_equal(pso.particle_mask(range(1, 3), 4), [False, True, True, False])


def test_batched_equals_unbatched_for_the_same_draws() -> None:
    params = PsoParams(particles=5, dimensions=3)
    runs = 4
    st = pso.init(np.random.default_rng(1), params, (runs,))
    singles = [
        pso.PsoState(*(np.array(getattr(st, f)[b]) for f in pso.PsoState.__dataclass_fields__))
        for b in range(runs)
    ]
    rng = np.random.default_rng(2)
    for it in range(4):
        fc, fr = rng.random((2, runs, 5))
        mask = rng.random((runs, 5)) < 0.7
        if it > 0:
            u = rng.random((2, runs, 5, 3))
            pso.move(replay_rng(u), st, params,
                     pso.neighbourhood_best(st.best_positions, st.best_fitness), mask)
            for b, s in enumerate(singles):
                pso.move(replay_rng(u[:, b]), s, params,
                         pso.neighbourhood_best(s.best_positions, s.best_fitness), mask[b])
        m = mask if it > 0 else None  # iteration 0: everyone has to get a best
        pso.record_candidate(st, params, fc, m)
        pso.record_reevaluation(st, params, fr, m)
        for b, s in enumerate(singles):
            pso.record_candidate(s, params, fc[b], None if m is None else m[b])
            pso.record_reevaluation(s, params, fr[b], None if m is None else m[b])
    for b, s in enumerate(singles):
        for f in pso.PsoState.__dataclass_fields__:
            np.testing.assert_array_equal(getattr(st, f)[b], getattr(s, f), err_msg=f)
    _, fit = pso.swarm_best(st)
    np.testing.assert_array_equal(fit, [pso.swarm_best(s)[1] for s in singles])


def test_distributed_sequential_equals_synchronous() -> None:
    """4 robots, each with its own copy of the swarm, evaluating its block one particle at a
    time and hearing only its block's outside neighbours, give the same swarm as `run`."""
    params = PsoParams(particles=10, dimensions=4, iterations=5)
    robots = 4
    noise = np.random.default_rng(7).normal(0, 0.1, (params.iterations, 2, params.particles))

    def fitness(x, it, kind):
        return -np.sum(x**2, axis=-1) + noise[it, kind]

    draws = [np.random.default_rng(100 + i).random((2, 10, 4)) for i in range(5)]

    ref = pso.init(np.random.default_rng(3), params)
    for it in range(params.iterations):
        if it:
            pso.move(replay_rng(draws[it]), ref, params,
                     pso.neighbourhood_best(ref.best_positions, ref.best_fitness))
        pso.record_candidate(ref, params, fitness(ref.positions, it, 0))
        pso.record_reevaluation(ref, params, fitness(ref.best_positions, it, 1))

    agents = [pso.init(np.random.default_rng(3), params) for _ in range(robots)]
    blocks = [pso.particle_block(r, robots, params.particles) for r in range(robots)]
    for it in range(params.iterations):
        for r, st in enumerate(agents):
            if it:
                nb = pso.neighbourhood_best(st.best_positions, st.best_fitness)
                pso.move(replay_rng(draws[it]), st, params, nb,
                         pso.particle_mask(blocks[r], params.particles))
            for j in blocks[r]:  # sequential evaluations with one-particle masks
                one = pso.particle_mask([j], params.particles)
                pso.record_candidate(st, params, fitness(st.positions, it, 0)[j], one)
                pso.record_reevaluation(st, params, fitness(st.best_positions, it, 1)[j], one)
        for r, st in enumerate(agents):  # "topics": the outside neighbours' bests
            for j in (blocks[r][0] - 1, blocks[r][-1] + 1):
                j %= params.particles
                owner = agents[next(k for k, b in enumerate(blocks) if j in b)]
                st.best_positions[j] = owner.best_positions[j]
                st.best_fitness[j] = owner.best_fitness[j]
                st.best_count[j] = owner.best_count[j]
    for r, st in enumerate(agents):
        b = list(blocks[r])
        for f in ("positions", "velocities", "best_positions", "best_fitness", "best_count"):
            np.testing.assert_array_equal(getattr(st, f)[b], getattr(ref, f)[b], err_msg=f)


def _noisy_sphere(rng, centre, noise):
    def evaluate(x):
        return -np.mean((x - centre) ** 2, axis=-1) + rng.normal(0.0, noise, x.shape[:-1])
    return evaluate


def test_finds_the_optimum_of_a_noisy_sphere_20d() -> None:
    params = PsoParams()  # the paper's: 20 particles, 30 iterations, D = 20, N_re = 1
    rng = np.random.default_rng(11)
    centre = np.linspace(-10, 10, 20)
    st, history = pso.run(rng, params, _noisy_sphere(rng, centre, 1.0), (40,))
    pos, _ = pso.swarm_best(st)
    rms = np.sqrt(np.mean((pos - centre) ** 2, axis=-1))
    start = np.sqrt(np.mean((np.random.default_rng(0).uniform(-20, 20, (1000, 20))
                             - centre) ** 2, axis=-1))
    assert np.median(rms) < 0.55 * np.median(start)
    assert (np.diff(history, axis=0).mean(axis=1) >= -0.5).all()  # the swarm best rises
    assert history[-1].mean() > history[0].mean() + 50


def test_finds_the_optimum_of_a_noisy_sphere_2d() -> None:
    params = PsoParams(dimensions=2, iterations=40)
    rng = np.random.default_rng(12)
    centre = np.array([3.0, -7.0])
    st, _ = pso.run(rng, params, _noisy_sphere(rng, centre, 1.0), (40,))
    pos, _ = pso.swarm_best(st)
    assert np.median(np.linalg.norm(pos - centre, axis=-1)) < 1.5


def test_reevaluation_reduces_the_optimism_of_the_best() -> None:
    """Without re-evaluation a lucky draw stays the best forever; averaging removes the bias."""
    centre = np.zeros(5)
    bias = {}
    for n_re in (0, 1):
        params = PsoParams(dimensions=5, reevaluations=n_re)
        rng = np.random.default_rng(13)
        st, _ = pso.run(rng, params, _noisy_sphere(rng, centre, 20.0), (60,))
        pos, f = pso.swarm_best(st)
        bias[n_re] = np.mean(f + np.mean((pos - centre) ** 2, axis=-1))
    assert bias[0] > 25.0
    assert bias[1] < 0.6 * bias[0]
