"""An agent process's settings: parsed and checked before anything starts, then applied to
its node; and its learner, built from them.

Settings come from the defaults (the paper's), then `--set KEY=VALUE`, then the flags, then
the node's ROS parameters (`--params-file FILE`, handed to rcl, and `--ros-args -p key:=value`
or `--params-file`), which rcl matches to the node's name; every setting is a declared
parameter of the running node (`ros_settings`), and `LIVE` ones may be set while it runs.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING, Any

from robot_agent.core.learner import AgentContext, learner, learners
from robot_agent.settings import AgentConfig, learner_params_class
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

__all__ = ["LIVE", "build_learner", "build_parser", "checkpoint_file", "describe",
           "parse_arguments", "parse_settings", "ros_settings"]

# Settings the running agent reads live, so a ROS `set_parameters` may change them.
LIVE = ("neighbour_timeout",)


def build_parser() -> argparse.ArgumentParser:
    p = OneLineParser(prog="python -m robot_agent",
                      description="One robot's learning agent, as a ROS 2 node.")
    p.add_argument("--robot", type=int, help="this robot's index, 0-based")
    p.add_argument("--robots", type=int, help="robots in the arena (default 4)")
    p.add_argument("--algorithm", help="the learner: an installed plug-in, see ./swarm "
                   "learners (default pso)")
    p.add_argument("--control", help="PSO controller: cc, cd or dd (default cc)")
    p.add_argument("--seed", type=int, help="run seed (default 0)")
    p.add_argument("--iterations", type=int, help="PSO iterations (default 30)")
    p.add_argument("--particles", type=int, help="PSO particles (default 20)")
    p.add_argument("--episodes", type=int, help="Q-learning episodes (default: the paper's, "
                   "1000 table, 1500 network)")
    p.add_argument("--params-file", help="ROS 2 parameters YAML, read by rcl like --ros-args "
                   "--params-file (sections /**, the node's name; wins over --set)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="any agent or learner setting, e.g. --set gamma=0.9 (repeatable)")
    p.add_argument("--exit-when-done", action="store_true",
                   help="exit at the end instead of standing still until stopped")
    p.add_argument("--describe-params", action="store_true",
                   help="print a markdown table of every parameter and exit")
    p.add_argument("--checkpoint-dir", metavar="DIR",
                   help="checkpoint the learner into DIR/robot_<i>.npz at every safe point")
    p.add_argument("--resume", metavar="PATH",
                   help="start from a checkpoint: a robot_<i>.npz file, or a run folder "
                        "(its checkpoints/robot_<i>.npz)")
    return p


def checkpoint_file(path: str, robot: int) -> Path:
    """The checkpoint `--resume PATH` names for robot `robot`."""
    p = Path(path)
    if p.is_dir():
        for candidate in (p / "checkpoints" / f"robot_{robot}.npz", p / f"robot_{robot}.npz"):
            if candidate.is_file():
                return candidate
        raise ConfigError(f"--resume {path}: no checkpoints/robot_{robot}.npz or "
                          f"robot_{robot}.npz in that folder")
    if not p.is_file():
        raise ConfigError(f"--resume {path}: no such checkpoint file or run folder")
    return p


def parse_settings(argv: list[str]) -> tuple[AgentConfig, Any]:
    """(AgentConfig, the learner's Params) from --set and flags (later wins).

    A `--set` key that contradicts a flag is refused. A `--params-file` is only checked
    here (`read_params_file`); rcl reads it at start.
    """
    agent, learner, _ = parse_arguments(argv)
    return agent, learner


# Flags that set a learner's setting (only for a learner that has it).
_LEARNER_FLAGS = ("control", "iterations", "particles", "episodes")


def parse_arguments(argv: list[str]) -> tuple[AgentConfig, Any, argparse.Namespace]:
    """`parse_settings`, and the parsed flags."""
    args = build_parser().parse_args(argv)
    flags = {k: getattr(args, k) for k in ("robot", "robots", "algorithm", "seed",
                                           *_LEARNER_FLAGS)}
    if args.exit_when_done:
        flags["exit_when_done"] = True
    if args.checkpoint_dir:
        flags["checkpoint_dir"] = str(Path(args.checkpoint_dir).resolve())
    ros_arguments(args.params_file, [])
    values: dict[str, Any] = parse_overrides(args.set)
    contradictions(values, {k: (f"--{k.replace('_', '-')}", v) for k, v in flags.items()})
    values.update({k: v for k, v in flags.items() if v is not None})
    algorithm = values.get("algorithm", "pso")
    spec = learner(str(algorithm))
    for key in _LEARNER_FLAGS:
        if flags[key] is not None and key not in spec.setting_names():
            raise ConfigError(f"--{key} {flags[key]}: the learner {spec.name!r} has no setting "
                              f"{key!r} (its settings: {', '.join(spec.setting_names())})")
    agent, params = build_settings(values, AgentConfig, spec.settings)
    return agent, params, args


def ros_settings(node: Node, config: AgentConfig, params: Any,
                 learner: Any) -> tuple[AgentConfig, Any, Any]:
    """The agent node's settings, learner settings and learner with its ROS parameter
    overrides, declared as parameters. Called by `AgentNode.__init__` before anything uses them.

    Raises ConfigError for an unknown key or a bad value, and for a `robot` other than the
    one the node is named for; a learner whose settings changed is built anew.
    """
    from swarm_ros.parameters import declare_settings, parameter_overrides, with_overrides

    overrides = parameter_overrides(node)
    algorithm = str(overrides.get("algorithm", config.algorithm))
    settings = learner_params_class(algorithm)  # ConfigError naming the installed learners
    new_config, new_params = with_overrides(overrides, (config, params), (AgentConfig, settings))
    if new_config.robot != config.robot:
        raise ConfigError(
            f"robot = {new_config.robot} from ROS parameters, but this node "
            f"({node.get_fully_qualified_name()}) drives robot {config.robot}: choose the "
            f"robot with --robot")
    if (new_config, new_params) != (config, params):
        learner = build_learner(new_config, new_params)
    declare_settings(node, {"config": new_config}, live=LIVE, fixed=(new_params,))
    return new_config, new_params, learner


def describe() -> str:
    """The markdown table of an agent's parameters (its own, then each learner's)."""
    return describe_table(
        [("agent", (AgentConfig,)),
         *((f"agent ({name})", (spec.settings,)) for name, spec in learners().items())],
        {"agent": LIVE})


def build_learner(agent: AgentConfig, params: Any) -> Any:
    """A fresh learner of `agent.algorithm` with its settings `params`."""
    from swarm_common.rng import generator

    rng = generator(agent.seed, f"agent.{agent.algorithm}", agent.robot)
    context = AgentContext(agent.robot, agent.robots, agent.seed, agent.evaluation_steps, rng)
    return learner(agent.algorithm).build(context, params)
