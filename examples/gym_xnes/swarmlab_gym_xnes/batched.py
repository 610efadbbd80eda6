"""The batched form (`LearnerSpec.batched`): every run's searches on one vector environment.

`./swarm repro leaderboard` asks for `runs` independent runs with `robots` robots, every robot
learning; this trains one `PolicySearch` per robot and run with `search.train_vector` on one
Gymnasium vector environment of `runs` arenas, stepped in one batch-engine call per step:

- one robot per arena: the lab's own vector environment,
  ``gymnasium.make_vec("swarmlab/ObstacleAvoidance-v0", num_envs=runs)``;
- several: `RobotsVectorEnv`, the same task with every robot of every arena learning, robot i
  of arena a being sub-environment ``a * robots + i`` (the lab's vector environment lets robot
  0 alone learn, the others being avoiders; its PettingZoo environment is one arena).

Seeds as the generic driver's (`robot_agent.core.learner.BatchJob`): robot i of run r draws from
its agent's stream of a ROS run with seed ``seed + r``, and arena r of the engine from
``world_seed + r``. The episodes are those of the environment (no settling step: robots placed
at rest that are told to stand still do not move), so the numbers are not those of the generic
driver step for step, only in distribution.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

import swarmlab.envs
from robot_agent.core.learner import BatchedRuns, BatchJob, EvaluationResult
from sim_server.world.config import WorldConfig
from swarm_batch.generic import GenericResult, summarise
from swarm_common.paper import EVALUATION_STEPS
from swarmlab.envs.task import Arenas, action_space, observation_space, task_config
from swarmlab_gym_xnes.onboard import task_spaces
from swarmlab_gym_xnes.search import Episode, PolicySearch, train_vector

__all__ = ["RobotsVectorEnv", "run_batched", "vector_env"]

_EMPTY = np.zeros(0)


class RobotsVectorEnv(VectorEnv[Any, Any, np.ndarray]):
    """`arenas` arenas of the task with every robot learning: ``arenas * world.robots``
    sub-environments, each one robot's view (the spaces and reward of
    ``swarmlab/ObstacleAvoidance-v0``). The arenas run in lockstep on one batch engine and are
    reset together, on the step after their episodes end (next-step autoreset).
    ``reset(seed=s)``: arena a from seed s + a, as the lab's vector environment."""

    metadata: dict[str, Any] = {  # noqa: RUF012  (gymnasium's own layout)
        "render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, arenas: int, world: WorldConfig,
                 episode_steps: int = EVALUATION_STEPS) -> None:
        self.task = task_config(world=world, learners=None, episode_steps=episode_steps)
        self.arenas = Arenas(self.task, arenas)
        self.robots = self.task.robots
        self.num_envs = self.arenas.arenas * self.robots
        self.single_observation_space = observation_space(self.task)
        self.single_action_space = action_space(self.task)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.render_mode = None
        self._autoreset = False
        self._started = False

    def reset(self, *, seed: int | Sequence[int] | None = None,
              options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        if options:
            raise ValueError(f"reset options {sorted(options)}: none are offered")
        n = self.arenas.arenas
        if seed is not None and not isinstance(seed, int):
            raise ValueError(f"seed = {seed!r}: expected one integer (arena a gets seed + a)")
        super().reset(seed=seed)
        if seed is not None:
            self.arenas.seed([seed + a for a in range(n)])
        elif not self.arenas.seeded:
            first = int(self.np_random.integers(2**63 - n))
            self.arenas.seed([first + a for a in range(n)])
        self.arenas.reset()
        self._autoreset, self._started = False, True
        return self._observations(), {}

    def step(self, actions: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                          dict[str, Any]]:
        if not self._started:
            raise RuntimeError("call reset() before step()")
        n = self.num_envs
        nothing = np.zeros(n, dtype=bool)
        if self._autoreset:  # this step starts the next episode everywhere
            self.arenas.reset()
            self._autoreset = False
            return self._observations(), np.zeros(n), nothing, nothing.copy(), {}
        a = np.asarray(actions)
        if a.shape != (n, 2):
            raise ValueError(f"actions of shape {a.shape}: expected {(n, 2)}")
        rewards = self.arenas.step(a.reshape(self.arenas.arenas, self.robots, 2)).reshape(n)
        over = self.arenas.truncated
        self._autoreset = over
        return self._observations(), rewards, nothing, np.full(n, over), {}

    def _observations(self) -> np.ndarray:
        return self.arenas.observe().reshape(self.num_envs, -1)


def vector_env(runs: int, world: WorldConfig, episode_steps: int) -> VectorEnv[Any, Any, Any]:
    """The vector environment of `runs` arenas of `world`, every robot a sub-environment."""
    if world.robots == 1:
        return gymnasium.make_vec(swarmlab.envs.ENV_ID, num_envs=runs, world=world,
                                  episode_steps=episode_steps)
    return RobotsVectorEnv(runs, world, episode_steps)


def _evaluation(e: Episode, k: int) -> EvaluationResult:
    # What the on-board learner would report, less what the environment does not show: the
    # two factors of the reward (NaN) and the world's step numbers (-1).
    return EvaluationResult(e.kind, e.generation, e.index, k + 1, e.score, np.nan, np.nan,
                            e.steps, -1, -1, e.theta)


def run_batched(job: BatchJob) -> BatchedRuns:
    """The job's runs, every robot's search trained on one vector environment."""
    runs, robots = job.run_count, job.robots
    searches = [PolicySearch(*task_spaces(), job.settings, job.rng(r, i))
                for r in range(runs) for i in range(robots)]
    envs = vector_env(runs, job.world, job.evaluation_steps)
    try:
        episodes = train_vector(envs, searches, seed=job.world_seed)
    finally:
        envs.close()
    evaluations = [[[_evaluation(e, k) for k, e in enumerate(episodes[r * robots + i])]
                    for i in range(robots)] for r in range(runs)]
    expected = [s.total_episodes for s in searches[:robots]]
    finals = [job.spec.scoring.final(evaluations[r], job.settings, expected) for r in range(runs)]
    steps = max((sum(e.steps for e in eps) for eps in episodes), default=0)
    result = GenericResult(evaluations, finals, steps)
    how = f"batched (vector env: {runs} arenas x {robots} robot{'s' * (robots != 1)})"
    return summarise(job.spec, result, job.evaluation_steps, how)
