"""The pure cores import no ROS (a rule of the house)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_core_imports_no_ros() -> None:
    # (scipy's base package is allowed: numba, which compiles the kernels, loads it.)
    code = (
        "import sys, robot_agent.core\n"
        "bad = sorted(m for m in sys.modules if m.split('.')[0] in "
        "{'rclpy', 'rosidl_runtime_py', 'swarm_msgs', 'rosbags', 'pybullet'})\n"
        "assert not bad, bad\n"
    )
    subprocess.run([sys.executable, "-c", code], cwd=ROOT, check=True)
