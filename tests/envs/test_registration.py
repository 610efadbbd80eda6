"""Registering the environments is cheap and pure; the id works without importing us first."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import gymnasium

import swarmlab.envs

ROOT = Path(__file__).resolve().parents[2]


def test_registered_with_both_entry_points() -> None:
    spec = gymnasium.spec(swarmlab.envs.ENV_ID)
    assert spec.entry_point == "swarmlab.envs.single:ObstacleAvoidanceEnv"
    assert spec.vector_entry_point == "swarmlab.envs.vector:ObstacleAvoidanceVectorEnv"
    swarmlab.envs.register_envs()  # again: a no-op
    gymnasium.register_envs(swarmlab.envs)


def test_import_is_cheap_pure_and_the_module_prefix_loads_it() -> None:
    code = (
        "import json, sys\n"
        "for name in ('rclpy', 'swarm_msgs', 'rosidl_runtime_py', 'std_msgs'):\n"
        "    sys.modules[name] = None  # any import of them now raises ImportError\n"
        "import gymnasium\n"
        # The module:id form imports swarmlab.envs itself (gymnasium 1.x has no plug-ins).
        "env = gymnasium.make('swarmlab.envs:swarmlab/ObstacleAvoidance-v0')\n"
        "env.reset(seed=0); env.step(env.action_space.sample())\n"
        "vec = gymnasium.make_vec('swarmlab.envs:swarmlab/ObstacleAvoidance-v0', num_envs=2)\n"
        "import swarmlab.envs.parallel\n"
        "print(json.dumps({'class': type(vec).__name__, 'ros': sorted(m for m in sys.modules\n"
        "    if m.split('.')[0] in {'rclpy', 'swarm_ros', 'swarm_msgs'} and sys.modules[m])}))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    seen = json.loads(out.stdout.splitlines()[-1])
    assert seen == {"class": "ObstacleAvoidanceVectorEnv", "ros": []}
    # The registering package alone loads neither the engine nor numba.
    code = ("import sys, swarmlab.envs\n"
            "heavy = sorted(m for m in sys.modules if m.split('.')[0] in\n"
            "    {'numba', 'sim_server', 'robot_agent', 'pettingzoo', 'rclpy'}\n"
            "    or m.startswith('swarmlab.envs.'))\n"
            "print(heavy)\n")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"
