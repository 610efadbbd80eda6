"""The batched Q-learning runner: the agents' schedule, per-episode records, learning."""

from __future__ import annotations

import numpy as np
import pytest

from robot_agent.core import qnet, qtable
from robot_agent.core.q_agent import q_agent
from sim_server.world.batch import BatchWorld
from sim_server.world.config import WorldConfig
from swarm_batch.q_batch import Block, q_steps, run_q_batch, run_q_blocks
from swarm_batch.q_reference import run_stepwise
from swarm_common.rng import generator


def _agent_rewards(algorithm: str, params: object, episodes: int, steps: int,
                   seed: int) -> list[float]:
    """One QAgent driven on a one-arena BatchWorld, as the ROS world node drives it."""
    world = BatchWorld(WorldConfig(robots=1), 1, seed)
    agent = q_agent(algorithm, params, generator(seed, "test.learner"), episodes,  # type: ignore[arg-type]
                   episode_steps=steps)
    episode, rewards, step = 0, [], 0
    while not agent.done:
        out = agent.on_scan(step, world.proximity()[0, 0])
        rewards += [r.fitness for r in out.finished]
        if agent.done:
            break
        if out.evaluation != episode:  # a new episode id: the world re-poses first
            episode = out.evaluation
            world.randomise_poses()
        world.step(np.array([[[out.left, out.right]]]))
        step += 1
    return rewards


@pytest.mark.parametrize(("learner", "algorithm"), [("qlearn-table", "qlearn-table"),
                                                    ("qlearn-nn", "qlearn-nn")])
def test_batch_of_one_equals_the_agent(learner: str, algorithm: str) -> None:
    # Same generators, same world calls: the batched runner is the agent's schedule exactly.
    params = qtable.QTableParams() if learner == "qlearn-table" else qnet.QNetParams(
        learning_episodes=2)
    episodes, steps, seed = 3, 40, 5
    res = run_q_batch(learner, WorldConfig(robots=1), 1, episodes,  # type: ignore[arg-type]
                      generator(seed, "test.learner"), seed, params=params,
                      episode_steps=steps)
    expected = _agent_rewards(algorithm, params, episodes, steps, seed)
    assert len(expected) == episodes
    np.testing.assert_allclose(res.reward[0, 0], expected, rtol=0, atol=1e-12)


def test_shapes_records_and_determinism() -> None:
    counted: list[int] = []
    cfg = WorldConfig(robots=4)
    a = run_q_batch("qlearn-table", cfg, 3, 4, generator(1, "t"), 9, episode_steps=30,
                    progress=counted.append)
    b = run_q_batch("qlearn-table", cfg, 3, 4, generator(1, "t"), 9, episode_steps=30)
    assert a.reward.shape == a.f_v.shape == a.f_i.shape == (3, 4, 4)  # runs, robots, episodes
    np.testing.assert_array_equal(a.reward, b.reward)
    assert np.all((a.reward >= 0) & (a.reward <= 1))
    # The reward is the speed term times (1 - i_max) step by step, so its mean is at most the
    # mean speed term, and f_i is a mean of proximities.
    assert np.all(a.reward <= a.f_v + 1e-12) and np.all((a.f_i >= 0) & (a.f_i <= 1))
    np.testing.assert_allclose(a.episode_time, 30 * 0.032 * np.arange(1, 5))
    assert sum(counted) == q_steps(4, 30)
    c = run_q_batch("qlearn-table", cfg, 3, 4, generator(2, "t"), 9, episode_steps=30)
    assert not np.array_equal(a.reward, c.reward)


def test_table_learner_learns() -> None:
    # 1 robot, 6 runs, 30 episodes of 80 steps, with faster decays than the paper's so that
    # the policy turns greedy within the budget (T: 20 -> 20 / 1.003^2400 = 0.015): the
    # near-uniform random start (~0.34) rises to 0.66-0.79 (seeds 3, 11, 12, 13 measured).
    params = qtable.QTableParams(temperature_decay=1.003, alpha_decay=1.001)
    res = run_q_batch("qlearn-table", WorldConfig(robots=1), 6, 30, generator(3, "t"), 4,
                      params=params, episode_steps=80)
    curve = res.reward[:, 0].mean(axis=0)
    assert curve[:3].mean() < 0.45
    assert curve[-5:].mean() > curve[:3].mean() + 0.2


@pytest.mark.parametrize(("learner", "config", "params"), [
    ("qlearn-table", WorldConfig(robots=1), qtable.QTableParams()),
    ("qlearn-table", WorldConfig(robots=4), qtable.QTableParams(schedule="state")),
    ("qlearn-nn", WorldConfig(robots=1), qnet.QNetParams(learning_episodes=2)),
    ("qlearn-nn", WorldConfig(robots=4, wheel_acceleration=7.57),
     qnet.QNetParams(learning_episodes=2)),
    ("qlearn-nn", WorldConfig(robots=2, sensor_noise=False, wheel_slip=0.0), qnet.QNetParams()),
    ("qlearn-table", WorldConfig(robots=4, actuation_delay=1, contact_friction=1.0),
     qtable.QTableParams()),
    ("qlearn-nn", WorldConfig(robots=2, actuation_delay=1, wheel_acceleration=7.57),
     qnet.QNetParams(learning_episodes=2)),
], ids=["table 1", "table 4 per state", "network 1", "network 4 torque", "network no noise",
        "table 4 delay friction encoder", "network 2 delay torque encoder"])
