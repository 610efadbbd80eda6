"""The single Gymnasium environment: the API checker, seeding, the reward, truncation."""

from __future__ import annotations

import math
from typing import Any

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from robot_agent.core import q_agent, qnet, qtable
from robot_agent.core.fitness import step_fitness
from swarm_common.rng import generator
from swarmlab.envs import ENV_ID
from swarmlab.envs.single import ObstacleAvoidanceEnv


@pytest.mark.parametrize("kwargs", [
    {},
    {"robots": 4, "actions": "discrete25", "observation": "binary"},
    {"robots": 2, "actions": "discrete9", "others": (0.5, 0.3), "episode_steps": 40},
])
def test_passes_gymnasiums_checker(kwargs: dict[str, Any]) -> None:
    env = gymnasium.make(ENV_ID, **kwargs)
    check_env(env.unwrapped)
    env.close()


def test_spaces() -> None:
    env = ObstacleAvoidanceEnv()
    assert env.observation_space == gymnasium.spaces.Box(0, 1, (9,), np.float32)
    assert env.action_space == gymnasium.spaces.Box(-1, 1, (2,), np.float32)
    assert ObstacleAvoidanceEnv(actions="discrete9").action_space == gymnasium.spaces.Discrete(9)
    assert ObstacleAvoidanceEnv(actions="discrete25").action_space.n == 25  # type: ignore[attr-defined]
    assert ObstacleAvoidanceEnv(observation="binary").observation_space.n == 512  # type: ignore[attr-defined]
    obs, info = env.reset(seed=0)
    assert obs.dtype == np.float32 and obs.shape == (9,) and info == {}


def _rollout(env: gymnasium.Env[Any, Any], seed: int, steps: int, action_seed: int = 0
             ) -> tuple[list[np.ndarray], list[float]]:
    env.action_space.seed(action_seed)
    obs, _ = env.reset(seed=seed)
    observations, rewards = [obs], []
    for _ in range(steps):
        obs, reward, _, truncated, _ = env.step(env.action_space.sample())
        observations.append(obs)
        rewards.append(float(reward))
        if truncated:
            obs, _ = env.reset()
            observations.append(obs)
    return observations, rewards


@pytest.mark.parametrize("kwargs", [{}, {"robots": 3, "actions": "discrete25"}])
def test_same_seed_same_episodes(kwargs: dict[str, Any]) -> None:
    # Two episodes (the second from reset() without a seed), noise and slip on.
    kwargs = {**kwargs, "episode_steps": 60}
    a = _rollout(ObstacleAvoidanceEnv(**kwargs), 11, 150)
    b = _rollout(ObstacleAvoidanceEnv(**kwargs), 11, 150)
    c = _rollout(ObstacleAvoidanceEnv(**kwargs), 12, 150)
    assert all(np.array_equal(x, y) for x, y in zip(a[0], b[0], strict=True))
    assert a[1] == b[1]
    assert not np.array_equal(a[0][0], c[0][0]) or a[1] != c[1]
    # A reused env seeded again repeats itself too.
    env = ObstacleAvoidanceEnv(**kwargs)
    _rollout(env, 5, 30)
    again = _rollout(env, 11, 150)
    assert a[1] == again[1]


@pytest.mark.parametrize("actions", ["continuous", "discrete9", "discrete25"])
def test_reward_is_the_fitness_per_step_term(actions: str) -> None:
    env = ObstacleAvoidanceEnv(robots=2, actions=actions)
    env.reset(seed=3)
    env.action_space.seed(3)
    arenas = env.arenas
    for k in range(200):
        action: Any = env.action_space.sample()
        if actions == "continuous" and k % 7 == 0:
            action = np.array([2.5, np.nan], dtype=np.float32)  # clipped, and read as 0
        _, reward, _, _, _ = env.step(action)
        wheels = arenas.commanded()[0, 0]
        if actions == "continuous":
            expected_wheels = np.nan_to_num(np.clip(np.asarray(action, np.float64), -1, 1))
        else:
            levels = (qnet.QNetParams.levels if actions == "discrete9"
                      else qtable.QTableParams.levels)
            expected_wheels = qtable.action_wheels(action, levels)
        np.testing.assert_array_equal(wheels, expected_wheels)
        # Judged on the scan that answers the action (the new observation), to the bit.
        assert reward == float(step_fitness(arenas.scan()[0, 0], wheels))


def _table_agent(params: qtable.QTableParams, rng: np.random.Generator, episodes: int,
                 steps: int) -> q_agent.QTableAgent:
    return q_agent.QTableAgent(params, rng, episodes, steps)


