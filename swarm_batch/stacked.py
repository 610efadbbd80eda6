"""Blocks of arenas stacked in one set of arrays, each block drawing from its own random
streams: the batch engine's face for loops of whole episodes that never return to Python.

`BatchWorld` (`sim_server/world/batch.py`) steps its arenas from Python, a control period
at a time (~40 us of calls per step, which the long, narrow Q-learning rows of Table IV would
pay a million times). `StackedWorlds` holds blocks b = 0, 1, ... of arenas in one
`batch_step.Arrays`, so that a learner's compiled loop can call the engine's own `step` and
`read` (`sim_server/world/batch_step.py`, the one definition of both, which `BatchWorld`
calls too). Block b is, number for number, a `BatchWorld(config, runs[b], seeds[b])`: the
same kernels on the same random numbers. What stays in Python, once per episode: the random
poses (each block's own `BatchWorld.randomise_poses`, read back with `poses()`), and the
random numbers, drawn in advance from each block's generators (``generator(seed,
"batch.sensor")`` and ``"batch.slip"``, the engine's documented streams) in the order the
engine draws them: slip factors for every step of the episode, and enough sensor normals for
every read (the surplus stays in the buffer for the next episode, so the stream is consumed
exactly as the engine consumes it). A test drives both faces and compares them bit for bit.

Blocks make results independent of how work is grouped: a block's numbers depend on its
seed and size only, whether it runs alone or stacked with others (in one process, in
several, or on a cluster).
"""

from __future__ import annotations

import numpy as np

from sim_server.world import batch_step
from sim_server.world.batch import BatchWorld
from sim_server.world.batch_step import BEAMS, Arrays, Constants, read, step
from sim_server.world.config import WorldConfig
from swarm_common.rng import generator

__all__ = ["BEAMS", "Arrays", "Constants", "StackedWorlds", "read", "step"]


class StackedWorlds:
    """Blocks of arenas stepped together: block b has ``runs[b]`` arenas and the streams of
    ``BatchWorld(config, runs[b], seeds[b])``.

    `arrays` and `constants` go to the compiled `read` and `step`. Per episode of ``steps``
    control steps with ``reads`` reads: `randomise` (new poses, as every episode starts),
    `prepare(steps, reads)` (the random numbers), then the compiled loop.
    """

    def __init__(self, config: WorldConfig, runs: list[int], seeds: list[int],
                 odometry: bool = False) -> None:
        """``odometry``: keep each step's realised forward speeds in ``arrays.forward``."""
        if not runs or len(runs) != len(seeds) or min(runs) < 1:
            raise ValueError(f"runs {runs} and seeds {seeds}: one positive count per seed")
        self.config = config
        self.robots = config.robots
        self.runs = [int(r) for r in runs]
        self.worlds = sum(self.runs)
        # Each block's own engine samples its poses (and nothing else).
        self._posers = [BatchWorld(config, r, int(s)) for r, s in zip(runs, seeds, strict=True)]
        self._sensor = [generator(int(s), "batch.sensor") for s in seeds]
        self._slip = [generator(int(s), "batch.slip") for s in seeds]
        self.constants = batch_step.constants(config, odometry=odometry)
        self.arrays = batch_step.arrays(config, self.runs)
        self._normal_end = np.zeros(len(runs), dtype=np.int64)
        self._normal_region = np.zeros(len(runs) + 1, dtype=np.int64)
        self._load_poses()

    @property
    def block_start(self) -> np.ndarray:
        return self.arrays.block_start

    def _load_poses(self) -> None:
        a = self.arrays
        for b, poser in enumerate(self._posers):
            w0, w1 = a.block_start[b], a.block_start[b + 1]
            p = poser.poses()
            a.x[w0:w1], a.y[w0:w1] = p[..., 0], p[..., 1]
            heading = np.ascontiguousarray(p[..., 2]).reshape(-1)
            a.th[w0:w1] = heading.reshape(w1 - w0, -1)
            # as BatchWorld computes them from the sampled headings
            a.c[w0:w1] = np.cos(heading).reshape(w1 - w0, -1)
            a.s[w0:w1] = np.sin(heading).reshape(w1 - w0, -1)

    def randomise(self) -> None:
        """New random poses for every robot (each block's `BatchWorld.randomise_poses`),
        placed at rest; nothing if `config.randomise_poses` is false."""
        if not self.config.randomise_poses:
            return
        for poser in self._posers:
            poser.randomise_poses()
        self._load_poses()
        self.arrays.speed.fill(0.0)
        self.arrays.pending.fill(0.0)

    def prepare(self, steps: int, reads: int) -> None:
        """Draw the slip uniforms of the next ``steps`` steps (step t of them is `step`'s t)
        and make sure every block has the sensor normals of ``reads`` more reads."""
        a, n = self.arrays, self.robots
        if self.constants.slip > 0.0:
            sizes = [steps * r * n * 2 for r in self.runs]
            if a.slip.size != sum(sizes):
                self.arrays = a = a._replace(slip=np.empty(sum(sizes)))
                a.slip_start[:] = np.concatenate([[0], np.cumsum(sizes)[:-1]])
            for b, rng in enumerate(self._slip):
                start = a.slip_start[b]
                rng.random(out=a.slip[start:start + sizes[b]])
        if not self.constants.noise:
            return
        need = [reads * r * n * BEAMS for r in self.runs]
        if a.normals.size < 2 * sum(need):  # (re)allocate: each block a region of 2 x need
            old = a.normals
            regions = np.concatenate([[0], np.cumsum([2 * x for x in need])]).astype(np.int64)
            normals = np.empty(int(regions[-1]))
            for b in range(len(need)):  # keep what is left unused
                left = old[a.normal_pos[b]:self._normal_end[b]]
                normals[regions[b]:regions[b] + left.size] = left
                a.normal_pos[b] = regions[b]
                self._normal_end[b] = regions[b] + left.size
            self._normal_region = regions
            self.arrays = a = a._replace(normals=normals)
        for b, rng in enumerate(self._sensor):
            start, end = self._normal_region[b], self._normal_region[b + 1]
            unused = int(self._normal_end[b] - a.normal_pos[b])
            if unused >= need[b]:
                continue
            a.normals[start:start + unused] = a.normals[a.normal_pos[b]:self._normal_end[b]].copy()
            rng.standard_normal(out=a.normals[start + unused:end])
            a.normal_pos[b] = start
            self._normal_end[b] = end
