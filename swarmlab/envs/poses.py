"""Random start poses with one stream per arena, by the batch engine's rule.

`BatchWorld` draws the poses of all its arenas from one generator, so an arena's poses would
depend on how many arenas share the world. Here every arena has a generator of its own,
``generator(seed, "batch.pose")``, the very stream a one-arena `BatchWorld` of that seed
draws from, and the draws are the engine's own (`sim_server.world.batch.sample_poses` for
one arena). So arena i's poses equal those of a one-arena world of seed i
(tests/envs/test_task.py checks it bit for bit), whatever the other arenas do.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from sim_server.world.batch import sample_poses
from sim_server.world.config import WorldConfig
from swarm_common.rng import generator

__all__ = ["PoseStreams"]


class PoseStreams:
    """Start poses (arenas, robots, 3) of every episode, each arena from its own seed."""

    def __init__(self, config: WorldConfig, seeds: Sequence[int]) -> None:
        self.config = config
        self._rngs = [generator(int(s), "batch.pose") for s in seeds]
        self._last: np.ndarray | None = None
        n = config.robots
        self._pose = np.zeros((3, 1, n))  # one arena's x, y, heading
        self._all = np.ones((1, n), dtype=bool)

    def draw(self) -> np.ndarray:
        """The next episode's poses, a new float64 array (x, y in m, heading in (-pi, pi]).

        With `config.randomise_poses` false only the first call draws; later ones repeat it
        (the engine's rule: a world made at random poses keeps them).
        """
        if self._last is not None and not self.config.randomise_poses:
            return self._last.copy()
        out = np.empty((len(self._rngs), self.config.robots, 3))
        x, y, th = self._pose
        for k, rng in enumerate(self._rngs):  # once an episode, ~20 us an arena
            sample_poses(rng, self.config, x, y, th, self._all)
            out[k] = np.moveaxis(self._pose[:, 0], 0, -1)
        self._last = out
        return out.copy()
