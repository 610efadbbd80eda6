"""Random start poses with one stream per arena, by the batch engine's rule.

`BatchWorld` draws the poses of all its arenas from one generator, so an arena's poses would
depend on how many arenas share the world. Here every arena has a generator of its own,
``generator(seed, "batch.pose")``, the very stream a one-arena `BatchWorld` of that seed
draws from, and the draws are the engine's (`BatchWorld._sample_poses` for one arena): robot
by robot, x and y uniform in the square where the body plus `pose_clearance` clears the
walls, redrawn until clear of the robots already placed; then every heading uniform in
[-pi, pi), -pi read as pi. So arena i's poses equal those of a one-arena world of seed i
(tests/envs/test_poses.py checks it bit for bit), whatever the other arenas do.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from sim_server.world.config import WorldConfig
from sim_server.world.khepera import KHEPERA
from swarm_common.rng import generator

__all__ = ["PoseStreams"]

_MAX_ROUNDS = 100_000  # as the engine: a clear pose is then all but impossible


class PoseStreams:
    """Start poses (arenas, robots, 3) of every episode, each arena from its own seed."""

    def __init__(self, config: WorldConfig, seeds: Sequence[int]) -> None:
        self.config = config
        self._rngs = [generator(int(s), "batch.pose") for s in seeds]
        self._last: np.ndarray | None = None

    def draw(self) -> np.ndarray:
        """The next episode's poses, a new float64 array (x, y in m, heading in (-pi, pi]).

        With `config.randomise_poses` false only the first call draws; later ones repeat it
        (the engine's rule: a world made at random poses keeps them).
        """
        if self._last is not None and not self.config.randomise_poses:
            return self._last.copy()
        cfg = self.config
        n = cfg.robots
        limit = cfg.half_size - KHEPERA.body_radius - cfg.pose_clearance
        min_sq = (2.0 * KHEPERA.body_radius + cfg.pose_clearance) ** 2
        rows: list[list[float]] = []  # x, y and heading of every robot of every arena
        for rng in self._rngs:  # once an episode, a few microseconds an arena
            xs: list[float] = []
            ys: list[float] = []
            for i in range(n):
                for _ in range(_MAX_ROUNDS):
                    cx, cy = rng.uniform(-limit, limit, size=2).tolist()
                    if all((x - cx) * (x - cx) + (y - cy) * (y - cy) >= min_sq
                           for x, y in zip(xs, ys, strict=True)):
                        break
                else:
                    raise RuntimeError(
                        f"no free pose for robot {i} after {_MAX_ROUNDS} attempts; use fewer "
                        "robots, a larger arena_size or a smaller pose_clearance")
                xs.append(cx)
                ys.append(cy)
            headings = rng.uniform(-math.pi, math.pi, size=n).tolist()
            for x, y, h in zip(xs, ys, headings, strict=True):
                rows.append([x, y, math.pi if h <= -math.pi else h])
        out = np.array(rows).reshape(len(self._rngs), n, 3)
        self._last = out
        return out.copy()
