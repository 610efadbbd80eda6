"""The PyBullet world core: sensing geometry, kinematics, contacts, poses, determinism."""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import pytest

from sim_server.world import sensor
from sim_server.world.config import WorldConfig
from sim_server.world.khepera import KHEPERA
from sim_server.world.pybullet_world import PyBulletWorld

R = KHEPERA.body_radius
MAX_SPEED = KHEPERA.max_speed
PERIOD = 0.032
ANGLES = KHEPERA.sensor_angles

MakeWorld = Callable[..., PyBulletWorld]


@pytest.fixture
def make_world() -> Iterator[MakeWorld]:
    """Build worlds (noise and slip off unless asked) and close them after the test."""
    made: list[PyBulletWorld] = []

    def make(robots: int = 1, seed: int = 0, ray_test: str = "analytic", **kw: Any) -> (
        PyBulletWorld
    ):
        kw.setdefault("sensor_noise", False)
        kw.setdefault("wheel_slip", 0.0)
        config = WorldConfig(robots=robots, **kw)
        world = PyBulletWorld(config, seed, ray_test=ray_test)  # type: ignore[arg-type]
        made.append(world)
        return world

    yield make
    for world in made:
        world.close()


def drive(world: PyBulletWorld, wheels: np.ndarray | list[list[float]], steps: int) -> None:
    w = np.asarray(wheels, dtype=np.float64)
    for _ in range(steps):
        world.step(w)


def angle_diff(a: float, b: float) -> float:
    return (a - b + math.pi) % (2.0 * math.pi) - math.pi


# ----------------------------------------------------------------------------- shapes, API


def test_shapes_dtypes_and_clock(make_world: MakeWorld) -> None:
    world = make_world(robots=4, sensor_noise=True, wheel_slip=0.1)
    assert world.poses().shape == (4, 3) and world.poses().dtype == np.float64
    prox = world.proximity()
    assert prox.shape == (4, 9) and prox.dtype == np.float64
    assert np.all((prox >= 0.0) & (prox <= 1.0))
    assert world.ray_distances().shape == (4, 9)
    assert world.time == 0.0 and world.step_count == 0
    drive(world, np.zeros((4, 2)), 3)
    assert world.step_count == 3
    assert world.time == pytest.approx(3 * PERIOD, abs=1e-15)


def test_returned_arrays_are_copies(make_world: MakeWorld) -> None:
    world = make_world(robots=2)
    world.poses()[:] = 99.0
    world.proximity()[:] = 99.0
    assert np.all(np.abs(world.poses()[:, :2]) < 0.5)
    assert np.all(world.proximity() <= 1.0)


def test_proximity_is_one_reading_per_state(make_world: MakeWorld) -> None:
    world = make_world(robots=4, sensor_noise=True)
    a = world.proximity()
    np.testing.assert_array_equal(a, world.proximity())  # no new noise without a step
    drive(world, np.zeros((4, 2)), 1)
    assert not np.array_equal(a, world.proximity())  # same poses, fresh noise


def test_context_manager_and_idempotent_close() -> None:
    import pybullet as pb

    with PyBulletWorld(WorldConfig(robots=1), 0) as world:
        client = world._client
        world.step(np.zeros((1, 2)))
        assert pb.isConnected(physicsClientId=client)
    assert not pb.isConnected(physicsClientId=client)  # the exit disconnected it
    world.close()  # a second close is harmless: nothing raised, still disconnected
    assert not pb.isConnected(physicsClientId=client)


def test_bad_ray_test_name() -> None:
    with pytest.raises(ValueError, match="ray_test"):
        PyBulletWorld(WorldConfig(robots=1), 0, ray_test="nope")  # type: ignore[arg-type]


# ----------------------------------------------------------------------------- sensing


def place_facing_wall(world: PyBulletWorld, sensor_index: int, distance: float) -> None:
    """Put robot 0 so that beam `sensor_index` points +x at the wall x = +h, `distance` away."""
    h = world.config.half_size
    x = h - KHEPERA.sensor_radius - distance
    world.set_poses(np.array([[x, 0.0, -ANGLES[sensor_index]]]))


DISTANCES = [0.0, 0.005, 0.02, 0.05, 0.08, 0.1, 0.12, 0.3]


