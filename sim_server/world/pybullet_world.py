"""One arena of Khepera III robots simulated with PyBullet (rigid-body contacts) and exact rays.

Geometry: a square arena of side `config.arena_size` centred on the origin, bounded by four
static box walls 0.1 m high whose inner faces are at +-half_size. A robot is the Khepera's
cylinder (radius 0.064 m, height 0.062 m, standing on z = 0, mass 0.69 kg), given to Bullet as
the cylindrical part of a vertical capsule (see `_ROBOT_GEOM`). There is no gravity and no
floor: the robots move in the plane, and every contact is inelastic and, by default,
frictionless, so a robot pushing against a wall or another robot slides along it (as the batch
engine's projection does); `config.contact_friction` mu gives every body Bullet's lateral
friction sqrt(mu) (Bullet multiplies a pair's coefficients): Coulomb friction mu.

Motion: differential drive. Each control period (`config.control_period`) is split into
`config.physics_substeps` physics steps; before each one every robot's base velocity is set to
its commanded twist, so contacts only ever remove the blocked part of a command for one substep.
The linear velocity of a substep is the chord of the exact unicycle arc over that substep, so a
free robot follows the wheel model exactly (straight lines and arcs alike). Contacts are made
before bodies touch (speculative contacts, see `_contact_threshold_factor`), so nothing ever
sinks into anything by more than Bullet's ~10-30 um slop.

Sensors: each of the 9 IR beams is a ray in the sensor plane (z = 0.027 m) from the mounting
point on the body surface, pointing radially out. By default the ray distances are computed in
closed form against the very geometry Bullet simulates (the walls' inner planes, the other
robots' circles), which is exact to rounding and faster than Bullet's ray test: Bullet casts
rays against curved convex shapes with GJK, to within 0.6 mm head-on and 5 mm near grazing, and
misses an obstacle that already covers the ray's origin. `ray_test="bullet"` uses one
`rayTestBatch` call for all robots instead (kept as a cross-check; see `ray_distances`).
"""

from __future__ import annotations

import math
from types import TracebackType
from typing import Literal

import numpy as np
import pybullet as pb

from sim_server.world import sensor
from sim_server.world.config import WorldConfig
from sim_server.world.khepera import KHEPERA
from sim_server.world.odometry import realised_speed
from swarm_common.rng import generator

__all__ = ["RAY_EPSILON", "WALL_HEIGHT", "WALL_THICKNESS", "PyBulletWorld"]

WALL_HEIGHT = 0.1  # m: taller than the robots and their sensors
WALL_THICKNESS = 0.05  # m: far more than a robot moves in one physics substep (3.2 mm)
# Bullet mode only: Bullet ignores the body a ray starts in or on, but the ray is started this
# far outside the body surface anyway so that rounding never puts the origin inside it; the
# distance reported is still measured from the surface.
RAY_EPSILON = 1e-6  # m
_MAX_POSE_ATTEMPTS = 100_000
# Contacts may nudge a robot out of its plane by rounding-sized amounts; beyond this it is reset.
_UPRIGHT_TOLERANCE = 1e-9
# The robot's collision shape: a vertical capsule whose cylindrical part is the body (radius
# 0.064 m, z from 0 to 0.062 m). In the plane it is the same disc as a cylinder (all robots
# share one height, the walls are vertical and taller than the body, so contacts always meet
# the cylindrical part); but Bullet handles capsule-capsule pairs in closed form and
# capsule-box pairs with a quicker GJK, which makes contact-heavy steps ~15 % cheaper and
# leaves less residual penetration (3e-5 m vs 1e-4 m) than GEOM_CYLINDER.
_ROBOT_GEOM = pb.GEOM_CAPSULE
_BIG_INERTIA = 1e3  # kg m^2, vs. the body's own ~1e-3


