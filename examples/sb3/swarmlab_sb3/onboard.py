"""An SB3 model as a Gymnasium agent fed step by step: what runs on a robot, and in the batch.

SB3 drives its environment itself: ``model.learn()`` calls ``reset()`` and ``step()``. A
robot of the lab is driven the other way round: the agent node calls the learner once per
scan. `Sb3Agent` joins the two. It is a Gymnasium agent with the interface of the gym_xnes
example's `PolicySearch` (``start_episode(observation, info)``, ``act(observation)``,
``observe(observation, reward, terminated, truncated, info)``, `done`, `total_episodes`), so:

- on a robot, gym_xnes's `OnboardLearner` (the Gymnasium adapter: the environment's episode
  contract played from the agent's scans) feeds it, unchanged;
- on the batch engine, `batched.run_lockstep` feeds every robot's agent from one vector
  environment.

While it learns, SB3's ``learn()`` runs in a thread of its own against `BridgeEnv`, a
Gymnasium environment whose ``reset()`` and ``step(action)`` hand the call over to the
agent's side and wait for its answer: the reset observation (`start_episode`), the action
asked for (`act`), the step's result (`observe`). One side runs at a time (the agent's side
waits for SB3's next question before it goes on), so the numbers are those of
``model.learn()`` on an environment that returns the same observations and rewards (a test
checks, bit for bit). After `episodes` learning episodes the thread is told that the
next reset is the last; SB3 finishes its rollout and its last update and ``learn()`` returns.
The final episodes run the learnt policy (``model.predict``) on the agent's side.

Episodes are reported as `swarmlab_gym_xnes.search.Episode`s: kind "episode" (learning) or
"final", `generation` the episode's index, `index` -1 and an empty `theta` (the policy is a
network: its weights are not sent with every Evaluation).
"""

from __future__ import annotations

import queue
import threading
from typing import Any

import gymnasium
import numpy as np
from stable_baselines3.common.base_class import BaseAlgorithm
from swarmlab_gym_xnes.onboard import task_spaces
from swarmlab_gym_xnes.search import Episode

from swarmlab_sb3.algorithms import Randomness, Settings, make_model

__all__ = ["BridgeEnv", "Sb3Agent"]

_EMPTY = np.zeros(0)
_LAST = object()  # the answer to SB3's reset after the last learning episode
_STOP = object()  # the answer to anything SB3 asks after that


class _LearningOver(BaseException):
    """Raised inside SB3's learn() when it asks for a step after learning is over (a rollout
    that would run past the learning episodes): ends the learning thread."""


