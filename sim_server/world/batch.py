"""Many independent arenas stepped at once: the world model for sweeps.

`BatchWorld` is the model of `pybullet_world.PyBulletWorld` (same geometry, drive, slip,
sensor response and noise, same pose rule) with a leading worlds dimension on every array:
poses (worlds, robots, 3), proximity (worlds, robots, 9), wheels (worlds, robots, 2).
It agrees with the PyBullet world statistically (tests/world/test_agreement.py), not bit for
bit: the random streams are its own, and contacts are resolved by projection instead of
Bullet's impulse solver.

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
  chains of three or more robots take a few passes (`_CONTACT_ITERATIONS`), and what is left
  (well under a millimetre, while robots keep pushing) carries over to the next substep.
- Sensors: nine rays per robot from the body surface (`KHEPERA.sensor_radius`) at the sensor
  angles, cast in closed form against the four walls and the other robots' circles; the
  nearest hit's distance goes through `sensor.proximity_from_distance`'s lookup-table
  response and noise (the same arithmetic, compiled; beams ending beyond `NOISE_CUTOFF` read 0
  without a draw, see there).

The state and the random draws live here, in NumPy arrays; motion, contacts and the rays
are compiled loops over worlds (`batch_kernels`).
"""

from __future__ import annotations

import math

import numpy as np

from sim_server.world import batch_kernels as kernels
from sim_server.world import sensor
from sim_server.world.config import WorldConfig
from sim_server.world.khepera import KHEPERA
from swarm_common.rng import generator

__all__ = ["NOISE_CUTOFF", "BatchWorld", "noisy_proximity"]

_MAX_POSE_ROUNDS = 100_000
# Beams ending at or beyond this distance (m) read 0 with sensor noise on, without a draw. The
# noise-free reading there is 0 and the table's noise makes it non-zero only when the raw value
# exceeds 67 (the 10 cm point), which takes z > 6.08 standard deviations at 0.252 m and more
# beyond: probability < 6e-10 per reading. Skipping those draws saves more than half of the
# sensor model's cost (normal draws are ~20 ns each here).
NOISE_CUTOFF = 0.252
# Projection passes per substep; after the first, only worlds that still overlap take part.
_CONTACT_ITERATIONS = 4
# Overlap (m) that counts as contact. Resting contacts (exactly touching, up to rounding) are
# not worth a pass; a pass resolves a lone pair exactly, while chains of three robots converge
# geometrically (about halving per pass), and what is left over carries to the next substep.
_CONTACT_TOLERANCE = 1e-6

# ----------------------------------------------------------------------------- sensor tables
# The lookup table's distances are all multiples of 4.5 mm and its raw values are integers, so
# both directions of the response are linear inside every cell of a uniform grid: a table
# lookup plus one multiply-add reproduces `np.interp` over the table exactly (to rounding),
# at a fraction of the cost of its binary search.
_CELL = 0.0045  # m
# Distances beyond both the noise cutoff and the noise-free range read 0: beams need not be
# cast farther (`batch_kernels.beam_distances`' reach).
READ_REACH = max(NOISE_CUTOFF, sensor.PROXIMITY_RANGE)
_D_TAB = sensor.LOOKUP_TABLE[:, 0]
_N_CELLS = round(float(_D_TAB[-1]) / _CELL)
if not np.allclose(_D_TAB / _CELL, np.round(_D_TAB / _CELL), rtol=0.0, atol=1e-9):
    raise AssertionError("sensor.LOOKUP_TABLE distances are no longer on the 4.5 mm grid")
_GRID = np.arange(_N_CELLS + 1) * _CELL
_RAW_AT = np.interp(_GRID, _D_TAB, sensor.LOOKUP_TABLE[:, 1])
_STD_AT = np.interp(_GRID, _D_TAB, sensor.LOOKUP_TABLE[:, 2])
# Per 4.5 mm cell: raw value and relative std at the cell's start, and their rises over it.
_RAW_STD = np.ascontiguousarray(
    np.stack([_RAW_AT[:-1], np.diff(_RAW_AT), _STD_AT[:-1], np.diff(_STD_AT)], axis=1)
)
_RAW_TOP = int(sensor.LOOKUP_TABLE[0, 1])  # raw value when touching; the inverse saturates
if not np.array_equal(sensor.LOOKUP_TABLE[:, 1], np.round(sensor.LOOKUP_TABLE[:, 1])):
    raise AssertionError("sensor.LOOKUP_TABLE raw values are no longer integers")