def test_compiled_episodes_equal_the_step_by_step_loop(learner: str, config: WorldConfig,
                                                       params: object) -> None:
    # The compiled runner (whole episodes in numba) makes the numbers of the reference loop
    # (BatchWorld and the cores' act/update, one Python iteration per step), bit for bit.
    runs = 3 if config.robots < 4 else 9  # 9 x 4 learners: two lane chunks of the network
    speeds = "encoder" if config.actuation_delay else "command"
    args = (learner, config, runs, 3, generator(5, "t"), 7)
    fast = run_q_batch(*args, params=params, episode_steps=40,  # type: ignore[arg-type]
                       reward_speeds=speeds)
    args = (learner, config, runs, 3, generator(5, "t"), 7)
    slow = run_stepwise(*args, params=params, episode_steps=40,  # type: ignore[arg-type]
                        reward_speeds=speeds)
    for name in ("reward", "f_v", "f_i", "episode_time"):
        np.testing.assert_array_equal(getattr(fast, name), getattr(slow, name), err_msg=name)
    assert fast.robot_steps == slow.robot_steps
    if learner == "qlearn-nn":  # the final networks too
        assert fast.weights is not None and slow.weights is not None
        for a, b in zip(fast.weights, slow.weights, strict=True):
            np.testing.assert_array_equal(a, b)
    else:
        assert fast.weights is None and slow.weights is None


@pytest.mark.parametrize("learner", ["qlearn-table", "qlearn-nn"])
def test_stacked_blocks_are_the_blocks_alone(learner: str) -> None:
    # Blocks of runs with their own streams give the same numbers stacked in one batch as
    # each alone: what lets table4 spread a row's blocks over processes or a cluster.
    config = WorldConfig(robots=4)
    params = qnet.QNetParams(learning_episodes=2) if learner == "qlearn-nn" else None

    def blocks() -> list[Block]:
        return [Block(r, generator(3, "b", i), 100 + i) for i, r in enumerate([3, 5, 2])]

    together = run_q_blocks(learner, config, blocks(), 3, params=params,  # type: ignore[arg-type]
                            episode_steps=30)
    for block, got in zip(blocks(), together, strict=True):
        alone = run_q_batch(learner, config, block.runs, 3, block.rng,  # type: ignore[arg-type]
                            block.world_seed, params=params, episode_steps=30)
        np.testing.assert_array_equal(got.reward, alone.reward)
        np.testing.assert_array_equal(got.f_i, alone.f_i)
        assert got.robot_steps == alone.robot_steps


def test_encoder_speeds_are_what_the_robots_achieved() -> None:
    # The reward's speed term from the realised motion: a free robot's is its command's (a
    # lone robot far from the walls of a 10 m arena, no slip: the same run), a robot in a
    # small arena with sticky walls achieves much less than it commands (its actions all
    # drive it forward: wheel speeds 0.9 or 1).
    free = WorldConfig(robots=1, arena_size=10.0, wheel_slip=0.0)
    runs = {speeds: run_q_batch("qlearn-table", free, 2, 2, generator(5, "t"), 7,
                                episode_steps=60, reward_speeds=speeds)
            for speeds in ("command", "encoder")}
    np.testing.assert_allclose(runs["encoder"].f_v, runs["command"].f_v, rtol=0, atol=1e-9)
    boxed = WorldConfig(robots=1, arena_size=0.4, contact_friction=1.0)
    ahead = qtable.QTableParams(levels=(0.9, 1.0))
    runs = {speeds: run_q_batch("qlearn-table", boxed, 8, 2, generator(5, "t"), 7,
                                params=ahead, episode_steps=200, reward_speeds=speeds)
            for speeds in ("command", "encoder")}
    assert runs["encoder"].f_v.mean() < 0.5 * runs["command"].f_v.mean()
    with pytest.raises(ValueError, match="reward_speeds = 'odometer'"):
        run_q_batch("qlearn-table", boxed, 1, 1, generator(5, "t"), 7,
                    reward_speeds="odometer")  # type: ignore[arg-type]


def test_network_saturation_of_final_weights() -> None:
    # Zero weights: nothing saturated; huge ones: nearly everything; a NaN: diverged.
    from swarm_batch.tasks import network_saturation

    config = WorldConfig(robots=4)
    shape = (3, 4)
    w1, b1 = np.zeros((*shape, 18, 9)), np.zeros((*shape, 18))
    w2, b2 = np.zeros((*shape, 9, 18)), np.zeros((*shape, 9))
    calm = network_saturation(w1, b1, w2, b2, config)
    assert np.all(calm["hidden_saturation"] == 0) and np.all(calm["output_saturation"] == 0)
    assert not calm["diverged"].any()
    b1[1] = 50.0
    b2[1] = -50.0
    w1[2, 0, 0, 0] = np.nan
    wild = network_saturation(w1, b1, w2, b2, config)
    assert wild["hidden_saturation"][1] == 1.0 and wild["output_saturation"][1] == 1.0
    assert wild["hidden_saturation"][0] == 0.0
    assert wild["diverged"].tolist() == [False, False, True]
