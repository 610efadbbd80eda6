"""The world process's settings: parsed and checked before anything starts, then applied
to its node.

Settings come from the defaults (the paper's), then `--set KEY=VALUE`, then the flags, then
the node's ROS parameters (`--params-file FILE`, handed to rcl, and `--ros-args -p key:=value`
or `--params-file`), which rcl matches to the node's name; every setting is a declared
parameter of the running node (`ros_settings`), and `LIVE` ones may be set while it runs.
"""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING, Any

from sim_server.settings import NODE_NAME, ServerConfig
from sim_server.world.config import WorldConfig
from sim_server.world.khepera import KHEPERA
from swarm_common.config import ConfigError
from swarm_common.params import (
    OneLineParser,
    build_settings,
    contradictions,
    describe_table,
    parse_overrides,
    ros_arguments,
)

if TYPE_CHECKING:
    from rclpy.node import Node

    from sim_server.world.interface import World

__all__ = ["LIVE", "build_parser", "build_world", "check_settings", "describe",
           "parse_settings", "ros_settings"]

# Settings the running world reads live, so a ROS `set_parameters` may change them.
LIVE = ("command_timeout", "recorder_timeout", "command_expiry", "poses_every", "step_rate")


def build_parser() -> argparse.ArgumentParser:
    p = OneLineParser(
        prog="python -m sim_server",
        description="The PyBullet world of Khepera III robots, as a ROS 2 node. ROS arguments "
                    "follow --ros-args (e.g. --ros-args -p command_timeout:=1.5).")
    p.add_argument("--robots", type=int, help="number of robots (default 4)")
    p.add_argument("--clock", choices=["lockstep", "realtime"], help="default lockstep")
    p.add_argument("--seed", type=int, help="run seed (default 0)")
    p.add_argument("--params-file", help="ROS 2 parameters YAML, read by rcl like --ros-args "
                   "--params-file (sections /**, world_server, /world_server; wins over --set)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="any world or server setting, e.g. --set wheel_slip=0 (repeatable)")
    p.add_argument("--print-params", action="store_true",
                   help="print the parameters YAML of the defaults, --set and flags, and exit")
    p.add_argument("--describe-params", action="store_true",
                   help="print a markdown table of every parameter and exit")
    return p


def check_settings(world: WorldConfig, server: ServerConfig) -> None:
    """Checks that span both classes: one start pose per robot, each robot's body inside
    the arena, no two bodies overlapping."""
    poses = len(server.initial_poses) // 3
    if server.initial_poses and poses != world.robots:
        raise ConfigError(f"initial_poses holds {poses} poses for {world.robots} robots: "
                          f"give x, y, heading for each robot, or none")
    limit = world.centre_limit
    centres = [server.initial_poses[3 * i:3 * i + 2] for i in range(poses)]
    for i, (x, y) in enumerate(centres):
        if abs(x) > limit or abs(y) > limit:
            raise ConfigError(
                f"initial_poses: robot {i} at x = {x}, y = {y} is outside the "
                f"{world.arena_size} m arena: expected |x|, |y| <= {limit:.3f} (arena_size / 2 "
                f"- the robot's radius {KHEPERA.body_radius} m)")
    for i, (x, y) in enumerate(centres):
        for j in range(i):
            gap = ((x - centres[j][0]) ** 2 + (y - centres[j][1]) ** 2) ** 0.5
            if gap < 2 * KHEPERA.body_radius:
                raise ConfigError(
                    f"initial_poses: robots {j} and {i} overlap (centres {gap:.3f} m apart): "
                    f"expected at least {2 * KHEPERA.body_radius:.3f} m (two radii)")


def parse_settings(argv: list[str]) -> tuple[WorldConfig, ServerConfig, argparse.Namespace]:
    """Every setting from --set and flags (later wins); errors name the bad value.

    A `--set` key that contradicts a flag is refused. A `--params-file` is only checked
    here (`read_params_file`); rcl reads it at start.
    """
    args = build_parser().parse_args(argv)
    values: dict[str, Any] = parse_overrides(args.set)
    flags = {key: getattr(args, key) for key in ("robots", "clock", "seed")}
    contradictions(values, {k: (f"--{k}", v) for k, v in flags.items()})
    values.update({k: v for k, v in flags.items() if v is not None})
    world, server = build_settings(values, WorldConfig, ServerConfig)
    check_settings(world, server)
    ros_arguments(args.params_file, [])
    return world, server, args


def build_world(config: WorldConfig, server: ServerConfig) -> World:
    import numpy as np

    from sim_server.world.pybullet_world import PyBulletWorld

    world = PyBulletWorld(config, seed=server.seed)
    if server.initial_poses:
        world.set_poses(np.asarray(server.initial_poses, dtype=np.float64).reshape(-1, 3))
    return world


def ros_settings(node: Node, world: World, config: WorldConfig, server: ServerConfig
                 ) -> tuple[World, WorldConfig, ServerConfig]:
    """The world node's settings with its ROS parameter overrides, declared as parameters.

    Called by `WorldServer.__init__` before anything uses the settings. Raises ConfigError
    for an unknown key or a bad value; a world whose settings changed is built anew.
    """
    from swarm_ros.parameters import declare_settings, parameter_overrides, with_overrides

    new_config, new_server = with_overrides(parameter_overrides(node), (config, server))
    check_settings(new_config, new_server)
    if (new_config, new_server.seed, new_server.initial_poses) != (
            config, server.seed, server.initial_poses):
        world.close()
        world = build_world(new_config, new_server)
    declare_settings(node, {"config": new_config, "server": new_server}, live=LIVE)
    return world, new_config, new_server


def describe() -> str:
    """The markdown table of the world's parameters."""
    return describe_table([(NODE_NAME, (WorldConfig, ServerConfig))], {NODE_NAME: LIVE})
