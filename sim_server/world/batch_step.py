"""The batch engine's control step and sensor read: the one definition of both.

`step` (`actuate`: delay, non-finite commands, clipping, slip, the torque limit; then the
motion of `batch_kernels.advance`) and `read` (the beams of `batch_kernels.beam_distances`
through the sensor's response and noise, `batch_kernels.noisy_reading`) are numba functions
over an `Arrays` of state and random buffers and the `Constants` of one `WorldConfig`. Two
faces call them and nothing else steps the model:

- `BatchWorld` (`batch.py`): arenas of one seed, stepped from Python a control period at a
  time; it draws each step's slip uniforms and each read's sensor normals as it goes. The
  PyBullet world is one of its arenas, driven by `actuate` (the step without its motion:
  Bullet moves the bodies) and read by `read_beams`.
- `swarm_batch.stacked.StackedWorlds`: blocks of arenas, each with the streams of its own
  `BatchWorld`, stepped inside a learner's compiled loop; it draws a whole episode's random
  numbers in advance, in the order `BatchWorld` would draw them.

The random numbers come in as buffers: ``slip`` holds uniforms in [0, 1), block after
block and step after step (block b's at ``slip_start[b]``, (arenas, robots, wheel) order
within a step); ``normals`` holds standard normals, one per beam that ends within
`NOISE_CUTOFF`, in (arena, robot, beam) order, block b's next one at ``normal_pos[b]``.
A new world option is then one field in `Constants`, one line in `constants` and its use in
`step` or `read`; `constants` refuses a `WorldConfig` field it does not know.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import numba
import numpy as np

from sim_server.world import sensor
from sim_server.world.batch_kernels import (
    advance,
    beam_distances,
    noisy_reading,
    realised_speeds,
)
from sim_server.world.config import WorldConfig
from sim_server.world.khepera import KHEPERA
from swarm_common import jitcache

jitcache.install()  # its cached kernels go stale with every project file it imports

__all__ = ["BEAMS", "CONTACT_ITERATIONS", "CONTACT_TOLERANCE", "NOISE_CUTOFF", "READ_REACH",
           "Arrays", "Constants", "actuate", "arrays", "commanded", "constants", "read",
           "read_beams", "step"]

BEAMS = KHEPERA.sensors
# Beams ending at or beyond this distance (m) read 0 with sensor noise on, without a draw. The
# noise-free reading there is 0 and the table's noise makes it non-zero only when the raw value
# exceeds 67 (the 10 cm point), which takes z > 6.08 standard deviations at 0.252 m and more
# beyond: probability < 6e-10 per reading. Skipping those draws saves more than half of the
# sensor model's cost (normal draws are ~20 ns each here).
NOISE_CUTOFF = 0.252
# Distances beyond both the noise cutoff and the noise-free range read 0: beams need not be
# cast farther (`batch_kernels.beam_distances`' reach).
READ_REACH = max(NOISE_CUTOFF, sensor.PROXIMITY_RANGE)
# Projection passes per substep; after the first, only worlds that still overlap take part.
CONTACT_ITERATIONS = 4
# Overlap (m) that counts as contact. Resting contacts (exactly touching, up to rounding) are
# not worth a pass; a pass resolves a lone pair exactly, while chains of three robots converge
# geometrically (about halving per pass), and what is left over carries to the next substep.
CONTACT_TOLERANCE = 1e-6

# The WorldConfig fields `constants` turns into the model (the rest of the model, pose
# sampling, reads randomise_poses and pose_clearance in `BatchWorld`).
_KNOWN = {"robots", "arena_size", "control_period", "physics_substeps", "sensor_noise",
          "wheel_slip", "wheel_acceleration", "randomise_poses", "pose_clearance",
          "actuation_delay", "contact_friction"}


class Arrays(NamedTuple):
    """The state, scratch and random buffers of W arenas of n robots (in blocks)."""

    x: np.ndarray  # (W, n) centres, headings and the headings' cos and sin
    y: np.ndarray
    th: np.ndarray
    c: np.ndarray
    s: np.ndarray
    speed: np.ndarray  # (W, n, 2) realised wheel speeds (torque-limited drive)
    wheels: np.ndarray  # (W, n, 2) the last step's realised speeds
    dist: np.ndarray  # (W, n, 9) scratch: beam distances
    cos_a: np.ndarray  # (9,) beam angles in the robot frame
    sin_a: np.ndarray
    raw_std: np.ndarray  # the sensor's response on a grid (`sensor.RAW_STD`, `PROX`)
    prox: np.ndarray
    block_start: np.ndarray  # (B + 1,) first arena of each block, then W
    normals: np.ndarray  # sensor noise: standard normals
    normal_pos: np.ndarray  # (B,) the next unused normal of each block
    slip: np.ndarray  # slip uniforms, block after block
    slip_start: np.ndarray  # (B,) where each block's uniforms start
    pending: np.ndarray  # (d, W, n, 2) commands not yet applied (actuation delay d)
    due: np.ndarray  # (1,) the oldest of them
    before: np.ndarray  # (4, W, n) x, y, cos, sin before the last step (with odometry)
    turn: np.ndarray  # (W, n) its heading change
    forward: np.ndarray  # (W, n) realised forward speeds of the last step (with odometry)


class Constants(NamedTuple):
    """The model's constants for one WorldConfig (`constants`)."""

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
    reach: float  # beams are exact up to it (READ_REACH)
    max_range: float
    cell: float
    raw_top: float
    proximity_range: float
    slip: float
    two_slip: float
    one_minus_slip: float
    speed_limit: float  # inf: the kinematic drive
    friction: float  # contact friction coefficient
    odometry: bool  # keep `forward`, the realised speeds, at every step
    period: float  # control period