def test_reward_is_the_q_learners_reward() -> None:
    # A table Q-learner driven through the env, fed the env's own (float64) scans: its
    # episode fitness (mean reward, computed on board) is the mean of the env's rewards.
    steps = 625
    env = ObstacleAvoidanceEnv(actions="discrete25", episode_steps=steps)
    agent = _table_agent(qtable.QTableParams(), generator(4, "test.envs"), 1, steps)
    env.reset(seed=4)
    scan = env.arenas.scan()[0, 0]
    out = agent.on_scan(0, scan)  # the settling scan: a zero-speed answer, not an env step
    assert (out.left, out.right) == (0.0, 0.0)
    rewards: list[float] = []
    truncated, k = False, 1
    while not truncated:
        out = agent.on_scan(k, scan)
        action = agent.prev_action
        assert qtable.action_wheels(action).tolist() == [out.left, out.right]
        _, reward, _, truncated, _ = env.step(action)
        rewards.append(reward)
        scan = env.arenas.scan()[0, 0]
        k += 1
    (result,) = agent.on_scan(k, scan).finished  # the scan answering the last action
    assert len(rewards) == steps == result.steps
    assert math.fsum(rewards) / steps == pytest.approx(result.fitness, abs=1e-12)


def test_driving_into_a_wall_scores_low() -> None:
    # Robot 0.136 m from the +x wall, heading at it, full speed ahead: free at first, then
    # pressed against the wall (i_max ~ 1) for the rest.
    env = ObstacleAvoidanceEnv()
    env.reset(seed=1, options={"poses": [[0.3, 0.0, 0.0]]})
    rewards = [env.step(np.array([1.0, 1.0], dtype=np.float32))[1] for _ in range(60)]
    assert rewards[0] > 0.9
    assert max(rewards[30:]) < 0.05
    x = env.arenas.poses()[0, 0, 0]
    assert x == pytest.approx(0.5 - 0.064, abs=1e-3)


def test_truncates_at_the_configured_length() -> None:
    env = gymnasium.make(ENV_ID, episode_steps=50)
    env.reset(seed=0)
    flags = [env.step(env.action_space.sample())[2:4] for _ in range(50)]
    assert flags[:-1] == [(False, False)] * 49 and flags[-1] == (False, True)
    with pytest.raises(RuntimeError, match="call reset"):
        env.unwrapped.step(env.action_space.sample())
    env.reset()
    assert env.step(env.action_space.sample())[3] is False


def test_start_poses_and_options() -> None:
    env = ObstacleAvoidanceEnv(robots=3)
    env.reset(seed=2)
    first = env.arenas.poses()
    env.reset()
    assert not np.array_equal(first, env.arenas.poses())
    env.reset(seed=2)
    np.testing.assert_array_equal(first, env.arenas.poses())
    poses = np.array([[0.0, 0.0, 0.5], [0.2, 0.2, -1.0], [-0.3, 0.1, 3.0]])
    env.reset(options={"poses": poses})
    np.testing.assert_allclose(env.arenas.poses()[0], poses, atol=1e-12)
    cases: list[tuple[dict[str, Any], str]] = [({"poses": [[0.0, 0.0, 0.0]] * 3}, "overlap"),
                       ({"poses": [[0.49, 0.0, 0.0], [0.2, 0.2, 0], [-0.3, 0, 0]]}, "outside"),
                       ({"poses": [[0.0, 0.0, 0.0]]}, "expected"),
                       ({"pose": poses}, "unknown reset option")]
    for bad, match in cases:
        with pytest.raises(ValueError, match=match):
            env.reset(options=bad)


def test_bad_settings_and_actions_are_refused() -> None:
    from swarm_common.config import ConfigError

    cases: list[tuple[dict[str, Any], str]] = [
        ({"actions": "discrete4"}, "actions"), ({"observation": "image"}, "observation"),
        ({"others": "chase"}, "others"), ({"others": (2.0, 0.0)}, "others"),
        ({"episode_steps": 0}, "episode_steps"),
        ({"robots": 2, "world": {"robots": 3}}, "contradicts"),
        ({"world": {"sensor_nois": False}}, "sensor_nois"),
    ]
    for kwargs, match in cases:
        with pytest.raises(ConfigError, match=match):
            ObstacleAvoidanceEnv(**kwargs)
    env = ObstacleAvoidanceEnv(world={"sensor_noise": False, "arena_size": 2.0}, robots=2)
    assert env.task.world.arena_size == 2.0 and env.task.robots == 2
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(2))
    env.reset(seed=0)
    with pytest.raises(ValueError, match="expected"):
        env.step(np.zeros(3))
    discrete = ObstacleAvoidanceEnv(actions="discrete9")
    discrete.reset(seed=0)
    with pytest.raises(ValueError, match="out of range"):
        discrete.step(9)
