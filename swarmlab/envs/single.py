"""`swarmlab/ObstacleAvoidance-v0`: one learning robot, a Gymnasium environment.

    env = gymnasium.make("swarmlab/ObstacleAvoidance-v0", robots=1)

The task (episode, reward, other robots) is `swarmlab.envs.task`'s, on a one-arena batch
engine, or with ``backend="ros"`` on a world server process in lockstep, over its topics
(`swarmlab.envs.ros`); `ObstacleAvoidanceVectorEnv` is the same with many arenas (batch only).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import gymnasium
import numpy as np

from sim_server.world.config import WorldConfig
from swarm_batch.pso_batch import EVALUATION_STEPS
from swarmlab.envs import render
from swarmlab.envs.task import Arenas, TaskConfig, action_space, observation_space, task_config

if TYPE_CHECKING:
    from swarmlab.envs.ros import RosArena, RosOptions

__all__ = ["BACKENDS", "ObstacleAvoidanceEnv", "batch_actions", "make_arenas", "reset_poses"]

BACKENDS = ("batch", "ros")


def make_arenas(task: TaskConfig, backend: str, ros: RosOptions | Mapping[str, Any] | None
                ) -> Arenas | RosArena:
    """One arena of `task` on `backend`: "batch" (the batch engine, in this process) or "ros"
    (a world server process in lockstep; ``ros``: its `RosOptions` or a mapping of them)."""
    if backend not in BACKENDS:
        raise ValueError(f"backend = {backend!r}: expected one of "
                         f"{', '.join(map(repr, BACKENDS))}")
    if backend == "batch":
        if ros is not None:
            raise ValueError("ros = ... goes with backend='ros'")
        return Arenas(task, 1)
    from swarmlab.envs.ros import RosArena, ros_options  # imports rclpy: only when asked

    return RosArena(task, ros_options(ros))


def batch_actions(actions: Any, task: TaskConfig, arenas: int | None) -> np.ndarray:
    """One learner's actions as `Arenas.step` takes them, (arenas, 1) indices or (arenas, 1,
    2) speeds: of one environment (``arenas=None``; an index, or (left, right)), or of a
    vector environment's `arenas` ((arenas,) indices, or (arenas, 2) speeds)."""
    a = np.asarray(actions)
    discrete = task.actions != "continuous"
    n = 1 if arenas is None else arenas
    if arenas is None:
        ok = a.shape in ((), (1,)) if discrete else a.shape == (2,)
        expected = "an index" if discrete else "(2,): (left, right) speeds"
    else:
        ok = a.shape == ((n,) if discrete else (n, 2))
        expected = f"({n},) indices" if discrete else f"({n}, 2) speeds"
    if not ok:
        raise ValueError(f"action(s) of shape {a.shape}: expected {expected}")
    return a.reshape(n, 1) if discrete else a.reshape(n, 1, 2)


def reset_poses(options: dict[str, Any] | None, shape: tuple[int, ...]) -> np.ndarray | None:
    """The ``poses`` of reset's options as (arenas, robots, 3) (one arena's may be given as
    (robots, 3)); other keys are refused."""
    if not options:
        return None
    unknown = sorted(set(options) - {"poses"})
    if unknown:
        raise ValueError(f"unknown reset option(s) {', '.join(map(repr, unknown))}: the only "
                         "option is 'poses'")
    poses = np.asarray(options["poses"], dtype=np.float64)
    if poses.shape == shape:
        return poses
    if shape[0] == 1 and poses.shape == shape[1:]:  # one arena: (robots, 3)
        return poses.reshape(shape)
    expected = shape[1:] if shape[0] == 1 else shape
    raise ValueError(f"poses of shape {poses.shape}: expected {expected} (x, y, heading of "
                     "each robot)")


