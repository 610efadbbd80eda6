"""The batch engine's control step and sensor read as compiled functions, for loops of whole
episodes that never return to Python, over blocks of arenas stacked in one set of arrays,
each block drawing from its own random streams.

`BatchWorld` (`sim_server/world/batch.py`) is the engine; its per-call cost (~40 us of NumPy
calls per control step around the compiled kernels) is what the long, narrow Q-learning rows
of Table IV paid a million times. `StackedWorlds` keeps the same state and makes the same
random draws for blocks b = 0, 1, ... of arenas: block b is, number for number, a
`BatchWorld(config, runs[b], seeds[b])` stepped and read as `q_batch` steps it (a test drives
both and compares them bit for bit), but the steps and reads are numba functions (`step`,
`read`) that call the engine's own kernels (`batch_kernels.advance`, `beam_distances`,
`noisy_reading`) with the engine's constants, so a learner's loop can run them in
compiled code. What stays in Python, once per episode: the random poses (each block's own
`BatchWorld.randomise_poses`, read back with `poses()`), and the random numbers, drawn in
advance from each block's generators (``generator(seed, "batch.sensor")`` and
``"batch.slip"``, the engine's documented streams) in the order the engine would draw them:
slip factors for every step of the episode, and enough sensor normals for every read (the
surplus stays in the buffer for the next episode, so the stream is consumed exactly as the
engine consumes it).

Blocks make results independent of how work is grouped: a block's numbers depend on its
seed and size only, whether it runs alone or stacked with others (in one process, in
several, or on a cluster).

This module mirrors `BatchWorld.step` and `BatchWorld._read`: a change there must be made
here too (the bit-for-bit test fails otherwise); `check_config` refuses world options it does
not know.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import numba
import numpy as np

from sim_server.world import batch as engine
from sim_server.world import sensor
from sim_server.world.batch import BatchWorld
from sim_server.world.batch_kernels import (
    advance,
    beam_distances,
    noisy_reading,
    realised_speeds,
)
from sim_server.world.config import WorldConfig
from sim_server.world.khepera import KHEPERA
from swarm_common import jitcache
from swarm_common.rng import generator

jitcache.install()  # its cached kernels go stale with every project file it imports

__all__ = ["Arrays", "Constants", "StackedWorlds", "check_config", "read", "step"]

BEAMS = KHEPERA.sensors
# The WorldConfig fields whose meaning `step` and `read` reproduce.
_KNOWN = {"robots", "arena_size", "control_period", "physics_substeps", "sensor_noise",
          "wheel_slip", "wheel_acceleration", "randomise_poses", "pose_clearance",
          "actuation_delay", "contact_friction"}


def check_config(config: WorldConfig) -> None:
    """Refuse a WorldConfig with options this mirror of the engine does not know."""
    unknown = {f.name for f in dataclasses.fields(config)} - _KNOWN
    if unknown:
        raise NotImplementedError(
            f"swarm_batch.stacked does not reproduce WorldConfig.{', '.join(sorted(unknown))}"
            " yet: update it together with BatchWorld")


class Arrays(NamedTuple):
    """The state, scratch and random buffers of stacked blocks (W arenas of n robots)."""

    x: np.ndarray  # (W, n) centres, headings and the headings' cos and sin
    y: np.ndarray
    th: np.ndarray
    c: np.ndarray
    s: np.ndarray
    speed: np.ndarray  # (W, n, 2) realised wheel speeds (torque-limited drive)
    wheels: np.ndarray  # (W, n, 2) scratch: the step's realised speeds
    dist: np.ndarray  # (W, n, 9) scratch: beam distances
    cos_a: np.ndarray  # (9,) beam angles in the robot frame
    sin_a: np.ndarray
    raw_std: np.ndarray  # the sensor model's tables (batch.py)
    prox: np.ndarray
    block_start: np.ndarray  # (B + 1,) first arena of each block, then W
    normals: np.ndarray  # sensor noise: each block's region of standard normals
    normal_pos: np.ndarray  # (B,) the next unused normal of each block
    slip: np.ndarray  # slip uniforms of the current episode, block after block
    slip_start: np.ndarray  # (B,) where each block's uniforms start
    pending: np.ndarray  # (d, W, n, 2) commands not yet applied (actuation delay d)
    due: np.ndarray  # (1,) the oldest of them
    before: np.ndarray  # (4, W, n) x, y, cos, sin before the last step (with odometry)
    turn: np.ndarray  # (W, n) its heading change
    forward: np.ndarray  # (W, n) realised forward speeds of the last step (with odometry)


class Constants(NamedTuple):
    """The engine's constants for one WorldConfig (as `BatchWorld.__init__` derives them)."""

    half_size: float
    radius: float
    sensor_radius: float
    limit: float  # wall clamp of a centre
    dt: float  # physics substep
    substeps: int
    max_speed: float
    separation: float
    tolerance: float
    iterations: int
    noise: bool
    cutoff: float
    reach: float  # beams are exact up to it (`batch.READ_REACH`)
    max_range: float
    cell: float
    raw_top: float
    proximity_range: float
    slip: float
    two_slip: float
    one_minus_slip: float
    speed_limit: float  # inf: the kinematic drive
    friction: float  # contact friction coefficient
    odometry: bool  # keep `forward`, the realised speeds (BatchWorld.realised_speed)
    period: float  # control period


