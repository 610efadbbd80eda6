"""Gymnasium and PettingZoo environments of the obstacle-avoidance task, on the batch engine
(or, ``backend="ros"``, on the ROS world server: `swarmlab.envs.ros`).

Importing this package registers ``swarmlab/ObstacleAvoidance-v0`` with Gymnasium and
nothing else (it imports neither the engine nor ROS); the environments load on first use:

    import gymnasium, swarmlab.envs
    env = gymnasium.make("swarmlab/ObstacleAvoidance-v0", robots=1)
    envs = gymnasium.make_vec("swarmlab/ObstacleAvoidance-v0", num_envs=1024)
    # without importing swarmlab.envs first:
    env = gymnasium.make("swarmlab.envs:swarmlab/ObstacleAvoidance-v0")

    from swarmlab.envs import parallel_env   # PettingZoo: robot_0 .. robot_{N-1}
    env = parallel_env(robots=4)

The task: `swarmlab.envs.task`; the environments: `single`, `vector`, `parallel`; the ROS
backend of the single and parallel ones: `ros`; their frames (``render_mode="rgb_array"`` or
``"human"``, the replay's picture of the arena): `render`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import gymnasium

if TYPE_CHECKING:
    from swarmlab.envs.parallel import ObstacleAvoidanceParallelEnv, parallel_env
    from swarmlab.envs.single import ObstacleAvoidanceEnv
    from swarmlab.envs.vector import ObstacleAvoidanceVectorEnv

__all__ = [
    "ENV_ID",
    "ObstacleAvoidanceEnv",
    "ObstacleAvoidanceParallelEnv",
    "ObstacleAvoidanceVectorEnv",
    "parallel_env",
    "register_envs",
]

ENV_ID = "swarmlab/ObstacleAvoidance-v0"

_LAZY = {
    "ObstacleAvoidanceEnv": "swarmlab.envs.single",
    "ObstacleAvoidanceVectorEnv": "swarmlab.envs.vector",
    "ObstacleAvoidanceParallelEnv": "swarmlab.envs.parallel",
    "parallel_env": "swarmlab.envs.parallel",
}


def register_envs() -> None:
    """Register `ENV_ID` with Gymnasium (done on import; repeating it is a no-op)."""
    if ENV_ID in gymnasium.registry:
        return
    gymnasium.register(
        id=ENV_ID,
        entry_point="swarmlab.envs.single:ObstacleAvoidanceEnv",
        vector_entry_point="swarmlab.envs.vector:ObstacleAvoidanceVectorEnv",
    )


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'swarmlab.envs' has no attribute {name!r}")
    import importlib

    return getattr(importlib.import_module(module), name)


register_envs()
