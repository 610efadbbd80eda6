"""The batch world engine: ray casting, kinematics, contacts, poses, noise, determinism.

Expected values are computed by hand from the geometry (closed-form trigonometry of one beam
and one obstacle), not by re-running the engine's vectorised formulas.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from sim_server.world import batch_kernels, sensor
from sim_server.world.batch import NOISE_CUTOFF, READ_REACH, BatchWorld, noisy_proximity
from sim_server.world.config import WorldConfig
from sim_server.world.khepera import KHEPERA
from swarm_common.rng import generator

R = KHEPERA.body_radius
RS = KHEPERA.sensor_radius
MAX_SPEED = KHEPERA.max_speed
PERIOD = 0.032
ANGLES = KHEPERA.sensor_angles
HALF = 0.5
LIMIT = HALF - R  # a centre touching a wall


def make(worlds: int = 1, robots: int = 1, seed: int = 0, **kw: Any) -> BatchWorld:
    """A batch world with noise and slip off unless asked."""
    kw.setdefault("sensor_noise", False)
    kw.setdefault("wheel_slip", 0.0)
    return BatchWorld(WorldConfig(robots=robots, **kw), worlds, seed)


def place(world: BatchWorld, *poses: tuple[float, float, float]) -> None:
    """Put the robots of every world at the same poses."""
    p = np.asarray(poses, dtype=np.float64)
    world.set_poses(np.broadcast_to(p, (world.worlds, *p.shape)))


def drive(world: BatchWorld, wheels: list[list[float]] | np.ndarray, steps: int) -> None:
    w = np.broadcast_to(np.asarray(wheels, dtype=np.float64), (world.worlds, world.robots, 2))
    for _ in range(steps):
        world.step(w)


def pair_gaps(poses: np.ndarray) -> np.ndarray:
    """Centre distance minus 2 r of every pair of every world, (worlds, pairs)."""
    i, j = np.triu_indices(poses.shape[1], 1)
    d = poses[:, i, :2] - poses[:, j, :2]
    return np.hypot(d[..., 0], d[..., 1]) - 2.0 * R


def wall_distance(x: float, y: float, heading: float, angle: float) -> float:
    """Hand formula: from the mounting point to the first wall along one beam."""
    a = heading + angle
    ux, uy = math.cos(a), math.sin(a)
    ox, oy = x + RS * ux, y + RS * uy
    ts = []
    if ux > 0:
        ts.append((HALF - ox) / ux)
    if ux < 0:
        ts.append((-HALF - ox) / ux)
    if uy > 0:
        ts.append((HALF - oy) / uy)
    if uy < 0:
        ts.append((-HALF - oy) / uy)
    return min(ts)


def circle_distance(
    x: float, y: float, heading: float, angle: float, cx: float, cy: float
) -> float:
    """Hand formula: from the mounting point along one beam to a robot's circle (inf: miss)."""
    a = heading + angle
    ux, uy = math.cos(a), math.sin(a)
    mx, my = cx - (x + RS * ux), cy - (y + RS * uy)  # mounting point -> centre
    b = mx * ux + my * uy
    disc = b * b - (mx * mx + my * my - R * R)
    if disc < 0 or b + math.sqrt(disc) < 0:
        return math.inf
    return max(b - math.sqrt(disc), 0.0)


# ----------------------------------------------------------------------------- shapes, API


def test_shapes_dtypes_and_clock() -> None:
    world = make(worlds=5, robots=4, sensor_noise=True, wheel_slip=0.1)
    assert world.poses().shape == (5, 4, 3) and world.poses().dtype == np.float64
    p = world.proximity()
    assert p.shape == (5, 4, 9) and p.dtype == np.float64
    assert np.all((p >= 0.0) & (p <= 1.0))
    assert world.distances().shape == (5, 4, 9)
    assert world.time == 0.0 and world.step_count == 0
    world.step(np.zeros((5, 4, 2)))
    world.step(np.zeros((5, 4, 2)))
    assert world.step_count == 2 and world.time == pytest.approx(2 * PERIOD)
    out = np.empty((5, 4, 9))
    assert world.proximity(out) is out
    world.close()


