"""Any installed learner on the batch engine: many independent instances against one engine.

A learner plug-in (`robot_agent.core.learner`) that brings no batched form of its own runs
here as it runs over ROS, step by step and one instance per robot, against a `BatchWorld` of
`runs` arenas: each step the engine's scans go to every learner, the commands come back, a
new evaluation id re-poses that robot at random first (as the world node does), and what a
`Sharing` learner shares is delivered to the other learners of its arena before the next step
(as the lockstep world waits for the agents' messages). A learner that is done stands still;
an arena is done when all its learners are.

Slower than a batched form (a Python call per robot and step), the same schedule and numbers
as the on-board learner: with one arena and one robot it makes the same world calls as
`q_batch.run_q_batch` (a test checks the two agree).

Seeds: run r's learner of robot i draws from ``generator(seed + r, "agent.<name>", i)``, the
stream of robot i's agent in a ROS run with ``--seed seed + r``; the engine from
``world_seed``.

`BatchJob` is what the leaderboard asks of a learner on the batch engine, and `BatchedRuns`
what it gets back, from the learner's batched form (`LearnerSpec.batched`) or, without one,
from `run_generic` here. `summarise` turns every Evaluation of a batch of runs into a
`BatchedRuns`, with the learner's own kind of curve (`Scoring.curve`): "mean", the mean
fitness of the learning evaluations against evaluation time per robot; "shared-best", the
best value shared so far after each iteration (PSO's swarm best, Fig. 3).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from robot_agent.core.learner import (
    AgentContext,
    BatchedRuns,
    BatchJob,
    EvaluationResult,
    FinalPerformance,
    LearnerSpec,
    SharedBest,
    Sharing,
)
from sim_server.world.batch import BatchWorld
from sim_server.world.config import WorldConfig
from swarm_common.paper import EVALUATION_STEPS
from swarm_common.rng import generator
from swarm_common.series import moving_mean

__all__ = ["BatchJob", "BatchedRuns", "GenericResult", "run_generic", "run_learner",
           "summarise"]


@dataclass(frozen=True)
class GenericResult:
    """Every Evaluation of every run and robot, and each run's final performance."""

    evaluations: list[list[list[EvaluationResult]]]  # [run][robot] in order
    finals: list[FinalPerformance]  # per run, as the learner defines it
    steps: int  # engine steps taken
    shared: list[list[SharedBest]] = field(default_factory=list)  # [run]: what was shared

    def final_values(self) -> np.ndarray:
        """One value per run: the mean of its final performance's values (NaN if none)."""
        return np.array([float(np.mean(f.values)) if f.values else np.nan for f in self.finals])


def run_learner(spec: LearnerSpec, settings: object, config: WorldConfig, runs: int,
                seed: int, world_seed: int, *, evaluation_steps: int = EVALUATION_STEPS,
                rngs: Callable[[int, int], np.random.Generator] | None = None,
                max_steps: int | None = None) -> GenericResult:
    """`runs` independent runs of `spec`'s learner on `config.robots` robots each.

    `rngs(run, robot)` overrides the learners' generators (tests); `max_steps` bounds the
    engine steps (a learner that never finishes).
    """
    robots = config.robots
    world = BatchWorld(config, runs, world_seed)
    learners = []
    for r in range(runs):
        row = []
        for i in range(robots):
            rng = rngs(r, i) if rngs else generator(seed + r, f"agent.{spec.name}", i)
            row.append(spec.build(AgentContext(i, robots, seed + r, evaluation_steps, rng),
                                  settings))
        learners.append(row)
    evaluations: list[list[list[EvaluationResult]]] = [[[] for _ in range(robots)]
                                                       for _ in range(runs)]
    shared_of: list[list[SharedBest]] = [[] for _ in range(runs)]
    # Which learners share (a Protocol check is slow: once, not per step).
    sharing = [[a if isinstance(a, Sharing) else None for a in row] for row in learners]
    last_id = np.zeros((runs, robots), dtype=np.int64)
    wheels = np.zeros((runs, robots, 2))
    repose = np.zeros((runs, robots), dtype=bool)
    scans = np.empty((runs, robots, 9))
    step = 0
    while not all(a.done for row in learners for a in row):
        if max_steps is not None and step >= max_steps:
            break
        world.proximity(out=scans)
        repose[:] = False
        for r, row in enumerate(learners):
            shared = []
            for i, agent in enumerate(row):
                if agent.done:
                    wheels[r, i] = 0.0
                    continue
                shares = sharing[r][i]
                if shares is not None and shares.missing_bests():
                    # Every best is delivered before the next scan, so this means a learner
                    # waits for a channel nobody owns: it goes on, as the node does.
                    shares.proceed_without_missing()
                out = agent.on_scan(step, scans[r, i].copy())
                wheels[r, i] = (out.left, out.right)
                evaluations[r][i] += out.finished
                shared += [(i, s) for s in out.share]
                shared_of[r] += out.share
                if out.evaluation != last_id[r, i]:
                    last_id[r, i] = out.evaluation
                    repose[r, i] = not agent.done
            for owner, best in shared:  # heard before the next scan, as in lockstep
                for i, hearer in enumerate(sharing[r]):
                    if i != owner and hearer is not None:
                        hearer.receive_best(best)
        if all(a.done for row in learners for a in row):
            break
        if repose.any():
            world.randomise_poses(repose)
        world.step(wheels)
        step += 1
    world.close()
    expected = [[int(a.total_evaluations) for a in row] for row in learners]
    finals = [spec.scoring.final(evaluations[r], settings, expected[r]) for r in range(runs)]
    return GenericResult(evaluations, finals, step, shared_of)


