"""The PettingZoo environment: PettingZoo's API and seed tests, agents, rewards, episodes."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test, parallel_seed_test

from robot_agent.core.fitness import step_fitness
from swarmlab.envs import parallel_env
from swarmlab.envs.parallel import ObstacleAvoidanceParallelEnv
from swarmlab.envs.single import ObstacleAvoidanceEnv


@pytest.mark.parametrize("kwargs", [
    {"robots": 4},
    {"robots": 3, "learners": 2, "actions": "discrete25", "observation": "binary",
     "episode_steps": 100},
])
def test_passes_pettingzoos_api_and_seed_tests(kwargs: dict[str, Any]) -> None:
    with pytest.warns(UserWarning, match="'options' ignored"):  # the API test's own option
        parallel_api_test(parallel_env(**kwargs), num_cycles=700)
    parallel_seed_test(lambda: parallel_env(**kwargs), num_cycles=200)


def test_agents_rewards_and_the_end_of_an_episode() -> None:
    env = parallel_env(robots=4, episode_steps=30)
    assert env.possible_agents == ["robot_0", "robot_1", "robot_2", "robot_3"]
    assert env.agents == []
    observations, infos = env.reset(seed=6)
    assert set(observations) == set(infos) == set(env.possible_agents)
    assert all(o.shape == (9,) and o.dtype == np.float32 for o in observations.values())
    space = env.action_space("robot_2")
    assert space is env.action_space("robot_2") and space is not env.action_space("robot_1")
    for agent in env.possible_agents:
        env.action_space(agent).seed(1)
    for k in range(30):
        actions = {a: env.action_space(a).sample() for a in env.agents}
        _, rewards, terminations, truncations, _ = env.step(actions)
        scans, wheels = env.arenas.scan()[0], env.arenas.commanded()[0]
        for i, agent in enumerate(env.possible_agents):
            np.testing.assert_array_equal(wheels[i], actions[agent])
            assert rewards[agent] == float(step_fitness(scans[i], wheels[i]))
        assert not any(terminations.values())
        assert all(truncations.values()) == (k == 29)
    assert env.agents == []
    with pytest.raises(RuntimeError, match="reset"):
        env.step({})


def test_one_learner_among_avoiders_is_the_single_env() -> None:
    kwargs: dict[str, Any] = {"robots": 3, "episode_steps": 40}
    par = ObstacleAvoidanceParallelEnv(learners=1, **kwargs)
    single = ObstacleAvoidanceEnv(**kwargs)
    p_obs, _ = par.reset(seed=13)
    s_obs, _ = single.reset(seed=13)
    assert np.array_equal(p_obs["robot_0"], s_obs)
    rng = np.random.default_rng(0)
    while par.agents:
        a = rng.uniform(-1, 1, 2).astype(np.float32)
        p_obs, p_rew, _, p_trunc, _ = par.step({"robot_0": a})
        s_obs, s_rew, _, s_trunc, _ = single.step(a)
        assert np.array_equal(p_obs["robot_0"], s_obs) and p_rew["robot_0"] == s_rew
        assert p_trunc["robot_0"] == s_trunc


def test_refusals() -> None:
    env = parallel_env(robots=2)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="missing"):
        env.step({"robot_0": np.zeros(2)})
    with pytest.raises(ValueError, match="unknown"):
        env.step({"robot_0": np.zeros(2), "robot_1": np.zeros(2), "robot_7": np.zeros(2)})
    with pytest.raises(KeyError, match="robot_2"):
        env.observation_space("robot_2")
    env.reset(options={"poses": [[0.1, 0.1, 0.0], [-0.2, -0.2, 1.0]]})
    np.testing.assert_allclose(env.arenas.poses()[0, :, :2],
                               [[0.1, 0.1], [-0.2, -0.2]])
