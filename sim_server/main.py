"""`python -m sim_server`: parse and check every setting, then serve the world until stopped.

The settings are `sim_server.configure`'s; the process's life (start-up under a watchdog,
the check for a rival world, serving, shutdown) is `swarm_ros.program`'s, the same as an
agent's; this module says what is the world's own.
"""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Mapping
from typing import Any

from sim_server.configure import build_world, describe, parse_settings
from sim_server.settings import NODE_NAME, ServerConfig
from sim_server.world.config import WorldConfig
from swarm_ros.program import NodeProgram, run

__all__ = ["WorldProgram", "main"]


class WorldProgram(NodeProgram):
    """The world server's process: the world, its node, lockstep or real time."""

    prog = "sim_server"

    def __init__(self) -> None:
        self.world_cfg: WorldConfig | None = None
        self.server_cfg: ServerConfig | None = None

    def configure(self, argv: list[str]) -> int | None:
        self.world_cfg, self.server_cfg, self.args = parse_settings(argv)
        self.watchdog_timeout = self.server_cfg.watchdog_timeout
        if self.args.describe_params:
            print(describe(), end="")
            return 0
        if self.args.print_params:
            from swarm_common.params import to_parameters_yaml

            print(to_parameters_yaml(NODE_NAME, self.world_cfg, self.server_cfg), end="")
            return 0
        return None

    @property
    def failures(self) -> Mapping[type[BaseException], int]:
        from sim_server.node import RobotLost

        return {TimeoutError: 3, RobotLost: 4}  # RobotLost: on_robot_lost = stop

    def make_node(self) -> Any:
        from sim_server.node import WorldServer

        assert self.world_cfg is not None and self.server_cfg is not None
        world = build_world(self.world_cfg, self.server_cfg)
        try:
            return WorldServer(world, self.world_cfg, self.server_cfg)
        except BaseException:
            world.close()
            raise

    def discard(self, node: Any | None) -> None:
        if node is not None:
            node.destroy_node()
            node.world.close()

    def alive_topic(self, node: Any) -> str:
        from swarm_ros.topics import WORLD_ALIVE

        return WORLD_ALIVE

    def rival(self, node: Any, holders: list[str]) -> str:
        return (f"another world already serves ROS domain {node.context.get_domain_id()} "
                f"({', '.join(holders)} is alive on {self.alive_topic(node)}): stop it, or "
                f"start this one with another ROS_DOMAIN_ID")

    def started(self, node: Any) -> None:
        node.get_logger().info(
            f"serving {node.config.robots} robots on ROS domain "
            f"{node.context.get_domain_id()} ({node.server.clock})")

    def serve(self, node: Any) -> int:
        if node.server.clock == "lockstep":
            node.run_lockstep()
        else:
            node.run_realtime()
        return 0

    def report(self, node: Any, exc: BaseException) -> None:
        node.get_logger().error(str(exc))

    def shut_down(self, node: Any) -> None:
        """The last status, the flush to the readers, the summary, and ROS down."""
        import rclpy

        from swarm_ros.process import release_writers

        with contextlib.suppress(Exception):  # the context may be going down under us
            node.publish_status(force=True)
        if rclpy.ok():
            node.flush()  # the last steps reach their readers (the recorder) before we go
            node.get_logger().info(node.summary())
        else:
            print(f"[world_server] {node.summary()}", file=sys.stderr, flush=True)
        node.waiter.close()
        node.pace.close()
        release_writers(node)
        node.world.close()
        rclpy.try_shutdown()


def main(argv: list[str] | None = None) -> int:
    return run(WorldProgram(), argv)