@pytest.mark.parametrize("k", range(9))
def test_wall_proximity_curve_for_each_sensor(make_world: MakeWorld, k: int) -> None:
    world = make_world()
    readings = []
    for d in DISTANCES:
        place_facing_wall(world, k, d)
        assert world.ray_distances()[0, k] == pytest.approx(d, abs=1e-12)
        readings.append(world.proximity()[0, k])
    r = np.array(readings)
    assert r[0] == pytest.approx(1.0, abs=1e-12)  # touching
    np.testing.assert_allclose(r, np.clip(1.0 - np.array(DISTANCES) / 0.1, 0, 1), atol=1e-9)
    assert np.all(np.diff(r) <= 0.0)
    assert np.all(r[np.array(DISTANCES) >= 0.1] == 0.0)


@pytest.mark.parametrize("k", range(9))
def test_robot_proximity_curve_for_each_sensor(make_world: MakeWorld, k: int) -> None:
    """Robot B's surface at a known distance along beam k of robot A, head-on and off-centre."""
    world = make_world(robots=2)
    heading = 0.4
    a = heading + ANGLES[k]
    u = np.array([math.cos(a), math.sin(a)])
    n = np.array([-u[1], u[0]])
    origin = KHEPERA.sensor_radius * u  # A at the origin
    for lateral in (0.0, 0.03, -0.05):
        readings = []
        for d in DISTANCES[:-1]:
            centre = origin + (d + math.sqrt(R * R - lateral * lateral)) * u + lateral * n
            world.set_poses(np.array([[0.0, 0.0, heading], [centre[0], centre[1], 1.0]]))
            assert world.ray_distances()[0, k] == pytest.approx(d, abs=1e-12)
            readings.append(world.proximity()[0, k])
        expected = np.clip(1.0 - np.array(DISTANCES[:-1]) / 0.1, 0, 1)
        np.testing.assert_allclose(readings, expected, atol=1e-9)


def test_no_hit_reads_inf_and_zero(make_world: MakeWorld) -> None:
    world = make_world(arena_size=3.0)
    world.set_poses(np.array([[0.0, 0.0, 0.3]]))
    assert np.all(np.isinf(world.ray_distances()))
    np.testing.assert_array_equal(world.proximity(), np.zeros((1, 9)))


def test_beam_misses_robot_beside_it(make_world: MakeWorld) -> None:
    """A circle just off the beam is not seen; one just on it is."""
    world = make_world(robots=2, arena_size=3.0)
    origin = KHEPERA.sensor_radius
    for lateral, seen in ((R + 1e-6, False), (R - 1e-6, True)):
        world.set_poses(np.array([[0.0, 0.0, -ANGLES[3]], [origin + 0.05, lateral, 0.0]]))
        assert np.isfinite(world.ray_distances()[0, 3]) == seen
    # A robot behind the beam's origin is never seen by it.
    world.set_poses(np.array([[0.0, 0.0, 0.0], [0.2, 0.0, 0.0]]))
    assert np.isinf(world.ray_distances()[0, 8])  # ds8 looks backwards


def test_touching_or_penetrating_obstacle_reads_one(make_world: MakeWorld) -> None:
    world = make_world(robots=2)
    # B overlaps A by 2 mm straight ahead of beam ds3.
    world.set_poses(np.array([[0.0, 0.0, -ANGLES[3]], [2 * R - 0.002, 0.0, 0.0]]))
    assert world.ray_distances()[0, 3] == 0.0
    # Beam ds3's origin 2 mm inside the wall x = +h.
    x = world.config.half_size - KHEPERA.sensor_radius + 0.002
    world.set_poses(np.array([[x, 0.0, -ANGLES[3]], [0.0, 0.0, 0.0]]))
    assert world.ray_distances()[0, 3] == 0.0
    assert world.proximity()[0, 3] == 1.0


def test_bullet_rays_see_the_same_walls(make_world: MakeWorld) -> None:
    """Bullet's one-batch ray test against the box walls agrees with the analytic planes."""
    world = make_world(robots=1)
    for _ in range(50):
        world.randomise_poses()
        a = world.ray_distances("analytic")
        b = world.ray_distances("bullet")
        np.testing.assert_array_equal(np.isinf(a), np.isinf(b))
        np.testing.assert_allclose(b[np.isfinite(b)], a[np.isfinite(a)], atol=1e-9)


