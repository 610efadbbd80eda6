"""Settings of an agent process; the learner's own are its `LearnerSpec.settings` class."""

from __future__ import annotations

from dataclasses import dataclass

from robot_agent.core.learner import learner
from swarm_common.config import ConfigError, check_range

__all__ = ["NODE_NAME", "AgentConfig", "learner_params_class", "robot_namespace"]

# Robot i's agent is the node `agent` in the namespace `/robot_<i>`: /robot_<i>/agent.
NODE_NAME = "agent"


@dataclass(frozen=True)
class AgentConfig:
    """Which robot this agent drives and with which learner; defaults are the paper's."""

    robot: int = 0  # this robot's index, 0-based (it names the node)
    robots: int = 4  # robots in the arena (PSO splits the particles among them)
    algorithm: str = "pso"  # the learner: an installed plug-in (./swarm learners)
    seed: int = 0  # run seed: the learner's random draws follow from it
    evaluation_steps: int = 625  # 20 s at 32 ms: one evaluation or Q-learning episode
    neighbour_timeout: float = 10.0  # wall s to wait for a neighbour's best before going on
    exit_when_done: bool = False  # exit at the end instead of standing still until stopped
    # Write the learner's checkpoint into this folder at every safe point (empty: never).
    checkpoint_dir: str = ""

    def __post_init__(self) -> None:
        name = type(self).__name__
        check_range(name, "robots", self.robots, 1, 64)
        if not 0 <= self.robot < self.robots:
            raise ConfigError(f"{name}.robot = {self.robot}: expected 0 <= robot < robots "
                              f"= {self.robots}")
        learner(self.algorithm)  # ConfigError naming the installed learners
        check_range(name, "seed", self.seed, 0, 2**63 - 1)
        check_range(name, "evaluation_steps", self.evaluation_steps, 1, 10**7)
        check_range(name, "neighbour_timeout", self.neighbour_timeout, 0.0, 3600.0,
                    low_open=True)


def learner_params_class(algorithm: str) -> type:
    """The settings class of the learner `algorithm` (ConfigError if it is not installed)."""
    return learner(algorithm).settings


def robot_namespace(robot: int) -> str:
    return f"/robot_{robot}"
