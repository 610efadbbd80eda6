"""Noise-resistant PSO runs batched on the batch engine: many runs, their evaluations at once.

A run is exactly `pso.run` (the core's protocol: iteration 0 evaluates the initial positions,
every iteration one candidate round then `reevaluations` re-evaluation rounds of the personal
bests, moves from the previous iteration's bests), with an ``evaluate`` that plays every
evaluation of a round of every run in parallel arenas of one `BatchWorld`:

- 1 robot: arena (run, p) holds the robot evaluating particle p (worlds = runs x P).
- N robots (distributed PSO): robot r owns the block `pso.particle_block(r, N, P)` and in
  round j evaluates its block's j-th particle, together with the other robots' j-th particles
  in the same arena, as the agents of `pso_agent` do; arena (run, j) is round j
  (worlds = runs x ceil(P / N)). A robot whose block has no j-th particle stands still.
- 1 learning robot + k avoiding robots (the control experiment of Fig. 6): the single-robot
  layout, with k more robots in every arena running a fixed, previously optimised
  controller (`AVOIDER`); only the learner's fitness counts.

Every evaluation is, as in `pso_agent`, a settling step (every robot of the arena gets a
fresh random pose, zero speed) and `evaluation_steps` scored steps; the fitness is Eq. 1-3
over the scans and the commands answering them (`FitnessAccumulator`).

Why parallel arenas give the paper's sequential algorithm (Fig. 2):
- Synchronous PSO: every move of iteration t uses only the personal bests as they stood at
  the end of iteration t - 1 (the core snapshots them before moving), and a particle's own
  best changes only through its own evaluations. So no evaluation of an iteration can
  influence another of the same iteration, and their order (sequential on one robot, or in
  rounds on N robots) does not change the swarm: evaluating them all at once is the same
  computation.
- No memory in an arena: every evaluation starts by randomising the pose of every robot in
  the arena (the paper: "at the beginning of each evaluation, the robots' pose is
  randomized"), so what an arena did before (the previous evaluation in sequence, or nothing
  in a fresh parallel arena) leaves no trace in the next evaluation: the only thing carried
  over is the world's random stream, which is a different but equally distributed draw.
- Other robots: in a distributed N-robot run the robots that share the arena during round j
  are the other robots evaluating their own j-th particles (candidates in the candidate slot,
  their personal bests in the re-evaluation slot), exactly as in the distributed algorithm,
  where all robots run their round j at the same time. The parallel arena (run, j) holds
  precisely those robots with precisely those controllers.
- Final performance: every robot tests the swarm's best 40 times (one after the other, in
  the same arena with the other robots doing the same); each of those 40 slots starts from
  fresh poses, so 40 parallel arenas per run with all robots running the best are the same
  experiment. Every robot's final evaluation counts (4 x 40 per 4-robot run).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numba
import numpy as np

from robot_agent.core import pso
from robot_agent.core.controller import (
    WEIGHTS,
    Control,
    braitenberg,
    kernel_control,
    wheel_speed,
)
from robot_agent.core.fitness import (
    FitnessAccumulator,
    forward_speed_term,
    proximity_term,
    speed_term,
)
from sim_server.world.batch import BatchWorld
from sim_server.world.config import WorldConfig
from swarm_batch import stacked
from swarm_batch.stacked import StackedWorlds
from swarm_common import jitcache
from swarm_common.paper import EVALUATION_STEPS

jitcache.install()  # its cached kernels go stale with every project file it imports

__all__ = [
    "AVOIDER",
    "EVALUATION_STEPS",
    "FINAL_EVALUATIONS",
    "Progress",
    "PsoBatchResult",
    "RewardSpeeds",
    "check_reward_speeds",
    "evaluate_arenas",
    "pso_steps",
    "round_layout",
    "run_pso_batch",
]

Progress = Callable[[int], None]  # told the number of control steps just stepped
# Where the fitness's (the reward's) speed term |v_l + v_r| / 2 comes from: the commanded
# wheel speeds (the paper's, the agents') or the robot's realised motion over the step
# ("encoder": `BatchWorld.realised_speed`; an ablation reading, batch engine only).
RewardSpeeds = Literal["command", "encoder"]


def check_reward_speeds(value: object) -> None:
    if value not in ("command", "encoder"):
        raise ValueError(f"reward_speeds = {value!r}: expected 'command' or 'encoder'")

_CHUNK = 25  # control steps per compiled call of an evaluation (and per progress report)
FINAL_EVALUATIONS = 40

# The avoiders of the 1-learning + 3-avoiding control experiment (Fig. 6): "a previously
# optimised controller". This is the swarm best of one single-robot CC PSO run with the
# paper's parameters on the batch engine (`run_pso_batch(WorldConfig(robots=1), "cc", runs=1,
# rng generator(2024, "repro.avoider"), world seeds 2024 / 2025), rounded to 0.1: its final
# performance was 0.86 alone (40 evaluations; 0.86 over 200 more), and 0.73 per robot with 4
# robots in the arena all running it (200 arenas). A fixed controller keeps the row
# independent of the other rows (it can run alone, in any order, and gives the same numbers).
# Layout as Eq. 4: left bias, 9 left sensor weights, right bias, 9 right sensor weights.
AVOIDER = np.array([
    48.0, 9.3, 5.1, 31.4, 31.4, 8.4, 21.3, 29.2, -53.0, 40.8,
    1.0, 13.6, -9.0, -12.1, -67.9, 31.5, -34.7, -41.5, 44.6, 51.0,
])
AVOIDER.flags.writeable = False


def round_layout(particles: int, learners: int) -> np.ndarray:
    """(rounds, learners) int array: the particle robot r evaluates in round j, -1 if none.

    Robot r's particles are its `pso.particle_block` in order, one per round, as in
    `pso_agent`; rounds = ceil(particles / learners).
    """
    rounds = math.ceil(particles / learners)
    layout = np.full((rounds, learners), -1, dtype=np.int64)
    for r in range(learners):
        for j, p in enumerate(pso.particle_block(r, learners, particles)):
            layout[j, r] = p
    return layout


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _evaluate_steps(a: stacked.Arrays, k: stacked.Constants, weights: np.ndarray, levels: int,
                    binary: bool, idle: np.ndarray, steps: int, proximity: np.ndarray,
                    wheels: np.ndarray, sums: np.ndarray) -> None:
    """``steps`` scored control steps of every robot, in one compiled call: the scan
    (`stacked.read`), the controller's command (`controller.wheel_speed`; 0 for an idle
    robot), `FitnessAccumulator.add`'s sums (sums[0] += |v_l + v_r| / 2, or with odometry
    the realised |forward speed| after the step; sums[1] += i_max), the step (`stacked.step`
    with the t-th prepared slip uniforms)."""
    w = weights.reshape(-1, WEIGHTS)
    p = proximity.reshape(-1, proximity.shape[-1])
    cmd = wheels.reshape(-1, 2)
    forward = a.forward.reshape(-1)
    off = idle.shape[0] > 0
    for t in range(steps):
        stacked.read(a, k, proximity)
        for i in range(p.shape[0]):
            if off and idle[i]:
                cmd[i, 0] = 0.0
                cmd[i, 1] = 0.0
            else:
                cmd[i, 0] = wheel_speed(w, i, 0, p, i, levels, binary)
                cmd[i, 1] = wheel_speed(w, i, 1, p, i, levels, binary)
            if not k.odometry:
                sums[0, i] += speed_term(cmd[i, 0], cmd[i, 1])
            sums[1, i] += proximity_term(p[i])
        stacked.step(a, k, t, wheels)
        if k.odometry:
            for i in range(p.shape[0]):
                if not (off and idle[i]):  # as their commands: an idle slot's term is 0
                    sums[0, i] += forward_speed_term(forward[i])


class _Chunked:
    """Reports control steps to `progress` in chunks of 25 (a call per step would cost more
    than the step's arithmetic for small batches)."""

    def __init__(self, progress: Progress | None, every: int = 25) -> None:
        self.progress, self.every, self.pending = progress, every, 0

    def tick(self) -> None:
        self.pending += 1
        if self.progress is not None and self.pending == self.every:
            self.progress(self.pending)
            self.pending = 0

    def close(self) -> None:
        if self.progress is not None and self.pending:
            self.progress(self.pending)
            self.pending = 0


def _evaluate_stacked(world: StackedWorlds, weights: np.ndarray, control: Control,
                      idle: np.ndarray | None, steps: int,
                      progress: Progress | None) -> np.ndarray:
    """`evaluate_arenas` on the engine's stacked face (the same numbers): chunks of
    `_CHUNK` steps, each one compiled call, the random numbers drawn before each chunk (in
    the engine's order: one draw of many or many of few give the same stream)."""
    shape = (world.worlds, world.robots)
    world.randomise()
    world.prepare(1, 0)
    stacked.step(world.arrays, world.constants, 0, np.zeros((*shape, 2)))  # settling step
    if progress is not None:
        progress(1)
    sums = np.zeros((2, shape[0] * shape[1]))
    proximity = np.empty((*shape, 9))
    wheels = np.empty((*shape, 2))
    off = np.zeros(0, dtype=np.bool_) if idle is None else np.ascontiguousarray(idle).reshape(-1)
    w = np.ascontiguousarray(weights, dtype=np.float64)
    levels, binary = kernel_control(control)
    done = 0
    while done < steps:
        chunk = min(_CHUNK, steps - done)
        world.prepare(chunk, chunk)
        _evaluate_steps(world.arrays, world.constants, w, levels, binary, off, chunk,
                        proximity, wheels, sums)
        done += chunk
        if progress is not None:
            progress(chunk)
    with np.errstate(invalid="ignore", divide="ignore"):
        f_v = sums[0] / steps
        f_i = sums[1] / steps
    return (f_v * (1.0 - f_i)).reshape(shape)  # type: ignore[no-any-return]


def evaluate_arenas(
    world: BatchWorld | StackedWorlds,
    weights: np.ndarray,
    control: Control,
    active: np.ndarray | None = None,
    steps: int = EVALUATION_STEPS,
    progress: Progress | None = None,
    reward_speeds: RewardSpeeds = "command",
) -> np.ndarray:
    """One evaluation in every arena of `world` at once: fitness (worlds, robots), Eq. 1-3.

    ``weights`` (worlds, robots, 20) are the robots' Braitenberg controllers, ``active``
    (worlds, robots) bool which robots drive (the others stand still: an idle slot). The
    evaluation is the agents' one: a settling step (every robot re-posed at random, zero
    speed), then `steps` scored steps, each answering the scan with the controller's command.
    On a `StackedWorlds` (as `run_pso_batch` uses) the engine's steps and reads and the
    fitness sums are compiled calls (the same numbers as on its `BatchWorld`).
    ``reward_speeds`` "encoder": the speed term from the robots' realised motion (on a
    `StackedWorlds`, which must keep it: `StackedWorlds(..., odometry=True)`).
    """
    check_reward_speeds(reward_speeds)
    shape = (world.worlds, world.robots)
    if weights.shape != (*shape, WEIGHTS):
        raise ValueError(f"weights {weights.shape}: expected {(*shape, WEIGHTS)}")
    idle = None if active is None or bool(np.all(active)) else ~np.asarray(active, dtype=bool)
    if isinstance(world, StackedWorlds):
        if world.constants.odometry != (reward_speeds == "encoder"):
            raise ValueError(f"reward_speeds = {reward_speeds!r} on a StackedWorlds made with "
                             f"odometry = {world.constants.odometry}")
        return _evaluate_stacked(world, weights, control, idle, steps, progress)
    world.randomise_poses()
    world.step(np.zeros((*shape, 2)))  # the settling step: not scored
    if progress is not None:
        progress(1)
    fitness = FitnessAccumulator(shape)
    proximity = np.empty((*shape, 9))
    w = np.ascontiguousarray(weights, dtype=np.float64)
    steps_done = _Chunked(progress)
    for _ in range(steps):
        world.proximity(out=proximity)
        wheels = braitenberg(w, proximity, control)
        if idle is not None:
            wheels[idle] = 0.0
        if reward_speeds == "command":
            fitness.add(proximity, wheels)
            world.step(wheels)
        else:
            world.step(wheels)
            forward = world.realised_speed()
            if idle is not None:
                forward[idle] = 0.0  # as their commands: an idle slot's speed term is 0
            fitness.add(proximity, np.repeat(forward[..., None], 2, axis=-1))
        steps_done.tick()
    steps_done.close()
    return fitness.result()[0]


@dataclass
class PsoBatchResult:
    """What a batch of PSO runs gives (runs = leading dimension of every per-run array)."""

    final: np.ndarray  # (runs,) final performance: mean of every final evaluation of the run
    final_evaluations: np.ndarray  # (runs, final evaluations x learners)
    history: np.ndarray  # (iterations, runs) swarm-best fitness after each iteration
    best_position: np.ndarray  # (runs, 20) the swarm best that was tested
    evaluation_time: np.ndarray  # (iterations,) s of evaluation time summed over robots
    wall_clock_time: np.ndarray  # (iterations,) s of evaluation time per robot (Eq. 8)
    evaluations: np.ndarray  # (runs,) evaluations scored (all robots), learning + final
    robot_steps: int  # control steps x robots stepped by the engine (cost)


def run_pso_batch(
    config: WorldConfig,
    control: Control,
    runs: int,
    rng: np.random.Generator,
    world_seed: int,
    final_seed: int,
    *,
    params: pso.PsoParams | None = None,
    learners: int | None = None,
    avoider: np.ndarray | None = None,
    evaluation_steps: int = EVALUATION_STEPS,
    final_evaluations: int = FINAL_EVALUATIONS,
    progress: Progress | None = None,
    reward_speeds: RewardSpeeds = "command",
) -> PsoBatchResult:
    """`runs` independent PSO runs of `control` controllers in arenas of `config.robots` robots.

    ``learners`` robots per arena learn (default: all of them, the distributed algorithm);
    the other ``config.robots - learners`` run ``avoider`` (default `AVOIDER`) and are not
    scored. ``rng`` drives the PSO core (one generator for the whole batch, as `pso.run`
    with ``batch_shape=(runs,)``); ``world_seed`` and ``final_seed`` seed the learning and
    the final-evaluation engines. ``reward_speeds``: see `evaluate_arenas`.
    """
    check_reward_speeds(reward_speeds)
    odometry = reward_speeds == "encoder"
    params = params or pso.PsoParams()
    robots = config.robots
    learners = robots if learners is None else learners
    if not 1 <= learners <= robots:
        raise ValueError(f"learners = {learners}: expected 1..{robots}")
    if learners < robots and learners != 1:
        raise ValueError("avoiding robots go with one learner (the control experiment)")
    others = np.asarray(AVOIDER if avoider is None else avoider, dtype=np.float64)
    layout = round_layout(params.particles, learners)
    rounds = layout.shape[0]
    slot_active = layout >= 0  # (rounds, learners)
    active = np.ones((rounds, robots), dtype=bool)
    active[:, :learners] = slot_active
    active_w = np.broadcast_to(active, (runs, rounds, robots)).reshape(runs * rounds, robots)
    world = StackedWorlds(config, [runs * rounds], [world_seed],  # = BatchWorld(config, ...)
                          odometry=odometry)
    counted = np.zeros(runs, dtype=np.int64)
    robot_steps = 0

    def evaluate(positions: np.ndarray) -> np.ndarray:
        """Fitness (runs, P) of positions (runs, P, D): one round-set in parallel arenas."""
        nonlocal robot_steps
        weights = np.empty((runs, rounds, robots, WEIGHTS))
        weights[:, :, :learners] = positions[:, np.maximum(layout, 0)]
        weights[:, :, learners:] = others
        f = evaluate_arenas(world, weights.reshape(runs * rounds, robots, WEIGHTS), control,
                            active_w, evaluation_steps, progress, reward_speeds)
        f = f.reshape(runs, rounds, robots)[:, :, :learners]
        out = np.full((runs, params.particles), np.nan)
        out[:, layout[slot_active]] = f[:, slot_active]
        counted[:] += int(slot_active.sum())
        robot_steps += world.worlds * robots * (evaluation_steps + 1)
        return out

    state, history = pso.run(rng, params, evaluate, (runs,))
    best, _ = pso.swarm_best(state)

    # Final performance: every learner tests the swarm best `final_evaluations` times, in
    # parallel arenas (see the module docstring), with the avoiders (if any) around it.
    finals = StackedWorlds(config, [runs * final_evaluations], [final_seed], odometry=odometry)
    weights = np.empty((runs, final_evaluations, robots, WEIGHTS))
    weights[:, :, :learners] = best[:, None, None, :]
    weights[:, :, learners:] = others
    f = evaluate_arenas(finals, weights.reshape(-1, robots, WEIGHTS), control, None,
                        evaluation_steps, progress, reward_speeds)
    f = f.reshape(runs, final_evaluations, robots)[:, :, :learners]
    final_evals = f.reshape(runs, final_evaluations * learners)
    counted += final_evaluations * learners
    robot_steps += finals.worlds * robots * (evaluation_steps + 1)
    t_e = evaluation_steps * config.control_period
    per_iteration = params.reevaluations + 1
    iterations = np.arange(1, params.iterations + 1)
    return PsoBatchResult(
        final=final_evals.mean(axis=1),
        final_evaluations=final_evals,
        history=history,
        best_position=best,
        evaluation_time=t_e * params.particles * per_iteration * iterations,
        wall_clock_time=t_e * rounds * per_iteration * iterations,
        evaluations=counted,
        robot_steps=robot_steps,
    )


def pso_steps(params: pso.PsoParams, evaluation_steps: int = EVALUATION_STEPS) -> int:
    """Sequential control steps of a batch (learning + final), for progress bars."""
    return (params.iterations * (params.reevaluations + 1) + 1) * (evaluation_steps + 1)