def test_bullet_rays_see_the_same_robots_within_bullet_tolerance(make_world: MakeWorld) -> None:
    """Against curved bodies Bullet's GJK ray cast is only good to a few mm near grazing."""
    world = make_world(robots=4)
    for _ in range(30):
        world.randomise_poses()
        a = world.ray_distances("analytic")
        b = world.ray_distances("bullet")
        both = np.isfinite(a) & np.isfinite(b)
        assert np.median(np.abs(a[both] - b[both])) < 1e-3
        # Head-on hits on another robot are close; Bullet errs towards early hits.
        assert np.all(b[both] <= a[both] + 1e-3)


# ----------------------------------------------------------------------------- kinematics


def test_straight_line_full_speed(make_world: MakeWorld) -> None:
    world = make_world()
    world.set_poses(np.array([[-0.4, -0.1, 0.0]]))
    steps = 25  # 0.8 s
    drive(world, [[1.0, 1.0]], steps)
    x, y, th = world.poses()[0]
    assert x == pytest.approx(-0.4 + MAX_SPEED * steps * PERIOD, abs=1e-9)
    assert y == pytest.approx(-0.1, abs=1e-12) and th == pytest.approx(0.0, abs=1e-12)
    assert MAX_SPEED == pytest.approx(0.40492)


def test_straight_line_at_an_angle_and_backwards(make_world: MakeWorld) -> None:
    world = make_world()
    world.set_poses(np.array([[0.1, 0.1, 2.0]]))
    drive(world, [[-0.5, -0.5]], 20)
    x, y, th = world.poses()[0]
    dist = -0.5 * MAX_SPEED * 20 * PERIOD
    assert x == pytest.approx(0.1 + dist * math.cos(2.0), abs=1e-9)
    assert y == pytest.approx(0.1 + dist * math.sin(2.0), abs=1e-9)
    assert th == pytest.approx(2.0, abs=1e-9)


def test_turn_in_place(make_world: MakeWorld) -> None:
    world = make_world()
    world.set_poses(np.array([[0.0, 0.0, 0.0]]))
    steps = 10
    drive(world, [[-1.0, 1.0]], steps)
    x, y, th = world.poses()[0]
    expected = 2.0 * MAX_SPEED / KHEPERA.wheel_separation * steps * PERIOD
    assert angle_diff(th, expected) == pytest.approx(0.0, abs=1e-9)
    assert abs(x) < 1e-12 and abs(y) < 1e-12
    drive(world, [[1.0, -1.0]], steps)
    assert abs(angle_diff(world.poses()[0, 2], 0.0)) < 1e-9


def test_arc_follows_the_unicycle_model(make_world: MakeWorld) -> None:
    world = make_world()
    world.set_poses(np.array([[0.0, -0.2, 0.0]]))
    vl, vr, steps = 0.5, 1.0, 40
    drive(world, [[vl, vr]], steps)
    v = 0.5 * (vl + vr) * MAX_SPEED
    w = (vr - vl) * MAX_SPEED / KHEPERA.wheel_separation
    t = steps * PERIOD
    x, y, th = world.poses()[0]
    assert x == pytest.approx(v / w * math.sin(w * t), abs=1e-9)
    assert y == pytest.approx(-0.2 + v / w * (1 - math.cos(w * t)), abs=1e-9)
    assert angle_diff(th, w * t) == pytest.approx(0.0, abs=1e-9)


def test_speeds_are_clipped(make_world: MakeWorld) -> None:
    a = make_world()
    b = make_world()
    a.set_poses(np.array([[0.0, 0.0, 0.5]]))
    b.set_poses(np.array([[0.0, 0.0, 0.5]]))
    drive(a, [[7.0, -3.0]], 5)
    drive(b, [[1.0, -1.0]], 5)
    np.testing.assert_array_equal(a.poses(), b.poses())


def test_non_finite_speeds_count_as_zero(make_world: MakeWorld) -> None:
    world = make_world(robots=2)
    start = np.array([[-0.2, 0.0, 0.0], [0.2, 0.0, 0.0]])
    world.set_poses(start)
    drive(world, [[np.nan, np.inf], [-np.inf, np.nan]], 5)
    np.testing.assert_array_equal(world.poses(), start)
    drive(world, [[1.0, np.nan], [0.0, 0.0]], 5)  # left wheel only: turns clockwise
    assert world.poses()[0, 2] < 0.0 and world.poses()[0, 0] > -0.2
    assert np.all(np.isfinite(world.poses()))


