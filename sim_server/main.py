"""`python -m sim_server`: parse and check every setting, then serve the world until stopped."""

from __future__ import annotations

import argparse
import contextlib
import sys
from typing import Any

from sim_server.settings import NODE_NAME, ServerConfig
from sim_server.world.config import WorldConfig
from swarm_common.config import ConfigError, to_mapping
from swarm_common.params import (
    build_settings,
    load_parameters_file,
    parse_overrides,
    split_ros_args,
)

__all__ = ["main", "parse_settings"]

# Parameters every rclpy node declares itself.
_ROS_OWN_PARAMETERS = ("use_sim_time", "start_type_description_service")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m sim_server",
        description="The PyBullet world of Khepera III robots, as a ROS 2 node.")
    p.add_argument("--robots", type=int, help="number of robots (default 4)")
    p.add_argument("--clock", choices=["lockstep", "realtime"], help="default lockstep")
    p.add_argument("--seed", type=int, help="run seed (default 0)")
    p.add_argument("--params-file", help="ROS 2 parameters YAML (world_server: ros__parameters)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="any world or server setting, e.g. --set wheel_slip=0 (repeatable)")
    p.add_argument("--print-params", action="store_true",
                   help="print the resulting parameters YAML and exit")
    return p


def parse_settings(argv: list[str]) -> tuple[WorldConfig, ServerConfig, argparse.Namespace]:
    """Every setting from file, --set and flags (later wins); errors name the bad value."""
    args = build_parser().parse_args(argv)
    values: dict[str, Any] = {}
    if args.params_file:
        values.update(load_parameters_file(args.params_file, NODE_NAME))
    values.update(parse_overrides(args.set))
    for key in ("robots", "clock", "seed"):
        if getattr(args, key) is not None:
            values[key] = getattr(args, key)
    world, server = build_settings(values, WorldConfig, ServerConfig)
    return world, server, args


def _apply_ros_parameters(world: WorldConfig, server: ServerConfig
                          ) -> tuple[WorldConfig, ServerConfig]:
    """Settings given as ROS parameters (`--ros-args -p key:=value` or `--params-file`) win."""
    from rclpy.node import Node

    probe = Node(NODE_NAME, automatically_declare_parameters_from_overrides=True)
    try:
        params: dict[str, Any] = probe.get_parameters_by_prefix("")
        given = {name: p.value for name, p in params.items() if name not in _ROS_OWN_PARAMETERS}
    finally:
        probe.destroy_node()
    if not given:
        return world, server
    values = {**to_mapping(world), **to_mapping(server), **given}
    return build_settings(values, WorldConfig, ServerConfig)  # type: ignore[return-value]


def main(argv: list[str] | None = None) -> int:
    import numpy as np
    import rclpy

    argv, ros_args = split_ros_args(sys.argv[1:] if argv is None else argv)
    try:
        world_cfg, server_cfg, args = parse_settings(argv)
    except ConfigError as exc:
        print(f"sim_server: {exc}", file=sys.stderr)
        return 2
    if args.print_params:
        from swarm_common.params import to_parameters_yaml

        print(to_parameters_yaml(NODE_NAME, world_cfg, server_cfg), end="")
        return 0

    from rclpy.executors import ExternalShutdownException

    from sim_server.node import WorldServer
    from sim_server.world.pybullet_world import PyBulletWorld
    from swarm_ros.process import init_node_process

    init_node_process(ros_args)
    try:
        world_cfg, server_cfg = _apply_ros_parameters(world_cfg, server_cfg)
    except ConfigError as exc:
        print(f"sim_server: {exc}", file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    world = PyBulletWorld(world_cfg, seed=server_cfg.seed)
    if server_cfg.initial_poses:
        poses = np.asarray(server_cfg.initial_poses, dtype=np.float64).reshape(-1, 3)
        if len(poses) != world_cfg.robots:
            print(f"sim_server: initial_poses holds {len(poses)} poses for "
                  f"{world_cfg.robots} robots", file=sys.stderr)
            world.close()
            rclpy.try_shutdown()
            return 2
        world.set_poses(poses)
    node = WorldServer(world, world_cfg, server_cfg)
    code = 0
    try:
        if server_cfg.clock == "lockstep":
            node.run_lockstep()
        else:
            node.run_realtime()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except TimeoutError as exc:
        node.get_logger().error(str(exc))
        code = 3
    except Exception:
        if rclpy.ok():
            raise
        # A signal shut the context down while a call was under way: a clean stop.
    finally:
        with contextlib.suppress(Exception):  # the context may be going down under us
            node.publish_status(force=True)
        if rclpy.ok():
            node.get_logger().info(node.summary())
        else:
            print(f"[world_server] {node.summary()}", file=sys.stderr, flush=True)
        node.waiter.close()
        node.destroy_node()
        world.close()
        rclpy.try_shutdown()
    return code
