"""The learner plug-in interface: what an on-board learner is, and how the lab finds one.

A learner drives one robot. The agent node feeds it the robot's scans, one per control step,
and sends back the wheel command it returns (`Learner.on_scan`); the learner marks where its
evaluations (or episodes) begin and end by the evaluation id it returns with each command (a
new id asks the world to re-pose the robot at random) and reports each finished one as an
`EvaluationResult`. That is all a learner must do. Optional, by offering the methods:

- exchange with the other robots (`Sharing`, as PSO shares its personal bests over
  `/pso/particle_<j>/best`: channel j is owned by one robot and heard by the others);
- checkpoints (`robot_agent.core.checkpoint.Checkpointable`), for `--resume` and restarts.

What a learner *declares* is one `LearnerSpec`, read by everything that runs or reads a run:
its settings class (every field a `--set KEY=VALUE`, a `./swarm run --agent-set` and a ROS
parameter of the agent node), how to build it, its schedule (`Learner.total_evaluations`),
how its final performance is computed from its Evaluations (`LearnerSpec.final`), how its
learning curve is drawn, how many exchange channels it uses, and, optionally, its batched form
on the batch engine (`LearnerSpec.batched`; without one the generic driver runs it there).

Learners are found through the Python entry-point group ``swarmlab.learners``: an entry point
names a `LearnerSpec` object (``name = "package.module:SPEC"``). The lab's own three (`pso`,
`qlearn-table`, `qlearn-nn`) are registered in our pyproject.toml like any other; a package of
yours registers in its own. `learners()` lists what is installed; `learner(name)` gives one or
raises `ConfigError` naming the choices. Pure: no ROS.
"""

from __future__ import annotations

import dataclasses
import importlib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import cache
from importlib.metadata import entry_points
from typing import Any, Literal, Protocol, runtime_checkable

import numpy as np

from swarm_common.config import ConfigError, from_mapping

__all__ = [
    "ENTRY_POINT_GROUP",
    "AgentContext",
    "EvaluationResult",
    "FinalPerformance",
    "Learner",
    "LearnerSpec",
    "SharedBest",
    "Sharing",
    "StepOutput",
    "broken_learners",
    "final_of_last_share",
    "final_tests",
    "learner",
    "learners",
]

ENTRY_POINT_GROUP = "swarmlab.learners"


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


@dataclass(frozen=True)
class FinalPerformance:
    """The values a run's final performance is the mean of, and how many were planned."""

    values: list[float]
    expected_n: int
    what: str  # e.g. "mean reward of episodes 800-999 of every robot"

    @property
    def partial(self) -> bool:
        return len(self.values) < self.expected_n


FinalRule = Callable[[Sequence[Sequence[Any]], Any, Sequence[int]], FinalPerformance]


def final_of_last_share(share: float, kind: str = "") -> FinalRule:
    """The final performance as the mean fitness of the last `share` of each robot's planned
    evaluations (of `kind` only, if given), as the paper's Q rows take the last 200 of 1000
    table episodes."""
    what = f"{kind}s" if kind else "evaluations"

    def rule(per_robot: Sequence[Sequence[Any]], settings: Any,
             expected: Sequence[int]) -> FinalPerformance:
        planned = max(expected, default=0)
        first = max(0, planned - max(1, round(planned * share)))
        values = [float(e.fitness) for evs in per_robot
                  for e in [x for x in evs if not kind or x.kind == kind][first:planned]]
        return FinalPerformance(values, (planned - first) * len(per_robot),
                                f"mean fitness of {what} {first}-{planned - 1} of every robot")
    return rule


def final_tests(what: str) -> FinalRule:
    """The final performance as the mean fitness of the "final" Evaluations, planned as
    `settings.final_evaluations` per robot (PSO's tests of the swarm's best); `what` names
    what was tested, e.g. "the swarm's best on each robot"."""

    def rule(per_robot: Sequence[Sequence[Any]], settings: Any,
             expected: Sequence[int]) -> FinalPerformance:
        n = int(settings.final_evaluations)
        values = [float(e.fitness) for evs in per_robot for e in evs if e.kind == "final"]
        return FinalPerformance(values, n * len(per_robot),
                                f"mean of {n} final evaluations of {what}")
    return rule