@numba.njit(cache=True, nogil=True, error_model="numpy", forceinline=True)
def read(a: Arrays, k: Constants, out: np.ndarray) -> None:
    """out (W, n, 9) <- every robot's proximities in the current state, as `BatchWorld.
    proximity` (its `_read`): noise drawn from each block's normals, in (arena, robot, beam)
    order for the beams that end within the cutoff."""
    beam_distances(a.x, a.y, a.c, a.s, a.cos_a, a.sin_a, k.half_size, k.radius,
                   k.sensor_radius, a.dist, k.reach)
    flat = a.dist.reshape(-1)
    o = out.reshape(-1)
    per_world = a.dist.shape[1] * a.dist.shape[2]
    if not k.noise:
        for f in range(flat.shape[0]):
            v = 1.0 - flat[f] / k.proximity_range
            o[f] = min(max(v, 0.0), 1.0)
        return
    for b in range(a.block_start.shape[0] - 1):
        pos = a.normal_pos[b]
        for f in range(a.block_start[b] * per_world, a.block_start[b + 1] * per_world):
            if flat[f] < k.cutoff:
                o[f] = noisy_reading(flat[f], a.normals[pos], a.raw_std, a.prox, k.max_range,
                                     k.cell, k.raw_top)
                pos += 1
            else:
                o[f] = 0.0
        a.normal_pos[b] = pos