def test_bad_shapes_and_values_are_errors() -> None:
    world = make(worlds=3, robots=2)
    with pytest.raises(ValueError, match="wheels"):
        world.step(np.zeros((3, 2)))
    with pytest.raises(ValueError, match="poses"):
        world.set_poses(np.zeros((3, 3, 3)))
    with pytest.raises(ValueError, match="finite"):
        world.set_poses(np.full((3, 2, 3), np.nan))
    with pytest.raises(ValueError, match="which"):
        world.randomise_poses(np.ones((2, 2), dtype=bool))
    with pytest.raises(ValueError, match="worlds"):
        world.reset_worlds(np.ones(4, dtype=bool))
    with pytest.raises(ValueError, match="worlds"):
        BatchWorld(WorldConfig(), 0, 0)


# ----------------------------------------------------------------------------- ray casting


@pytest.mark.parametrize("heading", [0.0, math.pi / 2, 2.5, -math.pi])
def test_beams_against_walls_match_hand_geometry(heading: float) -> None:
    # Near a wall, facing it (a radius from the wall in the heading direction) and off-axis.
    x = 0.36 * math.cos(heading) + 0.05 * math.sin(heading)
    y = 0.36 * math.sin(heading) - 0.05 * math.cos(heading)
    world = make()
    place(world, (x, y, heading))
    got = world.distances()[0, 0]
    for k, angle in enumerate(ANGLES):
        want = wall_distance(x, y, heading, float(angle))
        if want > sensor.MAX_RANGE:
            assert got[k] == math.inf, k
        else:
            assert got[k] == pytest.approx(want, abs=1e-12), k
    want_prox = np.clip(1.0 - got / 0.1, 0.0, 1.0)
    np.testing.assert_allclose(world.proximity()[0, 0], want_prox, atol=1e-12)


def test_touching_a_wall_reads_zero_distance_and_full_proximity() -> None:
    world = make()
    place(world, (LIMIT, 0.0, 0.0))  # body touching the +x wall, facing it
    d = world.distances()[0, 0]
    # Straight ahead would be 0; the front pair at 13.3 deg starts a sliver off the wall.
    a = float(ANGLES[3])
    sliver = (HALF - LIMIT - RS * math.cos(a)) / math.cos(a)
    assert d[3] == pytest.approx(sliver, abs=1e-12) and d[4] == pytest.approx(sliver, abs=1e-12)
    assert sliver < 0.002
    assert world.proximity()[0, 0, 3] > 0.98
    assert d[8] == math.inf  # the back beam: 0.872 m of free space


@pytest.mark.parametrize("k", [3, 1, 6, 8])
@pytest.mark.parametrize("gap", [0.0, 0.03, 0.09, 0.3])
def test_robot_centred_on_a_beam_is_seen_at_its_surface(k: int, gap: float) -> None:
    # Robot B's centre on beam k of robot A, so that the beam meets B at distance `gap` from
    # A's mounting point: |c2 - p| - r = gap with p = RS u and c2 = (RS + gap + r) u.
    heading = 0.7
    a = heading + float(ANGLES[k])
    u = np.array([math.cos(a), math.sin(a)])
    c2 = (RS + gap + R) * u
    world = make(robots=2)
    place(world, (0.0, 0.0, heading), (float(c2[0]), float(c2[1]), -1.0))
    d = world.distances()[0, 0]
    assert d[k] == pytest.approx(gap, abs=1e-12)
    assert world.proximity()[0, 0, k] == pytest.approx(max(0.0, 1.0 - gap / 0.1), abs=1e-12)
    # The other beams: B if they meet it (neighbours do when B is close), else a wall.
    for m in range(9):
        if m != k:
            am = float(ANGLES[m])
            want = min(wall_distance(0.0, 0.0, heading, am),
                       circle_distance(0.0, 0.0, heading, am, float(c2[0]), float(c2[1])))
            assert d[m] == (math.inf if want > sensor.MAX_RANGE else pytest.approx(want)), m


