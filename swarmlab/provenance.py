"""What a run records about itself: git commit, software versions, configuration."""

from __future__ import annotations

import importlib.metadata
import platform
import subprocess
from typing import Any

import yaml

from swarmlab import toolchain

__all__ = ["git_commit", "run_info", "versions"]

_PACKAGES = ("numpy", "pybullet", "rosbags", "ros-jazzy-rclpy", "ros-rclpy", "scipy",
             "matplotlib")


def git_commit() -> str:
    """The checkout's commit, with "-dirty" if it has uncommitted changes; "unknown" outside git."""
    try:
        sha = subprocess.run(["git", "rev-parse", "HEAD"], cwd=toolchain.ROOT,
                             capture_output=True, text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                               cwd=toolchain.ROOT, capture_output=True, text=True).stdout
        return sha + ("-dirty" if dirty.strip() else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for name in _PACKAGES:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            continue
    return out


def run_info(run_id: str, seed: int, algorithm: str, robots: int,
             config: dict[str, Any]) -> dict[str, Any]:
    """The fields of a swarm_msgs/RunInfo, as plain data (YAML texts for nested ones)."""
    return {"run_id": run_id, "seed": seed, "algorithm": algorithm, "robots": robots,
            "config_yaml": yaml.safe_dump(config, sort_keys=False),
            "git_commit": git_commit(),
            "versions_yaml": yaml.safe_dump(versions(), sort_keys=False)}