@dataclass(frozen=True)
class LearnerSpec:
    """Everything the lab needs to know of a learner, declared once by the learner."""

    name: str  # the --algorithm name, e.g. "pso"
    summary: str  # one line for `./swarm learners`
    settings: type  # a frozen dataclass with defaults, checked in its __post_init__
    build: Callable[[AgentContext, Any], Learner]  # (context, settings) -> a fresh learner
    # Final performance from the Evaluations of every robot: (per robot, settings, expected
    # evaluations per robot) -> FinalPerformance. Default: the last fifth of the evaluations.
    final: FinalRule = dataclasses.field(default_factory=lambda: final_of_last_share(0.2))
    # The learning curve: "mean" (the robots' mean fitness per evaluation) or "shared-best"
    # (the best shared value per iteration, PSO's personal bests).
    curve: Literal["mean", "shared-best"] = "mean"
    # How many exchange channels a run of these settings has (0: the learner does not share).
    channels: Callable[[Any], int] = lambda settings: 0
    # Evaluation kinds that are learning (drawn in curves); the rest (e.g. "final") are tests.
    learning_kinds: tuple[str, ...] = ()

    # How `./swarm bag rescore` recomputes an Evaluation from the recorded scans and commands:
    # "evaluation" (Eq. 1 over the steps it names, each command with the scan it answers, as
    # PSO), "reward" (the mean per-step reward, each command judged on the next scan, as the
    # Q-learners) or "" (the learner scores otherwise: not re-scored).
    scoring: Literal["evaluation", "reward", ""] = ""
    # Its batched form on the batch engine (`./swarm repro leaderboard`): a function of a
    # `swarmlab.repro.generic.BatchJob` returning `swarmlab.repro.generic.BatchedRuns`, or
    # None where it does not cover the job (then the generic driver runs it). Given as the
    # function or as its import path "package.module:function", imported only when used (the
    # agent node never loads it). None: no batched form, the generic driver
    # (`swarmlab.repro.generic`) runs the learner's instances step by step.
    batched: str | Callable[[Any], Any] | None = None

    def setting_names(self) -> list[str]:
        return [f.name for f in dataclasses.fields(self.settings)]

    def settings_from(self, values: Mapping[str, Any]) -> Any:
        """The settings of a run's recorded configuration (its `learner` section)."""
        return from_mapping(self.settings, dict(values))

    def batched_form(self) -> Callable[[Any], Any] | None:
        """The batched form as a function (imported if named by path), or None; ConfigError
        (one line) if its path does not name a function that imports."""
        if self.batched is None or callable(self.batched):
            return self.batched
        module, sep, attribute = self.batched.partition(":")
        try:
            if not sep or not module or not attribute:
                raise ValueError("expected 'package.module:function'")
            form = getattr(importlib.import_module(module), attribute)
        except Exception as exc:
            why = f"{type(exc).__name__}: {exc}".splitlines()[0]
            raise ConfigError(f"learner {self.name!r}: its batched form {self.batched!r} does "
                              f"not load ({why})") from None
        if not callable(form):
            raise ConfigError(f"learner {self.name!r}: its batched form {self.batched!r} is a "
                              f"{type(form).__name__}, not a function")
        return form  # type: ignore[no-any-return]


# --- the registry -----------------------------------------------------------------------------
@cache
def _load() -> tuple[dict[str, LearnerSpec], dict[str, str]]:
    found: dict[str, LearnerSpec] = {}
    broken: dict[str, str] = {}
    for ep in sorted(entry_points(group=ENTRY_POINT_GROUP), key=lambda e: e.name):
        try:
            spec = ep.load()
        except Exception as exc:  # a broken plug-in must not take the lab down
            broken[ep.name] = f"{ep.value}: {type(exc).__name__}: {exc}".splitlines()[0]
            continue
        if not isinstance(spec, LearnerSpec):
            broken[ep.name] = f"{ep.value} is a {type(spec).__name__}, not a LearnerSpec"
        elif spec.name != ep.name:
            broken[ep.name] = f"{ep.value} is named {spec.name!r}, not {ep.name!r}"
        elif not dataclasses.is_dataclass(spec.settings):
            broken[ep.name] = f"{ep.value}: its settings {spec.settings!r} are not a dataclass"
        elif ep.name not in found:
            found[ep.name] = spec
    return found, broken


def learners() -> dict[str, LearnerSpec]:
    """The installed learners by name (entry-point group ``swarmlab.learners``)."""
    return dict(_load()[0])


def broken_learners() -> dict[str, str]:
    """Entry points that do not load as a learner: name -> why (one line)."""
    return dict(_load()[1])


def learner(name: str) -> LearnerSpec:
    """The installed learner `name`; ConfigError naming the installed ones otherwise."""
    found, broken = _load()
    if name in found:
        return found[name]
    if name in broken:
        raise ConfigError(f"algorithm = {name!r}: its plug-in does not load ({broken[name]})")
    names = ", ".join(found) or "none (run ./swarm setup)"
    raise ConfigError(f"algorithm = {name!r}: expected an installed learner: {names}")
