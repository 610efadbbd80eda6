"""The built-in learners' batched forms (`LearnerSpec.batched`): their Table IV rows.

`./swarm repro leaderboard` runs a learner through its batched form where it has one that
covers the job. The paper's three learners have theirs here, below the experiments, so
that their specs (`robot_agent.core.pso_agent`, `q_agent`) name a layer they may: each runs
the learner's Table IV row (`rows.ROW_BY_KEY`, as `./swarm repro table4` runs it) for the
job's robot count and seed, with the learner's default settings; for other settings, or a
robot count without a row, it declines (None) and the generic driver runs the learner.
"""

from __future__ import annotations

import numpy as np

from robot_agent.core.learner import BatchedRuns, BatchJob
from sim_server.world.config import WorldConfig
from swarm_batch.rows import ROW_BY_KEY, Settings
from swarm_batch.tasks import run_row
from swarm_common.series import moving_mean

__all__ = ["table4_pso", "table4_qnet", "table4_qtable"]

_PERIOD = WorldConfig().control_period  # s: the batch engine's worlds use the default


def _table4_row(pattern: str, job: BatchJob) -> BatchedRuns | None:
    """The Table IV row `pattern` (e.g. "pso-cc-{n}") for the job's robot count, run as `repro
    table4` runs it; None (the generic driver then) for settings other than the learner's
    defaults, or a robot count without a row."""
    row = ROW_BY_KEY.get(pattern.format(n=job.robots))
    if row is None or not job.defaults:
        return None
    settings = Settings(seed=job.seed, runs=job.runs, scale=job.scale,
                        evaluation_steps=job.evaluation_steps)
    a = run_row(row, settings).arrays
    t_e = settings.evaluation_steps * _PERIOD
    if row.algorithm == "pso":
        # history (iterations, runs): the swarm best after each iteration (the shared-best
        # curve), at the evaluation time per robot `wall_clock_time` (Eq. 8).
        y = np.nanmean(a["history"], axis=1)
        t = np.asarray(a["wall_clock_time"], dtype=np.float64)
        budget = float(t[-1]) + settings.final_evaluations * t_e
    else:
        reward = a["reward"]  # (runs, robots, episodes): the mean curve
        y = moving_mean(reward.mean(axis=(0, 1)), 20)
        t = np.arange(1, reward.shape[2] + 1) * t_e
        budget = float(t[-1])
    return BatchedRuns(np.asarray(a["final"], dtype=np.float64), t, y, budget,
                       f"batched (table4 row {row.key})")


def table4_pso(job: BatchJob) -> BatchedRuns | None:
    """pso's batched form (`LearnerSpec.batched`): Table IV's PSO CC row."""
    return _table4_row("pso-cc-{n}", job)


def table4_qtable(job: BatchJob) -> BatchedRuns | None:
    """qlearn-table's batched form: Table IV's table Q-learning row."""
    return _table4_row("qtable-{n}", job)


def table4_qnet(job: BatchJob) -> BatchedRuns | None:
    """qlearn-nn's batched form: Table IV's network Q-learning row."""
    return _table4_row("qnet-{n}", job)
