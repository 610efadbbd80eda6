"""One robot's share of the distributed noise-resistant PSO, step by step (pure; no ROS).

The agent owns the particles `pso.particle_block(robot, robots, P)` and drives them, one
evaluation after the other, as the paper's Fig. 2: each iteration, for each owned particle,
evaluate its new position (a "candidate"), re-evaluate its personal best, then share the
personal best. Moves use the neighbours' bests from the end of the previous iteration
(synchronous PSO, see `pso`), so the agent moves all its particles when an iteration starts.

An evaluation is one settling step (zero speed, a new evaluation id, which asks the world to
randomise the pose; the scan it answers was taken at the old pose, so it is not scored)
followed by `evaluation_steps` scored steps. Every robot runs ceil(P / N) rounds per
iteration; a robot with fewer particles stands still through its missing rounds ("idle"), so
all robots reach an iteration's end at the same step and nobody waits in simulated time.
After the last iteration every agent tests the swarm's best with `final_evaluations`.

An evaluation interrupted (`interrupt`: the robot missed scans while it was frozen or cut
off, parked and re-posed by the world) is discarded and run again under a new id.

The node feeds `on_scan` and `receive_best` (which refuses a malformed best); at an
iteration boundary `missing_bests()` says which neighbours' bests it still needs (the node
waits for them, bounded, then calls `proceed_without_missing`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from robot_agent.core import pso
from robot_agent.core.controller import (
    CONTROLS,
    Control,
    braitenberg,
    kernel_control,
    warm_up,
)
from robot_agent.core.fitness import FitnessAccumulator
from robot_agent.core.fitness import warm_up as warm_up_fitness
from robot_agent.core.learner import (
    AgentContext,
    EvaluationResult,
    LearnerSpec,
    Scoring,
    SharedBest,
    StepOutput,
    best_limits,
    best_problem,
    final_tests,
)
from swarm_common.config import ConfigError, check_ranges, setting
from swarm_common.paper import EVALUATION_STEPS

__all__ = ["SPEC", "PsoAgent", "PsoSettings", "Task"]

Kind = Literal["candidate", "reevaluation", "final", "idle"]


@dataclass(frozen=True)
class Task:
    """One evaluation slot of the schedule."""

    kind: Kind
    iteration: int
    particle: int  # -1 for idle and final


@dataclass(frozen=True)
class PsoSettings(pso.PsoParams):
    """The PSO learner's settings: the swarm's (Table I) and the on-board schedule's."""

    control: Control = setting("cc", "the Braitenberg discretisation (CC, CD, DD; Section IV-A)")
    final_evaluations: int = setting(
        40, "tests of the swarm's best at the end, on every robot", low=0, high=10**6)

    def __post_init__(self) -> None:
        check_ranges(self)
        super().__post_init__()
        if self.control not in CONTROLS:
            raise ConfigError(f"{type(self).__name__}.control = {self.control!r}: expected "
                              f"one of {', '.join(CONTROLS)}")