def test_robot_hit_off_centre_matches_the_circle_equation() -> None:
    # B's centre is 0.02 m to the side of A's forward-left beam ds3, 0.15 m along it.
    a = float(ANGLES[3])
    u = np.array([math.cos(a), math.sin(a)])
    n = np.array([-u[1], u[0]])
    c2 = (RS + 0.15) * u + 0.02 * n
    world = make(robots=2)
    place(world, (0.0, 0.0, 0.0), (float(c2[0]), float(c2[1]), 0.0))
    # Along the beam from the mounting point: t = 0.15 - sqrt(r^2 - 0.02^2).
    want = 0.15 - math.sqrt(R * R - 0.02 * 0.02)
    assert world.distances()[0, 0, 3] == pytest.approx(want, abs=1e-12)


def test_own_body_and_robots_behind_are_not_seen() -> None:
    # B right behind A's ds3 beam (on the same line, other side of A): A's ds3 sees the wall.
    a = float(ANGLES[3])
    u = np.array([math.cos(a), math.sin(a)])
    c1 = np.array([0.15, 0.05])
    c2 = c1 - 0.2 * u
    world = make(robots=2)
    place(world, (c1[0], c1[1], 0.0), (float(c2[0]), float(c2[1]), 0.0))
    d = world.distances()[0, 0]
    assert d[3] == pytest.approx(wall_distance(c1[0], c1[1], 0.0, a), abs=1e-12)
    world1 = make(robots=1)
    place(world1, (c1[0], c1[1], 0.0))
    # Without B, every beam of A except those towards B is the same.
    dd = world1.distances()[0, 0]
    assert np.all(dd >= d - 1e-15)
    np.testing.assert_array_equal(dd[[1, 2, 3, 4, 5, 6]], d[[1, 2, 3, 4, 5, 6]])


def test_robots_touching_read_zero_on_the_centre_line_beam() -> None:
    a = float(ANGLES[2])
    c2 = 2.0 * R * np.array([math.cos(a), math.sin(a)])
    world = make(robots=2)
    place(world, (0.0, 0.0, 0.0), (float(c2[0]), float(c2[1]), math.pi))
    assert world.distances()[0, 0, 2] == pytest.approx(0.0, abs=1e-12)
    assert world.proximity()[0, 0, 2] == pytest.approx(1.0, abs=1e-10)


def test_many_worlds_see_the_same_as_one_world_each() -> None:
    batch = make(worlds=40, robots=4, seed=3)
    poses = batch.poses()
    d = batch.distances()
    for w in (0, 17, 39):
        single = make(worlds=1, robots=4)
        single.set_poses(poses[w : w + 1])
        np.testing.assert_allclose(single.distances()[0], d[w], rtol=0, atol=1e-14)


def test_beams_cast_only_within_reach_are_exact_within_it() -> None:
    # Crowded arenas (8 robots in 1 m, so that robots are near and far): distances cast
    # with a reach are those cast against every robot wherever either is within the reach,
    # and beyond it both are; the engine's readings (noise on and off) are unchanged.
    world = make(worlds=300, robots=8, seed=4)
    full = world.distances()
    pose = world.poses()
    x, y = np.ascontiguousarray(pose[..., 0]), np.ascontiguousarray(pose[..., 1])
    c, s = np.cos(pose[..., 2]), np.sin(pose[..., 2])
    cut = np.empty_like(full)
    ca, sa = np.cos(ANGLES), np.sin(ANGLES)
    batch_kernels.beam_distances(x, y, c, s, ca, sa, HALF, R, RS, cut, READ_REACH)
    exact = np.empty_like(full)
    batch_kernels.beam_distances(x, y, c, s, ca, sa, HALF, R, RS, exact)
    np.testing.assert_array_equal(np.where(exact > sensor.MAX_RANGE, np.inf, exact), full)
    near = (exact <= READ_REACH) | (cut <= READ_REACH)
    assert near.mean() > 0.3 and (~near).mean() > 0.2  # both kinds are there
    np.testing.assert_array_equal(cut[near], exact[near])
    assert np.all(cut[~near] > READ_REACH) and np.all(cut >= exact)
    assert np.any(cut[~near] > exact[~near])  # some far robot was really skipped
    for noise in (False, True):  # the reading: as if every robot had been cast against
        world = make(worlds=300, robots=8, seed=4, sensor_noise=noise)
        got = world.proximity()
        if noise:
            want = np.zeros_like(got)
            ok = exact < NOISE_CUTOFF  # the engine's documented sensor stream, in order:
            z = generator(4, "batch.sensor").standard_normal(int(ok.sum()))
            want[ok] = noisy_proximity(exact[ok], z)
        else:
            want = np.clip(1.0 - exact / sensor.PROXIMITY_RANGE, 0.0, 1.0)
        np.testing.assert_array_equal(got, want)


