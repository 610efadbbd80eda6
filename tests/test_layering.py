"""The pure cores import and run with rclpy made unimportable; imports run one way."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PURE = ["swarm_common", "sim_server/world", "robot_agent/core"]
PURE_MODULES = ["sim_server.commands", "sim_server.settings", "robot_agent.settings"]


def _modules(folder: str) -> list[str]:
    return [".".join(p.relative_to(ROOT).with_suffix("").parts)
            for p in sorted((ROOT / folder).rglob("*.py")) if p.name != "__main__.py"]


def test_pure_cores_work_without_rclpy() -> None:
    modules = [m for f in PURE for m in _modules(f)] + PURE_MODULES
    code = (
        "import sys\n"
        "for name in ('rclpy', 'swarm_msgs', 'rosidl_runtime_py', 'std_msgs'):\n"
        "    sys.modules[name] = None  # any import of them now raises ImportError\n"
        "import importlib\n"
        f"for m in {modules!r}:\n"
        "    importlib.import_module(m.replace('.__init__', ''))\n"
        "import numpy as np\n"
        "from sim_server.world import WorldConfig\n"
        "from sim_server.world.pybullet_world import PyBulletWorld\n"
        "from robot_agent.core import braitenberg\n"
        "w = PyBulletWorld(WorldConfig(robots=2), seed=1)\n"
        "for _ in range(10):\n"
        "    w.step(braitenberg(np.full((2, 20), 0.5), w.proximity()))\n"
        "print('ok', len(sys.modules))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "ok" in out.stdout


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.add(node.module.split(".")[0])
    return found


def test_imports_run_one_way() -> None:
    # msgs -> cores -> nodes -> orchestration: a lower layer never imports a higher one.
    layers = {"swarm_common": 0, "swarm_ros": 1, "sim_server": 2, "robot_agent": 2,
              "swarmlab": 3}
    bad = []
    for package, level in layers.items():
        for path in (ROOT / package).rglob("*.py"):
            for name in _imports(path):
                if layers.get(name, -1) > level:
                    bad.append(f"{path.relative_to(ROOT)} imports {name}")
    cores = [p for f in PURE for p in (ROOT / f).rglob("*.py")]
    bad += [f"{p.relative_to(ROOT)} imports a ROS package" for p in cores
            if _imports(p) & {"rclpy", "swarm_msgs", "swarm_ros", "std_msgs"}]
    assert not bad, bad