# Proximity as a function of an integer raw value k = 0 .. _RAW_TOP, then per unit cell:
# value at k and rise to k + 1.
_PROX_AT = np.clip(
    1.0 - sensor.distance_from_raw(np.arange(_RAW_TOP + 1, dtype=np.float64))
    / sensor.PROXIMITY_RANGE,
    0.0,
    1.0,
)
_PROX = np.ascontiguousarray(np.stack([_PROX_AT, np.append(np.diff(_PROX_AT), 0.0)], axis=1))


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
    kernels.noisy_proximity(d, noise, _RAW_STD, _PROX, sensor.MAX_RANGE, _CELL,
                            float(_RAW_TOP), out)
    return out


class BatchWorld:
    """`worlds` independent arenas of `config.robots` robots each, stepped together.

    The calls are those of `interface.World` with a leading worlds dimension. Randomness
    (all from `seed`): poses from `generator(seed, "batch.pose")`, sensor noise from
    `generator(seed, "batch.sensor")`, slip from `generator(seed, "batch.slip")`; the same
    seed, config, worlds and sequence of calls give bit-identical results.
    """

    def __init__(self, config: WorldConfig, worlds: int, seed: int) -> None:
        """Make the arenas and give every robot a random valid pose (always, even when
        `config.randomise_poses` is false, so that a fresh world is valid)."""
        if isinstance(worlds, bool) or not isinstance(worlds, (int, np.integer)) or worlds < 1:
            raise ValueError(f"worlds = {worlds!r}: expected a positive integer")
        self.config = config
        self.worlds = int(worlds)
        self.robots = config.robots
        self.seed = int(seed)
        self._pose_rng = generator(self.seed, "batch.pose")
        self._sensor_rng = generator(self.seed, "batch.sensor")
        self._slip_rng = generator(self.seed, "batch.slip")
        self._step_count = 0

        w, n = self.worlds, self.robots
        self._radius = KHEPERA.body_radius
        self._limit = config.half_size - self._radius  # wall clamp of a centre
        self._dt = config.control_period / config.physics_substeps
        angles = KHEPERA.sensor_angles
        self._cos_a = np.cos(angles)
        self._sin_a = np.sin(angles)
        m = self._cos_a.size

        # State, each (worlds, robots) and contiguous: x, y, heading, and the heading's cos
        # and sin, kept up to date by rotation (float64 sin/cos cost ~20 ns each here, more
        # than all the rest of a robot's substep).
        self._pose = np.zeros((3, w, n))
        self._x, self._y, self._th = self._pose
        self._cs = np.zeros((2, w, n))
        self._c, self._s = self._cs
        self._reading = np.empty((w, n, m))  # cached proximity of the current state
        self._reading_valid = False

        # Realised wheel speeds of the last step (the state of `config.wheel_acceleration`),
        # and scratch for step().
        self._speed = np.zeros((w, n, 2))
        self._wheels = np.empty((w, n, 2))
        self._slip = np.empty((w, n, 2))
        # Commands not yet applied (`config.actuation_delay`): a ring, the oldest at _due.
        self._pending = np.zeros((config.actuation_delay, w, n, 2))
        self._due = 0
        # The state before the last step (x, y, cos, sin), for `realised_speed` (with the
        # step's realised speeds, which stay in self._wheels); NaN before the first step.
        self._before = np.full((4, w, n), np.nan)

        # Scratch for proximity(): beam distances, and the noise model's buffers.
        size = w * n * m
        self._dist = np.empty((w, n, m))
        self._buf = np.empty((3, size))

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

    def set_poses(self, poses: np.ndarray) -> None:
        """Place the robots at `poses` (worlds, robots, 3) exactly; headings are wrapped to
        (-pi, pi]. No validity check: overlapping poses are the caller's business (the next
        step() separates them)."""
        p = np.asarray(poses, dtype=np.float64)
        if p.shape != (self.worlds, self.robots, 3):
            raise ValueError(
                f"poses have shape {p.shape}; expected ({self.worlds}, {self.robots}, 3)"
            )
        if not np.all(np.isfinite(p)):
            raise ValueError("poses must be finite")
        self._x[...] = p[..., 0]
        self._y[...] = p[..., 1]
        self._th[...] = p[..., 2]
        self._speed.fill(0.0)  # placed at rest
        self._pending.fill(0.0)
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
        out = self._dist.copy()
        out[out > sensor.MAX_RANGE] = np.inf
        return out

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
        cmd = np.asarray(wheels, dtype=np.float64)
        if cmd.shape != (self.worlds, self.robots, 2):
            raise ValueError(
                f"wheels have shape {cmd.shape}; expected ({self.worlds}, {self.robots}, 2)"
            )
        wh = self._wheels
        if self._pending.shape[0]:
            np.copyto(wh, self._pending[self._due])
            np.copyto(self._pending[self._due], cmd)
            self._due = (self._due + 1) % self._pending.shape[0]
        else:
            np.copyto(wh, cmd)
        if not np.isfinite(wh).all():
            wh[~np.isfinite(wh)] = 0.0
        np.clip(wh, -1.0, 1.0, out=wh)
        slip = self.config.wheel_slip
        if slip > 0.0:
            f = self._slip
            self._slip_rng.random(out=f)
            f *= 2.0 * slip
            f += 1.0 - slip
            wh *= f
        limit = self.config.speed_change_limit
        if limit < math.inf:  # torque-limited motors: the speed moves towards the command
            change = self._slip
            np.subtract(wh, self._speed, out=change)
            np.clip(change, -limit, limit, out=change)
            np.add(self._speed, change, out=wh)
            np.copyto(self._speed, wh)
        self._before[:2] = self._pose[:2]  # x, y
        self._before[2:] = self._cs
        kernels.advance(self._x, self._y, self._th, self._c, self._s, wh, KHEPERA.max_speed,
                KHEPERA.wheel_separation, self._dt, self.config.physics_substeps, self._radius,
                self._limit, _CONTACT_TOLERANCE, _CONTACT_ITERATIONS,
                self.config.contact_friction)
        self._step_count += 1
        self._reading_valid = False

    def realised_speed(self) -> np.ndarray:
        """Each robot's forward speed over the last step, from its motion, normalised like
        a command: (worlds, robots), (v_l + v_r) / 2 of the wheel speeds that move the body
        as it moved (encoders of wheels that do not slip on the floor). A free robot's is
        its realised command's (v_l + v_r) / 2 (slip, torque limit and delay included); one
        blocked by an obstacle reads only what it achieved. NaN before the first step."""
        turn = self._wheels[..., 1] - self._wheels[..., 0]
        turn *= KHEPERA.max_speed / KHEPERA.wheel_separation * self.config.control_period
        out = np.empty((self.worlds, self.robots))
        kernels.realised_speeds(self._x, self._y, self._before, turn,
                                self.config.control_period, KHEPERA.max_speed, out)
        return out

    def close(self) -> None:
        """Nothing to release (numpy arrays only); present for `interface.World`."""

    # ----------------------------------------------------------------------------- sensing

    def _beams(self, reach: float = np.inf) -> None:
        """Beam distances of the current state into self._dist (`batch_kernels`), exact up
        to ``reach``."""
        kernels.beam_distances(self._x, self._y, self._c, self._s, self._cos_a, self._sin_a,
                               self.config.half_size, self._radius, KHEPERA.sensor_radius,
                               self._dist, reach)

    def _read(self) -> None:
        """Fill the cached reading for the current state."""
        self._beams(READ_REACH)  # no beam reads anything beyond it
        t, o = self._dist, self._reading
        if self.config.sensor_noise:
            # Only beams that end within NOISE_CUTOFF can read non-zero: draw noise for those
            # alone (about 40% of beams with 4 robots), in (world, robot, beam) order, and
            # read 0 elsewhere.
            flat = t.reshape(-1)
            near = np.flatnonzero(flat < NOISE_CUTOFF)
            m = near.size
            o.fill(0.0)
            if m:
                d, z, val = (buf[:m] for buf in self._buf)
                np.take(flat, near, out=d)
                self._sensor_rng.standard_normal(out=z)
                noisy_proximity(d, z, val)
                np.put(o.reshape(-1), near, val)
        else:
            # sensor.proximity_from_distance without noise: clip(1 - d / 0.1, 0, 1).
            np.divide(t, sensor.PROXIMITY_RANGE, out=o)
            np.subtract(1.0, o, out=o)
            np.clip(o, 0.0, 1.0, out=o)
        self._reading_valid = True

    # ----------------------------------------------------------------------------- poses

    def _sample_poses(self, mask: np.ndarray) -> None:
        """Rejection-sample valid poses where `mask` (worlds, robots), robot index by robot
        index, redrawing only the rejected candidates."""
        cfg = self.config
        clearance = cfg.pose_clearance
        limit = cfg.half_size - self._radius - clearance
        min_sq = (2.0 * self._radius + clearance) ** 2
        rng = self._pose_rng
        x, y = self._x, self._y
        self._speed[mask] = 0.0  # placed at rest
        self._pending[:, mask] = 0.0
        placed = ~mask  # the obstacles a new robot must clear
        for i in range(self.robots):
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
        self._th[rows, cols] = heading
        self._c[rows, cols] = np.cos(heading)
        self._s[rows, cols] = np.sin(heading)
        self._reading_valid = False


def _wrap(angle: np.ndarray) -> None:
    """Wrap angles in place to (-pi, pi] (as the PyBullet world reports them)."""
    angle += math.pi
    np.mod(angle, 2.0 * math.pi, out=angle)
    angle -= math.pi  # [-pi, pi)
    np.copyto(angle, math.pi, where=angle <= -math.pi)
