"""CMA-ES of the 20 Braitenberg weights, as a learner plug-in of the swarm-learning lab.

Each robot runs its own CMA-ES (the `cma` package, Hansen's reference implementation) on the
same controller the paper's PSO learns (`robot_agent.core.braitenberg`, CC/CD/DD), and asks
nothing of the other robots. Noise: a controller's fitness varies from one evaluation to the
next (random start poses, the other robots), so CMA-ES's ranking sees noise. Like the paper's
noise-resistant PSO, it re-evaluates its incumbent (the best controller so far) once per
generation and keeps the mean of all its evaluations as the incumbent's fitness; a candidate
replaces the incumbent only when its single evaluation beats that mean.

Schedule, per robot: `generations` x (`population` candidates + 1 re-evaluation), then
`final_evaluations` tests of the incumbent (kind "final", the final performance, as PSO's).
The default budget, 23 x 13 = 299 learning evaluations, matches the paper's PSO with 4 robots
(20 particles x 30 iterations x 2 evaluations / 4 robots = 300 per robot).

Every evaluation is one settling step (zero speed, a new evaluation id: the world re-poses
the robot) and `evaluation_steps` scored steps, fitness Eq. 1-3 (scored as PSO's, so
`./swarm bag rescore` checks it). Randomness: the generator the lab hands the learner, also
for CMA-ES's samples (its `randn` option); numpy's global state is never touched.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import cma
import numpy as np

from robot_agent.core.controller import CONTROLS, braitenberg
from robot_agent.core.fitness import FitnessAccumulator
from robot_agent.core.learner import (
    AgentContext,
    EvaluationResult,
    LearnerSpec,
    Scoring,
    StepOutput,
    final_tests,
)
from swarm_common.config import ConfigError, check_ranges, setting

__all__ = ["SPEC", "CmaEsLearner", "CmaEsSettings"]

WEIGHTS = 20


@dataclass(frozen=True)
class CmaEsSettings:
    """CMA-ES's settings; the defaults give the paper's PSO budget per robot (4 robots)."""

    generations: int = setting(23, "CMA-ES iterations", low=1, high=100_000)
    population: int = setting(
        12, "candidates per generation (lambda; cma's default for 20 weights)", low=2, high=10_000)
    sigma0: float = setting(
        5.0, "initial step size, in weight units", low=0.0, high=1e6, low_open=True)
    init_range: float = setting(
        20.0, "the initial mean is uniform in [-r, r] (as PSO's positions)", low=0.0, high=1e6)
    control: Literal["cc", "cd", "dd"] = setting("cc", "the Braitenberg discretisation")
    final_evaluations: int = setting(40, "tests of the incumbent at the end", low=0, high=10**6)

    def __post_init__(self) -> None:
        check_ranges(self)
        name = type(self).__name__
        if self.control not in CONTROLS:
            raise ConfigError(f"{name}.control = {self.control!r}: expected one of "
                              f"{', '.join(CONTROLS)}")


class CmaEsLearner:
    """One robot's CMA-ES, step by step (the `robot_agent.core.learner.Learner` protocol)."""

    def __init__(self, settings: CmaEsSettings, rng: np.random.Generator,
                 evaluation_steps: int) -> None:
        self.settings, self.rng, self.evaluation_steps = settings, rng, evaluation_steps
        x0 = rng.uniform(-settings.init_range, settings.init_range, WEIGHTS)
        self.es = cma.CMAEvolutionStrategy(x0, settings.sigma0, {
            "popsize": settings.population, "seed": np.nan, "verbose": -9,
            "verb_log": 0, "verb_disp": 0, "tolfun": 0, "tolx": 0, "tolfunhist": 0,
            "tolstagnation": 10**9, "tolflatfitness": 10**9,
            "randn": lambda lam, n: rng.standard_normal((lam, n))})
        self.incumbent = x0.copy()
        self.incumbent_fitness: list[float] = []  # every evaluation of the incumbent
        self.generation = 0
        self.queue: list[tuple[str, int, np.ndarray]] = []  # (kind, index, weights) to run
        self.candidates: list[np.ndarray] = []
        self.scores: list[float] = []
        self.finals_left = settings.final_evaluations
        self.fitness = FitnessAccumulator()
        self.current: tuple[str, int, np.ndarray] | None = None
        self.step_in_evaluation = -1  # -1: the settling step comes next
        self.evaluation = 0
        self.start_step = 0
        self.done = False
        self._plan_generation()

    @property
    def total_evaluations(self) -> int:
        s = self.settings
        return s.generations * (s.population + 1) + s.final_evaluations

    def _plan_generation(self) -> None:
        self.candidates = [np.asarray(x, dtype=np.float64) for x in self.es.ask()]
        self.scores = []
        self.queue = [("candidate", k, x) for k, x in enumerate(self.candidates)]
        self.queue.append(("reevaluation", -1, self.incumbent.copy()))

    def _next(self) -> tuple[str, int, np.ndarray] | None:
        if not self.queue:
            if self.generation < self.settings.generations:
                self.es.tell(self.candidates, [-f for f in self.scores])  # cma minimises
                self.generation += 1
            if self.generation < self.settings.generations:
                self._plan_generation()
            elif self.finals_left > 0:
                self.finals_left -= 1
                return ("final", -1, self.incumbent.copy())
            else:
                return None
        return self.queue.pop(0)

    def on_scan(self, step: int, proximity: np.ndarray) -> StepOutput:
        if self.done:
            return StepOutput(0.0, 0.0, self.evaluation)
        if self.step_in_evaluation == -1:  # settling step: a new evaluation id, zero speed
            self.current = self._next()
            if self.current is None:
                self.done = True
                return StepOutput(0.0, 0.0, self.evaluation)
            self.evaluation += 1
            self.step_in_evaluation = 0
            self.start_step = step + 1
            self.fitness.reset()
            return StepOutput(0.0, 0.0, self.evaluation)
        assert self.current is not None
        kind, index, weights = self.current
        wheels = braitenberg(weights, proximity, self.settings.control)
        wheels = wheels.astype(np.float32).astype(np.float64)  # as WheelSpeeds carries it
        self.fitness.add(proximity, wheels)
        out = StepOutput(float(wheels[0]), float(wheels[1]), self.evaluation)
        self.step_in_evaluation += 1
        if self.step_in_evaluation >= self.evaluation_steps:
            f, f_v, f_i = (float(x) for x in self.fitness.result())
            self._record(kind, weights, f)
            out.finished.append(EvaluationResult(
                kind, self.generation, index, self.evaluation, f, f_v, f_i,
                int(self.fitness.steps), self.start_step, step, weights.copy()))
            self.step_in_evaluation = -1
        return out

    def _record(self, kind: str, weights: np.ndarray, f: float) -> None:
        if kind == "candidate":
            self.scores.append(f)
            incumbent = float(np.mean(self.incumbent_fitness)) if self.incumbent_fitness \
                else -np.inf
            if f > incumbent:
                self.incumbent, self.incumbent_fitness = weights.copy(), [f]
        elif kind == "reevaluation":
            self.incumbent_fitness.append(f)


def _build(context: AgentContext, settings: CmaEsSettings) -> CmaEsLearner:
    return CmaEsLearner(settings, context.rng, context.evaluation_steps)


SPEC = LearnerSpec(
    name="cma-es",
    summary="CMA-ES (the cma package) of the 20 Braitenberg weights on each robot, with "
            "re-evaluation of the incumbent under noise (example plug-in)",
    settings=CmaEsSettings, build=_build,
    scoring=Scoring(final=final_tests("each robot's incumbent"), curve="mean",
                    rescore="evaluation", learning_kinds=("candidate", "reevaluation")))