# ----------------------------------------------------------------------------- sensor noise


def test_noisy_proximity_is_the_sensor_model_for_the_same_draws() -> None:
    d = np.concatenate([np.linspace(0.0, 0.5, 5001), [np.inf, 0.1, 0.0045, 0.4455]])
    z = np.random.default_rng(5).standard_normal(d.shape)
    want = sensor.proximity_from_distance(d, np.random.default_rng(5))
    np.testing.assert_allclose(noisy_proximity(d, z), want, rtol=0, atol=1e-12)


def test_noise_statistics_and_cutoff() -> None:
    # 2000 worlds, one robot facing a wall 0.03 m ahead of its front; noise on.
    world = make(worlds=2000, sensor_noise=True)
    heading = 0.0
    x = HALF - 0.03 - RS  # the straight-ahead distance is 0.03; ds3/ds4 slant a little
    place(world, (x, 0.0, heading))
    d = world.distances()[0, 0]
    p = world.proximity()[:, 0]
    ref = sensor.proximity_from_distance(np.repeat(d[None], 20000, 0), np.random.default_rng(1))
    for k in (3, 4):
        assert abs(p[:, k].mean() - ref[:, k].mean()) < 4 * ref[:, k].std() / math.sqrt(2000)
        assert p[:, k].std() == pytest.approx(ref[:, k].std(), rel=0.1)
    # Beams ending beyond NOISE_CUTOFF read exactly 0 (the model's chance of more: < 1e-9).
    far = d >= NOISE_CUTOFF
    assert far.any()
    assert np.all(p[:, far] == 0.0)


def test_reading_is_cached_until_the_state_changes() -> None:
    world = make(worlds=8, robots=4, sensor_noise=True)
    a = world.proximity()
    np.testing.assert_array_equal(world.proximity(), a)
    world.step(np.zeros((8, 4, 2)))  # nobody moves, but it is a new reading: new noise
    assert not np.array_equal(world.proximity(), a)


# ----------------------------------------------------------------------------- kinematics


def test_straight_line_is_exact() -> None:
    world = make(worlds=3)
    place(world, (-0.2, 0.1, 0.3))
    drive(world, [[1.0, 1.0]], 10)
    dist = MAX_SPEED * PERIOD * 10
    want = (-0.2 + dist * math.cos(0.3), 0.1 + dist * math.sin(0.3), 0.3)
    np.testing.assert_allclose(world.poses()[:, 0], np.tile(want, (3, 1)), atol=1e-12)


def test_turn_in_place_is_exact() -> None:
    world = make()
    place(world, (0.0, 0.0, 0.0))
    drive(world, [[-0.5, 0.5]], 7)
    turn = (0.5 + 0.5) * MAX_SPEED / KHEPERA.wheel_separation * PERIOD * 7
    p = world.poses()[0, 0]
    assert p[:2] == pytest.approx([0.0, 0.0], abs=1e-15)
    assert p[2] == pytest.approx(math.remainder(turn, 2 * math.pi), abs=1e-12)


@pytest.mark.parametrize(("period", "substeps"), [(0.032, 4), (0.5, 1)])
def test_arc_is_the_exact_unicycle_arc(period: float, substeps: int) -> None:
    # (0.5, 1) turns 2.2 rad per substep: the general sin/cos path instead of the series.
    world = make(control_period=period, physics_substeps=substeps, arena_size=10.0)
    place(world, (0.0, 0.0, 0.0))
    vl, vr = 0.3, 1.0
    drive(world, [[vl, vr]], 3)
    v = (vl + vr) / 2 * MAX_SPEED
    w = (vr - vl) * MAX_SPEED / KHEPERA.wheel_separation
    t = 3 * period
    heading = math.remainder(w * t, 2 * math.pi)
    want = (v / w * math.sin(w * t), v / w * (1 - math.cos(w * t)), heading)
    np.testing.assert_allclose(world.poses()[0, 0], want, atol=1e-12)


