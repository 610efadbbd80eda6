"""The environment over the ROS world server (``backend="ros"``): Gymnasium's checker, the
same observations and rewards as the batch engine, clean ends, and a killed world.

Every test starts real world processes (`python -m sim_server`) on a leased ROS domain of its
own with localhost discovery; the file takes 45-55 s on a busy 2-core machine, nearly all of
it 13 world start-ups (~3 s each; `check_env` alone needs 8: a seeded reset starts a fresh
world).
"""

from __future__ import annotations

import os
import signal
import time
from typing import Any

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from sim_server.world.khepera import KHEPERA
from swarmlab.envs import ENV_ID
from swarmlab.envs.parallel import parallel_env
from swarmlab.envs.ros import RefusalWarning, RosArena, WorldServerError
from swarmlab.envs.single import ObstacleAvoidanceEnv
from swarmlab.procs import DomainLease, ProcessGroup, ros_environment
from tests.world.test_agreement import GOOD, braitenberg

pytestmark = pytest.mark.ros

QUIET = {"sensor_noise": False, "wheel_slip": 0.0}
# Two robots 0.71 m apart, heading for each other's side of the arena: over 200 steps they
# sense each other (proximity up to 0.84) and the walls, but never touch (gaps >= 14 mm,
# with one avoider or two GOOD learners).
POSES = np.array([[-0.25, -0.25, 0.8], [0.25, 0.25, -2.3]])
STEPS = 200
# test_agreement's bound on sensing with noise off (PyBullet vs batch, the same poses:
# `worst < 1e-6`, measured 1e-14), for observations and rewards alike. The trajectories
# agree as free motion does (1e-9 m) as long as no bodies touch, and contacts are excluded
# below; the float32 scans and commands on the wire add a few float32 ulps (~1e-7).
TOLERANCE = 1e-6


def _ros_arena(env: Any) -> RosArena:
    arena = env.unwrapped.arenas if hasattr(env, "unwrapped") else env.arenas
    assert isinstance(arena, RosArena)
    return arena


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False


def _assert_all_gone(arena: RosArena) -> None:
    assert arena.pids, "no world was started"
    left = [pid for pid in arena.pids if not _gone(pid)]
    assert not left, f"world processes left behind: {left}"
    with DomainLease(preferred=arena.domain) as lease:  # the domain is free again
        assert lease.domain == arena.domain


def test_check_env_passes_and_close_stops_every_world() -> None:
    env = gymnasium.make(ENV_ID, robots=2, backend="ros", episode_steps=20)
    try:
        check_env(env.unwrapped)  # seeded resets repeat: each starts a world of that seed
        arena = _ros_arena(env)
        assert len(arena.pids) >= 5  # every seeded reset started a fresh world
        assert sum(not _gone(pid) for pid in arena.pids) == 1  # the others were stopped
    finally:
        env.close()
    _assert_all_gone(arena)
    env.close()  # again: a no-op


def _clearances(poses: np.ndarray) -> tuple[float, float]:
    """(gap between the two bodies, gap to the nearest wall) of poses (2, 3), in m."""
    gap = float(np.hypot(*(poses[0, :2] - poses[1, :2]))) - 2 * KHEPERA.body_radius
    return gap, float((0.5 - KHEPERA.body_radius - np.abs(poses[:, :2])).min())


def test_both_backends_agree_for_the_same_seed_poses_and_actions() -> None:
    # The batch engine first: GOOD drives robot 0 (robot 1 is the avoider); its actions are
    # recorded and replayed on the ROS world.
    batch = ObstacleAvoidanceEnv(robots=len(POSES), world=QUIET)
    obs, _ = batch.reset(seed=5, options={"poses": POSES})
    obs_b, rewards_b, actions, clear = [obs], [], [], []
    for _ in range(STEPS):
        actions.append(braitenberg(GOOD, obs.astype(np.float64)).astype(np.float32))
        obs, reward, _, _, _ = batch.step(actions[-1])
        obs_b.append(obs)
        rewards_b.append(reward)
        clear.append(_clearances(batch.arenas.poses()[0]))
    assert np.min(clear) > 0.01  # no two bodies touch (see TOLERANCE)
    assert np.max(obs_b) > 0.8  # but they do see each other and the walls
    env = ObstacleAvoidanceEnv(robots=len(POSES), backend="ros", world=QUIET)
    try:
        obs, _ = env.reset(seed=5, options={"poses": POSES})
        obs_r, rewards_r = [obs], []
        for action in actions:
            obs, reward, terminated, truncated, _ = env.step(action)
            assert not (terminated or truncated)
            obs_r.append(obs)
            rewards_r.append(reward)
    finally:
        env.close()
    assert all(o.dtype == np.float32 for o in obs_r)
    d_obs = float(np.abs(np.array(obs_r, dtype=np.float64) - np.array(obs_b)).max())
    d_reward = float(np.abs(np.array(rewards_r) - np.array(rewards_b)).max())
    # Measured: observations 3.0e-08, rewards 2.8e-08 (a float32 ulp here and there).
    assert d_obs < TOLERANCE and d_reward < TOLERANCE, (d_obs, d_reward)
    _assert_all_gone(_ros_arena(env))


