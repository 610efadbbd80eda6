"""The native vector environment: N arenas of the task in one batch engine.

    envs = gymnasium.make_vec("swarmlab/ObstacleAvoidance-v0", num_envs=1024)

Every `step` is one `BatchWorld.step` of all N arenas (no loop over environments). The
arenas run in lockstep: the task never terminates and every episode lasts `episode_steps`
steps, so all of them truncate at the same step and are reset together.

What equals N single environments seeded alike (``reset(seed=s)`` here, ``reset(seed=s + i)``
for single environment i, gymnasium's convention) and what cannot:

- start poses: arena i's come from the pose stream of seed s + i alone, as environment i's
  do, so they are identical, in every episode, whatever N;
- with sensor noise and wheel slip off (``world={"sensor_noise": False, "wheel_slip": 0}``)
  the arenas' trajectories are then bit for bit those of the single environments given the
  same actions (the engine's motion, contacts and rays run arena by arena);
- with noise on they differ after the first draw: the engine draws the sensor noise of all
  arenas from one stream (only for beams ending within `batch.NOISE_CUTOFF`, in (arena,
  robot, beam) order) and the slip of all wheels from another, both of the world seed s, so
  arena i's draws depend on N and on the other arenas' states. The distribution is the same.
  With N = 1 the vector environment is the single environment exactly.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from sim_server.world.config import WorldConfig
from swarm_batch.pso_batch import EVALUATION_STEPS
from swarmlab.envs import render
from swarmlab.envs.single import batch_actions, reset_poses
from swarmlab.envs.task import Arenas, TaskConfig, action_space, observation_space, task_config

__all__ = ["ObstacleAvoidanceVectorEnv"]


class ObstacleAvoidanceVectorEnv(VectorEnv[Any, Any, np.ndarray]):
    """`num_envs` copies of `ObstacleAvoidanceEnv` (same keyword arguments), stepped together.

    Observations (num_envs, 9) float32 (or (num_envs,) codes), actions (num_envs, 2) speeds (or
    (num_envs,) indices), rewards (num_envs,) float64. ``autoreset_mode``: NEXT_STEP (the
    default: the step after a truncation resets, ignores its actions and returns reward 0) or
    SAME_STEP (the truncating step returns the new episode's observations, the last ones in
    ``infos["final_obs"]``).

    ``render_mode="rgb_array"``: `render()` returns a tuple of every arena's frame (each
    `ObstacleAvoidanceEnv`'s, labelled "arena i (N arenas)"; 5-15 ms and 1.5 MB an arena);
    ``"human"``: one window showing the first `render.HUMAN_ARENAS` arenas side by side.
    """

    metadata: dict[str, Any] = {  # noqa: RUF012  (gymnasium's own layout)
        "render_modes": list(render.RENDER_MODES),
        "render_fps": 1.0 / WorldConfig.control_period,  # per instance: its world's period
        "autoreset_mode": AutoresetMode.NEXT_STEP,
    }

    def __init__(
        self,
        num_envs: int = 1,
        robots: int | None = None,
        *,
        others: str | Sequence[float] = "avoider",
        actions: str = "continuous",
        observation: str = "proximity",
        episode_steps: int = EVALUATION_STEPS,
        world: WorldConfig | Mapping[str, Any] | None = None,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        render_mode: str | None = None,
        backend: str = "batch",
        ros: Any = None,
    ) -> None:
        if backend != "batch" or ros is not None:
            raise ValueError(f"backend = {backend!r}: the vector environment runs on the batch "
                             "engine only; for N ROS worlds use gymnasium.make_vec(..., "
                             "vectorization_mode='async', backend='ros')")
        mode = AutoresetMode(autoreset_mode)
        if mode == AutoresetMode.DISABLED:
            raise ValueError("autoreset_mode = DISABLED is not offered: the arenas run in "
                             "lockstep and are reset together (use NEXT_STEP or SAME_STEP)")
        self.task: TaskConfig = task_config(robots, learners=1, others=others, actions=actions,
                                            observation=observation,
                                            episode_steps=episode_steps, world=world)
        self.arenas = Arenas(self.task, num_envs)
        self.num_envs = self.arenas.arenas
        self.render_mode = render.check_render_mode(render_mode)
        self.metadata = {**render.instance_metadata(type(self).metadata, self.task),
                         "autoreset_mode": mode}
        self.autoreset_mode = mode
        self.single_observation_space = observation_space(self.task)
        self.single_action_space = action_space(self.task)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._view = render.view(self.arenas, self.render_mode, vector=True)
        self._autoreset = False  # NEXT_STEP: the last step truncated every arena
        self._started = False

    def reset(
        self,
        *,
        seed: int | Sequence[int] | None = None,
        options: dict[str, Any] | None = None,
    ) -> tuple[Any, dict[str, Any]]:
        """Start a new episode in every arena. ``seed``: s (arena i gets s + i) or one seed per
        arena; ``options={"poses": (num_envs, robots, 3)}`` places every robot exactly."""
        seeds: list[int] | None
        if seed is None:
            seeds = None
        elif isinstance(seed, Sequence):
            seeds = list(seed)
        else:
            seeds = [int(seed) + i for i in range(self.num_envs)]
        super().reset(seed=None if seeds is None else seeds[0])
        poses = reset_poses(options, (self.num_envs, self.task.robots, 3))
        if seeds is not None:
            self.arenas.seed(seeds)
        elif not self.arenas.seeded:
            first = int(self.np_random.integers(2**63 - self.num_envs))
            self.arenas.seed([first + i for i in range(self.num_envs)])
        self.arenas.reset(poses)
        self._autoreset = False
        self._started = True
        if self._view is not None:
            self._view.start()
        return self._observations(), {}

    def step(
        self, actions: Any
    ) -> tuple[Any, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        if not self._started:
            raise RuntimeError("call reset() before step()")
        n = self.num_envs
        terminated = np.zeros(n, dtype=bool)
        if self._autoreset:  # NEXT_STEP: this step starts the next episode everywhere
            self.arenas.reset()
            self._autoreset = False
            if self._view is not None:
                self._view.start()
            return self._observations(), np.zeros(n), terminated, np.zeros(n, dtype=bool), {}
        step_rewards = self.arenas.step(batch_actions(actions, self.task, n))
        if self._view is not None:
            self._view.record(step_rewards)
        rewards = step_rewards[:, 0]
        over = self.arenas.truncated
        truncated = np.full(n, over)
        obs = self._observations()
        infos: dict[str, Any] = {}
        if over and self.autoreset_mode == AutoresetMode.SAME_STEP:
            final = np.empty(n, dtype=object)
            for i in range(n):  # gymnasium's layout: one object per arena (once an episode)
                final[i] = obs[i]
            infos = {"final_obs": final, "_final_obs": np.ones(n, dtype=bool),
                     "final_info": {}, "_final_info": np.ones(n, dtype=bool)}
            self.arenas.reset()
            obs = self._observations()
            if self._view is not None:
                self._view.start()
        elif over:
            self._autoreset = True
        return obs, rewards, terminated, truncated, infos

    def render(self) -> tuple[np.ndarray, ...] | None:
        """Every arena now, a tuple of num_envs (640, 800, 3) uint8 RGB frames, with
        ``render_mode="rgb_array"``; None with "human" (which shows the first arenas) and with
        no render mode (which warns, Gymnasium's way)."""
        frames: tuple[np.ndarray, ...] | None = render.frame(self, self._view)
        return frames

    def close_extras(self, **kwargs: Any) -> None:
        """Close the "human" window (the arenas hold nothing else)."""
        if self._view is not None:
            self._view.close()

    def _observations(self) -> np.ndarray:
        obs = self.arenas.observe()
        return obs[:, 0]
