"""Many independent arenas stepped at once: the world model for sweeps.

`BatchWorld` is the world model with a leading worlds dimension on every array: poses
(worlds, robots, 3), proximity (worlds, robots, 9), wheels (worlds, robots, 2). The PyBullet
world (`pybullet_world.PyBulletWorld`) is one arena of it with Bullet's contacts in place of
the projection: it runs this class's drive (`actuate`), sensor read, odometry and pose draws
and `track`s Bullet's poses. The two agree statistically (tests/world/test_agreement.py), not
bit for bit: contacts differ, and each world has its own random streams.

Model:
- Arena: square of side `config.arena_size` centred on 0; walls' inner faces at +-half_size.
- Robots: discs of radius `KHEPERA.body_radius`; differential drive
  v = (vl + vr) / 2 * max_speed, w = (vr - vl) * max_speed / wheel_separation, commands
  clipped to [-1, 1] (non-finite -> 0) and, with `config.wheel_slip = s`, each wheel's
  realised speed multiplied by U(1 - s, 1 + s), drawn once per control step.
- Motion: the control period is split into `config.physics_substeps` substeps; in each a free
  robot moves along the chord of its exact unicycle arc (free motion is exact, as in the
  PyBullet world), then penetrations are removed by projection: clamp to the walls, and move
  overlapping pairs apart along their centre line until they touch, half each (equal masses),
  or mass-weighted when one of them is pinned to a wall and can only slide along it. That is
  frictionless, inelastic contact: a robot driving into an obstacle slides along it, and a
  robot pushing a resting one moves both at half speed. With `config.contact_friction` mu,
  position-based Coulomb friction then takes up to mu times the projection's push off each
  touching robot's sliding (`batch_kernels._rub`). Pairs are resolved together (Jacobi);
  chains of three or more robots take a few passes (`batch_step.CONTACT_ITERATIONS`), and
  what is left (well under a millimetre, while robots keep pushing) carries over to the next
  substep.
- Sensors: nine rays per robot from the body surface (`KHEPERA.sensor_radius`) at the sensor
  angles, cast in closed form against the four walls and the other robots' circles; the
  nearest hit's distance goes through `sensor.proximity_from_distance`'s lookup-table
  response and noise (the same arithmetic, compiled; beams ending beyond `NOISE_CUTOFF` read 0
  without a draw, see there).

The state and the random draws live here, in NumPy arrays; motion, contacts and the rays
are compiled loops over worlds: the step and the read are `batch_step`'s (the one
definition, which `swarm_batch.stacked` runs too), on `batch_kernels`.
"""

from __future__ import annotations

import math

import numpy as np

from sim_server.world import batch_kernels as kernels
from sim_server.world import batch_step, sensor
from sim_server.world.batch_step import NOISE_CUTOFF, READ_REACH
from sim_server.world.config import WorldConfig
from sim_server.world.khepera import KHEPERA
from swarm_common.rng import generator

__all__ = ["NOISE_CUTOFF", "BatchWorld", "noisy_proximity", "sample_poses"]

_MAX_POSE_ROUNDS = 100_000


def noisy_proximity(
    distance: np.ndarray, z: np.ndarray, out: np.ndarray | None = None
) -> np.ndarray:
    """`sensor.proximity_from_distance(distance, rng)` for given standard normals `z`.

    `distance` (m, >= 0, inf allowed) and `z` are 1-d of the same length n; the result
    equals sensor's to rounding when `z` holds the draws its `rng.standard_normal` would make.
    Written to `out` (contiguous float64 (n,)) if given.
    """
    d = np.ascontiguousarray(distance, dtype=np.float64)
    noise = np.ascontiguousarray(z, dtype=np.float64)
    if d.ndim != 1 or noise.shape != d.shape:
        raise ValueError(f"distance {d.shape} and z {noise.shape}: expected equal 1-d shapes")
    if out is None:
        out = np.empty(d.shape[0])
    kernels.noisy_proximity(d, noise, sensor.RAW_STD, sensor.PROX, sensor.MAX_RANGE,
                            sensor.CELL, float(sensor.RAW_TOP), out)
    return out


