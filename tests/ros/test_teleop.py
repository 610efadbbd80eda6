"""`./swarm teleop` drives a robot of a real-time world: keys in, the robot moves and stops."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from geometry_msgs.msg import PoseArray

from swarm_ros.topics import POSES, QOS

pytestmark = pytest.mark.ros


def _xy(msg: PoseArray) -> np.ndarray:
    p = msg.poses[0].position
    return np.array([p.x, p.y])


def test_keys_drive_the_robot_forward_and_stop_it(processes, probe, ros_env) -> None:
    poses = probe.collect(PoseArray, POSES, QOS)
    processes.spawn("world", ["sim_server", "--robots", "1", "--seed", "2", "--clock",
                              "realtime", "--set", "sensor_noise=false",
                              "--set", "wheel_slip=0.0", "--set", "initial_poses=[0, 0, 0]"])
    teleop = subprocess.Popen([sys.executable, "-m", "swarmlab", "teleop", "--robot", "0",
                               "--speed", "0.1"], env=ros_env, stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        assert teleop.stdin is not None
        probe.spin_until(lambda: len(poses) > 10, 60, "poses")
        start = _xy(poses[-1])
        teleop.stdin.write(b"i")
        teleop.stdin.flush()
        probe.spin_until(lambda: np.linalg.norm(_xy(poses[-1]) - start) > 0.05, 30,
                         "the robot to drive 5 cm")
        moved = _xy(poses[-1]) - start
        assert moved[0] > 0.04 and abs(moved[1]) < 0.02, moved  # forward: +x at heading 0
        teleop.stdin.write(b"k")
        teleop.stdin.flush()
        n = len(poses)
        probe.spin_until(lambda: len(poses) > n + 40, 30, "poses after the stop")
        still = np.array([_xy(m) for m in poses[-20:]])
        assert np.ptp(still, axis=0).max() < 1e-3, "the robot still moves after k"
        teleop.stdin.write(b"q")
        teleop.stdin.flush()
        assert teleop.wait(timeout=30) == 0
        assert b"driving robot 0" in (teleop.stdout.read() if teleop.stdout else b"")
    finally:
        if teleop.poll() is None:
            teleop.kill()
            teleop.wait()


def test_bad_flags_are_one_line() -> None:
    out = subprocess.run([sys.executable, "-m", "swarmlab", "teleop", "--speed", "0"],
                         capture_output=True, text=True)
    assert out.returncode == 2 and out.stderr.strip().count("\n") == 0
    assert "--speed 0" in out.stderr