class BridgeEnv(gymnasium.Env[np.ndarray, np.ndarray]):
    """The environment SB3 learns on: the obstacle-avoidance task's spaces; ``reset()`` and
    ``step()`` are answered by the agent's side of an `Sb3Agent`."""

    metadata: dict[str, Any] = {"render_modes": []}  # noqa: RUF012  (gymnasium's own layout)

    def __init__(self, agent: Sb3Agent) -> None:
        self.observation_space, self.action_space = task_spaces()
        self._agent = agent

    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        answer = self._agent._ask(("reset", None))
        if answer is _LAST:  # learning is over: SB3 may finish its rollout and update
            return np.zeros(9, np.float32), {}  # the task's 9 proximities
        return answer, {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        return self._agent._ask(("action", np.asarray(action, np.float32).copy()))


class Sb3Agent:
    """One robot's SB3 model (PPO or SAC, by its `settings`), episode by episode."""

    def __init__(self, settings: Settings, episode_steps: int, rng: np.random.Generator,
                 robot: int = 0) -> None:
        self.settings, self.episode_steps, self.robot = settings, episode_steps, robot
        seed = int(rng.integers(2**31 - 1))
        self.randomness = Randomness(seed)
        self.env = BridgeEnv(self)
        self.model: BaseAlgorithm = make_model(settings, self.env, seed, episode_steps,
                                               self.randomness)
        self.started = 0  # episodes started
        self.done = False
        self._kind = "episode"
        self._total, self._steps = 0.0, 0
        # SB3's side, in its thread: it puts what it asks for, the agent's side answers.
        self._asks: queue.SimpleQueue[tuple[str, Any]] = queue.SimpleQueue()
        self._answers: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self._next: tuple[str, Any] | None = None  # what SB3 asked, not answered yet
        self._thread: threading.Thread | None = None
        self._learning = settings.episodes > 0

    @property
    def total_episodes(self) -> int:
        return self.settings.episodes + self.settings.final_evaluations

    # --- SB3's side (the learning thread) ----------------------------------------------------
    def _learn(self) -> None:
        try:
            with self.randomness.torch():
                self.model.learn(total_timesteps=self.settings.episodes * self.episode_steps)
        except _LearningOver:
            pass
        except BaseException as exc:  # raised on the agent's side, where it is waited for
            self._asks.put(("error", exc))
            return
        self._asks.put(("over", None))

    def _ask(self, what: tuple[str, Any]) -> Any:
        """SB3 asks the agent's side (from the learning thread) and waits for the answer;
        the agent's torch generator state is out of place meanwhile."""
        self.randomness.leave_torch()
        self._asks.put(what)
        answer = self._answers.get()
        self.randomness.enter_torch()
        if answer is _STOP:
            raise _LearningOver
        return answer

    # --- the agent's side -------------------------------------------------------------------
    def _answer(self, value: Any) -> None:
        """Answer SB3's question, then wait until it asks the next one: SB3 and the agent's
        side never run at once (nor do two agents' SB3s: they share the global generators)."""
        self._answers.put(value)
        self._next = self._asks.get()

    def _expect(self, kind: str) -> Any:
        asked, value = self._next if self._next is not None else self._asks.get()
        self._next = None
        if asked == "error":
            raise value
        if asked != kind:
            raise RuntimeError(f"SB3 asked for {asked!r}, expected {kind!r}")
        return value

    def _finish_learning(self) -> None:
        """Tell SB3 that learning is over; wait until its last update is made."""
        self._learning = False
        if self._thread is None:
            return
        self._expect("reset")
        self._answer(_LAST)
        while self._next is not None and self._next[0] == "action":
            self._next = None
            self._answer(_STOP)  # a step past the learning episodes: not taken
        self._expect("over")
        self._thread.join()
        self._thread = None
        if self.settings.save:
            self.model.save(self.settings.save.replace("{robot}", str(self.robot)))

    def start_episode(self, observation: Any, info: dict[str, Any]) -> None:
        """A new episode begins with `observation` (what ``env.reset()`` returned)."""
        if self.done:
            raise RuntimeError("the agent is done: no more episodes")
        self._kind = "episode" if self.started < self.settings.episodes else "final"
        self._total, self._steps = 0.0, 0
        self.started += 1
        if self._kind == "episode":
            if self._thread is None:
                self._thread = threading.Thread(target=self._learn, daemon=True,
                                                name="sb3-learn")
                self._thread.start()
            self._expect("reset")
            self._answer(np.asarray(observation, np.float32).copy())

    def act(self, observation: Any) -> np.ndarray:
        """The action for `observation`: SB3's, learning; the learnt policy's, testing."""
        if self._kind == "episode":
            return np.asarray(self._expect("action"))
        with self.randomness.torch():
            action, _ = self.model.predict(np.asarray(observation, np.float32),
                                           deterministic=self.settings.deterministic)
        return np.asarray(action, np.float32)

    def observe(self, observation: Any, reward: float, terminated: bool, truncated: bool,
                info: dict[str, Any]) -> Episode | None:
        """What ``env.step(action)`` returned; the finished `Episode` when it ended."""
        self._total += float(reward)
        self._steps += 1
        if self._kind == "episode":
            self._answer((np.asarray(observation, np.float32).copy(), float(reward),
                          bool(terminated), bool(truncated), dict(info)))
        if not (terminated or truncated):
            return None
        kind: Any = self._kind  # "episode" or "final" (gym_xnes's Episode says "candidate")
        episode = Episode(kind, self.started - 1, -1, self._total, self._steps, _EMPTY)
        if self._learning and self.started == self.settings.episodes:
            self._finish_learning()
        if self.started == self.total_episodes:
            self.done = True
        return episode

    def close(self) -> None:
        """Stop the learning thread if it runs (a run cut short)."""
        if self._thread is not None and self._thread.is_alive():
            self._answers.put(_STOP)
            self._thread.join(timeout=10)
        self._thread = None