class PsoAgent:
    """The PSO schedule of robot `robot` of `robots`."""

    def __init__(self, robot: int, robots: int, params: pso.PsoParams, control: Control,
                 rng: np.random.Generator, evaluation_steps: int = EVALUATION_STEPS,
                 final_evaluations: int = 40) -> None:
        self.robot, self.robots, self.params, self.control = robot, robots, params, control
        kernel_control(control)  # a bad discretisation: one clear error, now
        warm_up()  # the compiled controller: the first command must not wait for it
        warm_up_fitness()  # nor its first fitness term
        self.rng = rng
        self.evaluation_steps = evaluation_steps
        self.final_evaluations = final_evaluations
        self.block = pso.particle_block(robot, robots, params.particles)
        self.rounds = math.ceil(params.particles / robots)
        self.state = pso.init(rng, params)
        self.ring = sorted({n for p in self.block for n in pso.ring_neighbours(p, params.particles)}
                           - set(self.block))
        # Bests received from other robots: particle -> iteration -> (position, fitness, count).
        self.received: dict[int, dict[int, tuple[np.ndarray, float, int]]] = {}
        self.fitness = FitnessAccumulator()
        self.tasks = self._schedule()
        self.task_index = 0
        self.step_in_task = -1  # -1: the settling step comes next
        self.evaluation = 0  # the id of the evaluation under way (0: none yet)
        self.start_step = 0
        self._gave_up_at = -1  # task index at which missing bests were given up on
        self._rerun = False  # the task under way was interrupted: run again, not moved again
        self.interrupted = 0  # evaluations discarded (interrupted) and run again
        self.best_position: np.ndarray | None = None
        self.done = False
        self._zero = (0.0, 0.0)

    # --- schedule ---------------------------------------------------------------------------
    def _schedule(self) -> list[Task]:
        tasks: list[Task] = []
        owned = list(self.block)
        for it in range(self.params.iterations):
            for r in range(self.rounds):
                if r < len(owned):
                    tasks.append(Task("candidate", it, owned[r]))
                    tasks += [Task("reevaluation", it, owned[r])] * self.params.reevaluations
                else:
                    tasks += [Task("idle", it, -1)] * (1 + self.params.reevaluations)
        tasks += [Task("final", self.params.iterations, -1)] * self.final_evaluations
        return tasks

    @property
    def total_evaluations(self) -> int:
        """Evaluations this agent reports (idle slots are not evaluations)."""
        return sum(t.kind != "idle" for t in self.tasks)

    # --- neighbours (the learner.Sharing protocol) ------------------------------------------
    def owned_channels(self) -> Sequence[int]:
        return self.block

    def heard_channels(self) -> Sequence[int]:
        return [j for j in range(self.params.particles) if j not in self.block]

    def best_limits(self) -> dict[str, int]:
        """The bounds a best of this swarm keeps (`learner.best_problem`'s keywords): its
        dimension, the last iteration, the most evaluations a personal best can average."""
        return best_limits(self.params)  # type: ignore[no-any-return]

    def receive_best(self, best: SharedBest) -> None:
        """A personal best shared by another robot (ignored if it is one of ours); raises
        ValueError, taking nothing, for a malformed one (`learner.best_problem`)."""
        if type(best) is SharedBest and best.particle in self.block:
            return
        problem = best_problem(best, range(self.params.particles), **self.best_limits())
        if problem:
            raise ValueError(f"a malformed best: {problem}")
        self.received.setdefault(best.particle, {})[best.iteration] = (
            np.asarray(best.position, dtype=np.float64), float(best.fitness), best.evaluations)

    def missing_bests(self) -> list[int]:
        """Particles whose best of the needed iteration is not in yet (empty: go on)."""
        task = self.tasks[self.task_index] if not self.done else None
        if task is None or self.step_in_task != -1:
            return []
        first_of_iteration = self.task_index == 0 or self.tasks[self.task_index - 1].iteration \
            != task.iteration
        if not first_of_iteration or task.iteration == 0 or self._gave_up_at == self.task_index:
            return []
        need = self.ring if task.kind != "final" else [
            p for p in range(self.params.particles) if p not in self.block]
        return [p for p in need if task.iteration - 1 not in self.received.get(p, {})]

    def proceed_without_missing(self) -> None:
        """Go on with the last known bests of the particles still missing (a robot is gone)."""
        self._gave_up_at = self.task_index

    def _take_snapshot(self, iteration: int) -> None:
        """Write the others' bests of `iteration` (or the latest known) into the state."""
        for p, by_iteration in self.received.items():
            known = [i for i in by_iteration if i <= iteration]
            if not known:
                continue
            position, fitness, count = by_iteration[max(known)]
            self.state.best_positions[p] = position
            self.state.best_fitness[p] = fitness
            self.state.best_count[p] = count
            for old in [i for i in by_iteration if i < max(known)]:
                del by_iteration[old]

    def _begin_iteration(self, task: Task) -> None:
        self._take_snapshot(task.iteration - 1)
        if task.kind == "final":
            position, _ = pso.swarm_best(self.state)
            self.best_position = position.copy()
        elif task.iteration > 0:
            nb = pso.neighbourhood_best(self.state.best_positions, self.state.best_fitness)
            mask = pso.particle_mask(self.block, self.params.particles)
            pso.move(self.rng, self.state, self.params, nb, mask)

    # --- stepping ---------------------------------------------------------------------------
    def _weights(self, task: Task) -> np.ndarray:
        if task.kind == "candidate":
            return self.state.positions[task.particle]
        if task.kind == "reevaluation":
            return self.state.best_positions[task.particle]
        assert self.best_position is not None
        return self.best_position

    def on_scan(self, step: int, proximity: np.ndarray) -> StepOutput:
        """The command answering scan `step`, and what finished with it."""
        if self.done:
            return StepOutput(0.0, 0.0, self.evaluation)
        task = self.tasks[self.task_index]
        if self.step_in_task == -1:  # settling step of a new evaluation
            if self._rerun:  # run again: the iteration has begun (moved) already
                self._rerun = False
            elif self.task_index == 0 or \
                    self.tasks[self.task_index - 1].iteration != task.iteration:
                self._begin_iteration(task)
            self.step_in_task = 0
            self.fitness.reset()
            self.start_step = step + 1
            if task.kind != "idle":
                self.evaluation += 1
            return StepOutput(0.0, 0.0, self.evaluation)
        if task.kind == "idle":
            left, right = self._zero
        else:
            # Score the command as it is sent and applied: WheelSpeeds carries float32.
            wheels = braitenberg(self._weights(task), proximity, self.control)
            wheels = wheels.astype(np.float32).astype(np.float64)
            left, right = wheels.tolist()
            self.fitness.add(proximity, wheels)
        self.step_in_task += 1
        out = StepOutput(left, right, self.evaluation)
        if self.step_in_task >= self.evaluation_steps:
            self._finish(task, step, out)
        return out

    def interrupt(self, step: int) -> None:
        """The robot missed the scans before `step` (frozen or cut off; the world parked and
        re-posed it): an evaluation under way is discarded and run again from its settling
        step, with a fresh evaluation id (so the world re-poses the robot), `step` its
        settling scan. Nothing is recorded of it; an idle slot or a settling step that comes
        next is not affected."""
        if self.done or self.step_in_task < 0 or self.tasks[self.task_index].kind == "idle":
            return
        self.step_in_task = -1
        self._rerun = True
        self.interrupted += 1

    def _finish(self, task: Task, step: int, out: StepOutput) -> None:
        if task.kind != "idle":
            f, f_v, f_i = (float(x) for x in self.fitness.result())
            position = self._weights(task).copy()
            mask = pso.particle_mask([task.particle], self.params.particles) \
                if task.particle >= 0 else None
            if task.kind == "candidate":
                pso.record_candidate(self.state, self.params, f, mask)
            elif task.kind == "reevaluation":
                pso.record_reevaluation(self.state, self.params, f, mask)
            out.finished.append(EvaluationResult(
                task.kind, task.iteration, task.particle, self.evaluation, f, f_v, f_i,
                int(self.fitness.steps), self.start_step, step, position))
            last_of_particle = (self.task_index + 1 >= len(self.tasks)
                                or self.tasks[self.task_index + 1].particle != task.particle
                                or self.tasks[self.task_index + 1].iteration != task.iteration)
            if task.kind in ("candidate", "reevaluation") and last_of_particle:
                p = task.particle
                out.share.append(SharedBest(
                    p, task.iteration, self.state.best_positions[p].copy(),
                    float(self.state.best_fitness[p]), int(self.state.best_count[p])))
        self.task_index += 1
        self.step_in_task = -1
        if self.task_index >= len(self.tasks):
            self.done = True

    # --- checkpoint (robot_agent.core.checkpoint: save_checkpoint, load_checkpoint, restore) -
    # The safe point is an iteration boundary: see the checkpoint module's docstring.
    def at_safe_point(self) -> bool:
        """Whether a checkpoint may be taken: the first evaluation of an iteration (or of the
        finals) comes next, and nothing of it has begun (not even its move)."""
        if self.done or self.step_in_task != -1 or self._rerun:
            return False
        i = self.task_index
        return i == 0 or self.tasks[i - 1].iteration != self.tasks[i].iteration

    def safe_point_label(self) -> dict[str, int]:
        """{"iteration": t}, the iteration that starts next (t = params.iterations: the finals)."""
        if not self.at_safe_point():
            raise ValueError("PsoAgent is not at an iteration boundary (at_safe_point() is "
                             "false): no safe point label")
        return {"iteration": self.tasks[self.task_index].iteration}

    def last_reported(self) -> int:
        """The id of the last Evaluation reported (the counter: idle slots have none)."""
        return self.evaluation

    def checkpoint_settings(self) -> dict[str, object]:
        """What the agent was built from (its generator aside); a checkpoint restores only
        into an agent built the same."""
        return {"algorithm": "pso", "robot": self.robot, "robots": self.robots,
                "params": self.params, "control": self.control,
                "evaluation_steps": self.evaluation_steps,
                "final_evaluations": self.final_evaluations}

    def checkpoint_state(
        self,
    ) -> tuple[dict[str, int], dict[str, np.ndarray], dict[str, np.ndarray]]:
        """(scalars, arrays, lists): the schedule position, the swarm state (every `PsoState`
        array) and the received bests (one row per particle and iteration, in arrival order)
        and `best_position` (0 or 1 rows). Copies."""
        scalars = {"task_index": self.task_index, "evaluation": self.evaluation,
                   "gave_up_at": self._gave_up_at, "start_step": self.start_step,
                   "interrupted": self.interrupted}  # ids skipped: reruns take new ones
        arrays = {name: np.array(value) for name, value in vars(self.state).items()}
        rows = [(p, i, *best) for p, by_iteration in self.received.items()
                for i, best in by_iteration.items()]
        d = self.params.dimensions
        best = [] if self.best_position is None else [self.best_position]
        lists = {
            "received_particle": np.array([r[0] for r in rows], dtype=np.int64),
            "received_iteration": np.array([r[1] for r in rows], dtype=np.int64),
            "received_position": np.array([r[2] for r in rows], dtype=np.float64).reshape(-1, d),
            "received_fitness": np.array([r[3] for r in rows], dtype=np.float64),
            "received_count": np.array([r[4] for r in rows], dtype=np.int64),
            "best_position": np.array(best, dtype=np.float64).reshape(-1, d),
        }
        return scalars, arrays, lists

    def restore_state(self, label: dict[str, int], scalars: dict[str, int],
                      arrays: dict[str, np.ndarray], lists: dict[str, np.ndarray]) -> None:
        """Take over a `checkpoint_state` (layout already checked by `checkpoint.restore`);
        raises ValueError, changing nothing, if it is not a safe point of this schedule."""
        i = int(scalars["task_index"])
        if not 0 <= i < len(self.tasks) or (
                i > 0 and self.tasks[i - 1].iteration == self.tasks[i].iteration):
            raise ValueError(f"task_index = {i}: expected the first task of an iteration of "
                             f"this schedule ({len(self.tasks)} tasks)")
        if label != {"iteration": self.tasks[i].iteration}:
            raise ValueError(f"label {label} does not match task_index = {i} "
                             f"(iteration {self.tasks[i].iteration})")
        particles = lists["received_particle"]
        rows = len(particles)
        names = ("received_particle", "received_iteration", "received_position",
                 "received_fitness", "received_count")
        if any(len(lists[n]) != rows for n in names) or len(lists["best_position"]) > 1:
            raise ValueError(f"received bests of unequal lengths {[len(lists[n]) for n in names]}"
                             f" or {len(lists['best_position'])} best positions (expected <= 1)")
        if any(p in self.block or not 0 <= p < self.params.particles for p in particles.tolist()):
            raise ValueError(f"received bests of particles {sorted(set(particles.tolist()))}: "
                             f"expected particles outside this robot's {list(self.block)}")
        for name, value in arrays.items():
            np.copyto(getattr(self.state, name), value)
        self.received = {}
        for p, it, position, fitness, count in zip(
                particles.tolist(), lists["received_iteration"].tolist(),
                lists["received_position"], lists["received_fitness"].tolist(),
                lists["received_count"].tolist(), strict=True):
            self.received.setdefault(p, {})[it] = (position.copy(), fitness, count)
        self.task_index, self.evaluation = i, int(scalars["evaluation"])
        self._gave_up_at, self.start_step = int(scalars["gave_up_at"]), int(scalars["start_step"])
        self.interrupted = int(scalars["interrupted"])
        best = lists["best_position"]
        self.best_position = best[0].copy() if len(best) else None
        self.step_in_task, self.done, self._rerun = -1, False, False
        self.fitness.reset()


def _build(context: AgentContext, settings: PsoSettings) -> PsoAgent:
    return PsoAgent(context.robot, context.robots, settings, settings.control, context.rng,
                    context.evaluation_steps, settings.final_evaluations)


SPEC = LearnerSpec(
    name="pso",
    summary="distributed noise-resistant PSO of the 20 Braitenberg weights (the paper's "
            "Section III; ring neighbourhood, personal bests shared over ROS)",
    settings=PsoSettings, build=_build,
    scoring=Scoring(final=final_tests("the swarm's best on each robot"), curve="shared-best",
                    rescore="evaluation", learning_kinds=("candidate", "reevaluation")),
    channels=lambda s: int(s.particles),
    batched="swarm_batch.forms:table4_pso")  # Table IV's CC row (the batch engine)
