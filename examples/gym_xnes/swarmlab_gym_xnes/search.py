"""The learner proper, written against the Gymnasium API: xNES over a `LinearPolicy`.

`PolicySearch` is a Gymnasium agent. It is built from an environment's observation and action
spaces (`gymnasium.spaces.Box`), and it consumes the environment's contract and nothing else:
the observation of ``reset()`` starts an episode (`start_episode`), `act` answers each
observation, and each ``step()``'s ``(observation, reward, terminated, truncated, info)``
goes to `observe`; an episode ends when ``terminated or truncated``. Its score is the
episode's mean reward. Nothing in it knows the robot, the world or ROS.

Schedule: `generations` x `population` episodes, one per candidate policy that xNES samples
(kind "candidate"); after each generation xNES is told the candidates' scores (it minimises:
minus the score). Then `final_evaluations` episodes of the search distribution's mean (kind
"final"), the learnt policy: with a noisy score (random start poses, the other robots) the
mean, an average over every generation's ranking, is a steadier pick than the best single
episode (the OpenAI-ES convention).

xNES: the `cmaes` package's `XNES` (exponential natural evolution strategies, Glasmachers et
al. 2010), its sampling seeded from the generator the learner is given; numpy's global
random state is never touched.

Two drivers run it on an environment: `train` (one `gymnasium.Env`) and `train_vector` (a
`gymnasium.vector.VectorEnv` with next-step autoreset, one search per sub-environment: how
the leaderboard runs it on the batch engine). On a robot of the lab it runs inside the agent
node, through `swarmlab_gym_xnes.onboard`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

import gymnasium
import numpy as np
from cmaes import XNES
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv

from swarm_common.config import check_ranges, setting
from swarmlab_gym_xnes.policy import LinearPolicy

__all__ = ["Episode", "PolicySearch", "XnesSettings", "train", "train_vector"]

Kind = Literal["candidate", "final"]


@dataclass(frozen=True)
class XnesSettings:
    """The search's settings; the defaults give the paper's PSO budget per robot (4 robots)."""

    generations: int = setting(25, "xNES generations", low=1, high=100_000)
    population: int = setting(
        12, "candidates per generation (cmaes' default for 20 parameters)", low=2, high=10_000)
    sigma0: float = setting(
        3.0, "initial step size, in parameter units", low=0.0, high=1e6, low_open=True)
    init_range: float = setting(0.5, "the initial mean is uniform in [-r, r]", low=0.0, high=1e6)
    final_evaluations: int = setting(
        40, "episodes of the search's mean at the end", low=0, high=10**6)

    def __post_init__(self) -> None:
        check_ranges(self)


@dataclass(frozen=True)
class Episode:
    """One finished episode: which policy, and how it scored."""

    kind: Kind
    generation: int  # the xNES generation (== generations for the final episodes)
    index: int  # the candidate within its generation; -1 for a final episode
    total_reward: float  # the sum of its rewards, added in step order
    steps: int  # steps taken
    theta: np.ndarray  # the policy's parameters

    @property
    def score(self) -> float:
        """The mean reward per step (the paper's Q-learning performance measure)."""
        return self.total_reward / self.steps if self.steps else 0.0


class PolicySearch:
    """xNES of a linear policy for `observation_space` -> `action_space`, episode by episode."""

    def __init__(self, observation_space: spaces.Space[Any], action_space: spaces.Space[Any],
                 settings: XnesSettings, rng: np.random.Generator) -> None:
        self.policy = LinearPolicy(observation_space, action_space)
        self.settings = settings
        mean = rng.uniform(-settings.init_range, settings.init_range, self.policy.size)
        self.xnes = XNES(mean=mean, sigma=settings.sigma0, population_size=settings.population,
                         seed=int(rng.integers(2**32 - 1)))
        self._mean = mean.copy()  # the distribution's mean, as xNES moves it (see _tell)
        self.generation = 0
        self._queue: list[tuple[Kind, int, np.ndarray]] = []
        self._told: list[tuple[np.ndarray, float]] = []
        self._current: tuple[Kind, int, np.ndarray] | None = None
        self._total, self._steps = 0.0, 0
        self.finals_left = settings.final_evaluations
        self.done = False
        self._plan()

    @property
    def total_episodes(self) -> int:
        s = self.settings
        return s.generations * s.population + s.final_evaluations

    @property
    def mean(self) -> np.ndarray:
        """The search distribution's mean: the policy the final episodes run."""
        return self._mean.copy()

    @property
    def theta(self) -> np.ndarray:
        """The parameters of the policy of the episode under way."""
        if self._current is None:
            raise RuntimeError("no episode under way: call start_episode() first")
        return self._current[2]

    # --- the Gymnasium loop -----------------------------------------------------------------
    def start_episode(self, observation: Any, info: dict[str, Any]) -> None:
        """A new episode begins with `observation` (what ``env.reset()`` returned)."""
        if self.done:
            raise RuntimeError("the search is over (done): no more episodes")
        self._current = self._queue.pop(0)
        self._total, self._steps = 0.0, 0

    def act(self, observation: Any) -> np.ndarray:
        """The action for `observation`, in the action space."""
        return self.policy.act(self.theta, observation)

    def observe(self, observation: Any, reward: float, terminated: bool, truncated: bool,
                info: dict[str, Any]) -> Episode | None:
        """What ``env.step(action)`` returned; the finished `Episode` when it ended."""
        if self._current is None:
            raise RuntimeError("no episode under way: call start_episode() first")
        self._total += float(reward)
        self._steps += 1
        if not (terminated or truncated):
            return None
        kind, index, theta = self._current
        episode = Episode(kind, self.generation, index, self._total, self._steps, theta.copy())
        self._current = None
        if kind == "candidate":
            self._told.append((theta, -episode.score))  # xNES minimises
            if len(self._told) == self.settings.population:
                self._tell()
        if not self._queue:
            self.done = True
        return episode

    # --- the schedule -----------------------------------------------------------------------
    def _plan(self) -> None:
        if self.generation < self.settings.generations:
            self._queue = [("candidate", k, self.xnes.ask())
                           for k in range(self.settings.population)]
        else:
            self._queue = [("final", -1, self._mean.copy())] * self.finals_left
            self.finals_left = 0

    def _tell(self) -> None:
        self.xnes.tell(self._told)
        self._told = []
        self.generation += 1
        # The mean after the update. cmaes' XNES keeps it in `_mean` (no public accessor in
        # 0.13.1, the pinned version; a test checks that it moves and that the finals run it).
        self._mean = np.array(self.xnes._mean, dtype=np.float64)
        self._plan()


def train(env: gymnasium.Env[Any, Any], search: PolicySearch, *,
          seed: int | None = None) -> list[Episode]:
    """Run `search` on `env` until it is done: the plain Gymnasium loop. ``seed`` goes to the
    first ``reset``; the episodes, in order."""
    episodes: list[Episode] = []
    first = True
    while not search.done:
        observation, info = env.reset(seed=seed) if first else env.reset()
        first = False
        search.start_episode(observation, info)
        while True:
            observation, reward, terminated, truncated, info = env.step(search.act(observation))
            episode = search.observe(observation, float(reward), bool(terminated),
                                     bool(truncated), info)
            if episode is not None:
                episodes.append(episode)
                break
    return episodes


def _info_of(infos: dict[str, Any], i: int) -> dict[str, Any]:
    """Sub-environment i's info from a vector environment's batched infos."""
    return {k: v[i] for k, v in infos.items()
            if not k.startswith("_") and (f"_{k}" not in infos or infos[f"_{k}"][i])}


def train_vector(envs: VectorEnv[Any, Any, Any], searches: Sequence[PolicySearch], *,
                 seed: int | Sequence[int] | None = None) -> list[list[Episode]]:
    """Run ``searches[i]`` on sub-environment i of `envs` until every search is done; the
    episodes of each, in order.

    `envs` must autoreset on the next step (Gymnasium 1.x's default): the step after an
    episode's end returns that sub-environment's reset observation (its reward is no
    reward). A search that is done idles with the action nearest zero in its bounds
    (a robot: standing still) while the others go on. Each step computes every
    sub-environment's action in one call (`LinearPolicy.act_batch`, the same numbers as
    `PolicySearch.act`).
    """
    n = envs.num_envs
    if len(searches) != n:
        raise ValueError(f"{len(searches)} searches for {n} sub-environments: expected one each")
    mode = envs.metadata.get("autoreset_mode", AutoresetMode.NEXT_STEP)
    if AutoresetMode(mode) != AutoresetMode.NEXT_STEP:
        raise ValueError(f"autoreset_mode {mode}: train_vector expects NEXT_STEP")
    policy = searches[0].policy
    for s in searches:
        if (s.policy.observation_space != envs.single_observation_space
                or s.policy.action_space != envs.single_action_space):
            raise ValueError("the searches' spaces are not the environment's: "
                             f"{s.policy.observation_space} -> {s.policy.action_space} vs "
                             f"{envs.single_observation_space} -> {envs.single_action_space}")
    space = policy.action_space
    idle = np.clip(np.zeros(space.shape), space.low, space.high).astype(space.dtype)
    episodes: list[list[Episode]] = [[] for _ in range(n)]
    thetas = np.zeros((n, policy.size))
    active = [False] * n  # sub-environments in an episode
    resetting = [False] * n  # sub-environments whose next step is their reset
    observations, infos = envs.reset(seed=seed)  # type: ignore[arg-type]
    for i, s in enumerate(searches):
        if not s.done:
            s.start_episode(observations[i], _info_of(infos, i))
            thetas[i], active[i] = s.theta, True
    while any(active) or any(r and not s.done for r, s in zip(resetting, searches,
                                                                strict=True)):
        actions = policy.act_batch(thetas, observations)
        actions[~np.array(active)] = idle
        observations, rewards, terminated, truncated, infos = envs.step(actions)
        reward, term, trunc = rewards.tolist(), terminated.tolist(), truncated.tolist()
        for i, s in enumerate(searches):
            if resetting[i]:  # this step was sub-environment i's reset
                resetting[i] = False
                if not s.done:
                    s.start_episode(observations[i], _info_of(infos, i))
                    thetas[i], active[i] = s.theta, True
            elif active[i]:
                episode = s.observe(observations[i], reward[i], term[i], trunc[i],
                                    _info_of(infos, i) if infos else {})
                if episode is not None:  # terminated or truncated
                    episodes[i].append(episode)
                    active[i], resetting[i] = False, True
    return episodes
