"""Settings of an agent process; the learner's own are its `LearnerSpec.settings` class."""

from __future__ import annotations

from dataclasses import dataclass

from robot_agent.core.learner import learner
from swarm_common.config import check_ranges, invalid, setting
from swarm_common.paper import EVALUATION_STEPS

__all__ = ["NODE_NAME", "AgentConfig", "learner_params_class", "robot_namespace"]

# Robot i's agent is the node `agent` in the namespace `/robot_<i>`: /robot_<i>/agent.
NODE_NAME = "agent"


@dataclass(frozen=True)
class AgentConfig:
    """Which robot this agent drives and with which learner; defaults are the paper's."""

    robot: int = setting(0, "this robot's index, 0-based (it names the node)")
    robots: int = setting(
        4, "robots in the arena (PSO splits the particles among them)", low=1, high=64)
    algorithm: str = setting("pso", "the learner: an installed plug-in (./swarm learners)")
    seed: int = setting(
        0, "run seed: the learner's random draws follow from it", low=0, high=2**63 - 1)
    evaluation_steps: int = setting(
        EVALUATION_STEPS, "20 s at 32 ms: one evaluation or Q-learning episode", low=1, high=10**7)
    neighbour_timeout: float = setting(
        10.0, "wall s to wait for a neighbour's best before going on", low=0.0, high=3600.0,
        low_open=True)
    exit_when_done: bool = setting(False, "exit at the end instead of standing still until stopped")
    exit_readers: tuple[str, ...] = setting(
        (), "With exit_when_done: the nodes that must read this agent's Evaluations before it "
        "exits, one full name per reader (e.g. [/run_monitor, /recorder]); done, it answers "
        "scans until the graph shows them all, for up to 10 s.")
    checkpoint_dir: str = setting(
        "", "Write the learner's checkpoint into this folder at every safe point (empty: never).")
    world_timeout: float = setting(
        180.0,
        "Wall s to wait for the world's first scan before exiting (code 3); a world seen once "
        "whose scans' publisher is gone for 10 s ends the agent the same way.",
        low=0.0, high=86400.0, low_open=True)
    watchdog_timeout: float = setting(
        60.0,
        "Wall seconds start-up (to the first wait for scans) and shutdown may take: past it the "
        "process writes every thread's stack to its log and exits (code 1), even if stuck inside "
        "DDS (0: never).",
        low=0.0, high=86400.0)

    def __post_init__(self) -> None:
        check_ranges(self)
        name = type(self).__name__
        if not 0 <= self.robot < self.robots:
            raise invalid(name, "robot", self.robot,
                          f"expected 0 <= robot < robots = {self.robots}")
        learner(self.algorithm)  # ConfigError naming the installed learners


def learner_params_class(algorithm: str) -> type:
    """The settings class of the learner `algorithm` (ConfigError if it is not installed)."""
    return learner(algorithm).settings


def robot_namespace(robot: int) -> str:
    return f"/robot_{robot}"
