"""A task of a Table IV row run on the batch engines: its runs stacked in one batch.

How a row's final performance (one value per run, the samples of the box plots and of the
Mann-Whitney tests) is computed:
- PSO: the mean of the final evaluations of the swarm best (40 per learning robot; with 4
  robots every robot's 40 count); 100 runs per row.
- Q-learning: per robot, the mean reward of the final window of episodes (table: the last
  200 of 1000; network: episodes 1000-1500 of 1500; `robot_agent.core.q_agent.final_window`, the
  same rule as the run monitor's, also for shorter runs); a run's value is the mean over its
  robots. 20 runs (table) and 100 runs (network) per row. The table also gives the std of
  the single episodes' rewards pooled over the window, runs and robots (the spread the
  paper's Figs. 7-10 show).

Seeds: every row's generators come from ``--seed``: ``generator(seed, "repro.learner",
row)`` drives the learning core (the PSO swarm of all runs, or the Q-learners' softmax
draws and network initialisations), ``"repro.world"`` and ``"repro.final-world"`` (with the
row's index) seed the batch engines. The network-Q rows, the long ones, are split into
blocks of `Row.block` (10) runs, block b with its own streams ``generator(seed,
"repro.learner", row, b)`` and ``"repro.world", row, b``; the other rows are one block.
So a row's numbers depend on the seed, its settings and (within a block) its runs, not on
which other rows are selected, nor on ``--jobs`` or ``--cluster``, which only decide how
blocks are grouped into tasks (`swarmlab.repro.plan.plan_tasks`) and where those run.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from robot_agent.core import qnet, qtable
from robot_agent.core.q_agent import final_window
from sim_server.world.batch import BatchWorld
from sim_server.world.config import WorldConfig
from swarm_batch.pso_batch import run_pso_batch
from swarm_batch.q_batch import Block, run_q_blocks
from swarm_batch.rows import ROW_BY_KEY, Row, RowResult, Settings, Task, blocks_of
from swarm_common.rng import generator

__all__ = ["SATURATED", "network_saturation", "run_row", "run_task"]

def _seed(seed: int, purpose: str, row: Row, *block: int) -> int:
    return int(generator(seed, purpose, row.index, *block).integers(2**62))


def run_task(task: Task, settings: Settings,
             progress: Callable[[int], None] | None = None) -> RowResult:
    """Run the task's blocks of runs (stacked in one batch) and return their records.

    A row of one block is one batch of all its runs with the row's streams; block b of a
    split row has its own: ``generator(seed, "repro.learner", row, b)``, engine seed from
    ``generator(seed, "repro.world", row, b)``. So a run's numbers depend on the seed, the
    settings and its block, not on how blocks are grouped into tasks.
    """
    row = ROW_BY_KEY[task.key]
    sizes = blocks_of(row, settings)[task.first:task.end]
    runs = sum(sizes)
    config = settings.world(row)
    start, cpu = time.perf_counter(), time.process_time()
    arrays: dict[str, np.ndarray]
    if row.algorithm == "pso":
        if row.block is not None:
            raise NotImplementedError("PSO rows are one batch")
        assert row.control is not None
        res = run_pso_batch(
            config, row.control, runs, generator(settings.seed, "repro.learner", row.index),
            _seed(settings.seed, "repro.world", row),
            _seed(settings.seed, "repro.final-world", row), params=settings.pso_params(),
            learners=row.learners, evaluation_steps=settings.evaluation_steps,
            final_evaluations=settings.final_evaluations, progress=progress,
            reward_speeds=settings.reward_speeds)  # type: ignore[arg-type]
        arrays = {"final": res.final, "final_evaluations": res.final_evaluations,
                  "history": res.history, "best_position": res.best_position,
                  "evaluation_time": res.evaluation_time,
                  "wall_clock_time": res.wall_clock_time, "evaluations": res.evaluations}
        robot_steps = res.robot_steps
    else:
        episodes = settings.episodes(row)
        params: qtable.QTableParams | qnet.QNetParams = (
            settings.qtable_params() if row.algorithm == "qlearn-table"
            else settings.qnet_params())
        if row.block is None:
            blocks = [Block(runs, generator(settings.seed, "repro.learner", row.index),
                            _seed(settings.seed, "repro.world", row))]
        else:
            blocks = [Block(n, generator(settings.seed, "repro.learner", row.index, b),
                            _seed(settings.seed, "repro.world", row, b))
                      for b, n in zip(range(task.first, task.end), sizes, strict=True)]
        parts = run_q_blocks(row.algorithm, config, blocks, episodes, params=params,
                             episode_steps=settings.evaluation_steps, progress=progress,
                             reward_speeds=settings.reward_speeds)  # type: ignore[arg-type]
        reward = np.concatenate([q.reward for q in parts])
        first, end = final_window(row.algorithm, episodes)
        per_robot = reward[:, :, first:end].mean(axis=2)
        arrays = {"final": per_robot.mean(axis=1), "final_per_robot": per_robot,
                  "reward": reward, "f_v": np.concatenate([q.f_v for q in parts]),
                  "f_i": np.concatenate([q.f_i for q in parts]),
                  "episode_time": parts[0].episode_time, "window": np.array([first, end])}
        if row.algorithm == "qlearn-nn":
            nets = [q.weights for q in parts if q.weights is not None]
            w1, b1, w2, b2 = (np.concatenate(w) for w in zip(*nets, strict=True))
            arrays.update(network_saturation(w1, b1, w2, b2, config))
        robot_steps = sum(q.robot_steps for q in parts)
    meta = settings.row_meta(row)
    meta.update(wall_s=time.perf_counter() - start, cpu_s=time.process_time() - cpu,
                robot_steps=int(robot_steps), tasks=1)
    return RowResult(row, arrays, meta)


SATURATED = 5.0  # |pre-activation| beyond which a sigmoid's slope is < 0.0066 (of 0.25)
_PROBES = 256  # scans per arena of the probe set


def network_saturation(w1: np.ndarray, b1: np.ndarray, w2: np.ndarray, b2: np.ndarray,
                       config: WorldConfig) -> dict[str, np.ndarray]:
    """How saturated each run's final networks are, on a fixed probe set of scans (the noisy
    readings of random poses in the row's arena, seeded): per run (runs,), the fraction of
    hidden and of output pre-activations beyond +-`SATURATED` (units that hardly learn any
    more), and whether any weight is non-finite (``diverged``). Weights (runs, robots, ...)
    as `qnet.QNetState`'s."""
    probe = BatchWorld(config, _PROBES, 20261216).proximity()
    x = probe.reshape(-1, w1.shape[-1])  # (P, 9)
    with np.errstate(all="ignore"):
        z = np.einsum("rnhk,pk->rnph", w1, x) + b1[:, :, None, :]
        h = 1.0 / (1.0 + np.exp(-z))
        o = np.einsum("rnah,rnph->rnpa", w2, h) + b2[:, :, None, :]
    finite = np.isfinite(w1).all(axis=(1, 2, 3)) & np.isfinite(w2).all(axis=(1, 2, 3))
    finite &= np.isfinite(b1).all(axis=(1, 2)) & np.isfinite(b2).all(axis=(1, 2))
    return {"hidden_saturation": (np.abs(z) > SATURATED).mean(axis=(1, 2, 3)),
            "output_saturation": (np.abs(o) > SATURATED).mean(axis=(1, 2, 3)),
            "diverged": ~finite}


def run_row(row: Row, settings: Settings,
            progress: Callable[[int], None] | None = None) -> RowResult:
    """Run every run of one row (all its blocks stacked in one batch) and return its records."""
    return run_task(Task(row.key, 0, len(blocks_of(row, settings))), settings, progress)