class PyBulletWorld:
    """One arena with `config.robots` Khepera III robots; implements `interface.World`.

    Randomness (all from `seed`): slip from `generator(seed, "world.slip")`, sensor noise from
    `generator(seed, "world.sensor")`, poses from `generator(seed, "world.pose")`. The same
    seed, config and sequence of calls give bit-identical results.

    The world owns a private PyBullet DIRECT client; call `close()` (or use it as a context
    manager) to release it.
    """

    def __init__(
        self,
        config: WorldConfig,
        seed: int,
        *,
        ray_test: Literal["analytic", "bullet"] = "analytic",
    ) -> None:
        """Build the arena and place every robot at a random valid pose (always, even when
        `config.randomise_poses` is false, so that a fresh world is valid)."""
        if ray_test not in ("analytic", "bullet"):
            raise ValueError(f"ray_test = {ray_test!r}: expected 'analytic' or 'bullet'")
        self.config = config
        self.seed = int(seed)
        self.ray_test = ray_test
        n = config.robots
        self._n = n
        self._slip_rng = generator(self.seed, "world.slip")
        self._sensor_rng = generator(self.seed, "world.sensor")
        self._pose_rng = generator(self.seed, "world.pose")

        self._radius = KHEPERA.body_radius
        self._z = 0.5 * KHEPERA.body_height
        self._max_speed = KHEPERA.max_speed
        self._separation = KHEPERA.wheel_separation
        self._dt = config.control_period / config.physics_substeps
        self._speeds = [[0.0, 0.0] for _ in range(n)]  # realised, for wheel_acceleration
        # Commands not yet applied (`config.actuation_delay`), oldest first, each (robots, 2).
        self._pending = [[[0.0, 0.0] for _ in range(n)] for _ in range(config.actuation_delay)]
        # Poses before the last step (a second buffer, swapped with the pose cache each step)
        # and its turn rates (rad/s), for `realised_speed`.
        self._before = np.full((n, 3), np.nan)
        self._omegas: list[float] = [0.0] * n
        self._angles = KHEPERA.sensor_angles  # (9,)
        self._step_count = 0
        # Ground truth (robots, 3), refreshed once per control step from Bullet, and the same
        # as complex numbers for the ray casting: centres x + iy and headings exp(i theta).
        self._poses = np.zeros((n, 3), dtype=np.float64)
        self._centres = np.zeros(n, dtype=np.complex128)
        self._units = np.ones(n, dtype=np.complex128)
        self._sensor_units = np.exp(1j * self._angles)  # (9,)
        self._reading: np.ndarray | None = None  # cached proximity of the current state

        self._client = pb.connect(pb.DIRECT)
        if self._client < 0:
            raise RuntimeError("could not start a PyBullet DIRECT client")
        try:
            self._build()
        except BaseException:
            pb.disconnect(physicsClientId=self._client)
            raise
        self._sample_poses(np.ones(n, dtype=bool))

    # ----------------------------------------------------------------------------- building

    def _build(self) -> None:
        cid = self._client
        # Bullet's friction of a contact is the product of its two bodies' coefficients.
        self._friction = math.sqrt(self.config.contact_friction)
        pb.resetSimulation(physicsClientId=cid)
        pb.setGravity(0.0, 0.0, 0.0, physicsClientId=cid)
        pb.setPhysicsEngineParameter(
            fixedTimeStep=self._dt,
            numSubSteps=0,
            # Same pair order on every run: part of bitwise reproducibility.
            deterministicOverlappingPairs=1,
            contactBreakingThreshold=_contact_threshold_factor(self._dt, self.config.wheel_slip),
            physicsClientId=cid,
        )
        half = self.config.half_size
        length = self.config.arena_size + 2.0 * WALL_THICKNESS  # walls overlap at the corners
        t = 0.5 * WALL_THICKNESS
        self._walls: list[int] = []
        for (cx, cy), (hx, hy) in (
            ((half + t, 0.0), (t, 0.5 * length)),
            ((-half - t, 0.0), (t, 0.5 * length)),
            ((0.0, half + t), (0.5 * length, t)),
            ((0.0, -half - t), (0.5 * length, t)),
        ):
            shape = pb.createCollisionShape(
                pb.GEOM_BOX, halfExtents=[hx, hy, 0.5 * WALL_HEIGHT], physicsClientId=cid
            )
            body = pb.createMultiBody(
                baseMass=0.0,
                baseCollisionShapeIndex=shape,
                basePosition=[cx, cy, 0.5 * WALL_HEIGHT],
                useMaximalCoordinates=True,
                physicsClientId=cid,
            )
            pb.changeDynamics(
                body, -1, lateralFriction=self._friction, spinningFriction=0.0,
                rollingFriction=0.0, restitution=0.0, physicsClientId=cid,
            )
            self._walls.append(body)

        shape = pb.createCollisionShape(
            _ROBOT_GEOM, radius=self._radius, height=KHEPERA.body_height,
            physicsClientId=cid,
        )
        self._bodies: list[int] = []
        for i in range(self._n):
            body = pb.createMultiBody(
                baseMass=KHEPERA.mass,
                baseCollisionShapeIndex=shape,
                # Temporary spread-out positions; the constructor then samples real poses.
                basePosition=[0.0, 0.0, self._z + 10.0 * i],
                # A plain rigid body, not a Featherstone multibody: it moves exactly with the
                # velocity it is given (a multibody base fell 2e-4 short per step) and is
                # cheaper to step.
                useMaximalCoordinates=True,
                physicsClientId=cid,
            )
            pb.changeDynamics(
                body, -1, lateralFriction=self._friction, spinningFriction=0.0,
                rollingFriction=0.0, restitution=0.0, linearDamping=0.0, angularDamping=0.0,
                # A huge inertia: contacts can practically neither tilt the robot (with its
                # own inertia a rim contact absorbs impulse in roll and lets the robot sink
                # ~1 cm into a wall) nor turn it (frictionless normals pass through the axis
                # anyway); the heading follows the commanded angular velocity. (Zero, which
                # Bullet reads as infinite, gives NaN poses here; and pybullet sets the
                # inertia of a maximal-coordinate body to NaN unless the mass is passed too.)
                mass=KHEPERA.mass,
                localInertiaDiagonal=[_BIG_INERTIA] * 3,
                activationState=pb.ACTIVATION_STATE_DISABLE_SLEEPING,
                physicsClientId=cid,
            )
            self._bodies.append(body)
        # R^2 per (robot j, beam of robot i), -1 where i == j: a beam never hits its own body.
        m = self._sensor_units.size
        r2 = np.full((self._n, self._n * m), self._radius * self._radius)
        for j in range(self._n):
            r2[j, j * m : (j + 1) * m] = -1.0
        self._circle_r2 = r2

    # ----------------------------------------------------------------------------- protocol

    @property
    def time(self) -> float:
        """Simulated time in seconds since the world was made (step_count * control_period)."""
        return self._step_count * self.config.control_period

    @property
    def step_count(self) -> int:
        """Number of control periods stepped."""
        return self._step_count

    def poses(self) -> np.ndarray:
        """Ground truth, a new float64 array (robots, 3): x, y (m), heading in (-pi, pi]."""
        return self._poses.copy()

    def set_poses(self, poses: np.ndarray) -> None:
        """Place the robots at `poses` (robots, 3) exactly, at rest; headings are wrapped to
        (-pi, pi]. No validity check: overlapping poses are the caller's business."""
        p = np.asarray(poses, dtype=np.float64)
        if p.shape != (self._n, 3):
            raise ValueError(f"poses have shape {p.shape}; expected ({self._n}, 3)")
        if not np.all(np.isfinite(p)):
            raise ValueError("poses must be finite")
        p = p.copy()
        p[:, 2] = _wrap(p[:, 2])
        for i in range(self._n):
            self._place(i, p[i])
        self._set_pose_cache(p)

    def place_robot(self, robot: int, pose: np.ndarray) -> None:
        """Place robot `robot` at `pose` (x, y, heading) exactly, at rest; the others stay
        (e.g. out of the arena and back, for a robot whose agent is gone)."""
        p = np.asarray(pose, dtype=np.float64)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ValueError(f"pose {p.tolist()}: expected three finite numbers x, y, heading")
        poses = self._poses.copy()
        poses[robot] = p
        poses[robot, 2] = _wrap(p[2:3])[0]
        self._place(robot, poses[robot])
        self._set_pose_cache(poses)

    def randomise_poses(self, which: np.ndarray | None = None) -> None:
        """Give the robots where `which` (robots,) is true (all if None) a random valid pose:
        x, y uniform where the body plus `config.pose_clearance` is clear of the walls and of
        every other robot, heading uniform in [-pi, pi); robots are placed in index order, each
        clear of the robots not being moved and of those already placed.

        If `config.randomise_poses` is false this does nothing: poses stay unchanged.
        """
        if not self.config.randomise_poses:
            return
        if which is None:
            mask = np.ones(self._n, dtype=bool)
        else:
            mask = np.asarray(which, dtype=bool)
            if mask.shape != (self._n,):
                raise ValueError(f"which has shape {mask.shape}; expected ({self._n},)")
        if mask.any():
            self._sample_poses(mask)

    def proximity(self) -> np.ndarray:
        """The nine normalised proximities of each robot, float64 (robots, 9) in [0, 1],
        ordered ds0..ds8: `sensor.proximity_from_distance` of the beam distances, noisy when
        `config.sensor_noise`.

        One reading per state: repeated calls without a step (or pose change) in between return
        the same values and draw no new noise.
        """
        if self._reading is None:
            rng = self._sensor_rng if self.config.sensor_noise else None
            # Beyond MAX_RANGE the response is that of inf: no need to mark misses.
            if self.ray_test == "analytic":
                d = self._analytic_distances()
            else:
                d = self._bullet_distances()
            self._reading = sensor.proximity_from_distance(d, rng)
        return self._reading.copy()

    def step(self, wheels: np.ndarray) -> None:
        """Advance one control period with normalised wheel speeds (robots, 2) (left, right).

        Speeds are clipped to [-1, 1] and non-finite ones count as 0; with
        `config.wheel_slip = s > 0` each wheel's realised speed is multiplied by an independent
        U(1 - s, 1 + s) factor, drawn once per control step. With `config.wheel_acceleration`
        > 0 the realised speed then moves from the last step's towards that target by at most
        `config.speed_change_limit` (robots are placed at rest). With
        `config.actuation_delay = d` the step drives the commands given d steps earlier
        (zeros for a robot placed since) and keeps these for later.
        """
        w = np.asarray(wheels, dtype=np.float64)
        if w.shape != (self._n, 2):
            raise ValueError(f"wheels have shape {w.shape}; expected ({self._n}, 2)")
        if self._pending:
            self._pending.append(w.tolist())
            w = np.asarray(self._pending.pop(0), dtype=np.float64)
        slip = self.config.wheel_slip
        if slip > 0.0:
            factors = self._slip_rng.uniform(1.0 - slip, 1.0 + slip, size=w.shape).tolist()
        else:
            factors = [[1.0, 1.0]] * self._n
        # Scalar Python maths: for a handful of robots it is several times faster than numpy.
        dt = self._dt
        half_v = 0.5 * self._max_speed
        turn = self._max_speed / self._separation
        limit = self.config.speed_change_limit
        chords = []  # linear speed along the chord of each substep's arc, m/s
        omegas = []  # rad/s
        starts = []  # heading at the middle of the first substep
        for (left, right), (slip_l, slip_r), heading, realised in zip(
            w.tolist(), factors, self._poses[:, 2].tolist(), self._speeds, strict=True
        ):
            left = slip_l * (left if -1.0 <= left <= 1.0 else _clip_speed(left))
            right = slip_r * (right if -1.0 <= right <= 1.0 else _clip_speed(right))
            if limit < math.inf:  # torque-limited motors: the speed moves towards the command
                left = realised[0] + min(max(left - realised[0], -limit), limit)
                right = realised[1] + min(max(right - realised[1], -limit), limit)
                realised[0], realised[1] = left, right
            v = half_v * (left + right)
            om = turn * (right - left)
            half_turn = 0.5 * om * dt
            # Chord of the arc over one substep: length v*dt*sin(h)/h with h = w*dt/2, along
            # the substep's mid heading. As the velocity of the substep, it makes free motion
            # follow the unicycle model exactly.
            chords.append(v * math.sin(half_turn) / half_turn if half_turn != 0.0 else v)
            omegas.append(om)
            starts.append(heading + half_turn)
        # The hot loop passes physicsClientId positionally: pybullet parses that faster.
        cid = self._client
        bodies = self._bodies
        reset_velocity = pb.resetBaseVelocity
        step_simulation = pb.stepSimulation
        cos = math.cos
        sin = math.sin
        for s in range(self.config.physics_substeps):
            for body, chord, om, start in zip(bodies, chords, omegas, starts, strict=True):
                heading = start + s * (om * dt)
                reset_velocity(
                    body, (chord * cos(heading), chord * sin(heading), 0.0), (0.0, 0.0, om), cid
                )
            step_simulation(cid)
        self._step_count += 1
        self._before, self._poses = self._poses, self._before  # _read_poses fills every row
        self._omegas = omegas
        self._read_poses()
        self._reading = None

    def realised_speed(self) -> np.ndarray:
        """Each robot's forward speed over the last step, from its motion, normalised like
        a command: (robots,), (v_l + v_r) / 2 of the wheel speeds that move the body as it
        moved (encoders of wheels that do not slip on the floor). A free robot's is its
        realised command's (slip, torque limit and delay included); one blocked by an
        obstacle reads only what it achieved. NaN before the first step."""
        b = self._before
        return realised_speed(self._poses[:, 0] - b[:, 0], self._poses[:, 1] - b[:, 1],
                              np.cos(b[:, 2]), np.sin(b[:, 2]),
                              np.asarray(self._omegas) * self.config.control_period,
                              self.config.control_period)

    def close(self) -> None:
        """Disconnect the PyBullet client (idempotent)."""
        if self._client >= 0:
            try:
                pb.disconnect(physicsClientId=self._client)
            finally:
                self._client = -1

    def __enter__(self) -> PyBulletWorld:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def __del__(self) -> None:
        # A forgotten close() must not leak a physics server for the process's lifetime.
        try:
            self.close()
        except Exception:
            pass

    # ----------------------------------------------------------------------------- sensing

    def ray_distances(self, method: Literal["analytic", "bullet"] | None = None) -> np.ndarray:
        """Distance (m) along each IR beam from its mounting point to the first obstacle,
        float64 (robots, 9); inf when nothing is within `sensor.MAX_RANGE`, 0 when an obstacle
        already covers the mounting point (touching or penetrating).

        `method` defaults to the world's `ray_test`. "analytic" intersects the beams with the
        wall planes and the other robots' circles in closed form (exact to rounding);
        "bullet" casts all beams of all robots in one `rayTestBatch`: exact on the walls, but
        on the curved robot bodies only to within 0.6 mm head-on and 5 mm near grazing (always
        early: Bullet sees them fatter), and blind to an obstacle covering the origin.
        """
        method = self.ray_test if method is None else method
        if method == "analytic":
            d = self._analytic_distances()
            return np.where(d <= sensor.MAX_RANGE, d, np.inf)
        if method == "bullet":
            return self._bullet_distances()
        raise ValueError(f"method = {method!r}: expected 'analytic' or 'bullet'")

    def _beams(self) -> tuple[np.ndarray, np.ndarray]:
        """Beam origins and unit directions as complex numbers x + iy, each (robots, 9)."""
        d = self._units[:, None] * self._sensor_units[None, :]
        o = self._centres[:, None] + KHEPERA.sensor_radius * d
        return o, d

    def _analytic_distances(self) -> np.ndarray:
        """Exact beam distances (robots, 9), >= 0, not limited to MAX_RANGE."""
        n = self._n
        # All beams of all robots in one flat axis: origins o and unit directions d as x + iy.
        d = (self._units[:, None] * self._sensor_units[None, :]).ravel()
        o = np.repeat(self._centres, self._sensor_units.size) + KHEPERA.sensor_radius * d
        # Walls, x and y at once on the interleaved float views: a beam leaves the (convex)
        # arena through the wall plane it points to, at t = (+-h - o) / d. A zero component
        # keeps its sign on the denominator and gives a huge t instead of a division by zero.
        dv = d.view(np.float64)
        ov = o.view(np.float64)
        t_axis = (np.copysign(self.config.half_size, dv) - ov) / (dv + np.copysign(1e-300, dv))
        t = np.minimum(t_axis[0::2], t_axis[1::2])
        if n > 1:
            # Beam against robot j's circle, (robots j, beams): in the beam's frame (rotate by
            # conj(d)) the origin is at along = b, across = e from the centre; the ray meets
            # the circle iff |e| <= R, first at t = -b - sqrt(R^2 - e^2), and not at all if the
            # circle is behind the origin (far intersection -b + sqrt(...) < 0).
            q = (o[None, :] - self._centres[:, None]) * d.conj()[None, :]
            b = q.real
            e = q.imag
            disc = self._circle_r2 - e * e  # R^2 is -1 against the beam's own body: no hit
            root = np.sqrt(np.maximum(disc, 0.0))
            key = np.where((disc >= 0.0) & (root >= b), b + root, -np.inf)
            # Nearest hit over robots = -max(b + root); an origin inside a circle gives < 0.
            t = np.minimum(t, -key.max(axis=0))
        # An obstacle covering the mounting point (touching or penetrating) reads 0.
        return np.maximum(t, 0.0).reshape(n, -1)

    def _bullet_distances(self) -> np.ndarray:
        o, d = self._beams()
        ox, oy, cx, cy = o.real, o.imag, d.real, d.imag
        n = self._n
        m = len(self._angles)
        eps = RAY_EPSILON
        length = sensor.MAX_RANGE - eps
        zs = np.full(n * m, KHEPERA.sensor_height)
        start = np.stack(
            [(ox + eps * cx).ravel(), (oy + eps * cy).ravel(), zs], axis=1
        )
        end = np.stack(
            [(ox + sensor.MAX_RANGE * cx).ravel(), (oy + sensor.MAX_RANGE * cy).ravel(), zs],
            axis=1,
        )
        hits = pb.rayTestBatch(
            start.tolist(), end.tolist(), numThreads=1, physicsClientId=self._client
        )
        d = np.array([eps + h[2] * length if h[0] >= 0 else np.inf for h in hits])
        return d.reshape(n, m)

    # ----------------------------------------------------------------------------- poses

    def _place(self, i: int, pose: np.ndarray) -> None:
        cid = self._client
        body = self._bodies[i]
        half = 0.5 * float(pose[2])
        pb.resetBasePositionAndOrientation(
            body, (float(pose[0]), float(pose[1]), self._z),
            (0.0, 0.0, math.sin(half), math.cos(half)), physicsClientId=cid,
        )
        pb.resetBaseVelocity(body, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), physicsClientId=cid)
        self._speeds[i] = [0.0, 0.0]  # placed at rest
        for pending in self._pending:
            pending[i] = [0.0, 0.0]

    def _read_poses(self) -> None:
        """Refresh the pose cache from Bullet; put robots back on their plane, upright, if
        contacts moved them off it by more than rounding."""
        cid = self._client
        out = self._poses
        centres = self._centres
        units = self._units
        tol = _UPRIGHT_TOLERANCE
        get_pose = pb.getBasePositionAndOrientation
        for i, body in enumerate(self._bodies):
            (x, y, z), (qx, qy, qz, qw) = get_pose(body, cid)  # cid = physicsClientId
            yaw = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
            if yaw <= -math.pi:
                yaw = math.pi
            out[i, 0] = x
            out[i, 1] = y
            out[i, 2] = yaw
            centres[i] = complex(x, y)
            units[i] = complex(math.cos(yaw), math.sin(yaw))
            if abs(z - self._z) > tol or abs(qx) > tol or abs(qy) > tol:
                half = 0.5 * yaw
                pb.resetBasePositionAndOrientation(
                    body, (x, y, self._z), (0.0, 0.0, math.sin(half), math.cos(half)),
                    physicsClientId=cid,
                )

    def _sample_poses(self, mask: np.ndarray) -> None:
        """Rejection-sample valid poses for the robots in `mask`, in index order."""
        cfg = self.config
        clearance = cfg.pose_clearance
        limit = cfg.half_size - self._radius - clearance
        min_sq = (2.0 * self._radius + clearance) ** 2
        rng = self._pose_rng
        poses = self._poses.copy()
        fixed = [i for i in range(self._n) if not mask[i]]
        obstacles = [poses[i, :2] for i in fixed]
        for i in np.flatnonzero(mask):
            for _ in range(_MAX_POSE_ATTEMPTS):
                x, y = rng.uniform(-limit, limit, size=2)
                if all((x - o[0]) ** 2 + (y - o[1]) ** 2 >= min_sq for o in obstacles):
                    break
            else:
                raise RuntimeError(
                    f"no free pose for robot {i} after {_MAX_POSE_ATTEMPTS} attempts; "
                    "use fewer robots, a larger arena_size or a smaller pose_clearance"
                )
            heading = rng.uniform(-math.pi, math.pi)
            poses[i] = (x, y, heading)
            obstacles.append(poses[i, :2])
        poses[:, 2] = _wrap(poses[:, 2])
        for i in np.flatnonzero(mask):
            self._place(int(i), poses[i])
        self._set_pose_cache(poses)

    def _set_pose_cache(self, poses: np.ndarray) -> None:
        self._poses = poses
        self._centres = poses[:, 0] + 1j * poses[:, 1]
        self._units = np.exp(1j * poses[:, 2])
        self._reading = None