def _mean_curve(spec: LearnerSpec, result: GenericResult, t_e: float,
                window: int) -> tuple[np.ndarray, np.ndarray]:
    learning = set(spec.scoring.learning_kinds)
    per_run_robot = [[e.fitness for e in evs if not learning or e.kind in learning]
                     for run in result.evaluations for evs in run]
    n = min((len(v) for v in per_run_robot), default=0)
    if not n:
        return np.zeros(0), np.zeros(0)
    y = moving_mean(np.mean([v[:n] for v in per_run_robot], axis=0), window)
    return np.arange(1, n + 1) * t_e, y


def _shared_best_curve(spec: LearnerSpec, result: GenericResult,
                       t_e: float) -> tuple[np.ndarray, np.ndarray]:
    learning = set(spec.scoring.learning_kinds)
    xs, ys = [], []
    for run, bests in zip(result.evaluations, result.shared, strict=True):
        per_iteration: dict[int, dict[int, float]] = {}
        for b in bests:
            per_iteration.setdefault(b.iteration, {})[b.particle] = b.fitness
        latest: dict[int, float] = {}
        x, y = [], []
        for it in sorted(per_iteration):
            latest.update(per_iteration[it])  # a channel not heard of keeps its last best
            done = [sum(1 for e in evs if (not learning or e.kind in learning)
                        and e.iteration <= it) for evs in run]
            x.append(t_e * float(np.mean(done)))  # evaluation time per robot (Eq. 8)
            y.append(max(latest.values()))
        xs.append(x)
        ys.append(y)
    n = min((len(x) for x in xs), default=0)
    if not n:
        return np.zeros(0), np.zeros(0)
    return (np.mean([x[:n] for x in xs], axis=0), np.mean([y[:n] for y in ys], axis=0))


def summarise(spec: LearnerSpec, result: GenericResult, evaluation_steps: int, how: str, *,
              period: float | None = None, window: int = 20) -> BatchedRuns:
    """`BatchedRuns` of every Evaluation of a batch of runs (the generic driver's, or a batched
    form's in the same layout): final values as the learner defines them, its own kind of
    curve ("mean": a `window`-point moving mean of the learning evaluations' fitness;
    "shared-best": the best shared value after each iteration, from `result.shared`), and
    the budget, the evaluations of the busiest robot. Time: `evaluation_steps` x `period`
    (default: the default world's control period) per evaluation."""
    t_e = evaluation_steps * (WorldConfig().control_period if period is None else period)
    if spec.scoring.curve == "shared-best" and result.shared and any(result.shared):
        t, y = _shared_best_curve(spec, result, t_e)
    else:
        t, y = _mean_curve(spec, result, t_e, window)
    evaluations = max((len(evs) for run in result.evaluations for evs in run), default=0)
    return BatchedRuns(result.final_values(), t, y, evaluations * t_e, how)


def run_generic(job: BatchJob, *, max_steps: int | None = None) -> BatchedRuns:
    """The job through the generic driver: `run_learner` with the job's seeds, summarised."""
    res = run_learner(job.spec, job.settings, job.world, job.run_count, job.seed,
                      job.world_seed, evaluation_steps=job.evaluation_steps,
                      max_steps=max_steps)
    return summarise(job.spec, res, job.evaluation_steps, "generic driver")

