"""The Gymnasium loop on board: the lab's `Learner` protocol around a `PolicySearch`.

The agent node calls ``on_scan(step, proximity)`` once per control step and sends back the
command; a Gymnasium learner wants ``reset()`` and ``step(action)``. `OnboardLearner` turns
the first into the second, with the environment's own contract (``swarmlab/
ObstacleAvoidance-v0``, `swarmlab.envs.task`), so the search sees on a robot what it sees
on the batch engine:

- an episode starts with a settling step: zero speed and a new evaluation id, which asks the
  world to re-pose the robot at random (the scan it answers was taken at the old pose);
- the next scan, at rest at the new pose, is the reset observation (`start_episode`);
- every scan after it answers the previous action: the observation of ``step()``, its reward
  ``|v_l + v_r| / 2 * (1 - i_max)`` with the commanded speeds of that action (as the
  WheelSpeeds message carries them, float32) and this scan's proximities, ``terminated``
  False, ``truncated`` once `evaluation_steps` actions are taken;
- the scan that answers an episode's last action is the next episode's settling scan.

Observations are the scans as float32, as the environment's `Box(0, 1, (9,), float32)`. Each
finished episode is reported as an Evaluation of the same kind ("candidate" or "final"),
fitness its mean reward, f_v and f_i the means of the two factors, so `./swarm bag rescore`
recomputes it from the recorded scans and commands (``Scoring(rescore="reward")``).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces

from robot_agent.core.learner import EvaluationResult, StepOutput
from swarmlab_gym_xnes.search import PolicySearch

__all__ = ["OnboardLearner", "task_spaces"]


def task_spaces() -> tuple[spaces.Box, spaces.Box]:
    """The obstacle-avoidance environment's observation and action spaces (continuous
    actions), without importing the environment (and the batch engine) into the agent."""
    return (spaces.Box(0.0, 1.0, (9,), dtype=np.float32),
            spaces.Box(-1.0, 1.0, (2,), dtype=np.float32))


class OnboardLearner:
    """One robot's `PolicySearch`, fed scan by scan (`robot_agent.core.learner.Learner`)."""

    def __init__(self, search: PolicySearch, evaluation_steps: int) -> None:
        self.search, self.evaluation_steps = search, evaluation_steps
        self.phase = "settle"  # "settle": a settling step next; "reset"; "act"
        self.evaluation = 0  # the id of the evaluation (episode) under way
        self.actions = 0  # actions taken in the episode under way
        self.prev_speed = 0.0  # |v_l + v_r| / 2 of the last command
        self.sums = [0.0, 0.0, 0.0]  # reward, speed term, i_max: added in step order
        self.start_step = 0
        self._done = False

    @property
    def done(self) -> bool:
        return self._done

    @property
    def total_evaluations(self) -> int:
        return self.search.total_episodes

    def on_scan(self, step: int, proximity: np.ndarray) -> StepOutput:
        proximity = np.asarray(proximity, dtype=np.float64)
        if self._done:
            return StepOutput(0.0, 0.0, self.evaluation)
        observation = proximity.astype(np.float32)
        out = StepOutput(0.0, 0.0, self.evaluation)
        if self.phase == "act":  # this scan answers the last action
            i_max = float(proximity.max())
            reward = self.prev_speed * (1.0 - i_max)
            self.sums[0] += reward
            self.sums[1] += self.prev_speed
            self.sums[2] += i_max
            truncated = self.actions >= self.evaluation_steps
            episode = self.search.observe(observation, reward, False, truncated, {})
            if not truncated:
                return self._command(self.search.act(observation))
            assert episode is not None
            n = self.actions
            out.finished.append(EvaluationResult(
                episode.kind, episode.generation, episode.index, self.evaluation,
                self.sums[0] / n, self.sums[1] / n, self.sums[2] / n, n, self.start_step,
                step - 1, episode.theta))
            self.phase = "settle"
        if self.phase == "settle":  # zero speed, a new evaluation id: the world re-poses
            if self.search.done:
                self._done = True
                return out
            self.evaluation += 1
            out.evaluation = self.evaluation
            self.phase = "reset"
            return out
        # "reset": at rest at the new pose, the episode's first observation
        self.search.start_episode(observation, {})
        self.start_step, self.actions = step, 0
        self.sums = [0.0, 0.0, 0.0]
        return self._command(self.search.act(observation))

    def _command(self, action: Any) -> StepOutput:
        left, right = (float(v) for v in np.asarray(action, dtype=np.float32))
        self.prev_speed = abs(left + right) * 0.5
        self.actions += 1
        self.phase = "act"
        return StepOutput(left, right, self.evaluation)
