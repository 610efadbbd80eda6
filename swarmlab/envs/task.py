"""The obstacle-avoidance task on the batch engine: what every environment here steps.

An episode is one evaluation of the paper, as the Q-learners see it (`q_agent`, `q_batch`):

- reset: every robot of the arena gets a fresh random pose, at rest, and the learners observe
  their scans. (The agents' settling step, a zero-speed control period after the re-pose,
  is not an environment step: robots placed at rest that are told to stand still do not
  move, so it would only cost a step.)
- step: each learning robot's action becomes its normalised wheel speeds, the other robots of
  the arena answer the same scan with their scripted controller, the world advances one
  control period (32 ms), and the learners observe the next scan.
- reward: the per-step fitness of the action, judged on the scan that answers it:
  ``|v_l + v_r| / 2 * (1 - i_max)`` with the commanded speeds of the action and the
  proximities of the next scan (`fitness.step_fitness`; the Q-learners' reward, Eq. 1 per
  step). The mean reward over an episode is the paper's Q-learning performance measure.
- an episode ends, truncated, after `episode_steps` actions (625: 20 s); nothing terminates.

`Arenas` holds any number of arenas on one `BatchWorld` and steps them all in one engine call.
Randomness: the engine's sensor-noise and wheel-slip streams (one per world, shared by its
arenas, from the world seed) and, per arena, a pose stream of its own (`Arenas.seed`), so an
arena's start poses depend only on its seed and episode count, not on the other arenas.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any, Literal, get_args

import numpy as np
from gymnasium import spaces

from robot_agent.core import qnet, qtable
from robot_agent.core.controller import PROXIMITY_SENSORS, braitenberg
from sim_server.world.batch import BatchWorld
from sim_server.world.config import WorldConfig
from sim_server.world.khepera import KHEPERA
from swarm_batch.pso_batch import AVOIDER, EVALUATION_STEPS
from swarm_common.config import ConfigError, check_range, from_mapping
from swarmlab.envs import kernels
from swarmlab.envs.poses import PoseStreams

__all__ = [
    "ACTION_SETS",
    "OBSERVATIONS",
    "STATES",
    "ActionSet",
    "Arenas",
    "Observation",
    "TaskConfig",
    "action_space",
    "check_poses",
    "observation_space",
    "task_config",
]

ActionSet = Literal["continuous", "discrete9", "discrete25"]
Observation = Literal["proximity", "binary"]
ACTION_SETS: tuple[str, ...] = get_args(ActionSet)
OBSERVATIONS: tuple[str, ...] = get_args(Observation)
# Wheel-speed levels of the discrete action sets: the network Q-learner's 3 x 3 and the
# table Q-learner's 5 x 5 (action a = (levels[a // n], levels[a % n]), n = len(levels)).
_LEVELS: dict[str, tuple[float, ...]] = {"discrete9": qnet.QNetParams.levels,
                                         "discrete25": qtable.QTableParams.levels}
STATES = qtable.STATES  # the binary observation: 2^9 codes


@dataclass(frozen=True)
class TaskConfig:
    """One environment's task. Defaults: one robot alone, continuous actions, 625 steps.

    ``world.robots`` robots share an arena; robots 0 .. learners-1 take the actions, the others
    run ``others``: "avoider" (the previously optimised Braitenberg controller of the paper's
    Fig. 6 control experiment, `pso_batch.AVOIDER`), "still" (they stand, as obstacles), or
    fixed (left, right) wheel speeds, as `robot_agent.scripted` drives a robot.
    """

    world: WorldConfig = field(default_factory=lambda: WorldConfig(robots=1))
    learners: int = 1
    others: str | tuple[float, float] = "avoider"
    actions: str = "continuous"
    observation: str = "proximity"
    episode_steps: int = EVALUATION_STEPS

    def __post_init__(self) -> None:
        name = type(self).__name__
        if not isinstance(self.world, WorldConfig):
            raise ConfigError(f"{name}.world = {self.world!r}: expected a WorldConfig")
        _check_int(name, "learners", self.learners, 1, self.world.robots)
        _check_int(name, "episode_steps", self.episode_steps, 1, None)
        if self.actions not in ACTION_SETS:
            raise ConfigError(f"{name}.actions = {self.actions!r}: expected one of "
                              f"{', '.join(map(repr, ACTION_SETS))}")
        if self.observation not in OBSERVATIONS:
            raise ConfigError(f"{name}.observation = {self.observation!r}: expected one of "
                              f"{', '.join(map(repr, OBSERVATIONS))}")
        if isinstance(self.others, str):
            if self.others not in ("avoider", "still"):
                raise ConfigError(f"{name}.others = {self.others!r}: expected 'avoider', "
                                  "'still' or (left, right) wheel speeds in [-1, 1]")
        else:
            pair = tuple(self.others)
            if len(pair) != 2 or any(isinstance(v, bool) or not isinstance(v, (int, float))
                                     for v in pair):
                raise ConfigError(f"{name}.others = {self.others!r}: expected 'avoider', "
                                  "'still' or (left, right) wheel speeds in [-1, 1]")
            for v in pair:
                check_range(name, "others", float(v), -1.0, 1.0)
            object.__setattr__(self, "others", (float(pair[0]), float(pair[1])))

    @property
    def robots(self) -> int:
        return self.world.robots

    @property
    def wheel_table(self) -> np.ndarray | None:
        """(actions, 2) wheel speeds of the discrete action set (None: continuous)."""
        return _wheel_table(self.actions)


@functools.cache
def _wheel_table(actions: str) -> np.ndarray | None:
    levels = _LEVELS.get(actions)
    if levels is None:
        return None
    table = qtable.action_wheels(np.arange(len(levels) ** 2), levels)
    table.flags.writeable = False
    return table


def _check_int(owner: str, name: str, value: object, low: int, high: int | None) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ConfigError(f"{owner}.{name} = {value!r}: expected an integer")
    check_range(owner, name, int(value), low, high)


def task_config(
    robots: int | None = None,
    *,
    default_robots: int = 1,
    learners: int | None = 1,
    others: str | Sequence[float] = "avoider",
    actions: str = "continuous",
    observation: str = "proximity",
    episode_steps: int = EVALUATION_STEPS,
    world: WorldConfig | Mapping[str, Any] | None = None,
) -> TaskConfig:
    """The `TaskConfig` of an environment's keyword arguments.

    ``world`` is a `WorldConfig` or a mapping of its settings (e.g. ``{"sensor_noise":
    False}``); ``robots`` overrides its number of robots (a contradiction is an error), and
    without either the arena holds ``default_robots``. ``learners=None``: every robot learns.
    """
    if world is None:
        base, given = WorldConfig(robots=default_robots), None
    elif isinstance(world, WorldConfig):
        base, given = world, world.robots
    elif isinstance(world, Mapping):
        values = dict(world)
        given = values.get("robots")
        values.setdefault("robots", default_robots if robots is None else robots)
        base = from_mapping(WorldConfig, values)
    else:
        raise ConfigError(f"world = {world!r}: expected a WorldConfig or a mapping of its "
                          "settings")
    if robots is not None:
        _check_int("env", "robots", robots, 1, None)
        if given is not None and given != robots:
            raise ConfigError(f"robots = {robots} contradicts world.robots = {given}: give "
                              "one of them")
        if base.robots != robots:
            base = replace(base, robots=int(robots))
    others_value: str | tuple[float, float]
    others_value = others if isinstance(others, str) else tuple(others)  # type: ignore[assignment]
    return TaskConfig(world=base, learners=base.robots if learners is None else learners,
                      others=others_value, actions=actions, observation=observation,
                      episode_steps=episode_steps)


def observation_space(config: TaskConfig) -> spaces.Space[Any]:
    """One learner's observation: its 9 proximities in [0, 1] (float32), or with
    ``observation="binary"`` the table learner's state, bit k set iff ds_k >= 0.5."""
    if config.observation == "binary":
        return spaces.Discrete(STATES)
    return spaces.Box(0.0, 1.0, (PROXIMITY_SENSORS,), dtype=np.float32)


