"""The code base is ruff- and mypy-clean (configuration in pyproject.toml)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ["swarm_common", "swarm_ros", "sim_server", "robot_agent", "swarmlab", "benchmarks",
            "examples/cma_es/swarmlab_cma_es", "examples/gym_xnes/swarmlab_gym_xnes"]


def test_ruff() -> None:
    out = subprocess.run([sys.executable, "-m", "ruff", "check", *PACKAGES, "tests", "examples"],
                         cwd=ROOT, capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr


def test_mypy() -> None:
    out = subprocess.run([sys.executable, "-m", "mypy", *PACKAGES], cwd=ROOT,
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stdout + out.stderr
