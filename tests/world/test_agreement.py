"""The batch engine and the PyBullet world are the same model: sensing agrees to rounding,
free motion agrees exactly, and fixed controllers score the same fitness distributions.

The fitness comparison runs whole evaluations (625 steps of 32 ms after a random pose, sensor
noise and wheel slip on, 4 robots running the same Braitenberg controller) on both backends.
Robots of one arena are correlated (a pair that collides both score low), so the unit of the
two-sample tests is the arena: its robots' mean fitness.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from sim_server.world.batch import BatchWorld
from sim_server.world.config import WorldConfig
from sim_server.world.khepera import KHEPERA
from sim_server.world.pybullet_world import PyBulletWorld

R = KHEPERA.body_radius
STEPS = 625  # 20 s at 32 ms

# Braitenberg weights (Eq. 4): [0] left bias, [1:10] left weights of ds0..ds8, [10] right bias,
# [11:20] right weights. GOOD is a hand-made avoider: full speed ahead; an obstacle on the left
# (ds1-ds3) speeds the left wheel and brakes the right one (turn right), one on the right the
# opposite, and one dead ahead (ds3 and ds4) turns right. It scores ~0.7 with 4 robots.
GOOD = np.zeros(20)
GOOD[0] = GOOD[10] = 1.0
GOOD[1:10] = 8.0 * np.array([0.0, 0.3, 0.6, 1.0, 0.0, -0.6, -0.3, 0.0, 0.0])
GOOD[11:20] = 8.0 * np.array([0.0, -0.3, -0.6, -2.0, 1.0, 0.6, 0.3, 0.0, 0.0])
# POOR barely reacts: it drives into walls and robots and slides along them (~0.27), which
# exercises the contact handling of both backends.
POOR = np.zeros(20)
POOR[0] = POOR[10] = 0.6
POOR[3:5] = 0.3


def braitenberg(weights: np.ndarray, proximity: np.ndarray) -> np.ndarray:
    """v_l = w0 + sum_k i_k w_k, v_r = w10 + sum_k i_k w_(k+10), clipped to [-1, 1]."""
    vl = weights[0] + proximity @ weights[1:10]
    vr = weights[10] + proximity @ weights[11:20]
    return np.clip(np.stack([vl, vr], axis=-1), -1.0, 1.0)


def evaluate(world: PyBulletWorld | BatchWorld, weights: np.ndarray) -> np.ndarray:
    """Fitness of every robot over one evaluation from the current poses (Eq. 1-3):
    mean(|vl + vr| / 2) * (1 - mean(max_k i_k))."""
    shape = world.poses().shape[:-1]
    speed = np.zeros(shape)
    near = np.zeros(shape)
    for _ in range(STEPS):
        p = world.proximity()
        wheels = braitenberg(weights, p)
        speed += np.abs(wheels[..., 0] + wheels[..., 1]) / 2.0
        near += p.max(axis=-1)
        world.step(wheels)
    return (speed / STEPS) * (1.0 - near / STEPS)


def pybullet_fitness(weights: np.ndarray, evaluations: int, seed: int,
                     config: WorldConfig | None = None) -> np.ndarray:
    """(evaluations, robots) fitness on PyBullet, a new random pose before each."""
    out = []
    with PyBulletWorld(config or WorldConfig(), seed) as world:
        for _ in range(evaluations):
            world.randomise_poses()
            out.append(evaluate(world, weights))
    return np.array(out)


def batch_fitness(weights: np.ndarray, evaluations: int, seed: int,
                  config: WorldConfig | None = None) -> np.ndarray:
    """(evaluations, robots) fitness on the batch engine, one world per evaluation."""
    return evaluate(BatchWorld(config or WorldConfig(), evaluations, seed), weights)


# ----------------------------------------------------------------------------- sensing


def scenes(count: int, seed: int) -> np.ndarray:
    """(count, 4, 3) valid poses: random ones, and in every other scene robot 1 placed 0-12 cm
    from robot 0 (so that beams meet robots at every distance the sensors resolve)."""
    poses = BatchWorld(WorldConfig(), count, seed).poses()
    rng = np.random.default_rng(seed)
    lim = 0.5 - R
    for w in range(0, count, 2):
        for _ in range(1000):
            a = rng.uniform(-math.pi, math.pi)
            c = poses[w, 0, :2] + (2 * R + rng.uniform(0.0, 0.12)) * np.array(
                [math.cos(a), math.sin(a)]
            )
            others = poses[w, 2:, :2]
            if np.abs(c).max() <= lim and np.all(np.hypot(*(others - c).T) >= 2 * R):
                poses[w, 1, :2] = c
                break
    return poses


def test_sensor_readings_agree_to_rounding_without_noise() -> None:
    config = WorldConfig(sensor_noise=False)
    poses = scenes(600, seed=4)
    batch = BatchWorld(config, len(poses), 0)
    batch.set_poses(poses)
    b_prox, b_dist = batch.proximity(), batch.distances()
    walls_only = BatchWorld(WorldConfig(robots=1, sensor_noise=False), 4 * len(poses), 0)
    walls_only.set_poses(poses.reshape(-1, 1, 3))
    wall_dist = walls_only.distances().reshape(b_dist.shape)
    worst = 0.0
    with PyBulletWorld(config, 0) as world:
        for w in range(len(poses)):
            world.set_poses(poses[w])
            d = world.ray_distances()
            np.testing.assert_array_equal(np.isinf(d), np.isinf(b_dist[w]))
            finite = np.isfinite(d)
            np.testing.assert_allclose(d[finite], b_dist[w][finite], rtol=0, atol=1e-9)
            worst = max(worst, float(np.abs(world.proximity() - b_prox[w]).max()))
    assert worst < 1e-6
    # The scenes put walls and robots in the beams' resolved range (10 cm) many times.
    robot_hits = (b_dist < wall_dist - 1e-9) & (b_dist < 0.1)
    wall_hits = (b_dist == wall_dist) & (b_dist < 0.1)
    assert robot_hits.sum() > 500 and wall_hits.sum() > 500


def test_free_motion_agrees_and_a_push_moves_both_alike() -> None:
    config = WorldConfig(sensor_noise=False, wheel_slip=0.0)
    start = np.array([[-0.3, -0.3, 0.0], [0.3, -0.3, math.pi / 2], [0.3, 0.3, 2.0],
                      [-0.2, 0.25, -2.5]])
    wheels = np.array([[1.0, 0.8], [-0.4, 0.6], [0.5, 0.5], [-1.0, 1.0]])
    batch = BatchWorld(config, 1, 0)
    batch.set_poses(start[None])
    with PyBulletWorld(config, 0) as world:
        world.set_poses(start)
        for _ in range(20):  # nobody meets anything in 0.64 s
            world.step(wheels)
            batch.step(wheels[None])
        np.testing.assert_allclose(batch.poses()[0], world.poses(), rtol=0, atol=1e-9)
        # A pushes a resting B for 1 s, head on: both move at half speed in both backends.
        push = np.array([[-0.3, 0.0, 0.0], [-0.3 + 2 * R + 0.01, 0.0, 0.0],
                         [0.3, 0.3, 0.0], [0.3, -0.3, 0.0]])
        cmd = np.array([[1.0, 1.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]])
        world.set_poses(push)
        batch.set_poses(push[None])
        for _ in range(31):
            world.step(cmd)
            batch.step(cmd[None])
        np.testing.assert_allclose(batch.poses()[0, :2, :2], world.poses()[:2, :2], atol=2e-3)


# ----------------------------------------------------------------------------- fitness


def compare(
    weights: np.ndarray, evaluations: int, seed: int
) -> tuple[float, float, float, float]:
    """(mean difference, Mann-Whitney p, KS p, batch mean) of arena-mean fitness, PyBullet vs
    batch (the batch side with 10x the evaluations, so that its own sampling error is small)."""
    return compare_samples(pybullet_fitness(weights, evaluations, seed).mean(axis=1),
                           batch_fitness(weights, 10 * evaluations, seed).mean(axis=1))[:4]


def compare_samples(pb: np.ndarray, bt: np.ndarray) -> tuple[float, float, float, float, float]:
    """(mean difference, Mann-Whitney p, KS p, batch mean, difference / its standard
    error) of two samples of arena-mean fitness."""
    mw = stats.mannwhitneyu(pb, bt).pvalue
    ks = stats.ks_2samp(pb, bt).pvalue
    se = math.sqrt(pb.var(ddof=1) / pb.size + bt.var(ddof=1) / bt.size)
    diff = float(pb.mean() - bt.mean())
    return diff, float(mw), float(ks), float(bt.mean()), diff / se


@pytest.mark.parametrize(("weights", "level"), [(GOOD, 0.7), (POOR, 0.27)], ids=["good", "poor"])
def test_fitness_agrees_quick(weights: np.ndarray, level: float) -> None:
    # Seeded, so deterministic; measured: good -0.008 (p 0.92), poor +0.000 (p 0.86). 40
    # evaluations: with 20, seed 21's good sample was a 3.1 SE outlier (-0.063, p 0.002) once
    # the PyBullet world drew as the engine does, while over seeds 21-40 the differences
    # were +0.10 +- 1.15 SE (good) and +0.46 +- 1.23 SE (poor).
    diff, mw, _, mean = compare(weights, 40, seed=21)
    assert abs(diff) < 0.05 and mw > 0.01, (diff, mw)
    assert mean == pytest.approx(level, abs=0.05)


@pytest.mark.slow
@pytest.mark.parametrize("weights", [GOOD, POOR], ids=["good", "poor"])
def test_fitness_agrees_at_200_evaluations(weights: np.ndarray) -> None:
    # The mean within 3 standard errors of the batch engine's (and 0.02), the distributions
    # not told apart at 1 % (KS): a chance failure in ~1.3 % of seeds, where two tests at 5 %
    # failed one seed in ten. Measured: good +0.001 (+0.2 SE, KS p 0.23), poor +0.002
    # (+1.6 SE, 0.82); over seeds 31-36 the PyBullet-minus-batch differences were -0.008 to
    # +0.009 (good) and -0.002 to +0.002 (poor), and 1,200 evaluations (seeds 40-43) gave
    # good 0.6966 +- 0.0022 against 0.6997 +- 0.0010, poor 0.2668 +- 0.0006 against
    # 0.2677 +- 0.0003. ~20 s each.
    pb = pybullet_fitness(weights, 200, 31).mean(axis=1)
    bt = batch_fitness(weights, 2000, 31).mean(axis=1)
    diff, _, ks, _, z = compare_samples(pb, bt)
    assert abs(diff) < 0.02 and abs(z) < 3.0 and ks > 0.01, (diff, z, ks)


@pytest.mark.parametrize("backend", ["batch", "pybullet"])
def test_torque_limited_motors_ramp_the_speed_alike(backend: str) -> None:
    # wheel_acceleration = the Webots motors' limit: a full reversal takes 4 control steps,
    # both backends realise the same hand-computed ramp, and placing a robot stops it.
    config = WorldConfig(robots=1, sensor_noise=False, wheel_slip=0.0,
                         wheel_acceleration=KHEPERA.motor_acceleration)
    limit = config.speed_change_limit
    assert KHEPERA.motor_acceleration == pytest.approx(7.57, abs=0.01)
    assert limit == pytest.approx(0.598, abs=0.001)
    commands = [1.0] * 5 + [-1.0] * 6 + ["place", 1.0]
    speeds, v = [], 0.0
    for c in commands:
        if c == "place":
            v = 0.0
            continue
        v += max(-limit, min(limit, c - v))
        speeds.append(v)
    assert speeds[:2] == pytest.approx([limit, 1.0]) and speeds[-2] == -1.0
    world: BatchWorld | PyBulletWorld
    if backend == "batch":
        world = BatchWorld(config, 1, 0)
        start = np.array([[[-0.3, 0.0, 0.0]]])
    else:
        world = PyBulletWorld(config, 0)
        start = np.array([[-0.3, 0.0, 0.0]])
    try:
        world.set_poses(start)
        moves = []
        for c in commands:
            before = float(world.poses().reshape(-1)[0])
            if c == "place":
                world.set_poses(start)
                continue
            world.step(np.full((*start.shape[:-1], 2), c))
            moves.append(float(world.poses().reshape(-1)[0]) - before)
    finally:
        world.close()
    np.testing.assert_allclose(moves, np.array(speeds) * KHEPERA.max_speed * 0.032,
                               rtol=0, atol=1e-9)


def test_wheel_acceleration_is_validated() -> None:
    with pytest.raises(ValueError, match="wheel_acceleration"):
        WorldConfig(wheel_acceleration=-1.0)
    assert WorldConfig().speed_change_limit == math.inf


def _one(backend: str, config: WorldConfig, pose: list[float]) -> BatchWorld | PyBulletWorld:
    world: BatchWorld | PyBulletWorld
    if backend == "batch":
        world = BatchWorld(config, 1, 0)
        world.set_poses(np.array([[pose]]))
    else:
        world = PyBulletWorld(config, 0)
        world.set_poses(np.array([pose]))
    return world


@pytest.mark.parametrize("backend", ["batch", "pybullet"])
def test_actuation_delay_applies_each_command_later(backend: str) -> None:
    # actuation_delay = 2: a step drives the command of two steps before; placing a robot
    # drops what was pending (it starts at rest, as with the torque limit).
    config = WorldConfig(robots=1, sensor_noise=False, wheel_slip=0.0, actuation_delay=2)
    world = _one(backend, config, [-0.3, 0.0, 0.0])
    full = KHEPERA.max_speed * config.control_period
    commands = [1.0, 0.5, -1.0, 0.0, "place", 1.0, 1.0, 1.0]
    expected = [0.0, 0.0, 1.0, 0.5, 0.0, 0.0, 1.0]
    moves = []
    try:
        for c in commands:
            if c == "place":
                world.set_poses(world.poses())
                continue
            before = float(world.poses().reshape(-1)[0])
            world.step(np.full((*world.poses().shape[:-1], 2), c))
            moves.append((float(world.poses().reshape(-1)[0]) - before) / full)
            np.testing.assert_allclose(world.realised_speed().reshape(-1), moves[-1],
                                       rtol=0, atol=1e-9)  # free: the realised speed
    finally:
        world.close()
    np.testing.assert_allclose(moves, expected, rtol=0, atol=1e-9)


@pytest.mark.parametrize("backend", ["batch", "pybullet"])
@pytest.mark.parametrize(("friction", "angle"), [(0.0, 30), (0.0, 60), (1.0, 30), (1.0, 60),
                                                 (0.5, 60), (1.0, 80)])
def test_contact_friction_is_coulombs(backend: str, friction: float, angle: float) -> None:
    # A robot driving into a wall at `angle` from its normal: frictionless it slides along
    # the wall at v sin(angle); with Coulomb friction mu, at v (sin - mu cos), or not at all
    # (stuck) within atan(mu). Its realised (encoder) speed is the slide along its heading.
    config = WorldConfig(robots=1, sensor_noise=False, wheel_slip=0.0,
                         contact_friction=friction)
    theta = math.radians(angle)
    world = _one(backend, config, [config.centre_limit - 1e-4, 0.0, theta])
    steps = 10
    try:
        for _ in range(steps):
            world.step(np.full((*world.poses().shape[:-1], 2), 1.0))
        slide = float(world.poses().reshape(-1)[1]) / (steps * KHEPERA.max_speed
                                                       * config.control_period)
        realised = float(world.realised_speed().reshape(-1)[0])
    finally:
        world.close()
    expected = max(0.0, math.sin(theta) - friction * math.cos(theta))
    # Bullet's impulse solver is within ~0.04 of Coulomb's law here, the projection ~0.01.
    assert slide == pytest.approx(expected, abs=0.04 if backend == "pybullet" else 0.01)
    assert realised == pytest.approx(expected * math.sin(theta),
                                     abs=0.04 if backend == "pybullet" else 0.01)


def test_friction_agrees_on_both_backends() -> None:
    # A hand-made avoider with friction on both backends: the same fitness distribution
    # (arena means, two-sample test, as without friction above).
    config = WorldConfig(contact_friction=1.0)
    pb = pybullet_fitness(GOOD, 20, 23, config).mean(axis=1)
    bt = batch_fitness(GOOD, 200, 23, config).mean(axis=1)
    assert abs(pb.mean() - bt.mean()) < 0.05 and stats.mannwhitneyu(pb, bt).pvalue > 0.01


def test_new_world_options_are_validated() -> None:
    for bad in ({"actuation_delay": -1}, {"actuation_delay": 1.5}, {"actuation_delay": 11},
                {"contact_friction": -0.1}, {"contact_friction": float("nan")}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            WorldConfig(**bad)
