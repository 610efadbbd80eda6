"""Settings of an agent process (the learners' own are their `Params` dataclasses)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from robot_agent.core import pso, qnet, qtable
from swarm_common.config import ConfigError, check_range

__all__ = ["ALGORITHMS", "NODE_NAME", "AgentConfig", "learner_params_class", "robot_namespace"]

# Robot i's agent is the node `agent` in the namespace `/robot_<i>`: /robot_<i>/agent.
NODE_NAME = "agent"

Algorithm = Literal["pso", "qlearn-table", "qlearn-nn"]
ALGORITHMS: tuple[str, ...] = ("pso", "qlearn-table", "qlearn-nn")
PAPER_EPISODES = {"qlearn-table": 1000, "qlearn-nn": 1500}


@dataclass(frozen=True)
class AgentConfig:
    """Which robot this agent drives and how; defaults are the paper's."""

    robot: int = 0  # this robot's index, 0-based (it names the node)
    robots: int = 4  # robots in the arena (PSO splits the particles among them)
    algorithm: Algorithm = "pso"  # the learner
    control: Literal["cc", "cd", "dd"] = "cc"  # PSO's Braitenberg discretisation
    seed: int = 0  # run seed: the learner's random draws follow from it
    evaluation_steps: int = 625  # 20 s at 32 ms: one PSO evaluation or Q-learning episode
    final_evaluations: int = 40  # PSO: tests of the swarm's best at the end
    episodes: int = 0  # Q-learning episodes; 0 = the paper's (1000 table, 1500 network)
    neighbour_timeout: float = 10.0  # wall s to wait for a neighbour's best before going on
    exit_when_done: bool = False  # exit at the end instead of standing still until stopped
    # Write the learner's checkpoint into this folder at every safe point (empty: never).
    checkpoint_dir: str = ""

    def __post_init__(self) -> None:
        name = type(self).__name__
        check_range(name, "robots", self.robots, 1, 20)
        if not 0 <= self.robot < self.robots:
            raise ConfigError(f"{name}.robot = {self.robot}: expected 0 <= robot < robots "
                              f"= {self.robots}")
        check_range(name, "seed", self.seed, 0, 2**63 - 1)
        check_range(name, "evaluation_steps", self.evaluation_steps, 1, 10**7)
        check_range(name, "final_evaluations", self.final_evaluations, 0, 10**6)
        check_range(name, "episodes", self.episodes, 0, 10**7)
        check_range(name, "neighbour_timeout", self.neighbour_timeout, 0.0, 3600.0,
                    low_open=True)

    @property
    def episode_count(self) -> int:
        return self.episodes or PAPER_EPISODES.get(self.algorithm, 0)


def learner_params_class(algorithm: str) -> type:
    return {"pso": pso.PsoParams, "qlearn-table": qtable.QTableParams,
            "qlearn-nn": qnet.QNetParams}[algorithm]


def robot_namespace(robot: int) -> str:
    return f"/robot_{robot}"
