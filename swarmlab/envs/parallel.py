"""N robots learning at once in one arena: a PettingZoo `ParallelEnv`.

    from swarmlab.envs import parallel_env
    env = parallel_env(robots=4)          # agents "robot_0" .. "robot_3"

The paper's multi-robot Q-learning: every robot is an independent learner and the others'
obstacle, with no communication. Each agent's observation, action and reward are those of
`ObstacleAvoidanceEnv`; the task is `swarmlab.envs.task`'s, on a one-arena batch engine, or
with ``backend="ros"`` on a world server process (`swarmlab.envs.ros`).
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from sim_server.world.config import WorldConfig
from swarm_batch.pso_batch import EVALUATION_STEPS
from swarmlab.envs import render
from swarmlab.envs.single import make_arenas, reset_poses
from swarmlab.envs.task import TaskConfig, action_space, observation_space, task_config

if TYPE_CHECKING:
    from swarmlab.envs.ros import RosOptions

__all__ = ["ObstacleAvoidanceParallelEnv", "parallel_env"]


class ObstacleAvoidanceParallelEnv(ParallelEnv[str, Any, Any]):
    """`learners` robots (default: all ``robots``) learning in one arena, keyed "robot_<i>".

    Robots ``learners .. robots - 1`` (none by default) run ``others`` ("avoider", "still",
    or fixed (left, right) speeds). Every agent's episode ends at the same step (truncated,
    after `episode_steps`); then `agents` is empty until the next `reset`.
    ``reset(seed=s)`` repeats the episodes of seed s; ``options={"poses": (robots, 3)}``
    places every robot exactly. ``backend="ros"`` and ``ros=``: as `ObstacleAvoidanceEnv`'s.
    ``render_mode``: as `ObstacleAvoidanceEnv`'s (one frame of the arena, every learner in
    the panel).
    """

    metadata: dict[str, Any] = {  # noqa: RUF012  (PettingZoo's own layout)
        "name": "swarmlab_obstacle_avoidance_v0",
        "render_modes": list(render.RENDER_MODES),
        "render_fps": 1.0 / WorldConfig.control_period,  # per instance: its world's period
        "is_parallelizable": True,
    }

    def __init__(
        self,
        robots: int | None = None,
        *,
        learners: int | None = None,
        others: str | Sequence[float] = "avoider",
        actions: str = "continuous",
        observation: str = "proximity",
        episode_steps: int = EVALUATION_STEPS,
        world: WorldConfig | Mapping[str, Any] | None = None,
        render_mode: str | None = None,
        backend: str = "batch",
        ros: RosOptions | Mapping[str, Any] | None = None,
    ) -> None:
        self.render_mode = render.check_render_mode(render_mode, backend)
        self.task: TaskConfig = task_config(robots, default_robots=4, learners=learners,
                                            others=others, actions=actions,
                                            observation=observation,
                                            episode_steps=episode_steps, world=world)
        self.backend = backend
        self.arenas = make_arenas(self.task, backend, ros)
        self.possible_agents = [f"robot_{i}" for i in range(self.task.learners)]
        self.agents: list[str] = []
        # One space object per agent, the same on every call (PettingZoo's rule), each with
        # its own generator.
        self.observation_spaces = {a: observation_space(self.task) for a in self.possible_agents}
        self.action_spaces = {a: action_space(self.task) for a in self.possible_agents}
        self.metadata = render.instance_metadata(type(self).metadata, self.task, backend)
        self._view = render.view(self.arenas, self.render_mode)

    def observation_space(self, agent: str) -> spaces.Space[Any]:
        return self.observation_spaces[self._known(agent)]

    def action_space(self, agent: str) -> spaces.Space[Any]:
        return self.action_spaces[self._known(agent)]

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, Any], dict[str, dict[str, Any]]]:
        options = dict(options or {})
        unknown = sorted(set(options) - {"poses"})
        if unknown:  # PettingZoo's own API test passes {"options": 1}: warn, not refuse
            warnings.warn(f"reset option(s) {', '.join(map(repr, unknown))} ignored: the only "
                          "option is 'poses'", stacklevel=2)
        poses = reset_poses({k: v for k, v in options.items() if k == "poses"},
                            (1, self.task.robots, 3))
        if seed is not None:
            self.arenas.seed([seed])
        elif not self.arenas.seeded:
            self.arenas.seed([int(np.random.SeedSequence().entropy)])  # type: ignore[arg-type]
        self.arenas.reset(poses)
        self.agents = self.possible_agents[:]
        if self._view is not None:
            self._view.start()
        obs = self.arenas.observe()[0]
        return ({a: obs[i] for i, a in enumerate(self.agents)},
                {a: {} for a in self.agents})

    def step(self, actions: dict[str, Any]) -> tuple[
        dict[str, Any], dict[str, float], dict[str, bool], dict[str, bool],
        dict[str, dict[str, Any]],
    ]:
        if not self.agents:
            raise RuntimeError("no live agents (the episode is over, or never began): call "
                               "reset() first")
        missing = [a for a in self.agents if a not in actions]
        unknown = sorted(set(actions) - set(self.agents))
        if missing or unknown:
            raise ValueError(f"actions must name every live agent once: missing {missing}, "
                             f"unknown {unknown}")
        ordered = np.stack([np.asarray(actions[a]) for a in self.agents])
        step_rewards = self.arenas.step(ordered[None])
        if self._view is not None:
            self._view.record(step_rewards)
        rewards = step_rewards[0].tolist()
        over = self.arenas.truncated
        obs = self.arenas.observe()[0]
        agents = self.agents
        if over:
            self.agents = []
        return ({a: obs[i] for i, a in enumerate(agents)},
                {a: rewards[i] for i, a in enumerate(agents)},
                {a: False for a in agents},
                {a: over for a in agents},
                {a: {} for a in agents})

    def render(self) -> np.ndarray | None:
        """The arena now, (640, 800, 3) uint8 RGB, with ``render_mode="rgb_array"``; None with
        "human" (which shows it) and with no render mode (which warns, Gymnasium's way)."""
        frame: np.ndarray | None = render.frame(self, self._view)
        return frame

    def close(self) -> None:
        """Release the arena (the ROS backend: stop its world, free the domain); close the
        "human" window."""
        if self._view is not None:
            self._view.close()
        self.arenas.close()

    def _known(self, agent: str) -> str:
        if agent not in self.observation_spaces:
            raise KeyError(f"agent {agent!r}: expected one of {self.possible_agents}")
        return agent


def parallel_env(**kwargs: Any) -> ObstacleAvoidanceParallelEnv:
    """PettingZoo's factory convention: ``parallel_env(robots=4, ...)``."""
    return ObstacleAvoidanceParallelEnv(**kwargs)