def test_commands_are_clipped_and_non_finite_is_zero() -> None:
    world = make(worlds=2)
    place(world, (0.0, 0.0, 0.0))
    world.step(np.array([[[5.0, 5.0]], [[np.nan, np.inf]]]))
    p = world.poses()
    assert p[0, 0, 0] == pytest.approx(MAX_SPEED * PERIOD, abs=1e-14)
    assert p[1, 0, :2] == pytest.approx([0.0, 0.0], abs=1e-15)


def test_slip_scales_each_wheel_by_a_bounded_factor() -> None:
    world = make(worlds=4000, wheel_slip=0.1)
    place(world, (0.0, 0.0, 0.0))
    world.step(np.broadcast_to([1.0, 1.0], (4000, 1, 2)))
    p = world.poses()[:, 0]
    # Distance ~ (f_l + f_r) / 2 * v T: in [0.9, 1.1] v T, mean 1; heading from f_r - f_l.
    ratio = np.hypot(p[:, 0], p[:, 1]) / (MAX_SPEED * PERIOD)
    assert ratio.min() >= 0.9 - 1e-3 and ratio.max() <= 1.1 + 1e-3
    assert ratio.mean() == pytest.approx(1.0, abs=0.005)
    assert ratio.std() == pytest.approx(0.2 / math.sqrt(12) / math.sqrt(2), rel=0.1)
    assert abs(p[:, 2].mean()) < 0.002 and p[:, 2].std() > 0.005


# ----------------------------------------------------------------------------- contacts


def test_robot_driving_into_a_wall_stops_at_it_and_slides_along_it() -> None:
    world = make()
    place(world, (0.3, -0.2, math.pi / 4))
    drive(world, [[1.0, 1.0]], 20)  # 0.26 m: reaches the +x wall, then slides up along it
    x, y, th = world.poses()[0, 0]
    assert x == LIMIT
    # Frictionless: the along-wall component of the motion is kept in full.
    assert y == pytest.approx(-0.2 + MAX_SPEED * PERIOD * 20 * math.sin(math.pi / 4), abs=1e-12)
    assert th == pytest.approx(math.pi / 4, abs=1e-12)


def test_head_on_robots_never_overlap_and_stay_off_the_walls() -> None:
    world = make(worlds=2, robots=2)
    place(world, (-0.2, 0.0, 0.0), (0.2, 0.01, math.pi))
    for _ in range(313):  # 10 s
        world.step(np.broadcast_to([1.0, 1.0], (2, 2, 2)))
        p = world.poses()
        assert pair_gaps(p).min() >= -1e-6
        assert np.abs(p[..., :2]).max() <= LIMIT
    # Slightly off-centre, they slide past each other and end up pressed to the walls.
    assert np.abs(world.poses()[0, :, 0]).max() == pytest.approx(LIMIT, abs=1e-9)


def test_pushing_a_robot_moves_both_at_half_speed() -> None:
    # Equal masses, inelastic frictionless contact: B (commanded to stay) is pushed by A.
    world = make(robots=2)
    place(world, (-0.3, 0.0, 0.0), (-0.3 + 2 * R, 0.0, 0.0))
    world.step(np.array([[[1.0, 1.0], [0.0, 0.0]]]))
    step = MAX_SPEED * PERIOD
    p = world.poses()[0]
    assert p[0, 0] == pytest.approx(-0.3 + step / 2, abs=1e-12)
    assert p[1, 0] == pytest.approx(-0.3 + 2 * R + step / 2, abs=1e-12)
    assert p[1, 0] - p[0, 0] == pytest.approx(2 * R, abs=1e-12)


