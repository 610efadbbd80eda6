"""The learner plug-in interface: what an on-board learner is, and how the lab finds one.

A learner drives one robot. The agent node feeds it the robot's scans, one per control step,
and sends back the wheel command it returns (`Learner.on_scan`); the learner marks where its
evaluations (or episodes) begin and end by the evaluation id it returns with each command (a
new id asks the world to re-pose the robot at random) and reports each finished one as an
`EvaluationResult`. That is all a learner must do. Optional, by offering the methods:

- exchange with the other robots (`Sharing`, as PSO shares its personal bests over
  `/pso/particle_<j>/best`: channel j is owned by one robot and heard by the others);
- checkpoints (`robot_agent.core.checkpoint.Checkpointable`), for `--resume` and restarts;
- being told of an interruption (`Interruptible`): the robot missed scans mid-evaluation
  (its agent was frozen or cut off, the world parked and re-posed its robot).

The agent checks what a learner returns before anything is sent (`output_problem`): a value
of the wrong type, NaN, inf or out of range ends the agent with `LearnerFailed` (exit code
4), as does an exception raised by the learner. Bests from other robots are checked before
they reach a learner (`best_problem`), by the node and by the monitor.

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
import math
from collections.abc import Callable, Collection, Mapping, Sequence
from dataclasses import dataclass, field
from functools import cache
from importlib.metadata import entry_points
from typing import Any, Generic, Literal, Protocol, TypeVar, runtime_checkable

import numpy as np

from swarm_common.config import ConfigError, from_mapping

__all__ = [
    "ENTRY_POINT_GROUP",
    "AgentContext",
    "EvaluationResult",
    "FinalPerformance",
    "Interruptible",
    "Learner",
    "LearnerFailed",
    "LearnerSpec",
    "SharedBest",
    "Sharing",
    "StepOutput",
    "best_limits",
    "best_problem",
    "broken_learners",
    "final_of_last_share",
    "final_tests",
    "learner",
    "learners",
    "output_problem",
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


@runtime_checkable
class Interruptible(Protocol):
    """Optional: a learner told that its robot missed scans (steps after the last one it
    saw up to `step`) while it was away: frozen, cut off, or lost and re-posed by the world.
    PSO runs the interrupted evaluation again; the Q-learners do not learn across the gap."""

    def interrupt(self, step: int) -> None: ...


# --- checks at the agent's boundaries (pure) --------------------------------------------------
class LearnerFailed(Exception):
    """The learner returned what cannot be sent, or raised: the agent stops (exit code 4)."""


_EXPECT_SPEED = "expected a finite number in [-1, 1]"
_MAX_ID = 2**63 - 1


def _int_problem(name: str, value: Any, low: int = 0, high: int = _MAX_ID) -> str | None:
    if type(value) is int or (isinstance(value, (int, np.integer))
                              and not isinstance(value, (bool, np.bool_))):
        if low <= value <= high:
            return None
    return f"{name} = {value!r} (expected an integer in [{low}, {high}])"


def _finite(value: Any) -> bool:
    if type(value) is float:
        return math.isfinite(value)
    return (isinstance(value, (int, float, np.integer, np.floating))
            and not isinstance(value, (bool, np.bool_)) and math.isfinite(float(value)))


def _position_problem(name: str, position: Any, dimension: int | None) -> str | None:
    if not isinstance(position, np.ndarray) or position.ndim != 1 or (
            position.dtype.kind not in "fiu"):
        shape = getattr(position, "shape", None)
        return (f"{name} = a {type(position).__name__}"
                f"{f' of shape {shape}' if shape is not None else ''} (expected a 1-D array "
                f"of numbers)")
    if dimension is not None and len(position) != dimension:
        return f"{name} of {len(position)} values (expected {dimension})"
    if not np.isfinite(position).all():
        return f"{name} with non-finite values (expected finite numbers)"
    return None


def output_problem(out: Any, owned: Collection[int] | None = None,
                   dimension: int | None = None) -> str | None:
    """What is wrong with a learner's answer to a scan ("field = value (expected ...)"), or
    None if it can be sent: a `StepOutput` whose `left`, `right` are finite numbers in
    [-1, 1] (a number that is not a Python float, e.g. numpy's, is replaced by its float in
    `out`), `evaluation` an integer >= 0, `finished` `EvaluationResult`s with integer ids
    and steps and finite scores, `share` `SharedBest`s of the channels in `owned` (if
    given) with `dimension` values (if given). Cheap for the usual answer (two floats, no
    results): it runs every step."""
    if type(out) is not StepOutput:
        return f"a {type(out).__name__} {_short(out)} (expected a StepOutput)"
    left, right = out.left, out.right
    if not (type(left) is float and -1.0 <= left <= 1.0):  # NaN fails the comparison
        if not (_finite(left) and -1.0 <= float(left) <= 1.0):
            return f"left = {_short(left)} ({_EXPECT_SPEED})"
        out.left = float(left)
    if not (type(right) is float and -1.0 <= right <= 1.0):
        if not (_finite(right) and -1.0 <= float(right) <= 1.0):
            return f"right = {_short(right)} ({_EXPECT_SPEED})"
        out.right = float(right)
    if not (type(out.evaluation) is int and 0 <= out.evaluation <= _MAX_ID):
        problem = _int_problem("evaluation", out.evaluation)
        if problem:
            return problem
        out.evaluation = int(out.evaluation)
    if out.finished:
        if not isinstance(out.finished, list):
            return f"finished = a {type(out.finished).__name__} (expected a list)"
        for k, r in enumerate(out.finished):
            problem = _result_problem(r)
            if problem:
                return f"finished[{k}].{problem}" if not problem.startswith("a ") else \
                    f"finished[{k}] = {problem}"
    if out.share:
        if not isinstance(out.share, list):
            return f"share = a {type(out.share).__name__} (expected a list)"
        for k, best in enumerate(out.share):
            problem = best_problem(best, owned, dimension)
            if problem:
                return f"share[{k}] = {problem}" if problem.startswith("a ") else \
                    f"share[{k}].{problem}"
    return None


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _result_problem(r: Any) -> str | None:
    if type(r) is not EvaluationResult:
        return f"a {type(r).__name__} {_short(r)} (expected an EvaluationResult)"
    if not isinstance(r.kind, str) or not r.kind:
        return f"kind = {_short(r.kind)} (expected a non-empty str)"
    for name in ("iteration", "particle", "evaluation", "steps", "start_step", "end_step"):
        problem = _int_problem(name, getattr(r, name), -1 if name == "particle" else 0)
        if problem:
            return problem
    for name in ("fitness", "f_v", "f_i"):
        if not _finite(getattr(r, name)):
            return f"{name} = {_short(getattr(r, name))} (expected a finite number)"
    return _position_problem("position", r.position, None)


def best_limits(settings: Any) -> dict[str, Any]:
    """The bounds of a shared best under a learner's `settings` (`best_problem`'s
    keywords), from the fields it has: `dimensions`; `iterations` (the last is
    iterations - 1) and `reevaluations` (a personal best averages at most
    iterations * (1 + reevaluations) evaluations)."""
    iterations = getattr(settings, "iterations", None)
    reevaluations = getattr(settings, "reevaluations", None)
    if not isinstance(iterations, int):
        return {"dimension": getattr(settings, "dimensions", None)}
    return {"dimension": getattr(settings, "dimensions", None), "iterations": iterations - 1,
            "evaluations": iterations * (1 + reevaluations)
            if isinstance(reevaluations, int) else None}


def best_problem(best: Any, channels: Collection[int] | None = None,
                 dimension: int | None = None, iterations: int | None = None,
                 evaluations: int | None = None) -> str | None:
    """What is wrong with a shared best ("field = value (expected ...)"), or None: a
    `SharedBest` of a channel in `channels` (if given), a finite position of `dimension`
    values (if given), a finite fitness, an iteration in [0, `iterations`] and an evaluation
    count in [0, `evaluations`] (if given; unbounded but sane otherwise). The node checks
    every best it hears and every best its learner shares with it, the learner's
    `receive_best` and the run's monitor too."""
    if type(best) is not SharedBest:
        return f"a {type(best).__name__} {_short(best)} (expected a SharedBest)"
    problem = _int_problem("particle", best.particle, 0, 2**32 - 1)
    if problem:
        return problem
    if channels is not None and best.particle not in channels:
        return f"particle = {best.particle} (expected one of the channels {sorted(channels)})"
    problem = (_int_problem("iteration", best.iteration, 0,
                            2**32 - 1 if iterations is None else iterations)
               or _int_problem("evaluations", best.evaluations, 0,
                               2**32 - 1 if evaluations is None else evaluations))
    if problem:
        return problem
    if not _finite(best.fitness):
        return f"fitness = {_short(best.fitness)} (expected a finite number)"
    return _position_problem("position", best.position, dimension)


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


