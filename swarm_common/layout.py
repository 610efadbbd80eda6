"""The lab's packages and their layers: the one list that the layering test, the static
checks, the numba cache's dependency scan and the cluster's code fingerprint read.

A package may import (and name in a "module:attr" string) only packages of its own layer or
below; the pure cores (`PURE`) import no ROS at all. `docs/architecture.md` draws it.
"""

from __future__ import annotations

__all__ = ["LAYERS", "PACKAGES", "PURE", "PURE_MODULES", "TOOLS", "TOOLS_BASE"]

# Layer of each top-level package: 0 shared helpers, 1 ROS plumbing, 2 the world, the agents
# and the batch engine's learners, 3 the lab's tools on top of them.
LAYERS: dict[str, int] = {
    "swarm_common": 0,
    "swarm_ros": 1,
    "sim_server": 2,
    "robot_agent": 2,
    "swarm_batch": 2,
    "swarmlab": 3,
}
PACKAGES: tuple[str, ...] = tuple(LAYERS)
# Folders and modules that import no ROS (rclpy, messages, swarm_ros), and run without it.
PURE: tuple[str, ...] = ("swarm_common", "sim_server/world", "robot_agent/core", "swarm_batch")
PURE_MODULES: tuple[str, ...] = ("sim_server.commands", "sim_server.settings",
                                 "robot_agent.settings")
# The lab's tools (layer 3) are packages of their own along their seams: the bag format and
# its tools, the Gymnasium/PettingZoo environments, the experiments (Table IV, ablation,
# leaderboard) and the live view. None imports another, nor the orchestration (run, parts,
# spec, monitor, recorder, teleop, CLI: the other modules of `swarmlab`), which uses them
# all; they share only `TOOLS_BASE` (set-up and processes, and the arena's picture).
TOOLS: tuple[str, ...] = ("swarmlab.bag", "swarmlab.envs", "swarmlab.repro", "swarmlab.view")
TOOLS_BASE: tuple[str, ...] = ("swarmlab", "swarmlab.toolchain", "swarmlab.procs",
                               "swarmlab.picture")
