"""The native vector environment: one engine for N arenas, autoreset, and N single envs."""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import data_equivalence
from gymnasium.vector import AutoresetMode

from swarmlab.envs import ENV_ID
from swarmlab.envs.single import ObstacleAvoidanceEnv
from swarmlab.envs.vector import ObstacleAvoidanceVectorEnv

NOISE_FREE = {"sensor_noise": False, "wheel_slip": 0.0}


def _actions(env: Any, steps: int, seed: int = 0) -> list[Any]:
    env.action_space.seed(seed)
    return [env.action_space.sample() for _ in range(steps)]


def _play(env: Any, seed: int, actions: list[Any]) -> list[tuple[Any, ...]]:
    obs, _ = env.reset(seed=seed)
    out: list[tuple[Any, ...]] = [(obs,)]
    for a in actions:
        out.append(env.step(a)[:4])
    return out


def test_make_vec_gives_the_native_env_and_its_spaces() -> None:
    envs = gymnasium.make_vec(ENV_ID, num_envs=5)
    assert isinstance(envs, ObstacleAvoidanceVectorEnv)
    assert envs.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    assert envs.observation_space.shape == (5, 9) and envs.action_space.shape == (5, 2)
    obs, info = envs.reset(seed=0)
    assert obs in envs.observation_space and info == {}
    obs2, rewards, terminated, truncated, _ = envs.step(envs.action_space.sample())
    assert obs2 in envs.observation_space and obs2.dtype == np.float32
    assert rewards.shape == (5,) and rewards.dtype == np.float64
    assert terminated.dtype == truncated.dtype == np.bool_ and not terminated.any()
    assert not np.shares_memory(obs, obs2)
    discrete = gymnasium.make_vec(ENV_ID, num_envs=3, actions="discrete9", observation="binary")
    assert discrete.action_space == gymnasium.spaces.MultiDiscrete([9, 9, 9])
    obs, _ = discrete.reset(seed=1)
    assert obs in discrete.observation_space and obs.dtype == np.int64
    assert discrete.step(discrete.action_space.sample())[0] in discrete.observation_space


def test_next_step_autoreset() -> None:
    envs = ObstacleAvoidanceVectorEnv(4, episode_steps=3)
    envs.reset(seed=2)
    first_poses = envs.arenas.poses()
    a = np.full((4, 2), 0.5, dtype=np.float32)
    flags = [envs.step(a)[3].tolist() for _ in range(3)]
    assert flags == [[False] * 4, [False] * 4, [True] * 4]
    # The next step resets every arena: its actions are ignored, reward 0, not truncated.
    _, rewards, terminated, truncated, _ = envs.step(np.full((4, 2), np.nan))
    assert rewards.tolist() == [0.0] * 4 and not truncated.any() and not terminated.any()
    assert not np.array_equal(first_poses, envs.arenas.poses())
    assert envs.arenas.steps == 0
    assert [envs.step(a)[3].any() for _ in range(3)] == [False, False, True]


def test_same_step_autoreset_matches_next_step() -> None:
    kwargs: dict[str, Any] = {"num_envs": 3, "episode_steps": 4}
    nxt = ObstacleAvoidanceVectorEnv(**kwargs)
    same = ObstacleAvoidanceVectorEnv(**kwargs, autoreset_mode="SameStep")
    assert same.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    nxt.reset(seed=9)
    same.reset(seed=9)
    a = np.zeros((3, 2), dtype=np.float32) + 0.3
    for _ in range(3):
        assert data_equivalence(nxt.step(a), same.step(a), exact=True)
    n_obs, n_rew, _, n_trunc, _ = nxt.step(a)
    s_obs, s_rew, _, s_trunc, infos = same.step(a)
    assert n_trunc.all() and s_trunc.all() and np.array_equal(n_rew, s_rew)
    assert infos["_final_obs"].all() and infos["_final_info"].all()
    assert all(np.array_equal(f, o) for f, o in zip(infos["final_obs"], n_obs, strict=True))
    reset_obs = nxt.step(a)[0]  # NEXT_STEP's reset step
    assert np.array_equal(s_obs, reset_obs)


