"""One robot's online Q-learner, step by step (pure; no ROS): the table or the network.

Episodes as PSO's evaluations: a settling step (zero speed, a new episode id, which asks the
world to randomise the pose) and `episode_steps` steps in which the learner acts. The reward
of the action taken at scan k is the per-step fitness of its consequence,
``|v_l + v_r| / 2 * (1 - i_max)`` with the speeds of the action and the proximities of scan
k + 1, and it is learnt from (Eq. 9) as soon as scan k + 1 arrives; the scan that answers an
episode's last action is the next episode's settling scan (taken before the re-pose). An
episode's fitness is its mean reward (the paper's Q-learning performance measure), with f_v
and f_i the means of the two factors. A transition across a gap in the scans (`interrupt`:
the robot was away, parked and re-posed) is neither learnt nor scored.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from robot_agent.core import qnet, qtable
from robot_agent.core.controller import PROXIMITY_SENSORS
from robot_agent.core.learner import (
    AgentContext,
    EvaluationResult,
    FinalPerformance,
    LearnerSpec,
    Scoring,
    StepOutput,
)
from robot_agent.core.softmax import float_max
from robot_agent.core.warming import warming
from swarm_common.config import check_ranges, setting
from swarm_common.paper import EVALUATION_STEPS

__all__ = ["QNET_SPEC", "QTABLE_SPEC", "QAgent", "QNetAgent", "QNetSettings", "QTableAgent",
           "QTableSettings", "final_window", "q_agent", "warm_up"]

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
    the world's command timeout). Nothing inside `warming.cold()`."""
    if not warming():
        return
    scratch = np.random.default_rng(0)  # a throwaway stream: the agent's is untouched
    scan = np.zeros(PROXIMITY_SENSORS)
    if algorithm == "qlearn-table":
        table_params = qtable.QTableParams()
        table = qtable.init(table_params)
        state = int(qtable.encode_state(scan))
        qtable.act(scratch, table, state)
        qtable.update(table, table_params, state, 0, 0.0, state)  # its first learning step
    else:
        params = qnet.QNetParams()
        net = qnet.init(scratch, params)
        qnet.update(net, params, scan, 0, 0.0, scan)
        qnet.act(scratch, net, params, scan)


class QAgent:
    """The Q-learning schedule of one robot, `episodes` episodes, then it stands still; the
    learner itself (state, action choice, update) is a subclass: `QTableAgent`, `QNetAgent`."""

    algorithm: Algorithm

    def __init__(self, params: qtable.QTableParams | qnet.QNetParams,
                 rng: np.random.Generator, episodes: int,
                 episode_steps: int = EVALUATION_STEPS) -> None:
        warm_up(self.algorithm)
        self.params, self.rng = params, rng
        self.episodes, self.episode_steps = episodes, episode_steps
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
        self.interrupted = 0  # transitions across a gap in the scans, not learnt

    @property
    def total_evaluations(self) -> int:
        return self.episodes

    # --- the learner proper (the subclasses) ------------------------------------------------
    def _observe(self, proximity: np.ndarray) -> Any:
        """The learner's state of a scan."""
        raise NotImplementedError

    def _update(self, reward: float, observed: Any) -> None:
        """Eq. 9 for the previous (state, action) with `reward` and the new state."""
        raise NotImplementedError

    def _act(self, observed: Any) -> int:
        raise NotImplementedError

    def _end_episode(self) -> None:
        """At the end of an episode (the network's schedules advance per episode)."""

    def _learner_state(self) -> Any:
        """The object whose arrays are the learner's state (checkpoints)."""
        raise NotImplementedError

    def _learn(self, proximity: np.ndarray, observed: Any) -> None:
        """Reward and Eq. 9 update of the previous action, now that its consequence is seen."""
        i_max = float_max(proximity) if proximity.ndim == 1 else float(proximity.max())
        reward = self.prev_speed * (1.0 - i_max)
        self._update(reward, observed)
        sums = self.sums  # sums += (reward, speed, i_max), in float arithmetic
        total_reward, total_speed, total_i_max = sums.tolist()
        sums[0] = total_reward + reward
        sums[1] = total_speed + self.prev_speed
        sums[2] = total_i_max + i_max
        self.count += 1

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

    def interrupt(self, step: int) -> None:
        """The robot missed the scans before `step` (frozen or cut off; the world parked and
        re-posed it): the last action's consequence is not seen, so that transition is not
        learnt (nor scored). The episode goes on; its Evaluation then has fewer `steps`
        than `last_step - first_step + 1`, which marks it as interrupted."""
        if self.done or self.prev_state is None:
            return
        self.prev_state = None
        self.interrupted += 1

    def _finish(self, step: int) -> EvaluationResult:
        self._end_episode()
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

    def last_reported(self) -> int:
        """Episodes 1..e are reported once episode e + 1 has begun."""
        return self.episode - 1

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
        arrays = {name: np.array(value) for name, value in vars(self._learner_state()).items()}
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
        learner = self._learner_state()
        for name, value in arrays.items():
            np.copyto(self.sums if name == "sums" else getattr(learner, name), value)
        self.episode, self.start_step = episode, int(scalars["start_step"])
        self.prev_action, self.count = int(scalars["prev_action"]), int(scalars["count"])
        self.prev_speed = float(scalars["prev_speed"])
        self.step_in_episode, self.prev_state, self.done = 0, None, False