def _parallel_run(backend: str, actions: list[dict[str, np.ndarray]] | None
                  ) -> tuple[np.ndarray, np.ndarray, list[dict[str, np.ndarray]]]:
    """Both robots learners: GOOD's actions on their observations (recorded), or `actions`."""
    env = parallel_env(robots=2, backend=backend, world=QUIET)
    try:
        observations, _ = env.reset(seed=2, options={"poses": POSES})
        seen, rewards, taken = [np.stack(list(observations.values()))], [], []
        for k in range(STEPS):
            a = actions[k] if actions is not None else {
                agent: braitenberg(GOOD, o.astype(np.float64)).astype(np.float32)
                for agent, o in observations.items()}
            observations, reward, _, _, _ = env.step(a)
            seen.append(np.stack(list(observations.values())))
            rewards.append(list(reward.values()))
            taken.append(a)
            if backend == "batch":
                assert min(_clearances(env.arenas.poses()[0])) > 0.01  # as above
    finally:
        env.close()
    return np.array(seen, dtype=np.float64), np.array(rewards), taken


def test_parallel_env_over_ros_agrees_with_the_batch_engine() -> None:
    obs_b, rewards_b, actions = _parallel_run("batch", None)
    obs_r, rewards_r, _ = _parallel_run("ros", actions)
    assert obs_b.max() > 0.8
    assert np.abs(obs_r - obs_b).max() < TOLERANCE
    assert np.abs(rewards_r - rewards_b).max() < TOLERANCE


def test_a_killed_world_is_a_one_line_error_and_reset_starts_a_new_one() -> None:
    env = ObstacleAvoidanceEnv(robots=1, backend="ros", world=QUIET)
    try:
        env.reset(seed=1)
        for _ in range(5):
            env.step(np.array([0.3, 0.3], dtype=np.float32))
        arena = _ros_arena(env)
        pid = arena.world_pid
        assert pid is not None
        os.kill(pid, signal.SIGKILL)
        start = time.monotonic()
        with pytest.raises(WorldServerError) as caught:
            env.step(np.array([0.3, 0.3], dtype=np.float32))
        assert time.monotonic() - start < 2.0  # noticed at once, not after the timeout
        message = str(caught.value)
        assert "\n" not in message
        assert f"pid {pid}" in message and "SIGKILL" in message and "reset()" in message
        with pytest.raises(WorldServerError):  # it stays broken until a reset
            env.step(np.array([0.3, 0.3], dtype=np.float32))
        obs, _ = env.reset()
        assert obs.shape == (9,) and arena.world_pid != pid
        env.step(np.array([0.3, 0.3], dtype=np.float32))
    finally:
        env.close()
    _assert_all_gone(arena)


def test_attaches_to_a_running_world_and_notices_when_it_stops(tmp_path) -> None:
    with DomainLease() as lease:
        group = ProcessGroup(env=ros_environment(lease.domain), log_dir=tmp_path, lease=lease)
        try:
            group.spawn("world", ["sim_server", "--robots", "1", "--seed", "4"])
            env = ObstacleAvoidanceEnv(backend="ros", ros={"domain": lease.domain,
                                                           "discovery": "localhost"})
            try:
                obs, _ = env.reset(seed=1)  # the world's own seed decides its draws
                for _ in range(20):
                    obs, reward, _, _, _ = env.step(np.array([0.5, 0.5], dtype=np.float32))
                assert obs.shape == (9,) and 0.0 <= reward <= 1.0
                with pytest.raises(ValueError, match="started by the environment"):
                    env.reset(options={"poses": [[0.0, 0.0, 0.0]]})
                assert group.stop() == {"world": 0}
                start = time.monotonic()
                with pytest.raises(WorldServerError, match=f"domain {lease.domain} is gone"):
                    env.step(np.array([0.5, 0.5], dtype=np.float32))
                assert time.monotonic() - start < 2.0
            finally:
                env.close()
        finally:
            group.stop()


def test_refused_scans_warn_at_most_every_two_seconds_with_their_count() -> None:
    clock = [100.0]
    warn = RefusalWarning(3, clock=lambda: clock[0])
    with pytest.warns(RuntimeWarning) as caught:
        for step in range(129):  # two seconds of a stray publisher at 64 Hz, and one more
            clock[0] = 100.0 + step / 64
            warn(f"a scan of step {step}")
    texts = [str(w.message) for w in caught]
    assert texts == ["robot 3: refused a scan of step 0 (1 so far; a publisher other than the "
                     "world?)",
                     "robot 3: refused a scan of step 128 (129 so far; a publisher other "
                     "than the world?)"]
    assert warn.count == 129
