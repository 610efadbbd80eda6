"""The paper's fixed numbers that several layers use, defined once.

An evaluation (PSO) or episode (Q-learning) lasts t_e = 20 s of 32 ms control periods: 625
control steps (Section III of the paper). The world, the agents, the learners' batched forms,
the leaderboard and the benchmarks all default to it from here.
"""

from __future__ import annotations

__all__ = ["CONTROL_PERIOD", "EVALUATION_STEPS"]

CONTROL_PERIOD = 0.032  # s, the robots' control step
EVALUATION_STEPS = 625  # control steps of one 20 s evaluation or episode
