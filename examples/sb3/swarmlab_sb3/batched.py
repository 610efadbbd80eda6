"""The batched form (`LearnerSpec.batched`): every run's robots on one vector environment.

`./swarm repro leaderboard` asks for `runs` independent runs with `robots` robots, every robot
learning. As the gym_xnes example's batched form, this gives each robot of each run its own
learner, a `Sb3Agent` (its own SB3 model, its generator that of its agent in a ROS run with
seed ``seed + r``), and steps them all on one Gymnasium vector environment of `runs` arenas
(gym_xnes's `vector_env`: robot i of arena r is sub-environment ``r * robots + i``), one
batch-engine call per step (`run_lockstep`). The models are independent: nothing is shared
between robots or runs. The engine is a small part of the time; SB3's per-step work (a
forward pass, the rollout or replay buffer, the updates) is the rest, robot by robot.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from swarmlab_gym_xnes.batched import vector_env
from swarmlab_gym_xnes.onboard import task_spaces
from swarmlab_gym_xnes.search import Episode

from robot_agent.core.learner import BatchedRuns, BatchJob, EvaluationResult
from swarm_batch.generic import GenericResult, summarise
from swarmlab_sb3.onboard import Sb3Agent

__all__ = ["run_batched", "run_lockstep"]


def run_lockstep(envs: VectorEnv[Any, Any, Any], agents: Sequence[Sb3Agent], *,
                 seed: int | None = None) -> list[list[Episode]]:
    """Run ``agents[i]`` on sub-environment i of `envs` (next-step autoreset) until every
    agent is done; the episodes of each, in order. An agent that is done stands still."""
    n = envs.num_envs
    if len(agents) != n:
        raise ValueError(f"{len(agents)} agents for {n} sub-environments: expected one each")
    mode = envs.metadata.get("autoreset_mode", AutoresetMode.NEXT_STEP)
    if AutoresetMode(mode) != AutoresetMode.NEXT_STEP:
        raise ValueError(f"autoreset_mode {mode}: run_lockstep expects NEXT_STEP")
    if (envs.single_observation_space, envs.single_action_space) != task_spaces():
        raise ValueError("the environment's spaces are not the obstacle-avoidance task's")
    episodes: list[list[Episode]] = [[] for _ in range(n)]
    actions = np.zeros((n, 2), np.float32)  # a robot that is done or resetting: still
    active = [False] * n
    resetting = [False] * n
    observations, _ = envs.reset(seed=seed)  # type: ignore[arg-type]
    for i, a in enumerate(agents):
        if not a.done:
            a.start_episode(observations[i], {})
            active[i] = True
    while any(active) or any(r and not a.done for r, a in zip(resetting, agents, strict=True)):
        for i, a in enumerate(agents):
            actions[i] = a.act(observations[i]) if active[i] else 0.0
        observations, rewards, terminated, truncated, _ = envs.step(actions)
        reward, term, trunc = rewards.tolist(), terminated.tolist(), truncated.tolist()
        for i, a in enumerate(agents):
            if resetting[i]:  # this step was sub-environment i's reset
                resetting[i] = False
                if not a.done:
                    a.start_episode(observations[i], {})
                    active[i] = True
            elif active[i]:
                episode = a.observe(observations[i], reward[i], term[i], trunc[i], {})
                if episode is not None:
                    episodes[i].append(episode)
                    active[i], resetting[i] = False, True
    return episodes


def _evaluation(e: Episode, k: int) -> EvaluationResult:
    # What the on-board learner would report, less what the environment does not show: the
    # two factors of the reward (NaN) and the world's step numbers (-1).
    return EvaluationResult(e.kind, e.generation, e.index, k + 1, e.score, np.nan, np.nan,
                            e.steps, -1, -1, e.theta)


def run_batched(job: BatchJob) -> BatchedRuns:
    """The job's runs, every robot's SB3 model trained on one vector environment."""
    runs, robots = job.run_count, job.robots
    agents = [Sb3Agent(job.settings, job.evaluation_steps, job.rng(r, i), i)
              for r in range(runs) for i in range(robots)]
    envs = vector_env(runs, job.world, job.evaluation_steps)
    try:
        episodes = run_lockstep(envs, agents, seed=job.world_seed)
    finally:
        envs.close()
        for a in agents:
            a.close()
    evaluations = [[[_evaluation(e, k) for k, e in enumerate(episodes[r * robots + i])]
                    for i in range(robots)] for r in range(runs)]
    expected = [a.total_episodes for a in agents[:robots]]
    finals = [job.spec.scoring.final(evaluations[r], job.settings, expected) for r in range(runs)]
    steps = max((sum(e.steps for e in eps) for eps in episodes), default=0)
    result = GenericResult(evaluations, finals, steps)
    how = f"batched (vector env: {runs} arenas x {robots} robot{'s' * (robots != 1)})"
    return summarise(job.spec, result, job.evaluation_steps, how)
