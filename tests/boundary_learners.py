"""A plug-in learner that fails on purpose, for tests/ros/test_agent_boundaries.py.

It stands still for `good_steps` scans, then answers with what `mode` says: "nan" (a NaN
left wheel speed), "inf", "str" (a str right speed), "tuple" (a tuple, not a StepOutput)
or "raise" (a ValueError from on_scan). Registered as the learner "bad-learner" by the test
(an entry point in a folder of its own on PYTHONPATH), never by the lab.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from robot_agent.core.learner import AgentContext, LearnerSpec, StepOutput


@dataclass(frozen=True)
class BadSettings:
    mode: str = "nan"
    good_steps: int = 3


class BadLearner:
    def __init__(self, settings: BadSettings) -> None:
        self.settings = settings
        self.done = False
        self.total_evaluations = 1
        self.seen = 0

    def on_scan(self, step: int, proximity: np.ndarray) -> Any:
        self.seen += 1
        if self.seen <= self.settings.good_steps:
            return StepOutput(0.0, 0.0, 1)
        mode = self.settings.mode
        if mode == "raise":
            raise ValueError(f"told to fail at scan {self.seen}")
        if mode == "tuple":
            return (0.1, 0.1, 1)
        if mode == "str":
            return StepOutput(0.0, "fast", 1)  # type: ignore[arg-type]
        return StepOutput(math.inf if mode == "inf" else math.nan, 0.0, 1)


def _build(context: AgentContext, settings: BadSettings) -> BadLearner:
    return BadLearner(settings)


SPEC = LearnerSpec(name="bad-learner", summary="fails on purpose (tests)",
                   settings=BadSettings, build=_build)