def _clip_speed(speed: float) -> float:
    """A normalised wheel speed outside [-1, 1] or non-finite, made valid (non-finite -> 0)."""
    if not math.isfinite(speed):
        return 0.0
    return 1.0 if speed > 1.0 else -1.0


def _contact_threshold_factor(dt: float, slip: float) -> float:
    """Bullet's contact breaking threshold factor for physics steps of `dt` s and wheel slip.

    Bullet makes contact points (speculative ones, at positive distance, included) only for
    pairs closer than this factor times the smaller shape's bounding radius (the robot's:
    half the diagonal of its capsule's bounding box, 0.131 m); the factor also widens every
    bounding box by that many metres in the broad phase. Two robots closing head-on at full
    speed approach by 2 * max_speed * (1 + slip) * dt per step (7.1 mm at 8 ms and 10 % slip):
    unless their contact exists before they touch, they overlap by up to that much and the
    solver then pushes them apart over several steps. 1.25 times that distance keeps the
    penetration at Bullet's ~10 um slop; more only costs time (every pair within the widened
    boxes goes through the narrow phase).
    """
    r = KHEPERA.body_radius
    bounding_radius = math.hypot(r, r, r + 0.5 * KHEPERA.body_height)
    closing = 2.0 * KHEPERA.max_speed * (1.0 + slip) * dt
    return max(0.02, 1.25 * closing / bounding_radius)


def _wrap(angle: np.ndarray) -> np.ndarray:
    """Angles wrapped to (-pi, pi]."""
    wrapped = np.mod(angle + math.pi, 2.0 * math.pi) - math.pi  # [-pi, pi)
    return np.where(wrapped <= -math.pi, math.pi, wrapped)
