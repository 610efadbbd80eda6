"""What a learner is: the protocol the agent node drives it by, and what it returns.

Part of the learner API; import it from `robot_agent.core.learner`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

__all__ = ["AgentContext", "EvaluationResult", "Interruptible", "Learner", "SharedBest",
           "Sharing", "StepOutput"]


# --- what a learner returns -------------------------------------------------------------------
@dataclass(frozen=True)
class EvaluationResult:
    """One finished evaluation (episode): published as a `swarm_msgs/Evaluation`."""

    kind: str  # e.g. "candidate", "reevaluation", "final" (PSO), "episode"
    iteration: int  # the learner's iteration (or episode index)
    particle: int  # the particle (or other individual) evaluated; -1 when not applicable
    evaluation: int  # the evaluation id its commands carried
    fitness: float  # its performance
    f_v: float  # mean speed term (Eq. 2)
    f_i: float  # mean most active proximity (Eq. 3)
    steps: int  # control steps scored
    start_step: int  # first and last control step scored, inclusive
    end_step: int
    position: np.ndarray  # the controller evaluated (e.g. 20 Braitenberg weights), or empty


@dataclass(frozen=True)
class SharedBest:
    """What a `Sharing` learner tells the others on channel `particle`."""

    particle: int
    iteration: int
    position: np.ndarray
    fitness: float
    evaluations: int


@dataclass
class StepOutput:
    """The command answering a scan, and what finished (or is to be shared) with it."""

    left: float  # normalised wheel speeds in [-1, 1]
    right: float
    evaluation: int  # the id of the evaluation this command belongs to
    finished: list[EvaluationResult] = field(default_factory=list)
    share: list[SharedBest] = field(default_factory=list)


# --- the protocol -----------------------------------------------------------------------------
@dataclass(frozen=True)
class AgentContext:
    """What every learner is built from besides its own settings."""

    robot: int  # this robot, 0-based
    robots: int  # robots in the arena
    seed: int  # the run's seed (`rng` is already derived from it for this robot and learner)
    evaluation_steps: int  # scored steps of one evaluation / episode (625 = 20 s at 32 ms)
    rng: np.random.Generator  # the learner's only source of randomness


@runtime_checkable
class Learner(Protocol):
    """An on-board learner of one robot."""

    @property
    def done(self) -> bool:
        """True once its schedule is over (it then stands still)."""
        ...

    @property
    def total_evaluations(self) -> int:
        """How many Evaluations it reports in a whole run (the monitor's expected count)."""
        ...

    def on_scan(self, step: int, proximity: np.ndarray) -> StepOutput:
        """The command answering scan `step` (nine proximities in [0, 1]), and the
        evaluations that finished with it. Called once per step, in step order."""
        ...


@runtime_checkable
class Sharing(Protocol):
    """Optional: a learner that exchanges results with the other robots' learners."""

    def owned_channels(self) -> Sequence[int]:
        """Channels this robot publishes on (PSO: its particles)."""
        ...

    def heard_channels(self) -> Sequence[int]:
        """Channels it listens to."""
        ...

    def receive_best(self, best: SharedBest) -> None: ...

    def missing_bests(self) -> list[int]:
        """Channels whose message it needs before it can go on (the node waits, bounded)."""
        ...

    def proceed_without_missing(self) -> None:
        """Go on without them (their robot is gone or silent)."""
        ...


@runtime_checkable
class Interruptible(Protocol):
    """Optional: a learner told that its robot missed scans (steps after the last one it
    saw up to `step`) while it was away: frozen, cut off, or lost and re-posed by the world.
    PSO runs the interrupted evaluation again; the Q-learners do not learn across the gap."""

    def interrupt(self, step: int) -> None: ...