class BatchWorld:
    """`worlds` independent arenas of `config.robots` robots each, stepped together.

    The calls are those of `interface.World` with a leading worlds dimension. Randomness
    (all from `seed`): poses from `generator(seed, f"{streams}.pose")`, sensor noise from
    `generator(seed, f"{streams}.sensor")`, slip from `generator(seed, f"{streams}.slip")`;
    the same seed, config, worlds and sequence of calls give bit-identical results.

    An outside physics engine can drive the model in place of its own motion: `actuate`
    gives a step's realised wheel speeds, the engine moves the bodies, and `track` takes
    their new poses; reads, odometry and pose draws are then this model's (the PyBullet
    world is one arena driven so, with Bullet's contacts).
    """

    def __init__(self, config: WorldConfig, worlds: int, seed: int, *,
                 streams: str = "batch") -> None:
        """Make the arenas and give every robot a random valid pose (always, even when
        `config.randomise_poses` is false, so that a fresh world is valid)."""
        if isinstance(worlds, bool) or not isinstance(worlds, (int, np.integer)) or worlds < 1:
            raise ValueError(f"worlds = {worlds!r}: expected a positive integer")
        self.config = config
        self.worlds = int(worlds)
        self.robots = config.robots
        self.seed = int(seed)
        self._pose_rng = generator(self.seed, f"{streams}.pose")
        self._sensor_rng = generator(self.seed, f"{streams}.sensor")
        self._slip_rng = generator(self.seed, f"{streams}.slip")
        self._step_count = 0

        w, n = self.worlds, self.robots
        self._radius = KHEPERA.body_radius
        # State, each (worlds, robots) and contiguous: x, y, heading, and the heading's cos
        # and sin, kept up to date by rotation (float64 sin/cos cost ~20 ns each here, more
        # than all the rest of a robot's substep). They are the rows of `_pose` and `_cs`,
        # and the state of `batch_step`'s Arrays, which `step` and `proximity` run on, with
        # the random numbers of each call drawn into its buffers.
        self._pose = np.zeros((3, w, n))
        self._x, self._y, self._th = self._pose
        self._cs = np.zeros((2, w, n))
        self._c, self._s = self._cs
        self._k = batch_step.constants(config)
        self._a = batch_step.arrays(config, [w], self._pose, self._cs)._replace(
            slip=np.empty(w * n * 2 if config.wheel_slip > 0.0 else 0),
            normals=np.empty(w * n * batch_step.BEAMS if config.sensor_noise else 0))
        self._reading = np.empty((w, n, batch_step.BEAMS))  # cached proximity of the state
        self._reading_valid = False
        # The state before the last step (x, y, cos, sin), for `realised_speed` (with the
        # step's realised speeds, `_a.wheels`); NaN before the first step.
        self._before = np.full((4, w, n), np.nan)

        self._sample_poses(np.ones((w, n), dtype=bool))

    # ----------------------------------------------------------------------------- protocol

    @property
    def time(self) -> float:
        """Simulated time in seconds since the world was made (step_count * control_period)."""
        return self._step_count * self.config.control_period

    @property
    def step_count(self) -> int:
        """Number of control periods stepped (all worlds step together)."""
        return self._step_count

    def poses(self) -> np.ndarray:
        """Ground truth, a new float64 array (worlds, robots, 3): x, y (m), heading in
        (-pi, pi]."""
        return np.moveaxis(self._pose, 0, -1).copy()

    def set_poses(self, poses: np.ndarray, which: np.ndarray | None = None) -> None:
        """Place the robots at `poses` (worlds, robots, 3) exactly, at rest and with no
        command pending; headings are wrapped to (-pi, pi]. With `which` (worlds, robots),
        only the robots where it is true (the others keep their poses, speeds and pending
        commands). No validity check: overlapping poses are the caller's business (the next
        step() separates them)."""
        p = self._checked_poses(poses)
        mask = (np.ones((self.worlds, self.robots), dtype=bool) if which is None
                else np.asarray(which, dtype=bool))
        if mask.shape != (self.worlds, self.robots):
            raise ValueError(
                f"which has shape {mask.shape}; expected ({self.worlds}, {self.robots})")
        self._a.speed[mask] = 0.0  # placed at rest
        self._a.pending[:, mask] = 0.0
        self._set_state(np.where(mask[..., None], p, np.moveaxis(self._pose, 0, -1)))

    def track(self, poses: np.ndarray) -> None:
        """Take the poses (worlds, robots, 3) an outside physics engine moved the bodies to
        after `actuate`, headings in (-pi, pi]: realised speeds and pending commands stay
        (see the class). Once a step: no more than the state's update."""
        p = self._checked_poses(poses)
        self._x[...] = p[..., 0]
        self._y[...] = p[..., 1]
        self._th[...] = p[..., 2]
        np.cos(self._th, out=self._c)
        np.sin(self._th, out=self._s)
        self._reading_valid = False

    def _checked_poses(self, poses: np.ndarray) -> np.ndarray:
        p = np.asarray(poses, dtype=np.float64)
        if p.shape != (self.worlds, self.robots, 3):
            raise ValueError(
                f"poses have shape {p.shape}; expected ({self.worlds}, {self.robots}, 3)"
            )
        if not np.all(np.isfinite(p)):
            raise ValueError("poses must be finite")
        return p

    def _set_state(self, p: np.ndarray) -> None:
        self._x[...] = p[..., 0]
        self._y[...] = p[..., 1]
        self._th[...] = p[..., 2]
        _wrap(self._th)
        np.cos(self._th, out=self._c)
        np.sin(self._th, out=self._s)
        self._reading_valid = False

    def randomise_poses(self, which: np.ndarray | None = None) -> None:
        """Give the robots where `which` (worlds, robots) is true (all if None) a random
        valid pose: x, y uniform where the body plus `config.pose_clearance` is clear of the
        walls and of every other robot of its world, heading uniform in [-pi, pi); in each
        world robots are placed in index order, each clear of the robots not being moved and
        of those already placed (the PyBullet world's rule).

        If `config.randomise_poses` is false this does nothing: poses stay unchanged.
        """
        if not self.config.randomise_poses:
            return
        if which is None:
            mask = np.ones((self.worlds, self.robots), dtype=bool)
        else:
            mask = np.asarray(which, dtype=bool)
            if mask.shape != (self.worlds, self.robots):
                raise ValueError(
                    f"which has shape {mask.shape}; expected ({self.worlds}, {self.robots})"
                )
        if mask.any():
            self._sample_poses(mask)

    def reset_worlds(self, worlds: np.ndarray) -> None:
        """`randomise_poses` for every robot of the worlds where `worlds` (worlds,) is true,
        e.g. those starting a new evaluation."""
        mask = np.asarray(worlds, dtype=bool)
        if mask.shape != (self.worlds,):
            raise ValueError(f"worlds has shape {mask.shape}; expected ({self.worlds},)")
        self.randomise_poses(np.repeat(mask[:, None], self.robots, axis=1))

    def distances(self) -> np.ndarray:
        """Distance (m) along each IR beam from its mounting point to the first obstacle,
        float64 (worlds, robots, 9); inf when nothing is within `sensor.MAX_RANGE`, 0 when an
        obstacle already covers the mounting point (touching or penetrating)."""
        self._beams()
        out = self._a.dist.copy()
        out[out > sensor.MAX_RANGE] = np.inf
        return out

    def read_distances(self, distances: np.ndarray) -> np.ndarray:
        """The proximities (worlds, robots, 9) of given beam distances (m, >= 0, inf
        allowed), through the sensor's response and with this world's noise draws, as
        `proximity` reads its own beams (for beams cast by an outside engine). Counts as
        the state's reading: `proximity` returns it until the next step or pose change."""
        d = np.asarray(distances, dtype=np.float64)
        if d.shape != self._a.dist.shape:
            raise ValueError(f"distances have shape {d.shape}; expected {self._a.dist.shape}")
        np.copyto(self._a.dist, d)
        self._read(cast=False)
        return self._reading.copy()

    def proximity(self, out: np.ndarray | None = None) -> np.ndarray:
        """The nine normalised proximities of each robot, float64 (worlds, robots, 9) in
        [0, 1], ordered ds0..ds8: `sensor.proximity_from_distance` of the beam distances,
        noisy when `config.sensor_noise`. Written to `out` if given, else a new array.

        One reading per state: repeated calls without a step (or pose change) in between return
        the same values and draw no new noise.
        """
        if not self._reading_valid:
            self._read()
        if out is None:
            return self._reading.copy()
        np.copyto(out, self._reading)
        return out

    def has_reading(self) -> bool:
        """Whether the current state has been read: `proximity` would draw nothing."""
        return self._reading_valid

    def step(self, wheels: np.ndarray) -> None:
        """Advance one control period with normalised wheel speeds (worlds, robots, 2)
        (left, right).

        Speeds are clipped to [-1, 1] and non-finite ones count as 0; with
        `config.wheel_slip = s > 0` each wheel's realised speed is multiplied by an independent
        U(1 - s, 1 + s) factor, drawn once per control step. With `config.wheel_acceleration`
        > 0 the realised speed then moves from the last step's towards that target by at most
        `config.speed_change_limit` (robots are placed at rest). With
        `config.actuation_delay = d` the step drives the commands given d steps earlier
        (zeros for a robot placed since) and keeps these for later.
        """
        batch_step.step(self._a, self._k, 0, self._command(wheels))
        self._step_count += 1
        self._reading_valid = False

    def actuate(self, wheels: np.ndarray) -> np.ndarray:
        """`step`'s drive without its motion, for an outside physics engine: the realised
        normalised wheel speeds (worlds, robots, 2) of these commands (delay, clipping, slip,
        torque limit; the same draws as `step`). The engine moves the bodies by them for one
        control period, then calls `track` with the poses they reached."""
        batch_step.actuate(self._a, self._k, 0, self._command(wheels))
        self._step_count += 1
        self._reading_valid = False
        return self._a.wheels.copy()

    def _command(self, wheels: np.ndarray) -> np.ndarray:
        """The commands of a step, checked; draws its slip and remembers the state before."""
        cmd = np.ascontiguousarray(wheels, dtype=np.float64)
        if cmd.shape != (self.worlds, self.robots, 2):
            raise ValueError(
                f"wheels have shape {cmd.shape}; expected ({self.worlds}, {self.robots}, 2)"
            )
        a = self._a
        if a.slip.size:
            self._slip_rng.random(out=a.slip)
        self._before[:2] = self._pose[:2]  # x, y
        self._before[2:] = self._cs
        return cmd

    def realised_speed(self) -> np.ndarray:
        """Each robot's forward speed over the last step, from its motion, normalised like
        a command: (worlds, robots), (v_l + v_r) / 2 of the wheel speeds that move the body
        as it moved (encoders of wheels that do not slip on the floor). A free robot's is
        its realised command's (v_l + v_r) / 2 (slip, torque limit and delay included); one
        blocked by an obstacle reads only what it achieved. NaN before the first step."""
        wheels = self._a.wheels
        turn = wheels[..., 1] - wheels[..., 0]
        turn *= KHEPERA.max_speed / KHEPERA.wheel_separation * self.config.control_period
        out = np.empty((self.worlds, self.robots))
        kernels.realised_speeds(self._x, self._y, self._before, turn,
                                self.config.control_period, KHEPERA.max_speed, out)
        return out

    def close(self) -> None:
        """Nothing to release (numpy arrays only); present for `interface.World`."""

    # ----------------------------------------------------------------------------- sensing

    def _beams(self, reach: float = np.inf) -> None:
        """Beam distances of the current state into the state's scratch (`batch_kernels`),
        exact up to ``reach``."""
        a, k = self._a, self._k
        kernels.beam_distances(a.x, a.y, a.c, a.s, a.cos_a, a.sin_a, k.half_size, k.radius,
                               k.sensor_radius, a.dist, reach)

    def _read(self, cast: bool = True) -> None:
        """Fill the cached reading for the current state (`batch_step.read_beams`) from its
        beams (or, not ``cast``, the distances already in the scratch): with sensor noise,
        one standard normal drawn for each beam that ends within NOISE_CUTOFF (about 40% of
        beams with 4 robots), in (world, robot, beam) order; the others read 0."""
        a = self._a
        if cast:
            self._beams(READ_REACH)  # no beam reads anything beyond it
        if self._k.noise:
            near = np.count_nonzero(a.dist < NOISE_CUTOFF)
            if near:
                self._sensor_rng.standard_normal(out=a.normals[:near])
            a.normal_pos[0] = 0
        batch_step.read_beams(a, self._k, self._reading)
        self._reading_valid = True

    # ----------------------------------------------------------------------------- poses

    def _sample_poses(self, mask: np.ndarray) -> None:
        """New random poses where `mask` (worlds, robots) (`sample_poses`), placed at rest."""
        self._a.speed[mask] = 0.0
        self._a.pending[:, mask] = 0.0
        sample_poses(self._pose_rng, self.config, self._x, self._y, self._th, mask)
        rows, cols = np.nonzero(mask)
        heading = self._th[rows, cols]
        self._c[rows, cols] = np.cos(heading)
        self._s[rows, cols] = np.sin(heading)
        self._reading_valid = False