def constants(config: WorldConfig, odometry: bool = False) -> Constants:
    """The model's constants for ``config``; a WorldConfig field the model does not know
    (a newer option, or a subclass's) is refused rather than ignored."""
    unknown = {f.name for f in dataclasses.fields(config)} - _KNOWN
    if unknown:
        raise NotImplementedError(
            f"the batch engine does not model WorldConfig.{', '.join(sorted(unknown))} yet:"
            " add it to sim_server/world/batch_step.py (constants, then step or read)")
    slip = float(config.wheel_slip)
    return Constants(
        half_size=float(config.half_size), radius=float(KHEPERA.body_radius),
        sensor_radius=float(KHEPERA.sensor_radius),
        limit=float(config.half_size - KHEPERA.body_radius),
        dt=float(config.control_period / config.physics_substeps),
        substeps=int(config.physics_substeps), max_speed=float(KHEPERA.max_speed),
        separation=float(KHEPERA.wheel_separation), tolerance=float(CONTACT_TOLERANCE),
        iterations=int(CONTACT_ITERATIONS), noise=bool(config.sensor_noise),
        cutoff=float(NOISE_CUTOFF), reach=float(READ_REACH), max_range=float(sensor.MAX_RANGE),
        cell=float(sensor.CELL), raw_top=float(sensor.RAW_TOP),
        proximity_range=float(sensor.PROXIMITY_RANGE),
        slip=slip, two_slip=2.0 * slip, one_minus_slip=1.0 - slip,
        speed_limit=float(config.speed_change_limit), friction=float(config.contact_friction),
        odometry=bool(odometry), period=float(config.control_period))


def arrays(config: WorldConfig, runs: list[int], pose: np.ndarray | None = None,
           cs: np.ndarray | None = None) -> Arrays:
    """Zeroed state for blocks of ``runs`` arenas (empty random buffers). ``pose`` (3, W, n)
    and ``cs`` (2, W, n): arrays whose rows become x, y, th and c, s (views), if given."""
    w, n = sum(runs), config.robots
    pose = np.zeros((3, w, n)) if pose is None else pose
    cs = np.zeros((2, w, n)) if cs is None else cs
    angles = KHEPERA.sensor_angles
    return Arrays(
        x=pose[0], y=pose[1], th=pose[2], c=cs[0], s=cs[1], speed=np.zeros((w, n, 2)),
        wheels=np.zeros((w, n, 2)), dist=np.empty((w, n, BEAMS)), cos_a=np.cos(angles),
        sin_a=np.sin(angles), raw_std=sensor.RAW_STD, prox=sensor.PROX,
        block_start=np.concatenate([[0], np.cumsum(runs)]).astype(np.int64),
        normals=np.empty(0), normal_pos=np.zeros(len(runs), dtype=np.int64),
        slip=np.empty(0), slip_start=np.zeros(len(runs), dtype=np.int64),
        pending=np.zeros((config.actuation_delay, w, n, 2)), due=np.zeros(1, dtype=np.int64),
        before=np.zeros((4, w, n)), turn=np.zeros((w, n)), forward=np.zeros((w, n)))


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def commanded(v: float) -> float:
    """A wheel command as the model takes it: a non-finite one is 0, the rest clipped to
    [-1, 1] (`step`'s rule, before slip and the torque limit)."""
    if not math.isfinite(v):
        return 0.0
    return min(max(v, -1.0), 1.0)


@numba.njit(cache=True, nogil=True, error_model="numpy", forceinline=True)
def read_beams(a: Arrays, k: Constants, out: np.ndarray) -> None:
    """out (W, n, 9) <- every robot's proximities from the beam distances in ``a.dist``
    (cast up to ``k.reach``): noise-free, or with block b's normals from ``normal_pos[b]``
    on, one for each beam that ends within the cutoff, in (arena, robot, beam) order."""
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
def read(a: Arrays, k: Constants, out: np.ndarray) -> None:
    """out (W, n, 9) <- every robot's proximities in the current state: the beams, then
    `read_beams`."""
    beam_distances(a.x, a.y, a.c, a.s, a.cos_a, a.sin_a, k.half_size, k.radius,
                   k.sensor_radius, a.dist, k.reach)
    read_beams(a, k, out)


@numba.njit(cache=True, nogil=True, error_model="numpy", forceinline=True)
def actuate(a: Arrays, k: Constants, t: int, command: np.ndarray) -> None:
    """``a.wheels`` <- the realised wheel speeds of normalised commands (W, n, 2) (left,
    right); ``t``: the step's index in each block's slip uniforms.

    Each wheel: with an actuation delay d the command given d steps earlier is driven (and
    this one kept); a non-finite one counts as 0; clipped to [-1, 1]; with wheel slip s
    times 1 - s + 2 s u for its uniform u; with the torque limit, the realised speed moves
    from the last step's towards it by at most ``k.speed_limit``. The drive of both worlds:
    `step` moves the bodies by these speeds, the PyBullet world gives them to Bullet."""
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
                    v = commanded(v)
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


@numba.njit(cache=True, nogil=True, error_model="numpy", forceinline=True)
def step(a: Arrays, k: Constants, t: int, command: np.ndarray) -> None:
    """One control period with normalised wheel commands (W, n, 2) (left, right); ``t``: the
    step's index in each block's slip uniforms: `actuate`, then `advance` moves the bodies
    by the realised speeds (``a.wheels``)."""
    actuate(a, k, t, command)
    robots = a.x.shape[1]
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