class ObstacleAvoidanceEnv(gymnasium.Env[Any, Any]):
    """One robot learning obstacle avoidance in the paper's arena (Khepera III, 1 m x 1 m).

    Observation: its 9 normalised proximities, Box [0, 1] float32 (``observation="binary"``:
    Discrete(512), the table Q-learner's state). Action: normalised (left, right) wheel
    speeds, Box [-1, 1] float32 (``actions="discrete9"``: Discrete(9), the network
    Q-learner's 3 x 3 levels {-1, 0, 1}; ``"discrete25"``: Discrete(25), the table's 5 x 5
    levels {-1, -0.5, 0, 0.5, 1}; action a = (levels[a // n], levels[a % n])). Reward: the
    per-step fitness ``|v_l + v_r| / 2 * (1 - i_max)`` of the action on the next scan.
    An episode is one evaluation: `episode_steps` steps (625 = 20 s), then ``truncated``.

    ``robots`` robots share the arena; robot 0 is this one, the others run ``others``
    ("avoider", "still" or fixed (left, right) speeds). ``world``: a `WorldConfig` or a mapping
    of its settings (sensor noise, wheel slip, arena size, ...).

    Seeding: ``reset(seed=s)`` gives the same episodes (poses, noise, slip) for the same s;
    ``reset()`` goes on to the next episode. ``reset(options={"poses": (robots, 3)})`` places
    the robots exactly instead (x, y in m, heading in rad).

    ``backend="ros"``: the same task on a world server process (`python -m sim_server`,
    PyBullet) in lockstep, driven over its topics as the agents drive it; ``ros``: its
    `swarmlab.envs.ros.RosOptions` (e.g. ``{"domain": 42}`` to attach to a running world).
    `close()` stops the world. See docs/envs.md, "The ROS backend".

    ``render_mode="rgb_array"``: `render()` returns the arena as the lab's replay draws it,
    (640, 800, 3) uint8; ``"human"``: a matplotlib window, redrawn at every step (nothing
    without a display: a warning). `swarmlab.envs.render`; the ROS backend does not render.
    """

    metadata: dict[str, Any] = {  # noqa: RUF012  (gymnasium's own layout)
        "render_modes": list(render.RENDER_MODES),
        "render_fps": 1.0 / WorldConfig.control_period,  # per instance: its world's period
    }

    def __init__(
        self,
        robots: int | None = None,
        *,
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
        self.task: TaskConfig = task_config(robots, learners=1, others=others, actions=actions,
                                            observation=observation,
                                            episode_steps=episode_steps, world=world)
        self.backend = backend
        self.arenas = make_arenas(self.task, backend, ros)
        self.observation_space = observation_space(self.task)
        self.action_space = action_space(self.task)
        self.metadata = render.instance_metadata(type(self).metadata, self.task, backend)
        self._view = render.view(self.arenas, self.render_mode)
        self._over = True

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        super().reset(seed=seed)
        poses = reset_poses(options, (1, self.task.robots, 3))
        if seed is not None:
            self.arenas.seed([seed])
        elif not self.arenas.seeded:
            self.arenas.seed([int(self.np_random.integers(2**63))])
        self.arenas.reset(poses)
        self._over = False
        if self._view is not None:
            self._view.start()
        return self.arenas.observe()[0, 0], {}

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        if self._over:
            raise RuntimeError("the episode is over (or never began): call reset() first")
        reward = self.arenas.step(batch_actions(action, self.task, None))
        truncated = self.arenas.truncated
        self._over = truncated
        if self._view is not None:
            self._view.record(reward)
        return self.arenas.observe()[0, 0], float(reward[0, 0]), False, truncated, {}

    def render(self) -> np.ndarray | None:  # type: ignore[override]
        """The arena now, (640, 800, 3) uint8 RGB, with ``render_mode="rgb_array"``; None with
        "human" (which shows it) and with no render mode (which warns, Gymnasium's way)."""
        frame: np.ndarray | None = render.frame(self, self._view)
        return frame

    def close(self) -> None:
        """Release the arena: with the ROS backend, stop its world (by pid) and free the
        domain; close the "human" window. Idempotent."""
        if self._view is not None:
            self._view.close()
        self.arenas.close()