def test_crowds_driving_into_each_other_for_ten_seconds_barely_overlap() -> None:
    world = make(worlds=64, robots=4, seed=2, wheel_slip=0.1)
    rng = np.random.default_rng(0)
    wheels = np.broadcast_to(rng.uniform(0.5, 1.0, (64, 4, 2)), (64, 4, 2))
    worst = 0.0
    for k in range(313):
        if k % 50 == 0:  # aim everybody at the centre now and then: jams
            p = world.poses()
            p[..., 2] = np.arctan2(-p[..., 1], -p[..., 0])
            world.set_poses(p)
        world.step(wheels)
        p = world.poses()
        assert np.abs(p[..., :2]).max() <= LIMIT  # walls are hard
        worst = max(worst, -pair_gaps(p).min())
    # Lone pairs are resolved exactly; chains of 3-4 robots converge over a few passes and
    # substeps (a mm at worst, transiently, while being pushed).
    assert worst < 3e-3
    assert pair_gaps(world.poses()).min() > -1e-3


# ----------------------------------------------------------------------------- poses


def test_random_poses_are_valid_over_a_thousand_draws() -> None:
    cfg = WorldConfig(robots=4)
    world = BatchWorld(cfg, 64, 7)
    lim = cfg.half_size - R - cfg.pose_clearance
    xs, hs = [], []
    for _ in range(1000):
        world.randomise_poses()
        p = world.poses()
        assert np.abs(p[..., :2]).max() <= lim
        assert pair_gaps(p).min() >= cfg.pose_clearance - 1e-12
        assert np.all((p[..., 2] > -math.pi) & (p[..., 2] <= math.pi))
        xs.append(p[..., 0].ravel())
        hs.append(p[..., 2].ravel())
    x, h = np.concatenate(xs), np.concatenate(hs)
    assert abs(x.mean()) < 0.005 and x.std() > 0.2
    assert abs(h.mean()) < 0.02 and h.std() == pytest.approx(math.pi / math.sqrt(3), rel=0.01)


def test_randomising_some_robots_keeps_the_others_and_clears_them() -> None:
    world = BatchWorld(WorldConfig(robots=4), 200, 1)
    before = world.poses()
    which = np.zeros((200, 4), dtype=bool)
    which[:, 2] = True
    which[::3, 0] = True
    world.randomise_poses(which)
    after = world.poses()
    np.testing.assert_array_equal(after[~which], before[~which])
    assert np.all(np.any(after[which] != before[which], axis=-1))
    assert pair_gaps(after).min() >= 0.01 - 1e-12
    world.reset_worlds(np.arange(200) < 5)
    again = world.poses()
    assert np.all(again[:5] != after[:5]) and np.array_equal(again[5:], after[5:])


def test_randomise_poses_is_a_no_op_when_switched_off() -> None:
    world = BatchWorld(WorldConfig(robots=4, randomise_poses=False), 3, 1)
    before = world.poses()
    world.randomise_poses()
    np.testing.assert_array_equal(world.poses(), before)


def test_headings_are_wrapped() -> None:
    world = make(worlds=2)
    world.set_poses(np.array([[[0.0, 0.0, 3 * math.pi]], [[0.0, 0.0, -math.pi]]]))
    np.testing.assert_allclose(world.poses()[:, 0, 2], [math.pi, math.pi])
    drive(world, [[-1.0, 1.0]], 50)
    assert np.all(np.abs(world.poses()[..., 2]) <= math.pi)


# ----------------------------------------------------------------------------- determinism


def run(seed: int) -> tuple[np.ndarray, np.ndarray]:
    world = BatchWorld(WorldConfig(robots=4), 16, seed)
    rng = np.random.default_rng(0)
    scans = []
    for k in range(60):
        scans.append(world.proximity())
        world.step(rng.uniform(-1, 1, (16, 4, 2)))
        if k == 30:
            world.randomise_poses(rng.random((16, 4)) < 0.5)
    return world.poses(), np.array(scans)


def test_same_seed_same_run_other_seed_other_run() -> None:
    a, b, c = run(5), run(5), run(6)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    assert not np.array_equal(a[0], c[0])
    assert not np.array_equal(a[1], c[1])
