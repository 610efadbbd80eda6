"""`python -m robot_agent`: parse and check every setting, then learn until done or stopped."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from robot_agent.settings import ALGORITHMS, AgentConfig, learner_params_class, node_name
from swarm_common.config import ConfigError
from swarm_common.params import (
    build_settings,
    load_parameters_file,
    parse_overrides,
    split_ros_args,
)

__all__ = ["build_learner", "main", "parse_settings"]


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m robot_agent",
                                description="One robot's learning agent, as a ROS 2 node.")
    p.add_argument("--robot", type=int, help="this robot's index, 0-based")
    p.add_argument("--robots", type=int, help="robots in the arena (default 4)")
    p.add_argument("--algorithm", choices=ALGORITHMS, help="default pso")
    p.add_argument("--control", choices=["cc", "cd", "dd"], help="PSO controller (default cc)")
    p.add_argument("--seed", type=int, help="run seed (default 0)")
    p.add_argument("--iterations", type=int, help="PSO iterations (default 30)")
    p.add_argument("--particles", type=int, help="PSO particles (default 20)")
    p.add_argument("--episodes", type=int, help="Q-learning episodes (default: the paper's)")
    p.add_argument("--params-file", help="ROS 2 parameters YAML (agent_<i>: ros__parameters)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="any agent or learner setting, e.g. --set gamma=0.9 (repeatable)")
    p.add_argument("--exit-when-done", action="store_true",
                   help="exit at the end instead of standing still until stopped")
    return p


def parse_settings(argv: list[str]) -> tuple[AgentConfig, Any]:
    """(AgentConfig, the learner's Params) from file, --set and flags (later wins)."""
    args = build_parser().parse_args(argv)
    values: dict[str, Any] = {}
    flags = {k: getattr(args, k) for k in ("robot", "robots", "algorithm", "control", "seed",
                                           "iterations", "particles", "episodes")}
    if args.exit_when_done:
        flags["exit_when_done"] = True
    if args.params_file:
        robot = flags["robot"] if flags["robot"] is not None else 0
        values.update(load_parameters_file(args.params_file, node_name(robot)))
    values.update(parse_overrides(args.set))
    values.update({k: v for k, v in flags.items() if v is not None})
    algorithm = values.get("algorithm", "pso")
    if algorithm not in ALGORITHMS:
        raise ConfigError(f"algorithm = {algorithm!r}: expected one of {', '.join(ALGORITHMS)}")
    agent, learner = build_settings(values, AgentConfig, learner_params_class(algorithm))
    return agent, learner


def build_learner(agent: AgentConfig, params: Any) -> Any:
    from robot_agent.core.pso_agent import PsoAgent
    from robot_agent.core.q_agent import QAgent
    from swarm_common.rng import generator

    rng = generator(agent.seed, f"agent.{agent.algorithm}", agent.robot)
    if agent.algorithm == "pso":
        return PsoAgent(agent.robot, agent.robots, params, agent.control, rng,
                        agent.evaluation_steps, agent.final_evaluations)
    return QAgent(agent.algorithm, params, rng, agent.episode_count,  # type: ignore[arg-type]
                  agent.evaluation_steps)


def main(argv: list[str] | None = None) -> int:
    argv, ros_args = split_ros_args(sys.argv[1:] if argv is None else argv)
    try:
        agent_cfg, params = parse_settings(argv)
        learner = build_learner(agent_cfg, params)
    except ConfigError as exc:
        print(f"robot_agent: {exc}", file=sys.stderr)
        return 2

    import rclpy
    from rclpy.executors import ExternalShutdownException

    from robot_agent.node import AgentNode
    from swarm_ros.process import init_node_process

    init_node_process(ros_args)
    node = AgentNode(agent_cfg, learner)
    log = node.get_logger()
    log.info(f"robot {agent_cfg.robot}/{agent_cfg.robots}: {agent_cfg.algorithm}, "
             f"{learner.total_evaluations} evaluations to run")
    announced = False
    try:
        while rclpy.ok():
            node.waiter.wait(0.5)
            while node.scans:
                node.answer(node.scans.popleft())
            if learner.done and not announced:
                log.info(f"done after {node.answered} steps")
                announced = True
                if agent_cfg.exit_when_done:
                    break
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:
        if rclpy.ok():
            raise
        # A signal shut the context down while a call was under way: a clean stop.
    finally:
        node.waiter.close()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0
