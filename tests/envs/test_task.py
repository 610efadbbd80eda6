"""The task's parts: per-arena pose streams (the engine's rule), the compiled arithmetic."""

from __future__ import annotations

import numpy as np
import pytest

from robot_agent.core.fitness import step_fitness
from sim_server.world.batch import BatchWorld
from sim_server.world.config import WorldConfig
from swarmlab.envs import kernels
from swarmlab.envs.poses import PoseStreams


@pytest.mark.parametrize("config", [WorldConfig(robots=1), WorldConfig(robots=4),
                                    WorldConfig(robots=8, arena_size=1.2, pose_clearance=0.03),
                                    WorldConfig(robots=2, randomise_poses=False)])
def test_pose_streams_are_one_arena_engines(config: WorldConfig) -> None:
    # Arena i's poses, episode after episode, are those of a one-arena BatchWorld of seed i
    # (made at random poses, then randomise_poses() per episode), to the bit.
    seeds = [3, 40, 41]
    streams = PoseStreams(config, seeds)
    worlds = [BatchWorld(config, 1, s) for s in seeds]
    for episode in range(4):
        if episode:
            for w in worlds:
                w.randomise_poses()
        np.testing.assert_array_equal(streams.draw(), np.concatenate([w.poses() for w in worlds]))


def test_compiled_rewards_and_commands_are_the_reference_ones() -> None:
    rng = np.random.default_rng(0)
    scan = rng.random((50, 3, 9))
    scan[rng.random((50, 3, 9)) < 0.5] = 0.0
    wheels = rng.uniform(-1, 1, (50, 3, 2))
    out = np.empty((50, 2))
    kernels.step_rewards(scan, wheels, out)
    np.testing.assert_array_equal(out, step_fitness(scan[:, :2], wheels[:, :2]))
    actions = rng.uniform(-3, 3, (50, 2, 2))
    actions[0, 0] = [np.nan, np.inf]
    actions[1, 1] = [-np.inf, -0.0]
    commanded = np.full((50, 3, 2), 9.0)
    kernels.commanded_wheels(actions, commanded)
    expected = np.where(np.isfinite(actions), actions, 0.0).clip(-1, 1)  # BatchWorld.step's rule
    np.testing.assert_array_equal(commanded[:, :2], expected)
    assert (commanded[:, 2] == 9.0).all()  # the other robots' commands are left alone