def action_space(config: TaskConfig) -> spaces.Space[Any]:
    """One learner's action: (left, right) normalised wheel speeds in [-1, 1] (float32), or the
    index of a discrete (left, right) pair."""
    table = config.wheel_table
    if table is None:
        return spaces.Box(-1.0, 1.0, (2,), dtype=np.float32)
    return spaces.Discrete(len(table))


class Arenas:
    """`arenas` arenas of the task, stepped together on one `BatchWorld`.

    Arrays are (arenas, learners, ...). All arenas run in lockstep: an episode starts in every
    arena at `reset` and ends in every arena after `episode_steps` steps (there is no
    termination in this task), so `steps` counts for all of them.
    """

    def __init__(self, config: TaskConfig, arenas: int) -> None:
        _check_int("Arenas", "arenas", arenas, 1, None)
        self.config = config
        self.arenas = int(arenas)
        self.world: BatchWorld | None = None
        self.steps = 0  # actions taken in the current episode
        self._poses: PoseStreams | None = None
        shape = (self.arenas, config.robots)
        self._scan = np.zeros((*shape, PROXIMITY_SENSORS))
        self._wheels = np.zeros((*shape, 2))  # every robot's command of the last step
        self._rewards = np.zeros((self.arenas, config.learners))
        self._table = config.wheel_table
        if not isinstance(config.others, str):
            self._wheels[:, config.learners:] = config.others

    @property
    def seeded(self) -> bool:
        return self.world is not None

    def seed(self, seeds: Sequence[int]) -> None:
        """Start afresh from one seed per arena (non-negative integers).

        Arena i draws its start poses from its own stream of ``seeds[i]`` (`PoseStreams`: the
        poses a one-arena environment of seed ``seeds[i]`` gets); the sensor noise and wheel
        slip of every arena come from the engine's streams of ``seeds[0]``. Call `reset` next.
        """
        if len(seeds) != self.arenas:
            raise ValueError(f"{len(seeds)} seeds for {self.arenas} arenas: expected one each")
        values = []
        for s in seeds:
            if isinstance(s, bool) or not isinstance(s, (int, np.integer)) or s < 0:
                raise ValueError(f"seed = {s!r}: expected a non-negative integer")
            values.append(int(s))
        self.world = BatchWorld(self.config.world, self.arenas, values[0])
        self._poses = PoseStreams(self.config.world, values)
        self.steps = 0

    def reset(self, poses: np.ndarray | None = None) -> None:
        """A new episode in every arena: each arena's next random poses (the first ones again
        if `config.world.randomise_poses` is false), or ``poses`` (arenas, robots, 3) exactly
        (x, y in m, heading in rad; inside the arena, not overlapping), drawing nothing."""
        world = self._need_world()
        assert self._poses is not None
        world.set_poses(self._poses.draw() if poses is None else self._check_poses(poses))
        world.proximity(out=self._scan)
        self.steps = 0

    def poses(self) -> np.ndarray:
        """Every robot's pose, float64 (arenas, robots, 3): x, y (m), heading in (-pi, pi]."""
        return self._need_world().poses()

    def scan(self) -> np.ndarray:
        """The learners' current scans, float64 (arenas, learners, 9): a new array."""
        return self._scan[:, : self.config.learners].copy()

    def all_scans(self) -> np.ndarray:
        """Every robot's current scan, learners and others, float64 (arenas, robots, 9): a
        new array (what the rendering draws as rays)."""
        return self._scan.copy()

    def commanded(self) -> np.ndarray:
        """The learners' wheel speeds of the last step (arenas, learners, 2): a new array."""
        return self._wheels[:, : self.config.learners].copy()

    def observe(self) -> np.ndarray:
        """The learners' observations of the current scans, a new array: float32 (arenas,
        learners, 9), or int64 (arenas, learners) codes with ``observation="binary"``."""
        scan = self._scan[:, : self.config.learners]
        if self.config.observation == "binary":
            return np.asarray(qtable.encode_state(scan), dtype=np.int64)
        return scan.astype(np.float32)

    def step(self, actions: Any) -> np.ndarray:
        """One control period of every arena; returns the rewards (arenas, learners), a new
        array.

        ``actions``: indices (arenas, learners) of the discrete set, or wheel speeds (arenas,
        learners, 2), clipped to [-1, 1] with non-finite ones read as 0 (the engine's rule for
        a command; the reward scores the speeds so commanded). The other robots answer the
        current scan with their controller; then the world steps and the next scan is read.
        """
        world = self._need_world()
        full = self._wheels
        fill_commands(self.config, self._table, actions, self._scan, full)
        world.step(full)
        world.proximity(out=self._scan)
        self.steps += 1
        kernels.step_rewards(self._scan, full, self._rewards)
        return self._rewards.copy()

    @property
    def truncated(self) -> bool:
        """Whether the episode is over: `episode_steps` actions taken."""
        return self.steps >= self.config.episode_steps

    def close(self) -> None:
        """Nothing to release here (the ROS backend's `RosArena` stops its world)."""

    def _need_world(self) -> BatchWorld:
        if self.world is None:
            raise RuntimeError("the arenas are not seeded: call seed() (an environment's "
                               "reset()) first")
        return self.world

    def _check_poses(self, poses: np.ndarray) -> np.ndarray:
        return check_poses(self.config.world, poses, self.arenas)


