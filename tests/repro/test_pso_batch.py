"""The batched PSO runner: the core's protocol, the round structure, counts and shapes."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from robot_agent.core import pso
from sim_server.world.batch import BatchWorld
from sim_server.world.config import WorldConfig
from swarm_batch import pso_batch
from swarm_batch.pso_batch import AVOIDER, evaluate_arenas, round_layout, run_pso_batch
from swarm_batch.stacked import StackedWorlds
from swarm_common.rng import generator

TARGET = np.linspace(-5.0, 5.0, 20)


def _score(weights: np.ndarray) -> np.ndarray:
    """A deterministic stand-in fitness that depends on which weights a robot runs."""
    return np.exp(-np.sum((weights - TARGET) ** 2, axis=-1) / 4000.0)


class FakeArenas:
    """Replaces evaluate_arenas: records every call and scores the weights with `_score`."""

    def __init__(self) -> None:
        self.calls: list[dict[str, Any]] = []

    def __call__(self, world: BatchWorld, weights: np.ndarray, control: str,
                 active: np.ndarray | None = None, steps: int = 625,
                 progress: Any = None, reward_speeds: str = "command") -> np.ndarray:
        assert weights.shape == (world.worlds, world.robots, 20)
        assert reward_speeds == "command"
        self.calls.append({"worlds": world.worlds, "weights": weights.copy(),
                           "active": None if active is None else np.array(active)})
        f = _score(weights)
        if active is not None:
            f = np.where(active, f, np.nan)
        return f


def test_round_layout_is_the_agents_blocks() -> None:
    np.testing.assert_array_equal(round_layout(20, 1)[:, 0], np.arange(20))
    four = round_layout(20, 4)
    assert four.shape == (5, 4)
    for r in range(4):  # robot r evaluates its block 5r .. 5r + 4, one particle per round
        assert list(four[:, r]) == list(pso.particle_block(r, 4, 20))
    six = round_layout(20, 6)  # blocks of 4: robot 5 has none, it idles
    assert six.shape == (4, 6) and np.all(six[:, 5] == -1) and list(six[:, 4]) == [16, 17, 18, 19]


@pytest.mark.parametrize("robots", [1, 4])
def test_batched_run_is_pso_run(monkeypatch: pytest.MonkeyPatch, robots: int) -> None:
    # With the same generator and a fitness that depends on the particle's weights, the
    # batched runner (particles in parallel arenas, rounds for 4 robots) computes exactly the
    # swarm of pso.run evaluating all particles of a round at once.
    fake = FakeArenas()
    monkeypatch.setattr(pso_batch, "evaluate_arenas", fake)
    params = pso.PsoParams(particles=8, iterations=3)
    runs = 2
    res = run_pso_batch(WorldConfig(robots=robots), "cc", runs, generator(4, "t"), 1, 2,
                        params=params, final_evaluations=3)
    state, history = pso.run(generator(4, "t"), params, lambda x: _score(x), (runs,))
    np.testing.assert_array_equal(res.history, history)
    best, _ = pso.swarm_best(state)
    np.testing.assert_array_equal(res.best_position, best)
    # Counts: P x N_i x (N_re + 1) learning evaluations + the finals of every robot.
    assert list(res.evaluations) == [8 * 3 * 2 + 3 * robots] * runs
    rounds = 8 // robots
    learning = fake.calls[:-1]
    assert len(learning) == params.iterations * (params.reevaluations + 1)
    assert all(c["worlds"] == runs * rounds for c in learning)
    # Round structure: in the first candidate round, arena (run, j) holds robot r running the
    # initial position of particle layout[j, r] (its block's j-th particle).
    initial = pso.init(generator(4, "t"), params, (runs,)).positions
    weights = learning[0]["weights"].reshape(runs, rounds, robots, 20)
    layout = round_layout(8, robots)
    for j in range(rounds):
        for r in range(robots):
            np.testing.assert_array_equal(weights[:, j, r], initial[:, layout[j, r]])
    # Finals: runs x 40 (here 3) arenas, every robot running the run's swarm best.
    final = fake.calls[-1]
    assert final["worlds"] == runs * 3
    np.testing.assert_array_equal(final["weights"].reshape(runs, 3, robots, 20),
                                  np.broadcast_to(best[:, None, None], (runs, 3, robots, 20)))
    assert res.final_evaluations.shape == (runs, 3 * robots)
    np.testing.assert_allclose(res.final, _score(best))
    np.testing.assert_allclose(res.evaluation_time, 20.0 * 8 * 2 * np.arange(1, 4))
    np.testing.assert_allclose(res.wall_clock_time, 20.0 * rounds * 2 * np.arange(1, 4))


def test_idle_robots_and_avoiders(monkeypatch: pytest.MonkeyPatch) -> None:
    fake = FakeArenas()
    monkeypatch.setattr(pso_batch, "evaluate_arenas", fake)
    params = pso.PsoParams(particles=6, iterations=1)
    # 6 particles on 4 robots: blocks of 2, robot 3 has none and stands still.
    res = run_pso_batch(WorldConfig(robots=4), "cc", 1, generator(1, "t"), 1, 2,
                        params=params, final_evaluations=2)
    assert fake.calls[0]["worlds"] == 2
    np.testing.assert_array_equal(fake.calls[0]["active"], [[1, 1, 1, 0]] * 2)
    assert res.evaluations[0] == 6 * 2 + 2 * 4
    # 1 learner + 3 avoiders: single-robot rounds, the others run AVOIDER and do not count.
    fake.calls.clear()
    res = run_pso_batch(WorldConfig(robots=4), "cc", 2, generator(1, "t"), 1, 2,
                        params=params, learners=1, final_evaluations=2)
    w = fake.calls[0]["weights"]
    assert w.shape == (2 * 6, 4, 20)
    np.testing.assert_array_equal(w[:, 1:], np.broadcast_to(AVOIDER, (12, 3, 20)))
    assert res.final_evaluations.shape == (2, 2)
    assert list(res.evaluations) == [6 * 2 + 2] * 2


def test_on_the_engine_shapes_and_determinism() -> None:
    params = pso.PsoParams(particles=4, iterations=2)
    kwargs: dict[str, Any] = {"params": params, "evaluation_steps": 12, "final_evaluations": 3}
    cfg = WorldConfig(robots=4)
    steps: list[int] = []
    a = run_pso_batch(cfg, "dd", 2, generator(7, "t"), 3, 4, progress=steps.append, **kwargs)
    b = run_pso_batch(cfg, "dd", 2, generator(7, "t"), 3, 4, **kwargs)
    assert a.history.shape == (2, 2) and a.final.shape == (2,)
    assert a.final_evaluations.shape == (2, 12) and a.best_position.shape == (2, 20)
    np.testing.assert_array_equal(a.final_evaluations, b.final_evaluations)
    np.testing.assert_array_equal(a.history, b.history)
    assert np.all((a.final_evaluations >= 0) & (a.final_evaluations <= 1))
    assert np.all(np.diff(a.history, axis=0) >= -1.0)  # finite and comparable
    assert sum(steps) == pso_batch.pso_steps(params, 12)
    c = run_pso_batch(cfg, "dd", 2, generator(8, "t"), 3, 4, **kwargs)
    assert not np.array_equal(a.final_evaluations, c.final_evaluations)


def test_evaluate_arenas_scores_eq_1_to_3() -> None:
    world = BatchWorld(WorldConfig(robots=2), 3, 5)
    still = np.zeros((3, 2, 20))
    np.testing.assert_array_equal(evaluate_arenas(world, still, "cc", None, 10), 0.0)
    forward = np.zeros((3, 2, 20))
    forward[..., 0] = forward[..., 10] = 1.0  # full speed ahead, blind
    f = evaluate_arenas(world, forward, "cc", np.array([[True, False]] * 3), 10)
    assert f.shape == (3, 2)
    assert np.all(f[:, 1] == 0.0)  # idle: zero speed
    assert np.all((f[:, 0] > 0.0) & (f[:, 0] <= 1.0))  # f_v = 1, times 1 - mean i_max


@pytest.mark.parametrize("control", ["cc", "cd", "dd"])
@pytest.mark.parametrize("config", [
    WorldConfig(robots=3),
    WorldConfig(robots=1, wheel_acceleration=7.57, actuation_delay=2),
    WorldConfig(robots=2, wheel_slip=0.0, sensor_noise=False),
], ids=["defaults", "torque-delay", "no-noise"])
def test_the_compiled_evaluation_is_the_engines(control: str, config: WorldConfig) -> None:
    # The whole evaluation in compiled chunks (the controller, the fitness sums, the engine's
    # stacked face) scores what the NumPy engine with `braitenberg` scores, bit for bit: idle
    # robots, a step count that is not a whole number of chunks, two evaluations in a row
    # (the random streams carry over).
    rng = np.random.default_rng(5)
    n = config.robots
    active = rng.random((7, n)) < 0.8
    engine, stack = BatchWorld(config, 7, 11), StackedWorlds(config, [7], [11])
    steps = pso_batch._CHUNK * 2 + 13
    for _ in range(2):
        weights = rng.normal(0.0, 20.0, (7, n, 20))
        a = evaluate_arenas(engine, weights, control, active, steps)  # type: ignore[arg-type]
        b = evaluate_arenas(stack, weights, control, active, steps)  # type: ignore[arg-type]
        np.testing.assert_array_equal(a, b)
        assert np.all(a[~active] == 0.0) and np.any(a[active] > 0.0)
    np.testing.assert_array_equal(engine.poses(), np.stack(
        [stack.arrays.x, stack.arrays.y, stack.arrays.th], axis=-1))


def test_encoder_fitness_is_the_same_on_both_faces_of_the_engine() -> None:
    # evaluate_arenas with the speed term from the realised motion: the stacked face
    # scores what the engine scores, bit for bit.
    config = WorldConfig(robots=2, contact_friction=1.0, actuation_delay=1)
    rng = np.random.default_rng(3)
    weights = rng.normal(0.0, 20.0, (6, 2, 20))
    active = np.array([[True, False]] + [[True, True]] * 5)
    engine = evaluate_arenas(BatchWorld(config, 6, 5), weights, "cc", active, 50,
                             reward_speeds="encoder")
    stack = evaluate_arenas(StackedWorlds(config, [6], [5], odometry=True), weights, "cc",
                             active, 50, reward_speeds="encoder")
    np.testing.assert_array_equal(engine, stack)
    assert engine[0, 1] == 0.0  # idle
    with pytest.raises(ValueError, match="odometry"):
        evaluate_arenas(StackedWorlds(config, [6], [5]), weights, "cc", active, 50,
                        reward_speeds="encoder")


def test_encoder_fitness_counts_only_the_motion_achieved() -> None:
    # One robot per arena, no slip: the walls can only take motion away, so the encoder
    # fitness is at most the commanded one, the same where a robot never met a wall, and
    # lower where it pushed one (with friction it stays stuck).
    config = WorldConfig(robots=1, contact_friction=1.0, wheel_slip=0.0, sensor_noise=False)
    weights = np.random.default_rng(4).normal(0.0, 20.0, (16, 1, 20))
    realised = evaluate_arenas(BatchWorld(config, 16, 5), weights, "cc", None, 150,
                               reward_speeds="encoder")
    commanded = evaluate_arenas(BatchWorld(config, 16, 5), weights, "cc", None, 150)
    assert np.all(realised <= commanded + 1e-12)
    assert np.sum(realised < commanded - 0.01) >= 4
    assert np.sum(np.isclose(realised, commanded, rtol=0, atol=1e-9)) >= 1