class QTableAgent(QAgent):
    """The tabular Q-learner (the paper's Section IV-B): 2^9 binarised scans x 9 actions."""

    algorithm: Algorithm = "qlearn-table"

    def __init__(self, params: qtable.QTableParams, rng: np.random.Generator, episodes: int,
                 episode_steps: int = EVALUATION_STEPS) -> None:
        super().__init__(params, rng, episodes, episode_steps)
        self.table_params = params
        self.table = qtable.init(params, rng=rng)  # draws only with q_init_noise > 0

    def _observe(self, proximity: np.ndarray) -> Any:
        return int(qtable.encode_state(proximity, self.table_params.threshold))

    def _update(self, reward: float, observed: Any) -> None:
        qtable.update(self.table, self.table_params, self.prev_state, self.prev_action, reward,
                      observed)

    def _act(self, observed: Any) -> int:
        return int(qtable.act(self.rng, self.table, observed))

    def _end_episode(self) -> None:
        qtable.end_episode(self.table, self.table_params)

    def _learner_state(self) -> Any:
        return self.table


class QNetAgent(QAgent):
    """The network Q-learner (Section IV-C): the nine proximities in, one Q-value per action."""

    algorithm: Algorithm = "qlearn-nn"

    def __init__(self, params: qnet.QNetParams, rng: np.random.Generator, episodes: int,
                 episode_steps: int = EVALUATION_STEPS) -> None:
        super().__init__(params, rng, episodes, episode_steps)
        self.net_params = params
        self.net = qnet.init(rng, params)

    def _observe(self, proximity: np.ndarray) -> Any:
        return proximity

    def _update(self, reward: float, observed: Any) -> None:
        qnet.update(self.net, self.net_params, self.prev_state, self.prev_action, reward,
                    observed)

    def _act(self, observed: Any) -> int:
        return int(qnet.act(self.rng, self.net, self.net_params, observed))

    def _end_episode(self) -> None:
        qnet.end_episode(self.net, self.net_params)

    def _learner_state(self) -> Any:
        return self.net


def q_agent(algorithm: str, params: qtable.QTableParams | qnet.QNetParams,
            rng: np.random.Generator, episodes: int,
            episode_steps: int = EVALUATION_STEPS) -> QAgent:
    """The Q-learner named `algorithm` ("qlearn-table" or "qlearn-nn")."""
    if algorithm == "qlearn-table":
        assert isinstance(params, qtable.QTableParams)
        return QTableAgent(params, rng, episodes, episode_steps)
    assert isinstance(params, qnet.QNetParams)
    return QNetAgent(params, rng, episodes, episode_steps)


@dataclass(frozen=True)
class QTableSettings(qtable.QTableParams):
    """The table learner's settings (Table II) and its schedule."""

    episodes: int = setting(1000, "episodes to run (the paper's: 1000)", low=1, high=10**7)

    def __post_init__(self) -> None:
        check_ranges(self)
        super().__post_init__()


@dataclass(frozen=True)
class QNetSettings(qnet.QNetParams):
    """The network learner's settings (Table III) and its schedule."""

    episodes: int = setting(1500, "episodes to run (the paper's: 1500)", low=1, high=10**7)

    def __post_init__(self) -> None:
        check_ranges(self)
        super().__post_init__()


def _final(algorithm: str) -> Any:
    def rule(per_robot: Sequence[Sequence[Any]], settings: Any,
             expected: Sequence[int]) -> FinalPerformance:
        first, end = final_window(algorithm, max(expected, default=0))
        values = [float(e.fitness) for evs in per_robot for e in evs[first:end]]
        return FinalPerformance(values, (end - first) * len(per_robot),
                                f"mean reward of episodes {first}-{end - 1} of every robot")
    return rule


def _build_table(context: AgentContext, settings: QTableSettings) -> QTableAgent:
    return QTableAgent(settings, context.rng, settings.episodes, context.evaluation_steps)


def _build_net(context: AgentContext, settings: QNetSettings) -> QNetAgent:
    return QNetAgent(settings, context.rng, settings.episodes, context.evaluation_steps)


QTABLE_SPEC = LearnerSpec(
    name="qlearn-table", summary="tabular Q-learning, 512 binarised scans x 9 actions, "
    "softmax exploration (the paper's Section IV-B)", settings=QTableSettings,
    build=_build_table,
    scoring=Scoring(final=_final("qlearn-table"), learning_kinds=("episode",), rescore="reward"),
    batched="swarm_batch.forms:table4_qtable")  # Table IV's row (the batch engine)
QNET_SPEC = LearnerSpec(
    name="qlearn-nn", summary="Q-learning with a 9-input network, one Q-value per action "
    "(the paper's Section IV-C)", settings=QNetSettings,
    build=_build_net,
    scoring=Scoring(final=_final("qlearn-nn"), learning_kinds=("episode",), rescore="reward"),
    batched="swarm_batch.forms:table4_qnet")  # Table IV's row (the batch engine)