@numba.njit(cache=True, nogil=True, error_model="numpy", forceinline=True)
def step(a: Arrays, k: Constants, t: int, command: np.ndarray) -> None:
    """One control period with normalised wheel commands (W, n, 2), as `BatchWorld.step`;
    ``t``: the step's index in the episode's slip uniforms."""
    robots = a.x.shape[1]
    delay = a.pending.shape[0]
    due = a.due[0]
    for b in range(a.block_start.shape[0] - 1):
        w0, w1 = a.block_start[b], a.block_start[b + 1]
        base = a.slip_start[b] + t * (w1 - w0) * robots * 2
        for w in range(w0, w1):
            for i in range(robots):
                for j in range(2):
                    v = command[w, i, j]
                    if delay:
                        v, a.pending[due, w, i, j] = a.pending[due, w, i, j], v
                    if not math.isfinite(v):
                        v = 0.0
                    v = min(max(v, -1.0), 1.0)
                    if k.slip > 0.0:
                        f = a.slip[base + ((w - w0) * robots + i) * 2 + j]
                        f *= k.two_slip
                        f += k.one_minus_slip
                        v *= f
                    if k.speed_limit < math.inf:
                        change = v - a.speed[w, i, j]
                        change = min(max(change, -k.speed_limit), k.speed_limit)
                        v = a.speed[w, i, j] + change
                        a.speed[w, i, j] = v
                    a.wheels[w, i, j] = v
    if delay:
        a.due[0] = (due + 1) % delay
    if k.odometry:
        turn_scale = k.max_speed / k.separation * k.period
        for w in range(a.x.shape[0]):
            for i in range(robots):
                a.before[0, w, i] = a.x[w, i]
                a.before[1, w, i] = a.y[w, i]
                a.before[2, w, i] = a.c[w, i]
                a.before[3, w, i] = a.s[w, i]
                a.turn[w, i] = (a.wheels[w, i, 1] - a.wheels[w, i, 0]) * turn_scale
    advance(a.x, a.y, a.th, a.c, a.s, a.wheels, k.max_speed, k.separation, k.dt, k.substeps,
            k.radius, k.limit, k.tolerance, k.iterations, k.friction)
    if k.odometry:
        realised_speeds(a.x, a.y, a.before, a.turn, k.period, k.max_speed, a.forward)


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
        check_config(config)
        if not runs or len(runs) != len(seeds) or min(runs) < 1:
            raise ValueError(f"runs {runs} and seeds {seeds}: one positive count per seed")
        self.config = config
        self.robots = n = config.robots
        self.runs = [int(r) for r in runs]
        self.worlds = w = sum(self.runs)
        # Each block's own engine samples its poses (and nothing else).
        self._posers = [BatchWorld(config, r, int(s)) for r, s in zip(runs, seeds, strict=True)]
        self._sensor = [generator(int(s), "batch.sensor") for s in seeds]
        self._slip = [generator(int(s), "batch.slip") for s in seeds]
        start = np.concatenate([[0], np.cumsum(self.runs)]).astype(np.int64)
        angles = KHEPERA.sensor_angles
        self.arrays = Arrays(
            x=np.empty((w, n)), y=np.empty((w, n)), th=np.empty((w, n)), c=np.empty((w, n)),
            s=np.empty((w, n)), speed=np.zeros((w, n, 2)), wheels=np.empty((w, n, 2)),
            dist=np.empty((w, n, BEAMS)), cos_a=np.cos(angles), sin_a=np.sin(angles),
            raw_std=engine._RAW_STD, prox=engine._PROX, block_start=start,
            normals=np.empty(0), normal_pos=np.zeros(len(runs), dtype=np.int64),
            slip=np.empty(0), slip_start=np.zeros(len(runs), dtype=np.int64),
            pending=np.zeros((config.actuation_delay, w, n, 2)), due=np.zeros(1, dtype=np.int64),
            before=np.zeros((4, w, n)), turn=np.zeros((w, n)), forward=np.zeros((w, n)))
        slip = float(config.wheel_slip)
        self.constants = Constants(
            half_size=float(config.half_size), radius=float(KHEPERA.body_radius),
            sensor_radius=float(KHEPERA.sensor_radius),
            limit=float(config.half_size - KHEPERA.body_radius),
            dt=float(config.control_period / config.physics_substeps),
            substeps=int(config.physics_substeps), max_speed=float(KHEPERA.max_speed),
            separation=float(KHEPERA.wheel_separation),
            tolerance=float(engine._CONTACT_TOLERANCE),
            iterations=int(engine._CONTACT_ITERATIONS), noise=bool(config.sensor_noise),
            cutoff=float(engine.NOISE_CUTOFF), reach=float(engine.READ_REACH),
            max_range=float(sensor.MAX_RANGE),
            cell=float(engine._CELL), raw_top=float(engine._RAW_TOP),
            proximity_range=float(sensor.PROXIMITY_RANGE), slip=slip, two_slip=2.0 * slip,
            one_minus_slip=1.0 - slip, speed_limit=float(config.speed_change_limit),
            friction=float(config.contact_friction), odometry=bool(odometry),
            period=float(config.control_period))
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
