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

Everything but the contacts is the batch engine's model, run on one arena: the world keeps a
one-arena `batch.BatchWorld` whose `actuate` gives each step's realised wheel speeds (delay,
clipping, slip, torque limit) and which `track`s the poses Bullet reaches. Its pose draws,
its sensor read (beams, lookup-table response and noise) and its odometry are then the
PyBullet world's, with the same arithmetic and draw order as the batch engine's, from this
world's own streams.

Sensors: each of the 9 IR beams is a ray in the sensor plane (z = 0.027 m) from the mounting
point on the body surface, pointing radially out. By default the ray distances are the batch
engine's closed form against the very geometry Bullet simulates (the walls' inner planes, the
other robots' circles), which is exact to rounding and faster than Bullet's ray test: Bullet
casts rays against curved convex shapes with GJK, to within 0.6 mm head-on and 5 mm near
grazing, and misses an obstacle that already covers the ray's origin. `ray_test="bullet"`
uses one `rayTestBatch` call for all robots instead (kept as a cross-check; see
`ray_distances`), read through the same response and noise.
"""

from __future__ import annotations

import math
from types import TracebackType
from typing import Literal

import numpy as np
import pybullet as pb

from sim_server.world import sensor
from sim_server.world.batch import BatchWorld
from sim_server.world.config import WorldConfig
from sim_server.world.khepera import KHEPERA

__all__ = ["RAY_EPSILON", "WALL_HEIGHT", "WALL_THICKNESS", "PyBulletWorld"]

WALL_HEIGHT = 0.1  # m: taller than the robots and their sensors
WALL_THICKNESS = 0.05  # m: far more than a robot moves in one physics substep (3.2 mm)
# Bullet mode only: Bullet ignores the body a ray starts in or on, but the ray is started this
# far outside the body surface anyway so that rounding never puts the origin inside it; the
# distance reported is still measured from the surface.
RAY_EPSILON = 1e-6  # m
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
    `generator(seed, "world.sensor")`, poses from `generator(seed, "world.pose")`, drawn as
    the batch engine draws them (its model is this world's; see the module). The same seed,
    config and sequence of calls give bit-identical results.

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
        # The model (drive, sensors, odometry, pose draws) of this one arena; its state is
        # Bullet's, taken after every step (`_read_poses`).
        self._model = BatchWorld(config, 1, self.seed, streams="world")

        self._radius = KHEPERA.body_radius
        self._z = 0.5 * KHEPERA.body_height
        self._max_speed = KHEPERA.max_speed
        self._separation = KHEPERA.wheel_separation
        self._dt = config.control_period / config.physics_substeps
        self._angles = KHEPERA.sensor_angles  # (9,)
        # Ground truth (robots, 3), refreshed once per control step from Bullet.
        self._poses = self._model.poses()[0]
        self._sensor_units = np.exp(1j * self._angles)  # (9,)

        self._client = pb.connect(pb.DIRECT)
        if self._client < 0:
            raise RuntimeError("could not start a PyBullet DIRECT client")
        try:
            self._build()
        except BaseException:
            pb.disconnect(physicsClientId=self._client)
            raise
        self._place_from_model(np.ones(n, dtype=bool))  # the model's first poses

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

    # ----------------------------------------------------------------------------- protocol

    @property
    def time(self) -> float:
        """Simulated time in seconds since the world was made (step_count * control_period)."""
        return self._model.step_count * self.config.control_period

    @property
    def step_count(self) -> int:
        """Number of control periods stepped."""
        return self._model.step_count  # the model's drive counts every step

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
        self._model.set_poses(p[None])
        self._place_from_model(np.ones(self._n, dtype=bool))

    def place_robot(self, robot: int, pose: np.ndarray) -> None:
        """Place robot `robot` at `pose` (x, y, heading) exactly, at rest; the others stay
        (e.g. out of the arena and back, for a robot whose agent is gone)."""
        p = np.asarray(pose, dtype=np.float64)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ValueError(f"pose {p.tolist()}: expected three finite numbers x, y, heading")
        which = np.zeros(self._n, dtype=bool)
        which[robot] = True
        poses = self._poses.copy()
        poses[robot] = p
        self._model.set_poses(poses[None], which[None])
        self._place_from_model(which)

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
            self._model.randomise_poses(mask[None])
            self._place_from_model(mask)

    def proximity(self) -> np.ndarray:
        """The nine normalised proximities of each robot, float64 (robots, 9) in [0, 1],
        ordered ds0..ds8: the beam distances through the sensor's lookup-table response,
        noisy when `config.sensor_noise` (the batch engine's read, `BatchWorld.proximity`).

        One reading per state: repeated calls without a step (or pose change) in between return
        the same values and draw no new noise.
        """
        if self.ray_test == "analytic" or self._model.has_reading():
            return self._model.proximity()[0]
        return self._model.read_distances(self._bullet_distances()[None])[0]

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
        realised = self._model.actuate(w[None])[0].tolist()
        # Scalar Python maths: for a handful of robots it is several times faster than numpy.
        dt = self._dt
        half_v = 0.5 * self._max_speed
        turn = self._max_speed / self._separation
        chords = []  # linear speed along the chord of each substep's arc, m/s
        omegas = []  # rad/s
        starts = []  # heading at the middle of the first substep
        for (left, right), heading in zip(realised, self._poses[:, 2].tolist(), strict=True):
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
        self._read_poses()

    def realised_speed(self) -> np.ndarray:
        """Each robot's forward speed over the last step, from its motion, normalised like
        a command: (robots,), (v_l + v_r) / 2 of the wheel speeds that move the body as it
        moved (encoders of wheels that do not slip on the floor). A free robot's is its
        realised command's (slip, torque limit and delay included); one blocked by an
        obstacle reads only what it achieved. NaN before the first step."""
        return self._model.realised_speed()[0]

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
            return self._model.distances()[0]
        if method == "bullet":
            return self._bullet_distances()
        raise ValueError(f"method = {method!r}: expected 'analytic' or 'bullet'")

    def _beams(self) -> tuple[np.ndarray, np.ndarray]:
        """Beam origins and unit directions as complex numbers x + iy, each (robots, 9)."""
        p = self._poses
        d = np.exp(1j * p[:, 2:3]) * self._sensor_units[None, :]
        o = (p[:, 0:1] + 1j * p[:, 1:2]) + KHEPERA.sensor_radius * d
        return o, d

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

    def _place_from_model(self, which: np.ndarray) -> None:
        """Put the bodies of the robots where `which` (robots,) is true at the model's poses,
        at rest (the model has placed them at rest too)."""
        cid = self._client
        self._poses = self._model.poses()[0]
        for i in np.flatnonzero(which):
            x, y, heading = self._poses[i].tolist()
            half = 0.5 * heading
            pb.resetBasePositionAndOrientation(
                self._bodies[i], (x, y, self._z), (0.0, 0.0, math.sin(half), math.cos(half)),
                physicsClientId=cid,
            )
            pb.resetBaseVelocity(self._bodies[i], (0.0, 0.0, 0.0), (0.0, 0.0, 0.0),
                                 physicsClientId=cid)

    def _read_poses(self) -> None:
        """Refresh the pose cache from Bullet; put robots back on their plane, upright, if
        contacts moved them off it by more than rounding."""
        cid = self._client
        out = np.empty((self._n, 3))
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
            if abs(z - self._z) > tol or abs(qx) > tol or abs(qy) > tol:
                half = 0.5 * yaw
                pb.resetBasePositionAndOrientation(
                    body, (x, y, self._z), (0.0, 0.0, math.sin(half), math.cos(half)),
                    physicsClientId=cid,
                )
        self._poses = out
        self._model.track(out[None])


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
