"""One robot's online Q-learner, step by step (pure; no ROS): the table or the network.

Episodes as PSO's evaluations: a settling step (zero speed, a new episode id, which asks the
world to randomise the pose) and `episode_steps` steps in which the learner acts. The reward
of the action taken at scan k is the per-step fitness of its consequence,
``|v_l + v_r| / 2 * (1 - i_max)`` with the speeds of the action and the proximities of scan
k + 1, and it is learnt from (Eq. 9) as soon as scan k + 1 arrives; the scan that answers an
episode's last action is the next episode's settling scan (taken before the re-pose). An
episode's fitness is its mean reward (the paper's Q-learning performance measure), with f_v
and f_i the means of the two factors.
"""

from __future__ import annotations

from typing import Any, Literal

import numpy as np

from robot_agent.core import qnet, qtable
from robot_agent.core.controller import PROXIMITY_SENSORS
from robot_agent.core.pso_agent import EvaluationResult, StepOutput
from robot_agent.core.softmax import float_max

__all__ = ["QAgent", "final_window", "warm_up"]

Algorithm = Literal["qlearn-table", "qlearn-nn"]
_EMPTY = np.zeros(0)


def final_window(algorithm: str, episodes: int) -> tuple[int, int]:
    """Episodes [first, end) whose mean reward is the paper's final performance.

    The table learner: the last 200 of 1000 episodes; the network: episodes 1000-1500 of
    1500. Shorter runs keep the same fractions (the last fifth, the last third).
    """
    share = 200 / 1000 if algorithm == "qlearn-table" else 500 / 1500
    first = episodes - max(1, round(episodes * share))
    return max(0, first), episodes


def warm_up(algorithm: Algorithm) -> None:
    """Compile the learner's kernels (or load them from numba's cache) now, on a throwaway
    learner: the first control step must not wait seconds for the compiler (it would miss
    the world's command timeout)."""
    scratch = np.random.default_rng(0)  # a throwaway stream: the agent's is untouched
    scan = np.zeros(PROXIMITY_SENSORS)
    if algorithm == "qlearn-table":
        table = qtable.init(qtable.QTableParams())
        qtable.act(scratch, table, qtable.encode_state(scan))
    else:
        params = qnet.QNetParams()
        net = qnet.init(scratch, params)
        qnet.update(net, params, scan, 0, 0.0, scan)
        qnet.act(scratch, net, params, scan)