@pytest.mark.parametrize(
    "bad", [np.zeros((1, 2)), np.zeros((2, 3)), np.zeros(4), np.zeros((2, 2, 1)), "fast"]
)
def test_bad_wheel_arrays_are_refused(make_world: MakeWorld, bad: object) -> None:
    world = make_world(robots=2)
    with pytest.raises(ValueError):
        world.step(bad)  # type: ignore[arg-type]
    assert world.step_count == 0


def test_slip_changes_realised_speed_within_bounds(make_world: MakeWorld) -> None:
    world = make_world(wheel_slip=0.2)
    world.set_poses(np.array([[-0.4, 0.0, 0.0]]))
    xs = []
    for _ in range(20):
        before = world.poses()[0]
        world.step(np.array([[1.0, 1.0]]))
        after = world.poses()[0]
        xs.append(math.hypot(after[0] - before[0], after[1] - before[1]) / PERIOD)
    speeds = np.array(xs) / MAX_SPEED
    assert np.all(speeds > 0.8 - 1e-9) and np.all(speeds < 1.2 + 1e-9)
    assert speeds.std() > 0.01


# ----------------------------------------------------------------------------- contacts


def max_penetration(world: PyBulletWorld) -> float:
    """Deepest overlap of any robot with a wall or another robot, m (<= 0: none)."""
    p = world.poses()
    h = world.config.half_size
    worst = float(np.max(np.abs(p[:, :2]) + R - h))
    for i in range(len(p)):
        for j in range(i + 1, len(p)):
            worst = max(worst, 2 * R - math.hypot(*(p[i, :2] - p[j, :2])))
    return worst


@pytest.mark.parametrize(
    "start", [(0.0, 0.0, 0.0), (0.1, -0.2, 0.3), (-0.2, 0.1, 2.4), (0.0, 0.0, 0.785)]
)
def test_driving_into_a_wall_does_not_penetrate(
    make_world: MakeWorld, start: tuple[float, float, float]
) -> None:
    world = make_world()
    world.set_poses(np.array([start]))
    worst = -1.0
    for _ in range(313):  # 10 s
        world.step(np.array([[1.0, 1.0]]))
        worst = max(worst, max_penetration(world))
    assert worst < 1e-3
    assert max_penetration(world) < 1e-4
    # Frictionless: pressing obliquely, the robot slid along the wall into a corner (or, head
    # on, stayed put), with its heading untouched.
    # (Contacts act on a finite, if huge, inertia: the heading drifts by ~1e-8 rad in 10 s.)
    assert world.poses()[0, 2] == pytest.approx(start[2], abs=1e-6)


def test_robot_pushing_robot_does_not_penetrate(make_world: MakeWorld) -> None:
    world = make_world(robots=3)
    # Head-on pair, and a third robot driving into their side.
    world.set_poses(np.array([[-0.3, 0.0, 0.0], [0.0, 0.0, math.pi], [-0.15, 0.35, -1.5]]))
    worst = -1.0
    wheels = np.array([[1.0, 1.0], [1.0, 1.0], [1.0, 1.0]])
    for step in range(313):
        if step == 150:
            wheels = np.array([[1.0, 1.0], [0.0, 0.0], [0.3, 1.0]])  # one stops, one circles
        world.step(wheels)
        worst = max(worst, max_penetration(world))
    assert worst < 1e-3
    assert np.all(np.isfinite(world.poses()))


def test_pushing_a_robot_into_a_wall_does_not_penetrate(make_world: MakeWorld) -> None:
    world = make_world(robots=2)
    world.set_poses(np.array([[0.0, 0.0, 0.0], [0.2, 0.0, 1.0]]))
    worst = -1.0
    for _ in range(313):
        world.step(np.array([[1.0, 1.0], [0.0, 0.0]]))
        worst = max(worst, max_penetration(world))
    assert worst < 1e-3
    p = world.poses()
    assert p[1, 0] > 0.5 - R - 1e-3  # B was pushed to the wall, A is pressing on it
    assert p[0, 0] > 0.5 - 3 * R - 2e-3


def test_random_driving_with_slip_never_penetrates(make_world: MakeWorld) -> None:
    """Four robots, slip on, mostly forward commands held for 1.6 s: many collisions of all
    kinds (head-on at up to 2 * 1.1 * max_speed), none deeper than 1 mm."""
    world = make_world(robots=4, seed=2, wheel_slip=0.1)
    rng = np.random.default_rng(0)
    worst = -1.0
    wheels = np.zeros((4, 2))
    for k in range(1500):
        if k % 50 == 0:
            wheels = rng.uniform(0.3, 1.0, size=(4, 2))
        world.step(wheels)
        worst = max(worst, max_penetration(world))
    assert worst < 1e-3