def test_one_arena_is_the_single_env_exactly() -> None:
    # Noise and slip on, three episodes: the same engine calls with the same seed.
    kwargs: dict[str, Any] = {"robots": 2, "episode_steps": 20}
    vec = ObstacleAvoidanceVectorEnv(1, **kwargs)
    single = ObstacleAvoidanceEnv(**kwargs)
    actions = _actions(vec, 62)
    vec_out = _play(vec, 5, actions)
    obs, _ = single.reset(seed=5)
    assert np.array_equal(vec_out[0][0][0], obs)
    ended = False
    for a, (v_obs, v_rew, _, v_trunc) in zip(actions, vec_out[1:], strict=True):
        if ended:  # the vector env's autoreset step
            obs, _ = single.reset()
            ended = False
            assert np.array_equal(v_obs[0], obs) and v_rew[0] == 0.0
            continue
        obs, reward, _, ended, _ = single.step(a[0])
        assert np.array_equal(v_obs[0], obs) and v_rew[0] == reward and v_trunc[0] == ended


@pytest.mark.parametrize("robots", [1, 3])
def test_noise_free_arenas_are_single_envs_seeded_alike(robots: int) -> None:
    # Gymnasium's SyncVectorEnv of 4 single envs seeds env i with s + i, as our arenas are.
    kwargs: dict[str, Any] = {"robots": robots, "episode_steps": 25, "world": NOISE_FREE}
    native = gymnasium.make_vec(ENV_ID, num_envs=4, **kwargs)
    sync = gymnasium.make_vec(ENV_ID, num_envs=4, vectorization_mode="sync", **kwargs)
    assert isinstance(sync, gymnasium.vector.SyncVectorEnv)
    actions = _actions(native, 60)  # two episodes and a half
    for a, b in zip(_play(native, 3, actions), _play(sync, 3, actions), strict=True):
        assert data_equivalence(a, b, exact=True)


def test_with_noise_start_poses_are_still_the_single_envs() -> None:
    # Sensor noise and slip of all arenas come from shared streams (trajectories differ), but
    # every arena's start poses come from its own seed, in every episode, whatever N.
    vec = ObstacleAvoidanceVectorEnv(3, robots=4, episode_steps=5)
    other = ObstacleAvoidanceVectorEnv(5, robots=4, episode_steps=5)
    singles = [ObstacleAvoidanceEnv(robots=4, episode_steps=5) for _ in range(3)]
    vec.reset(seed=20)
    other.reset(seed=20)
    for i, env in enumerate(singles):
        env.reset(seed=20 + i)
    zero = np.zeros((3, 2), dtype=np.float32)
    for _episode in range(3):
        poses = vec.arenas.poses()
        np.testing.assert_array_equal(poses, other.arenas.poses()[:3])
        for i, env in enumerate(singles):
            np.testing.assert_array_equal(poses[i], env.arenas.poses()[0])
            for _ in range(5):
                env.step(zero[0])
            env.reset()
        for _ in range(6):  # five steps and the autoreset step
            vec.step(zero)
            other.step(np.zeros((5, 2), dtype=np.float32))


def test_seeds_and_determinism() -> None:
    vec = ObstacleAvoidanceVectorEnv(2, episode_steps=30)
    actions = _actions(vec, 70)
    a, b = _play(vec, 8, actions), _play(ObstacleAvoidanceVectorEnv(2, episode_steps=30), 8,
                                         actions)
    assert data_equivalence(a, b, exact=True)
    assert not data_equivalence(a, _play(vec, 9, actions), exact=True)
    # One seed per arena: arena 1 of seeds [7, 3] starts as a single env of seed 3.
    vec.reset(seed=[7, 3])
    single = ObstacleAvoidanceEnv()
    single.reset(seed=3)
    np.testing.assert_array_equal(vec.arenas.poses()[1], single.arenas.poses()[0])
    unseeded = ObstacleAvoidanceVectorEnv(2)
    assert unseeded.reset()[0] in unseeded.observation_space


def test_refusals() -> None:
    with pytest.raises(ValueError, match="DISABLED"):
        ObstacleAvoidanceVectorEnv(2, autoreset_mode=AutoresetMode.DISABLED)
    envs = ObstacleAvoidanceVectorEnv(2)
    with pytest.raises(RuntimeError, match="reset"):
        envs.step(np.zeros((2, 2)))
    envs.reset(seed=0)
    with pytest.raises(ValueError, match=r"\(2, 2\)"):
        envs.step(np.zeros((2,)))
    with pytest.raises(ValueError, match="one each"):
        envs.reset(seed=[1, 2, 3])
    with pytest.raises(ValueError, match="poses"):
        envs.reset(options={"poses": np.zeros((3, 1, 3))})