S = TypeVar("S")  # a learner's settings class


@dataclass(frozen=True)
class LearnerSpec(Generic[S]):
    """Everything the lab needs to know of a learner, declared once by the learner.

    Generic over the learner's settings class ``S``: ``LearnerSpec("mine", "...", MySettings,
    build)`` is a ``LearnerSpec[MySettings]``, and a type checker then holds ``build`` and
    ``channels`` to taking a ``MySettings``."""

    name: str  # the --algorithm name, e.g. "pso"
    summary: str  # one line for `./swarm learners`
    settings: type[S]  # a frozen dataclass with defaults, checked in its __post_init__
    build: Callable[[AgentContext, S], Learner]  # (context, settings) -> a fresh learner
    # Final performance from the Evaluations of every robot: (per robot, settings, expected
    # evaluations per robot) -> FinalPerformance. Default: the last fifth of the evaluations.
    final: FinalRule = dataclasses.field(default_factory=lambda: final_of_last_share(0.2))
    # The learning curve: "mean" (the robots' mean fitness per evaluation) or "shared-best"
    # (the best shared value per iteration, PSO's personal bests).
    curve: Literal["mean", "shared-best"] = "mean"
    # How many exchange channels a run of these settings has (0: the learner does not share).
    channels: Callable[[S], int] = lambda settings: 0
    # Evaluation kinds that are learning (drawn in curves); the rest (e.g. "final") are tests.
    learning_kinds: tuple[str, ...] = ()

    # How `./swarm bag rescore` recomputes an Evaluation from the recorded scans and commands:
    # "evaluation" (Eq. 1 over the steps it names, each command with the scan it answers, as
    # PSO), "reward" (the mean per-step reward, each command judged on the next scan, as the
    # Q-learners) or "" (the learner scores otherwise: not re-scored).
    scoring: Literal["evaluation", "reward", ""] = ""
    # Its batched form on the batch engine (`./swarm repro leaderboard`): a function of a
    # `robot_agent.core.batched.BatchJob` returning `robot_agent.core.batched.BatchedRuns`, or
    # None where it does not cover the job (then the generic driver runs it). Given as the
    # function or as its import path "package.module:function", imported only when used (the
    # agent node never loads it). None: no batched form, the generic driver
    # (`swarm_batch.generic`) runs the learner's instances step by step.
    batched: str | Callable[[Any], Any] | None = None

    def setting_names(self) -> list[str]:
        return [f.name for f in dataclasses.fields(self.settings)]  # type: ignore[arg-type]

    def settings_from(self, values: Mapping[str, Any]) -> S:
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