# ----------------------------------------------------------------------------- poses


def assert_valid(world: PyBulletWorld) -> None:
    cfg = world.config
    p = world.poses()
    limit = cfg.half_size - R - cfg.pose_clearance
    assert np.all(np.abs(p[:, :2]) <= limit)
    assert np.all((p[:, 2] > -math.pi) & (p[:, 2] <= math.pi))
    gap = 2 * R + cfg.pose_clearance
    for i in range(len(p)):
        for j in range(i + 1, len(p)):
            assert math.hypot(*(p[i, :2] - p[j, :2])) >= gap


def test_random_poses_are_valid_over_many_draws(make_world: MakeWorld) -> None:
    world = make_world(robots=4, seed=3)
    assert_valid(world)
    draws = []
    for _ in range(1000):
        world.randomise_poses()
        assert_valid(world)
        draws.append(world.poses())
    p = np.concatenate(draws)
    limit = 0.5 - R - world.config.pose_clearance
    # Uniform over the free square and over headings (loose moments; 4000 samples).
    assert abs(p[:, 0].mean()) < 0.02 and abs(p[:, 1].mean()) < 0.02
    assert p[:, 0].min() < -0.9 * limit and p[:, 0].max() > 0.9 * limit
    assert abs(p[:, 2].mean()) < 0.1 and p[:, 2].std() == pytest.approx(math.pi / 3**0.5, rel=0.05)


def test_randomise_some_robots_only(make_world: MakeWorld) -> None:
    world = make_world(robots=4, seed=5)
    for _ in range(200):
        before = world.poses()
        which = np.array([True, False, True, False])
        world.randomise_poses(which)
        after = world.poses()
        np.testing.assert_array_equal(after[~which], before[~which])
        assert not np.any(np.all(after[which] == before[which], axis=1))
        assert_valid(world)
    with pytest.raises(ValueError):
        world.randomise_poses(np.array([True, False]))


def test_randomise_disabled_keeps_poses_but_fresh_world_is_valid(make_world: MakeWorld) -> None:
    world = make_world(robots=4, randomise_poses=False)
    assert_valid(world)
    before = world.poses()
    world.randomise_poses()
    np.testing.assert_array_equal(world.poses(), before)


def test_larger_arena_and_clearance(make_world: MakeWorld) -> None:
    world = make_world(robots=10, arena_size=2.0, pose_clearance=0.05)
    for _ in range(100):
        world.randomise_poses()
        assert_valid(world)


def test_set_poses_exact_and_wrapped(make_world: MakeWorld) -> None:
    world = make_world(robots=2)
    world.set_poses(np.array([[0.1, -0.2, 3 * math.pi], [-0.3, 0.25, -math.pi]]))
    p = world.poses()
    np.testing.assert_array_equal(p[:, :2], [[0.1, -0.2], [-0.3, 0.25]])
    np.testing.assert_allclose(p[:, 2], [math.pi, math.pi], atol=1e-12)
    with pytest.raises(ValueError):
        world.set_poses(np.zeros((3, 3)))
    with pytest.raises(ValueError):
        world.set_poses(np.array([[0.0, 0.0, np.nan], [0.2, 0.2, 0.0]]))


# ----------------------------------------------------------------------------- determinism


def run_trajectory(seed: int, steps: int = 200) -> tuple[np.ndarray, np.ndarray]:
    commands = np.random.default_rng(99).uniform(-1.0, 1.0, size=(steps, 4, 2))
    with PyBulletWorld(WorldConfig(robots=4, sensor_noise=True, wheel_slip=0.1), seed) as world:
        poses, scans = [], []
        for k in range(steps):
            if k == steps // 2:
                world.randomise_poses(np.array([True, False, False, True]))
            scans.append(world.proximity())
            world.step(commands[k])
            poses.append(world.poses())
    return np.array(poses), np.array(scans)


def test_same_seed_same_trajectory_other_seed_different() -> None:
    p1, s1 = run_trajectory(11)
    p2, s2 = run_trajectory(11)
    assert np.array_equal(p1, p2) and np.array_equal(s1, s2)  # bitwise
    p3, s3 = run_trajectory(12)
    assert not np.array_equal(p1, p3) and not np.array_equal(s1, s3)


def test_max_range_constant() -> None:
    assert sensor.MAX_RANGE == pytest.approx(0.4455)