class QAgent:
    """The Q-learning schedule of one robot: `episodes` episodes, then it stands still."""

    def __init__(self, algorithm: Algorithm, params: qtable.QTableParams | qnet.QNetParams,
                 rng: np.random.Generator, episodes: int, episode_steps: int = 625) -> None:
        warm_up(algorithm)
        self.algorithm, self.params, self.rng = algorithm, params, rng
        self.episodes, self.episode_steps = episodes, episode_steps
        if algorithm == "qlearn-table":
            assert isinstance(params, qtable.QTableParams)
            self.table = qtable.init(params)
        else:
            assert isinstance(params, qnet.QNetParams)
            self.net = qnet.init(rng, params)
        self.levels = params.levels
        self.episode = 0  # episodes started so far; the id of the one under way
        self.step_in_episode = -1  # -1: the settling step comes next
        self.prev_state: Any = None  # int (table) or proximity (network); None: no action yet
        self.prev_action = 0
        self.prev_speed = 0.0
        self.sums = np.zeros(3)  # reward, speed term, i_max
        self.count = 0
        self.start_step = 0
        self.done = False

    @property
    def total_evaluations(self) -> int:
        return self.episodes

    def missing_bests(self) -> list[int]:
        return []  # no communication: the robots are only each other's obstacles

    def _observe(self, proximity: np.ndarray) -> Any:
        if self.algorithm == "qlearn-table":
            assert isinstance(self.params, qtable.QTableParams)
            return int(qtable.encode_state(proximity, self.params.threshold))
        return proximity

    def _learn(self, proximity: np.ndarray, observed: Any) -> None:
        """Reward and Eq. 9 update of the previous action, now that its consequence is seen."""
        i_max = float_max(proximity) if proximity.ndim == 1 else float(proximity.max())
        reward = self.prev_speed * (1.0 - i_max)
        if self.algorithm == "qlearn-table":
            assert isinstance(self.params, qtable.QTableParams)
            qtable.update(self.table, self.params, self.prev_state, self.prev_action, reward,
                          observed)
        else:
            assert isinstance(self.params, qnet.QNetParams)
            qnet.update(self.net, self.params, self.prev_state, self.prev_action, reward,
                        observed)
        sums = self.sums  # sums += (reward, speed, i_max), in float arithmetic
        total_reward, total_speed, total_i_max = sums.tolist()
        sums[0] = total_reward + reward
        sums[1] = total_speed + self.prev_speed
        sums[2] = total_i_max + i_max
        self.count += 1

    def _act(self, observed: Any) -> int:
        if self.algorithm == "qlearn-table":
            return int(qtable.act(self.rng, self.table, observed))
        assert isinstance(self.params, qnet.QNetParams)
        return int(qnet.act(self.rng, self.net, self.params, observed))

    def on_scan(self, step: int, proximity: np.ndarray) -> StepOutput:
        """The command answering scan `step`, and the episode that finished with it."""
        proximity = np.asarray(proximity, dtype=np.float64)
        if self.done:
            return StepOutput(0.0, 0.0, self.episode)
        observed = self._observe(proximity)
        if self.prev_state is not None:
            self._learn(proximity, observed)
        if self.step_in_episode == -1:
            out = StepOutput(0.0, 0.0, self.episode)
            if self.episode > 0:
                out.finished.append(self._finish(step))
            if self.episode >= self.episodes:
                self.done = True
                return out
            self.episode += 1
            out.evaluation = self.episode
            self.step_in_episode = 0
            self.start_step = step + 1
            self.sums[:] = 0.0
            self.count = 0
            self.prev_state = None
            return out
        action = self._act(observed)
        left, right = (self.levels[action // len(self.levels)],
                       self.levels[action % len(self.levels)])
        self.prev_state = observed.copy() if isinstance(observed, np.ndarray) else observed
        self.prev_action = action
        self.prev_speed = abs(left + right) * 0.5
        self.step_in_episode += 1
        if self.step_in_episode >= self.episode_steps:
            self.step_in_episode = -1
        return StepOutput(float(left), float(right), self.episode)

    def _finish(self, step: int) -> EvaluationResult:
        if self.algorithm == "qlearn-nn":
            assert isinstance(self.params, qnet.QNetParams)
            qnet.end_episode(self.net, self.params)
        self.prev_state = None
        reward, f_v, f_i = self.sums / max(self.count, 1)
        return EvaluationResult("episode", self.episode - 1, -1, self.episode, float(reward),
                                float(f_v), float(f_i), self.count, self.start_step, step - 1,
                                _EMPTY)

    # --- checkpoint (robot_agent.core.checkpoint: save_checkpoint, load_checkpoint, restore) -
    # The safe point is just after an episode's settling scan, when the previous episode's
    # last action is learnt: see the checkpoint module's docstring.
    def at_safe_point(self) -> bool:
        """Whether a checkpoint may be taken: an episode has just begun (its settling scan is
        answered, the previous episode learnt and reported) and nothing of it is acted yet."""
        return (not self.done and self.episode >= 1 and self.step_in_episode == 0
                and self.prev_state is None)

    def safe_point_label(self) -> dict[str, int]:
        """{"episode": e}: the episode about to be acted (0-based; e episodes are finished)."""
        if not self.at_safe_point():
            raise ValueError("QAgent is not at the start of an episode (at_safe_point() is "
                             "false): no safe point label")
        return {"episode": self.episode - 1}

    def checkpoint_settings(self) -> dict[str, object]:
        """What the agent was built from (its generator aside); a checkpoint restores only
        into an agent built the same."""
        return {"algorithm": self.algorithm, "params": self.params, "episodes": self.episodes,
                "episode_steps": self.episode_steps}

    def checkpoint_state(
        self,
    ) -> tuple[dict[str, Any], dict[str, np.ndarray], dict[str, np.ndarray]]:
        """(scalars, arrays, lists): the episode counters, the running sums and the learner
        (every array of the table's or the network's state). Copies."""
        scalars = {"episode": self.episode, "start_step": self.start_step,
                   "prev_action": self.prev_action, "prev_speed": self.prev_speed,
                   "count": self.count}
        learner = self.table if self.algorithm == "qlearn-table" else self.net
        arrays = {name: np.array(value) for name, value in vars(learner).items()}
        arrays["sums"] = self.sums.copy()
        return scalars, arrays, {}

    def restore_state(self, label: dict[str, int], scalars: dict[str, Any],
                      arrays: dict[str, np.ndarray], lists: dict[str, np.ndarray]) -> None:
        """Take over a `checkpoint_state` (layout already checked by `checkpoint.restore`);
        raises ValueError, changing nothing, if it is not a safe point of this schedule."""
        episode = int(scalars["episode"])
        if not 1 <= episode <= self.episodes or label != {"episode": episode - 1}:
            raise ValueError(f"episode = {episode}, label {label}: expected an episode in "
                             f"1..{self.episodes} and the label {{'episode': {episode - 1}}}")
        learner = self.table if self.algorithm == "qlearn-table" else self.net
        for name, value in arrays.items():
            np.copyto(self.sums if name == "sums" else getattr(learner, name), value)
        self.episode, self.start_step = episode, int(scalars["start_step"])
        self.prev_action, self.count = int(scalars["prev_action"]), int(scalars["count"])
        self.prev_speed = float(scalars["prev_speed"])
        self.step_in_episode, self.prev_state, self.done = 0, None, False
