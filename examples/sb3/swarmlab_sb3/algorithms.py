"""The two Stable-Baselines3 algorithms as lab learners: their settings, and their models.

Each setting is a `--agent-set KEY=VALUE` of `./swarm run`, a `--set sb3-ppo:KEY=VALUE` of the
leaderboard and a ROS parameter of the agent node (a field of a frozen dataclass, described by
its comment, checked in ``__post_init__``). Schedule per robot, both algorithms: `episodes`
learning episodes (SB3's ``learn()`` for ``episodes * evaluation_steps`` steps), then
`final_evaluations` test episodes of the learnt policy (kind "final": the final performance,
their mean reward). The defaults, 300 + 40 episodes of 20 s = 6,800 s per robot, are the
paper's PSO budget per robot with 4 robots (the xNES and CMA-ES examples' budget).

The rest are SB3's own hyperparameters, at SB3's defaults except where said. `load` starts
from a saved model (``model.save(path)``, a .zip) instead of a fresh one: with ``episodes=0``
the robot runs that policy as it is, with no learning; `save` writes the model when learning
ends ("{robot}" in it is replaced by the robot's index).

Randomness. SB3 draws from the global generators (Python's `random`, numpy's legacy
``np.random``, torch's default generator). Each learner keeps private states of all three,
seeded from its `context.rng`, and puts them in place only while SB3 computes
(`Randomness`): the same seed gives the same numbers whatever else runs in the process (the
leaderboard interleaves many learners), and the process's own global states are left as
they were. The models are SB3's PPO and SAC with that one change (`OwnPPO`, `OwnSAC`); they
save as theirs (``PPO.load`` reads them).
"""

from __future__ import annotations

import random
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import gymnasium
import numpy as np
import torch
from stable_baselines3 import PPO, SAC
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.logger import Logger

from swarm_common.config import ConfigError, check_ranges, setting

__all__ = ["OwnPPO", "OwnSAC", "PpoSettings", "Randomness", "SacSettings", "make_model"]

# The networks are tiny (9 inputs, 2 outputs): more intra-op threads only contend for the
# cores (4 agents on 2 cores), and one thread gives the same floats run after run.
TORCH_THREADS = 1


def _net(name: str, net: tuple[int, ...]) -> None:
    if not net or not all(isinstance(n, int) and 1 <= n <= 4096 for n in net):
        raise ConfigError(f"{name}: net = {net!r} (expected hidden layer sizes in [1, 4096], "
                          f"at least one)")


@dataclass(frozen=True)
class _Schedule:
    """What both algorithms' settings begin with: the episodes to learn and to test, and
    Adam's step size. (Each adds its own, then `net`, `load` and `save`.)"""

    episodes: int = setting(
        300, "learning episodes of the robot (SB3 learn() for episodes x steps)", low=0,
        high=10**6)
    final_evaluations: int = setting(
        40, "test episodes of the learnt policy at the end", low=0, high=10**6)
    deterministic: bool = setting(True, "tests with the policy's mean action (False: sampled)")
    learning_rate: float = setting(3e-4, "Adam's step size", low=0.0, high=1.0, low_open=True)

    def __post_init__(self) -> None:
        check_ranges(self)
        if self.episodes + self.final_evaluations == 0:
            raise ConfigError(f"{type(self).__name__}: episodes = final_evaluations = 0 "
                              f"(nothing to run)")