def fill_commands(config: TaskConfig, table: np.ndarray | None, actions: Any,
                  scan: np.ndarray, full: np.ndarray) -> None:
    """Every robot's command into `full` (arenas, robots, 2): the learners' `actions`
    (indices into the discrete `table`, or wheel speeds, checked), the others' controller
    on their `scan`. Shared by both backends."""
    learners = config.learners
    shape = (full.shape[0], learners)
    if table is not None:
        a = np.asarray(actions)
        if a.shape != shape or a.dtype.kind not in "iu":
            raise ValueError(f"actions {a.dtype} {a.shape}: expected integers of shape "
                             f"{shape}")
        n = len(table)
        if a.size and (a.min() < 0 or a.max() >= n):
            raise ValueError(f"actions out of range [0, {n}): {a.min()}..{a.max()}")
        full[:, :learners] = table[a]
    else:
        w = np.ascontiguousarray(actions, dtype=np.float64)
        if w.shape != (*shape, 2):
            raise ValueError(f"actions of shape {w.shape}: expected {(*shape, 2)}")
        kernels.commanded_wheels(w, full)
    if learners < config.robots and config.others == "avoider":
        full[:, learners:] = braitenberg(AVOIDER, scan[:, learners:])


def check_poses(world: WorldConfig, poses: Any, arenas: int = 1) -> np.ndarray:
    """``poses`` as a new float64 (arenas, robots, 3) array (x, y in m, heading in rad), or
    ValueError if they are not finite, put a robot outside the arena or overlap."""
    shape = (arenas, world.robots, 3)
    p = np.array(poses, dtype=np.float64)
    if p.shape != shape:
        raise ValueError(f"poses of shape {p.shape}: expected {shape} (x, y, heading)")
    if not np.isfinite(p).all():
        raise ValueError("poses must be finite")
    limit = world.centre_limit
    if np.abs(p[..., :2]).max() > limit:
        raise ValueError(f"poses put a robot outside the arena: |x|, |y| must be at most "
                         f"{limit:g} m (half the arena minus the body radius)")
    xy = p[..., :2]
    d = np.linalg.norm(xy[:, :, None] - xy[:, None, :], axis=-1)
    d[:, np.arange(shape[1]), np.arange(shape[1])] = math.inf
    if d.size and d.min() < 2.0 * KHEPERA.body_radius - 1e-12:
        raise ValueError(f"poses overlap: robot centres must be at least "
                         f"{2 * KHEPERA.body_radius:g} m apart")
    return p
