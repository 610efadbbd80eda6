"""What a learner declares (`LearnerSpec`), by concern: who it is and how it is built, how its
runs are judged (`Scoring`), what it exchanges (`channels`) and its batched form on the batch
engine (`BatchJob` in, `BatchedRuns` out).

Part of the learner API; import it from `robot_agent.core.learner`.
"""

from __future__ import annotations

import dataclasses
import importlib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Generic, Literal, TypeVar

import numpy as np

from sim_server.world.config import WorldConfig
from swarm_common.config import ConfigError, from_mapping
from swarm_common.paper import EVALUATION_STEPS
from swarm_common.rng import generator

from ._protocol import AgentContext, Learner

__all__ = ["BatchJob", "BatchedForm", "BatchedRuns", "FinalPerformance", "FinalRule",
           "LearnerSpec", "Scoring", "final_of_last_share", "final_tests"]

S = TypeVar("S")  # a learner's settings class


# --- judging a run ----------------------------------------------------------------------------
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
class Scoring:
    """How a learner's runs are judged and drawn, by the monitor, the bag tools and the
    leaderboard."""

    # Final performance from the Evaluations of every robot: (per robot, settings, expected
    # evaluations per robot) -> FinalPerformance. Default: the last fifth of the evaluations.
    final: FinalRule = dataclasses.field(default_factory=lambda: final_of_last_share(0.2))
    # The learning curve: "mean" (the robots' mean fitness per evaluation) or "shared-best"
    # (the best shared value per iteration, PSO's personal bests).
    curve: Literal["mean", "shared-best"] = "mean"
    # Evaluation kinds that are learning (drawn in curves); the rest (e.g. "final") are tests.
    learning_kinds: tuple[str, ...] = ()
    # How `./swarm bag rescore` recomputes an Evaluation from the recorded scans and commands:
    # "evaluation" (Eq. 1 over the steps it names, each command with the scan it answers, as
    # PSO), "reward" (the mean per-step reward, each command judged on the next scan, as the
    # Q-learners) or "" (the learner scores otherwise: not re-scored).
    rescore: Literal["evaluation", "reward", ""] = ""


# --- the batched form -------------------------------------------------------------------------
@dataclass(frozen=True)
class BatchJob(Generic[S]):
    """`runs` independent runs of one learner with `robots` robots each, on the batch engine:
    what the leaderboard asks of a learner's batched form (`LearnerSpec.batched`).

    `settings` are the learner's for this job; `defaults` says they are its defaults (nothing
    was set), which a batched form that reproduces one fixed protocol (the paper's Table IV
    rows) needs. `runs` None: the form's own number (the paper's per row; `DEFAULT_RUNS`
    otherwise). `scale` scales a fixed protocol's schedule (the paper's rows); a form of the
    learner's own settings may ignore it, as the generic driver does.
    """

    spec: LearnerSpec[S]
    settings: S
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
    curve_y: np.ndarray  # the learner's own curve (Scoring.curve), mean over runs
    budget_s: float  # evaluation time per robot, learning and tests
    how: str  # e.g. "batched (table4 row pso-cc-4)", "generic driver"


# A batched form: the job's runs, or None where it does not cover the job (then the generic
# driver, `swarm_batch.generic`, runs the learner's instances step by step).
BatchedForm = Callable[[BatchJob[Any]], "BatchedRuns | None"]


# --- the declaration --------------------------------------------------------------------------
@dataclass(frozen=True)
class LearnerSpec(Generic[S]):
    """Everything the lab needs to know of a learner, declared once by the learner, by
    concern: identity (`name`, `summary`), building (`settings`, `build`), judging
    (`scoring`), exchange (`channels`) and batching (`batched`).

    Generic over the learner's settings class ``S``: ``LearnerSpec("mine", "...", MySettings,
    build)`` is a ``LearnerSpec[MySettings]``, and a type checker then holds ``build`` and
    ``channels`` to taking a ``MySettings``."""

    name: str  # the --algorithm name, e.g. "pso"
    summary: str  # one line for `./swarm learners`
    settings: type[S]  # a frozen dataclass of `setting(...)` fields, checked in __post_init__
    build: Callable[[AgentContext, S], Learner]  # (context, settings) -> a fresh learner
    scoring: Scoring = Scoring()
    # How many exchange channels a run of these settings has (0: the learner does not share).
    channels: Callable[[S], int] = lambda settings: 0
    # Its batched form on the batch engine (`./swarm repro leaderboard`), as the function or
    # as its import path "package.module:function", imported only when used (the agent node
    # never loads it). None: the generic driver runs the learner's instances step by step.
    batched: BatchedForm | str | None = None

    def setting_names(self) -> list[str]:
        return [f.name for f in dataclasses.fields(self.settings)]  # type: ignore[arg-type]

    def settings_from(self, values: Mapping[str, Any]) -> S:
        """The settings of a run's recorded configuration (its `learner` section)."""
        return from_mapping(self.settings, dict(values))

    def batched_form(self) -> BatchedForm | None:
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