@dataclass(frozen=True)
class PpoSettings(_Schedule):
    """SB3's PPO (a diagonal Gaussian policy, its actions clipped to the wheel bounds)."""

    rollout_episodes: int = setting(
        4, "episodes per rollout: n_steps = rollout_episodes x steps", low=1, high=10_000)
    batch_size: int = setting(
        250, "minibatch size of the updates (SB3's default: 64)", low=2, high=10**7)
    n_epochs: int = setting(10, "passes over each rollout", low=1, high=1000)
    gamma: float = setting(0.99, "discount factor", low=0.0, high=1.0)
    gae_lambda: float = setting(0.95, "GAE's lambda", low=0.0, high=1.0)
    ent_coef: float = setting(0.0, "entropy bonus", low=0.0, high=10.0)
    log_std_init: float = setting(
        0.0, "initial log standard deviation of the actions", low=-20.0, high=5.0)
    net: tuple[int, ...] = setting((64, 64), "hidden layers of the policy and value networks")
    load: str = setting("", 'a saved SB3 PPO model (.zip) to start from; "" = a new one')
    save: str = setting(
        "", 'save the model here when learning ends ("{robot}": the robot\'s index)')

    def __post_init__(self) -> None:
        super().__post_init__()
        _net(type(self).__name__, self.net)


@dataclass(frozen=True)
class SacSettings(_Schedule):
    """SB3's SAC (a tanh-squashed Gaussian policy, two Q-networks)."""

    buffer_size: int = setting(
        200_000, "replay buffer, transitions (SB3's default: 1,000,000)", low=1, high=10**8)
    learning_starts: int = setting(
        1000, "random actions before the first update (SB3's: 100)", low=0, high=10**8)
    batch_size: int = setting(64, "minibatch size of the updates (SB3's: 256)", low=1, high=10**7)
    train_freq: int = setting(8, "steps between updates (SB3's: 1)", low=1, high=10**6)
    gradient_steps: int = setting(1, "gradient steps per update", low=1, high=10**4)
    gamma: float = setting(0.99, "discount factor", low=0.0, high=1.0)
    tau: float = setting(
        0.005, "soft update coefficient of the target networks", low=0.0, high=1.0, low_open=True)
    ent_coef: str = setting("auto_0.1", 'entropy coefficient: "auto_X" learnt from X, or a number')
    net: tuple[int, ...] = setting(
        (64, 64), "hidden layers of the actor and critics (SB3's: 256, 256)")
    load: str = setting("", 'a saved SB3 SAC model (.zip) to start from; "" = a new one')
    save: str = setting(
        "", 'save the model here when learning ends ("{robot}": the robot\'s index)')

    def __post_init__(self) -> None:
        super().__post_init__()
        name = type(self).__name__
        _net(name, self.net)
        text = self.ent_coef.removeprefix("auto").removeprefix("_")
        try:
            ok = text == "" or float(text) > 0.0
        except ValueError:
            ok = False
        if not ok:
            raise ConfigError(f"{name}: ent_coef = {self.ent_coef!r} (expected \"auto\", "
                              f"\"auto_X\" or a number X > 0)")


Settings = PpoSettings | SacSettings


class Randomness:
    """Private states of the global generators SB3 draws from: Python's `random`, numpy's
    legacy ``np.random`` and torch's default CPU generator.

    ``with randomness.all():`` puts all three in place and, on leaving, keeps what SB3 made of
    them and puts the outer states back; ``.torch()`` does so for torch's alone (a few
    microseconds: it runs at every step of a learning robot), ``.numpy()`` for numpy's and
    `random`'s (a few hundred: it runs around SB3's updates, the only place that draws from
    them once a model is made: the rollout buffer's permutation, the replay buffer's samples).
    """

    def __init__(self, seed: int) -> None:
        self._torch = torch.Generator().manual_seed(seed).get_state()
        self._numpy = np.random.RandomState(seed).get_state()
        self._random = random.Random(seed).getstate()
        self._outer_torch: torch.Tensor | None = None

    def enter_torch(self) -> None:
        """Put the own torch state in place (`leave_torch` puts the outer one back)."""
        if self._outer_torch is not None:
            raise RuntimeError("Randomness: torch's state is in place already")
        self._outer_torch = torch.get_rng_state()
        torch.set_rng_state(self._torch)

    def leave_torch(self) -> None:
        if self._outer_torch is None:
            raise RuntimeError("Randomness: torch's state is not in place")
        self._torch = torch.get_rng_state()
        torch.set_rng_state(self._outer_torch)
        self._outer_torch = None

    @contextmanager
    def torch(self) -> Iterator[None]:
        self.enter_torch()
        try:
            yield
        finally:
            self.leave_torch()

    @contextmanager
    def numpy(self) -> Iterator[None]:
        outer = np.random.get_state(), random.getstate()  # noqa: NPY002 - SB3's own draws
        np.random.set_state(self._numpy)  # noqa: NPY002
        random.setstate(self._random)
        try:
            yield
        finally:
            self._numpy, self._random = np.random.get_state(), random.getstate()  # noqa: NPY002
            np.random.set_state(outer[0])  # noqa: NPY002
            random.setstate(outer[1])

    @contextmanager
    def all(self) -> Iterator[None]:
        with self.torch(), self.numpy():
            yield