def sample_poses(rng: np.random.Generator, config: WorldConfig, x: np.ndarray, y: np.ndarray,
                 th: np.ndarray, mask: np.ndarray) -> None:
    """The batch engine's pose rule: random valid poses, in place, for the robots where
    `mask` (worlds, robots) is true, drawn from `rng`.

    Robot index by robot index (for all worlds at once), x and y uniform in the square where
    the body plus `config.pose_clearance` clears the walls, redrawn (only the rejected
    candidates) until clear of the robots not being moved and of those already placed; then
    every heading uniform in [-pi, pi), -pi read as pi, in (world, robot) order. With one
    world, these are one arena's draws whatever else shares the generator's seed
    (`swarmlab.envs.poses` gives every arena a stream of its own this way).
    """
    clearance = config.pose_clearance
    radius = KHEPERA.body_radius
    limit = config.half_size - radius - clearance
    min_sq = (2.0 * radius + clearance) ** 2
    placed = ~mask  # the obstacles a new robot must clear
    for i in range(mask.shape[1]):
        todo = np.flatnonzero(mask[:, i])
        rounds = 0
        while todo.size:
            rounds += 1
            if rounds > _MAX_POSE_ROUNDS:
                raise RuntimeError(
                    f"no free pose for robot {i} after {_MAX_POSE_ROUNDS} attempts; "
                    "use fewer robots, a larger arena_size or a smaller pose_clearance"
                )
            cand = rng.uniform(-limit, limit, size=(todo.size, 2))
            dx = x[todo] - cand[:, :1]
            dy = y[todo] - cand[:, 1:]
            clear = (dx * dx + dy * dy >= min_sq) | ~placed[todo]
            ok = clear.all(axis=1)
            rows = todo[ok]
            x[rows, i] = cand[ok, 0]
            y[rows, i] = cand[ok, 1]
            placed[rows, i] = True
            todo = todo[~ok]
    rows, cols = np.nonzero(mask)
    heading = rng.uniform(-math.pi, math.pi, size=rows.size)
    heading[heading <= -math.pi] = math.pi  # (-pi, pi], as reported everywhere
    th[rows, cols] = heading


def _wrap(angle: np.ndarray) -> None:
    """Wrap angles in place to (-pi, pi] (as the PyBullet world reports them)."""
    angle += math.pi
    np.mod(angle, 2.0 * math.pi, out=angle)
    angle -= math.pi  # [-pi, pi)
    np.copyto(angle, math.pi, where=angle <= -math.pi)
