"""What the leaderboard asks of a learner on the batch engine (`BatchJob`) and what it gets
back (`BatchedRuns`): the types of a learner's batched form (`LearnerSpec.batched`).

Here, beside the learner API, so that a plug-in's batched form imports them from the layer
it is written against, not from the experiments above it (`swarm_batch.generic` runs a
learner without a batched form, and re-exports both).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from robot_agent.core.learner import AgentContext, LearnerSpec
from sim_server.world.config import WorldConfig
from swarm_common.paper import EVALUATION_STEPS
from swarm_common.rng import generator

__all__ = ["BatchJob", "BatchedRuns"]


@dataclass(frozen=True)
class BatchJob:
    """`runs` independent runs of one learner with `robots` robots each, on the batch engine.

    `settings` are the learner's for this job; `defaults` says they are its defaults (nothing
    was set), which a batched form that reproduces one fixed protocol (the paper's Table IV
    rows) needs. `runs` None: the form's own number (the paper's per row; `DEFAULT_RUNS`
    otherwise). `scale` scales a fixed protocol's schedule (the paper's rows); a form of the
    learner's own settings may ignore it, as the generic driver does.
    """

    spec: LearnerSpec
    settings: Any
    defaults: bool
    robots: int
    runs: int | None
    seed: int
    scale: float = 1.0
    evaluation_steps: int = EVALUATION_STEPS

    DEFAULT_RUNS = 20

    @property
    def run_count(self) -> int:
        return self.DEFAULT_RUNS if self.runs is None else int(self.runs)

    @property
    def world(self) -> WorldConfig:
        """The engine's world: the default world with `robots` robots."""
        return WorldConfig(robots=self.robots)

    @property
    def world_seed(self) -> int:
        """The engine's seed: ``generator(seed, "leaderboard.world.<name>", robots)``."""
        return int(generator(self.seed, f"leaderboard.world.{self.spec.name}",
                             self.robots).integers(2**62))

    def rng(self, run: int, robot: int) -> np.random.Generator:
        """The learner's generator of robot `robot` in run `run`: that of its agent in a ROS
        run with ``--seed seed + run``."""
        return generator(self.seed + run, f"agent.{self.spec.name}", robot)

    def context(self, run: int, robot: int) -> AgentContext:
        """The `AgentContext` its agent would be built with."""
        return AgentContext(robot, self.robots, self.seed + run, self.evaluation_steps,
                            self.rng(run, robot))


@dataclass(frozen=True)
class BatchedRuns:
    """One learner's runs on the batch engine, as the leaderboard reports them."""

    final: np.ndarray  # (runs,) final performance per run, as the learner defines it (NaN: none)
    curve_t: np.ndarray  # evaluation time per robot (s) of each point of the curve
    curve_y: np.ndarray  # the learner's own curve (LearnerSpec.curve), mean over runs
    budget_s: float  # evaluation time per robot, learning and tests
    how: str  # e.g. "batched (table4 row pso-cc-4)", "generic driver"