class _OwnRandomness:
    """SB3's updates with the model's own numpy and `random` states (`Randomness.numpy`)."""

    randomness: Randomness | None = None

    def train(self, *args: Any, **kwargs: Any) -> Any:
        if self.randomness is None:
            return super().train(*args, **kwargs)  # type: ignore[misc]
        with self.randomness.numpy():
            return super().train(*args, **kwargs)  # type: ignore[misc]

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "randomness"]  # type: ignore[misc]


class OwnPPO(_OwnRandomness, PPO):
    """PPO whose updates draw from its own generator states (saved as a plain PPO's)."""


class OwnSAC(_OwnRandomness, SAC):
    """SAC whose updates draw from its own generator states (saved as a plain SAC's)."""


def make_model(settings: Settings, env: gymnasium.Env[Any, Any], seed: int,
               episode_steps: int, randomness: Randomness | None = None) -> BaseAlgorithm:
    """A new SB3 model of `settings` on `env` (episodes of `episode_steps` steps), seeded, or
    the saved one `settings.load` on `env`. With `randomness`, SB3 draws from its states
    (made and updated within them: call its other methods within ``randomness.torch()``)."""
    torch.set_num_threads(TORCH_THREADS)
    if randomness is None:
        model = _make(settings, env, seed, episode_steps)
    else:
        with randomness.all():
            model = _make(settings, env, seed, episode_steps)
        model.randomness = randomness  # type: ignore[attr-defined]
    # A logger that writes nowhere: SB3's own (verbose=0) makes an empty folder in /tmp on
    # every learn(), a thousand of them in a day of tests.
    model.set_logger(Logger(folder=None, output_formats=[]))
    return model


def _make(settings: Settings, env: gymnasium.Env[Any, Any], seed: int,
          episode_steps: int) -> BaseAlgorithm:
    cls: type[BaseAlgorithm] = OwnPPO if isinstance(settings, PpoSettings) else OwnSAC
    if settings.load:
        model = cls.load(settings.load, env=env, device="cpu")
        model.set_random_seed(seed)
        return model
    if isinstance(settings, PpoSettings):
        s = settings
        n_steps = s.rollout_episodes * episode_steps
        return OwnPPO("MlpPolicy", env, learning_rate=s.learning_rate,
                   n_steps=n_steps, batch_size=min(s.batch_size, n_steps),
                   n_epochs=s.n_epochs, gamma=s.gamma, gae_lambda=s.gae_lambda,
                   ent_coef=s.ent_coef, seed=seed, device="cpu", verbose=0,
                   policy_kwargs={"net_arch": list(s.net), "log_std_init": s.log_std_init})
    t = settings
    return OwnSAC("MlpPolicy", env, learning_rate=t.learning_rate, buffer_size=t.buffer_size,
               learning_starts=t.learning_starts, batch_size=t.batch_size,
               train_freq=t.train_freq, gradient_steps=t.gradient_steps, gamma=t.gamma,
               tau=t.tau, ent_coef=t.ent_coef if t.ent_coef.startswith("auto")
               else float(t.ent_coef), seed=seed, device="cpu", verbose=0,
               policy_kwargs={"net_arch": list(t.net)})
