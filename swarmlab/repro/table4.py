"""`./swarm repro table4`: the ten rows of the paper's Table IV, their tests and figures.

Rows (keys), in the paper's order, plus the control experiment of Fig. 6:

    pso-dd-1 pso-cd-1 pso-cc-1 pso-dd-4 pso-cd-4 pso-cc-4   PSO, controller, robots
    qtable-1 qnet-1 qtable-4 qnet-4                         Q-learning, robots
    pso-cc-1+3                                              1 CC learner + 3 avoiders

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
blocks are grouped into tasks (`plan_tasks`) and where those run.

Work: a task is a run of consecutive blocks of one row, stacked in one batch
(`run_task`); with one process every row is one task, with J processes (or a cluster's J
worker threads) rows that can be split are cut into tasks of about half a worker's share
of the whole, and tasks run longest first, so that the workers finish together.

Results: one ``rows/<key>.npz`` per row in the output folder (written as soon as the row is
done; ``--resume`` keeps those made with the same settings), then ``table4.md``,
``table4.csv`` and the figures, regenerated after every row.
"""

from __future__ import annotations

import argparse
import csv
import functools
import hashlib
import io
import itertools
import json
import math
import multiprocessing as mp
import queue
import sys
import time
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from robot_agent.core import pso, qnet, qnet_kernel, qtable
from robot_agent.core.controller import Control
from robot_agent.core.learner import learner
from robot_agent.core.q_agent import final_window
from sim_server.world.batch import BatchWorld
from sim_server.world.config import WorldConfig
from swarm_common.rng import generator
from swarmlab.repro.pso_batch import (
    EVALUATION_STEPS,
    FINAL_EVALUATIONS,
    pso_steps,
    run_pso_batch,
)
from swarmlab.repro.q_batch import Block, q_steps, run_q_blocks
from swarmlab.repro.stats import COMPARISONS, compare, summarise

__all__ = [
    "ROWS",
    "Row",
    "RowResult",
    "Settings",
    "Task",
    "add_table4_arguments",
    "blocks_of",
    "load_row",
    "makespan",
    "merge_tasks",
    "plan_tasks",
    "row_cost",
    "row_samples",
    "run_row",
    "run_rows",
    "run_task",
    "table4_main",
    "task_cost",
    "task_share",
    "write_report",
]

Algorithm = Literal["pso", "qlearn-table", "qlearn-nn"]


@dataclass(frozen=True)
class Row:
    key: str
    algorithm: Algorithm
    control: Control | None  # PSO's controller discretisation
    robots: int  # robots in the arena
    learners: int  # of which learning
    runs: int  # the paper's runs per row
    sensors: str
    speeds: str
    paper_mean: float | None
    paper_std: float | None
    # Runs per block for rows split over processes / cluster workers: each block of runs has
    # its own streams (see "Seeds" above). None: the row's runs are one batch.
    block: int | None = None

    @property
    def index(self) -> int:
        """The row's place in `ROWS`: its seed index (fixed, whatever rows are selected)."""
        return next(i for i, r in enumerate(ROWS) if r.key == self.key)

    @property
    def label(self) -> str:
        if self.algorithm == "pso":
            who = f"{self.robots} rob" if self.learners == self.robots else \
                f"{self.learners} learning + {self.robots - self.learners} avoiding"
            return f"PSO {self.control.upper() if self.control else ''}, {who}"
        name = "table-Q" if self.algorithm == "qlearn-table" else "network-Q"
        return f"{name}, {self.robots} rob"


ROWS: tuple[Row, ...] = (
    Row("pso-dd-1", "pso", "dd", 1, 1, 100, "discrete", "discrete", 0.72, 0.04),
    Row("pso-cd-1", "pso", "cd", 1, 1, 100, "continuous", "discrete", 0.81, 0.02),
    Row("pso-cc-1", "pso", "cc", 1, 1, 100, "continuous", "continuous", 0.82, 0.02),
    Row("pso-dd-4", "pso", "dd", 4, 4, 100, "discrete", "discrete", 0.65, 0.03),
    Row("pso-cd-4", "pso", "cd", 4, 4, 100, "continuous", "discrete", 0.72, 0.03),
    Row("pso-cc-4", "pso", "cc", 4, 4, 100, "continuous", "continuous", 0.73, 0.03),
    Row("qtable-1", "qlearn-table", None, 1, 1, 20, "discrete", "discrete", 0.72, 0.15),
    Row("qnet-1", "qlearn-nn", None, 1, 1, 100, "continuous", "discrete", 0.73, 0.25, 10),
    Row("qtable-4", "qlearn-table", None, 4, 4, 20, "discrete", "discrete", 0.55, 0.17),
    Row("qnet-4", "qlearn-nn", None, 4, 4, 100, "continuous", "discrete", 0.72, 0.22, 10),
    # Fig. 6's control experiment (not a row of Table IV; the paper gives no mean).
    Row("pso-cc-1+3", "pso", "cc", 4, 1, 100, "continuous", "continuous", None, None),
)
ROW_BY_KEY = {r.key: r for r in ROWS}
# The paper's episodes of each Q-learner: its settings' default (`./swarm learners`).
EPISODES = {name: int(learner(name).settings().episodes) for name in ("qlearn-table", "qlearn-nn")}


@dataclass(frozen=True)
class Settings:
    """What a row's numbers depend on besides its key."""

    seed: int = 1
    runs: int | None = None  # None: the paper's runs per row
    row_runs: tuple[tuple[str, int], ...] = ()  # per-row overrides (key, runs) of `runs`
    scale: float = 1.0  # PSO iterations and Q episodes (and the network's learning episodes)
    evaluation_steps: int = EVALUATION_STEPS
    final_evaluations: int = FINAL_EVALUATIONS
    wheel_acceleration: float = 0.0  # WorldConfig's; 0: the kinematic drive
    qtable_schedule: str = "step"  # QTableParams.schedule: "step" (Table II per step), "state"
    # Further learner settings (name, value) over the defaults (`./swarm repro ablation`'s
    # readings); empty for Table IV.
    qtable_options: tuple[tuple[str, Any], ...] = ()
    qnet_options: tuple[tuple[str, Any], ...] = ()
    world_options: tuple[tuple[str, Any], ...] = ()  # further WorldConfig settings
    reward_speeds: str = "command"  # the fitness's speed term: "command" or "encoder"

    def world(self, row: Row) -> WorldConfig:
        return WorldConfig(**{"robots": row.robots, "wheel_acceleration": self.wheel_acceleration,
                              **dict(self.world_options)})

    def runs_of(self, row: Row) -> int:
        override = dict(self.row_runs).get(row.key)
        if override is not None:
            return override
        return row.runs if self.runs is None else self.runs

    def pso_params(self) -> pso.PsoParams:
        return pso.PsoParams(iterations=max(1, round(30 * self.scale)))

    def episodes(self, row: Row) -> int:
        return max(1, round(EPISODES[row.algorithm] * self.scale))

    def qtable_params(self) -> qtable.QTableParams:
        return qtable.QTableParams(**{"schedule": self.qtable_schedule,
                                      **dict(self.qtable_options)})

    def qnet_params(self) -> qnet.QNetParams:
        return qnet.QNetParams(**{"learning_episodes": max(1, round(1000 * self.scale)),
                                  **dict(self.qnet_options)})

    def row_meta(self, row: Row) -> dict[str, Any]:
        """The settings that make a row's numbers (for --resume)."""
        return {"key": row.key, "seed": self.seed, "runs": self.runs_of(row),
                "scale": self.scale, "evaluation_steps": self.evaluation_steps,
                "final_evaluations": self.final_evaluations,
                "wheel_acceleration": self.wheel_acceleration,
                **({"qtable_schedule": self.qtable_schedule} if row.algorithm == "qlearn-table"
                   else {}),
                **({"qtable_options": [list(o) for o in self.qtable_options]}
                   if self.qtable_options and row.algorithm == "qlearn-table" else {}),
                **({"qnet_options": [list(o) for o in self.qnet_options]}
                   if self.qnet_options and row.algorithm == "qlearn-nn" else {}),
                **({"world_options": [list(o) for o in self.world_options]}
                   if self.world_options else {}),
                **({"reward_speeds": self.reward_speeds}
                   if self.reward_speeds != "command" else {}),
                **({"block": row.block} if row.block is not None else {})}

    def sequential_steps(self, row: Row) -> int:
        if row.algorithm == "pso":
            return pso_steps(self.pso_params(), self.evaluation_steps)
        return q_steps(self.episodes(row), self.evaluation_steps)


@dataclass
class RowResult:
    row: Row
    arrays: dict[str, np.ndarray]
    meta: dict[str, Any]


def _seed(seed: int, purpose: str, row: Row, *block: int) -> int:
    return int(generator(seed, purpose, row.index, *block).integers(2**62))


def blocks_of(row: Row, settings: Settings) -> list[int]:
    """The runs of each block of the row: `row.block` runs each (the last one what is left),
    or one block of all its runs."""
    runs = settings.runs_of(row)
    if row.block is None:
        return [runs]
    return [min(row.block, runs - first) for first in range(0, runs, row.block)]


@dataclass(frozen=True)
class Task:
    """Blocks ``first .. end - 1`` of a row: the unit of work of a process or cluster worker."""

    key: str
    first: int
    end: int


def tasks_of(row: Row, settings: Settings, pieces: int = 1) -> list[Task]:
    """The row's blocks in ``pieces`` tasks of consecutive blocks, as even as possible."""
    n = len(blocks_of(row, settings))
    pieces = max(1, min(pieces, n))
    cuts = [round(i * n / pieces) for i in range(pieces + 1)]
    return [Task(row.key, a, b) for a, b in itertools.pairwise(cuts)]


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


# Records of a row's runs, concatenated in run order when its tasks are merged.
_PER_RUN = ("final", "final_per_robot", "reward", "f_v", "f_i", "final_evaluations",
            "best_position", "evaluations", "hidden_saturation", "output_saturation",
            "diverged")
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


def merge_tasks(parts: list[tuple[Task, RowResult]]) -> RowResult:
    """One row's result from its tasks' (any order): runs in block order, costs summed."""
    parts = sorted(parts, key=lambda p: p[0].first)
    first = parts[0][1]
    if len(parts) == 1:
        return first
    arrays = {k: (np.concatenate([r.arrays[k] for _, r in parts]) if k in _PER_RUN else v)
              for k, v in first.arrays.items()}
    meta = dict(first.meta)
    for k in ("wall_s", "cpu_s", "robot_steps", "tasks"):
        meta[k] = sum(r.meta[k] for _, r in parts)
    return RowResult(first.row, arrays, meta)


def run_row(row: Row, settings: Settings,
            progress: Callable[[int], None] | None = None) -> RowResult:
    """Run every run of one row (all its blocks stacked in one batch) and return its records."""
    return run_task(Task(row.key, 0, len(blocks_of(row, settings))), settings, progress)


def save_row(result: RowResult, folder: Path) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{result.row.key}.npz"
    tmp = path.with_suffix(".tmp.npz")
    arrays: dict[str, Any] = {"meta": np.array(json.dumps(result.meta)), **result.arrays}
    np.savez_compressed(tmp, **arrays)
    tmp.replace(path)
    return path


def load_row(path: Path) -> RowResult | None:
    try:
        with np.load(path) as data:
            meta = json.loads(str(data["meta"]))
            arrays = {k: data[k] for k in data.files if k != "meta"}
    except (OSError, ValueError, KeyError):
        return None
    row = ROW_BY_KEY.get(meta.get("key", ""))
    return None if row is None else RowResult(row, arrays, meta)


def row_samples(results: dict[str, RowResult]) -> dict[str, np.ndarray]:
    """Per-run final performance of every row: the samples of the tests and box plots."""
    return {k: r.arrays["final"] for k, r in results.items()}


# ----------------------------------------------------------------------------- report

def _fmt(x: float | None, digits: int = 3) -> str:
    return "—" if x is None or not math.isfinite(x) else f"{x:.{digits}f}"


def _fmt_p(p: float | None) -> str:
    if p is None or not math.isfinite(p):
        return "—"
    return f"{p:.2g}" if p >= 1e-3 else f"{p:.1e}"


def table_rows(results: dict[str, RowResult]) -> list[dict[str, Any]]:
    out = []
    for row in ROWS:
        res = results.get(row.key)
        if res is None:
            continue
        s = summarise(res.arrays["final"])
        std_ep = math.nan
        if row.algorithm != "pso":
            first, end = (int(x) for x in res.arrays["window"])
            std_ep = float(np.std(res.arrays["reward"][:, :, first:end]))
        diff = s.mean - row.paper_mean if row.paper_mean is not None else math.nan
        out.append({
            "key": row.key, "algorithm": "PSO" if row.algorithm == "pso" else
            ("Q-learning (table)" if row.algorithm == "qlearn-table" else "Q-learning (network)"),
            "sensors": row.sensors, "speeds": row.speeds, "robots": row.robots,
            "learners": row.learners, "runs": res.meta["runs"], "n": s.n, "mean": s.mean,
            "std": s.std, "median": s.median,
            "paper_mean": row.paper_mean if row.paper_mean is not None else math.nan,
            "paper_std": row.paper_std if row.paper_std is not None else math.nan,
            "diff": diff, "std_episodes": std_ep, "wall_s": res.meta["wall_s"],
            "cpu_s": float(res.meta.get("cpu_s", math.nan)), "tasks": res.meta.get("tasks", 1),
            "robot_steps": res.meta["robot_steps"]})
    return out


def write_report(results: dict[str, RowResult], out: Path, settings: Settings,
                 command: str, wall_s: float | None = None, figures: bool = True) -> str:
    """table4.md, table4.csv (and the figures) from the rows in `results`; returns the md."""
    out.mkdir(parents=True, exist_ok=True)
    rows = table_rows(results)
    fields = ["key", "algorithm", "sensors", "speeds", "robots", "learners", "runs", "n",
              "mean", "std", "median", "paper_mean", "paper_std", "diff", "std_episodes",
              "wall_s", "cpu_s", "tasks", "robot_steps"]
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=fields, lineterminator="\n")
    writer.writeheader()
    for r in rows:
        writer.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})
    (out / "table4.csv").write_text(buf.getvalue())

    tests = compare(row_samples(results))
    lines = [
        "# Table IV, reproduced on the batch engine",
        "",
        f"Command: `{command}`  ",
        f"Seed {settings.seed}; runs per row: "
        + ("the paper's (100 PSO, 20 table-Q, 100 network-Q)" if settings.runs is None
           else str(settings.runs))
        + "".join(f", {k} {n}" for k, n in settings.row_runs)
        + f"; scale {settings.scale:g} (PSO iterations "
        f"{settings.pso_params().iterations}, episodes {EPISODES['qlearn-table']}/"
        f"{EPISODES['qlearn-nn']} x scale); evaluations of {settings.evaluation_steps} steps "
        f"(+1 settling step), {settings.final_evaluations} final evaluations; drive: "
        + (f"torque-limited, wheel_acceleration {settings.wheel_acceleration:g} m/s^2"
           if settings.wheel_acceleration else "kinematic (wheel_acceleration 0)")
        + ("; table-Q schedules per state" if settings.qtable_schedule == "state" else "")
        + ".  ",
        f"Written {time.strftime('%Y-%m-%d %H:%M:%S')}"
        + (f"; wall time {wall_s:.0f} s" if wall_s is not None else "") + ".",
        "",
        "Final performance per run (PSO: mean of the final evaluations of the swarm best; "
        "Q: mean reward of the final window of episodes, averaged over the run's robots); "
        "mean and std (ddof 0) over runs. `std ep.`: std of single episodes' rewards in the "
        "final window, pooled over runs and robots.",
        "",
        "| row | algorithm | sensors | speeds | N_rob | runs | mean | std | paper mean | "
        "paper std | diff | std ep. |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        robots = str(r["robots"]) if r["learners"] == r["robots"] else \
            f"{r['learners']}+{r['robots'] - r['learners']}"
        lines.append(
            f"| {r['key']} | {r['algorithm']} | {r['sensors']} | {r['speeds']} | {robots} | "
            f"{r['runs']} | {_fmt(r['mean'])} | {_fmt(r['std'])} | {_fmt(r['paper_mean'], 2)} "
            f"| {_fmt(r['paper_std'], 2)} | {_fmt(r['diff'], 3)} | {_fmt(r['std_episodes'])} |")
    lines += ["", "## Mann-Whitney U tests (two-sided, per-run final performance)", "",
              "| comparison | rows | medians | p (ours) | p (paper) | paper |",
              "|---|---|---|---|---|---|"]
    samples = row_samples(results)
    for c, p in tests:
        med = f"{np.median(samples[c.a]):.3f} / {np.median(samples[c.b]):.3f}"
        lines.append(f"| {c.name} | {c.a} vs {c.b} | {med} | {_fmt_p(p)} | "
                     f"{_fmt_p(c.paper_p)} | {c.paper_says} |")
    missing = [c.name for c in COMPARISONS if c.a not in samples or c.b not in samples]
    if missing:
        lines += ["", "Not computed (rows not run): " + "; ".join(missing) + "."]
    lines += ["", "## Cost", "",
              "Per row, summed over its tasks (a long row is split into tasks of blocks of "
              "runs, run side by side): wall time of the tasks, their process CPU time.", "",
              "| row | tasks | wall s | CPU s | robot-steps | robot-steps per CPU s |",
              "|---|---|---|---|---|---|"]
    for r in rows:
        rate = r["robot_steps"] / r["cpu_s"] if r["cpu_s"] > 0 else math.nan
        lines.append(f"| {r['key']} | {r['tasks']} | {r['wall_s']:.0f} | {_fmt(r['cpu_s'], 0)} "
                     f"| {r['robot_steps']:.3g} | {rate:.3g} |")
    if figures:
        from swarmlab.repro.figures import write_figures

        names = write_figures(results, out)
        lines += ["", "## Figures", ""] + [f"- [{n}]({n})" for n in names]
    text = "\n".join(lines) + "\n"
    (out / "table4.md").write_text(text)
    return text


def print_summary(results: dict[str, RowResult], stream: Any = sys.stdout) -> None:
    rows = table_rows(results)
    print(f"{'row':<12} {'runs':>4} {'mean':>6} {'std':>6} {'paper':>6} {'diff':>7} "
          f"{'wall s':>7}", file=stream)
    for r in rows:
        print(f"{r['key']:<12} {r['runs']:>4} {r['mean']:6.3f} {r['std']:6.3f} "
              f"{_fmt(r['paper_mean'], 2):>6} {_fmt(r['diff']):>7} {r['wall_s']:7.0f}",
              file=stream)
    for c, p in compare(row_samples(results)):
        print(f"Mann-Whitney {c.name}: p = {_fmt_p(p)} (paper {_fmt_p(c.paper_p)}, "
              f"{c.paper_says})", file=stream)


# ----------------------------------------------------------------------------- progress

# Cost model: CPU seconds per sequential step of a row's whole batch, a fixed part plus a
# part per robot stepped (measured on this machine, 2026-12, `./swarm bench repro_rows`):
# for the progress bar's ETA and for splitting long rows into tasks (never for results).
def row_cost(row: Row, settings: Settings) -> float:
    """Estimated CPU seconds of a row (quiet machine), as one task."""
    return task_cost(Task(row.key, 0, len(blocks_of(row, settings))), settings)


def task_cost(task: Task, settings: Settings) -> float:
    """Estimated CPU seconds of a task (quiet machine). The network learners run in lanes of
    `qnet_kernel.LANES` (`q_batch`): a task pays for its learners rounded up to whole
    chunks, so where a row is cut changes its cost."""
    row = ROW_BY_KEY[task.key]
    runs = sum(blocks_of(row, settings)[task.first:task.end])
    steps = settings.sequential_steps(row)
    if row.algorithm == "pso":
        worlds = runs * math.ceil(20 / row.learners)  # the learning rounds' arenas
        per_robot = 2.1e-7 if row.robots == 1 else 2.7e-7  # with others: more rays to cast
        return steps * (1e-5 + per_robot * worlds * row.robots)
    robots = runs * row.robots
    if row.algorithm == "qlearn-table":
        return steps * (5e-6 + 2.5e-7 * robots)
    lanes = qnet_kernel.chunks(robots) * qnet_kernel.LANES
    learning = min(1.0, settings.qnet_params().learning_episodes / settings.episodes(row))
    return steps * (5e-6 + robots * 2e-7 + lanes * (5e-7 * learning
                                                    + 2.5e-7 * (1.0 - learning)))


def task_share(task: Task, settings: Settings) -> float:
    """The task's share of its row's runs."""
    sizes = blocks_of(ROW_BY_KEY[task.key], settings)
    return sum(sizes[task.first:task.end]) / sum(sizes)


_PLANS = 2000  # at most this many ways to cut the rows are compared


def makespan(costs: list[float], workers: int) -> float:
    """The finishing time of tasks of these costs on ``workers``, longest first, each to the
    worker free first (what `run_rows` does)."""
    load = [0.0] * max(1, workers)
    for c in sorted(costs, reverse=True):
        load[load.index(min(load))] += c
    return max(load)


def plan_tasks(rows: list[Row], settings: Settings, workers: int) -> list[Task]:
    """The rows' tasks for ``workers`` parallel workers, longest first.

    One task per row on one worker (every block of a row stacked: the cheapest); on more,
    rows that can be split (`Row.block`) are cut into tasks of about half a worker's share
    of the whole, so that the workers finish together: of the ways to cut them at block
    boundaries, the one whose estimated finishing time (`makespan` of `task_cost`) is the
    least, then the least CPU (a network row cut where its learners fill whole lanes costs
    less). Which tasks there are changes only speed, never numbers.
    """
    whole = {r.key: row_cost(r, settings) for r in rows}
    total = sum(whole.values())
    fixed: list[Task] = []
    options: list[list[list[Task]]] = []
    for row in rows:
        n = len(blocks_of(row, settings))
        pieces = 1 if workers <= 1 or total <= 0 else \
            max(1, min(n, math.ceil(whole[row.key] / (total / (2 * workers)))))
        if pieces == 1:
            fixed.append(Task(row.key, 0, n))
            continue
        even = tasks_of(row, settings, pieces)
        cuts = [list(c) for c in itertools.islice(
            itertools.combinations(range(1, n), pieces - 1), _PLANS)]
        if math.comb(n - 1, pieces - 1) > _PLANS:
            cuts = []
        ways = [even] + [[Task(row.key, a, b) for a, b in itertools.pairwise([0, *c, n])]
                         for c in cuts]
        options.append(ways)
    best: list[Task] = []
    best_key = (math.inf, math.inf)
    if math.prod(len(w) for w in options) > _PLANS:
        options = [w[:1] for w in options]  # too many: the even cuts
    for choice in itertools.product(*options):
        tasks = fixed + [t for way in choice for t in way]
        costs = [task_cost(t, settings) for t in tasks]
        key = (round(makespan(costs, workers), 6), round(sum(costs), 6))
        if key < best_key:
            best, best_key = tasks, key
    return sorted(best, key=lambda t: -task_cost(t, settings))


class ProgressBar:
    """One line: rows done, per-row and weighted overall progress, elapsed time and ETA."""

    def __init__(self, rows: list[Row], settings: Settings, stream: Any = sys.stderr,
                 period: float = 30.0) -> None:
        self.rows = rows
        self.total = {r.key: settings.sequential_steps(r) for r in rows}
        self.weight = {r.key: row_cost(r, settings) for r in rows}
        self.done = dict.fromkeys(self.total, 0.0)
        self.finished: set[str] = set()
        self.stream, self.period = stream, period
        self.tty = bool(getattr(stream, "isatty", lambda: False)())
        self.start = time.perf_counter()
        self._last = -math.inf

    def advance(self, key: str, steps: float, share: float = 1.0) -> None:
        """``steps`` more sequential steps of a task that holds ``share`` of the row's runs."""
        self.done[key] = min(self.total[key], self.done[key] + steps * share)
        self.show()

    def finish(self, key: str) -> None:
        self.done[key] = self.total[key]
        self.finished.add(key)
        self.show(force=True)

    def fraction(self) -> float:
        total = sum(self.weight.values())
        return sum(self.weight[k] * self.done[k] / max(self.total[k], 1)
                   for k in self.total) / max(total, 1e-12)

    def show(self, force: bool = False) -> None:
        now = time.perf_counter()
        if not force and now - self._last < (0.5 if self.tty else self.period):
            return
        self._last = now
        f = self.fraction()
        elapsed = now - self.start
        eta = elapsed * (1 - f) / f if f > 1e-6 else math.nan
        bar = "#" * int(30 * f) + "." * (30 - int(30 * f))
        running = [f"{k} {100 * self.done[k] / max(self.total[k], 1):.0f}%"
                   for k in self.total if k not in self.finished and self.done[k] > 0]
        line = (f"[{bar}] {100 * f:5.1f}%  rows {len(self.finished)}/{len(self.total)}  "
                f"{'  '.join(running)}  elapsed {_hms(elapsed)}  eta {_hms(eta)}")
        if self.tty:
            print("\r" + line[:160].ljust(160), end="", file=self.stream, flush=True)
        else:
            print(line, file=self.stream, flush=True)

    def close(self) -> None:
        if self.tty:
            print(file=self.stream)


def _hms(s: float) -> str:
    if not math.isfinite(s):
        return "--:--"
    s = int(s)
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}" if s >= 3600 else \
        f"{s // 60}:{s % 60:02d}"


# ----------------------------------------------------------------------------- running

def _job(task: Task, settings: Settings, q: Any) -> RowResult:
    """A task in a worker process; progress goes to the parent through `q`."""
    pending = 0
    share = task_share(task, settings)

    def progress(n: int) -> None:
        nonlocal pending
        pending += n
        if pending >= 500:
            q.put((task.key, pending, share))
            pending = 0

    return run_task(task, settings, progress)


class _Rows:
    """Collects tasks' results; a row is done (`on_done`) when all its tasks are."""

    def __init__(self, tasks: list[Task], on_done: Callable[[RowResult], None] | None,
                 bar: ProgressBar | None) -> None:
        self.expected = {t.key: sum(1 for u in tasks if u.key == t.key) for t in tasks}
        self.parts: dict[str, list[tuple[Task, RowResult]]] = {k: [] for k in self.expected}
        self.results: dict[str, RowResult] = {}
        self.on_done, self.bar = on_done, bar

    def add(self, task: Task, result: RowResult) -> None:
        parts = self.parts[task.key]
        parts.append((task, result))
        if len(parts) < self.expected[task.key]:
            return
        res = merge_tasks(parts)
        self.results[task.key] = res
        if self.bar:
            self.bar.finish(task.key)
        if self.on_done:
            self.on_done(res)


def run_rows(rows: list[Row], settings: Settings, jobs: int = 1,
             on_done: Callable[[RowResult], None] | None = None,
             bar: ProgressBar | None = None, cluster: str | None = None) -> dict[str, RowResult]:
    """Run `rows` in `jobs` processes (or on the Dask cluster at ``cluster``), longest
    tasks first, and return their results: the same numbers whatever `jobs` or the cluster.
    """
    if cluster is not None:
        return _run_on_cluster(rows, settings, cluster, on_done, bar)
    tasks = plan_tasks(rows, settings, jobs)
    collect = _Rows(tasks, on_done, bar)
    if jobs <= 1 or len(tasks) <= 1:
        for task in tasks:
            progress: Callable[[int], None] | None = None
            if bar is not None:
                progress = functools.partial(bar.advance, task.key,
                                             share=task_share(task, settings))
            collect.add(task, run_task(task, settings, progress))
        return collect.results
    ctx = mp.get_context("spawn")
    with ctx.Manager() as manager:
        q = manager.Queue()
        with ProcessPoolExecutor(max_workers=jobs, mp_context=ctx) as pool:
            futures: dict[Future[RowResult], Task] = {
                pool.submit(_job, task, settings, q): task for task in tasks}
            pending = set(futures)
            while pending:
                done, pending = wait(pending, timeout=1.0, return_when=FIRST_COMPLETED)
                while True:
                    try:
                        key, n, share = q.get_nowait()
                    except queue.Empty:
                        break
                    if bar:
                        bar.advance(key, n, share)
                for fut in done:
                    collect.add(futures[fut], fut.result())
    return collect.results


@functools.cache
def code_fingerprint() -> str:
    """A hash of everything a row's numbers depend on besides its settings: the sources of
    the learners, the engine and this package, and the numerical libraries' versions."""
    import numba
    import scipy

    root = Path(__file__).resolve().parents[2]
    digest = hashlib.sha256(f"numpy {np.__version__} numba {numba.__version__} "
                            f"scipy {scipy.__version__}".encode())
    for folder in ("robot_agent/core", "sim_server/world", "swarm_common", "swarmlab/repro"):
        for path in sorted((root / folder).glob("*.py")):
            digest.update(path.name.encode())
            digest.update(path.read_bytes())
    return digest.hexdigest()


def _cluster_task(task: Task, settings: Settings, fingerprint: str) -> RowResult:
    """`run_task` on a cluster worker, which must run the client's code (same numbers)."""
    if code_fingerprint() != fingerprint:
        raise RuntimeError(
            "this Dask worker's checkout or libraries differ from the client's (its numbers "
            "would too): start the workers from the same commit with ./swarm exec")
    return run_task(task, settings)


def _run_on_cluster(rows: list[Row], settings: Settings, address: str,
                    on_done: Callable[[RowResult], None] | None,
                    bar: ProgressBar | None) -> dict[str, RowResult]:
    """The tasks as Dask tasks on the scheduler at ``address`` (its workers need this
    checkout and its venv: `./swarm exec dask worker ADDRESS --nthreads 1`)."""
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise SystemExit("--cluster needs Dask's distributed package (requirements/"
                         "direct.txt): run ./swarm setup") from None
    try:
        client = Client(address, timeout="30s")
    except (OSError, TimeoutError) as e:
        raise SystemExit(f"--cluster {address}: no Dask scheduler there ({e})") from None
    with client:
        workers = max(1, sum(client.nthreads().values()))
        tasks = plan_tasks(rows, settings, workers)
        collect = _Rows(tasks, on_done, bar)
        tag = hashlib.sha256(json.dumps(asdict(settings), sort_keys=True).encode()).hexdigest()
        futures = {client.submit(_cluster_task, task, settings, code_fingerprint(), pure=False,
                                 key=f"table4-{task.key}-{task.first}-{task.end}-{tag[:12]}",
                                 priority=len(tasks) - i): task
                   for i, task in enumerate(tasks)}
        for fut in as_completed(futures):
            task = futures[fut]
            if bar:
                bar.advance(task.key, bar.total[task.key], task_share(task, settings))
            collect.add(task, fut.result())
    return collect.results


def add_table4_arguments(p: argparse.ArgumentParser) -> None:
    keys = [r.key for r in ROWS]
    p.add_argument("--runs", nargs="+", default=None, metavar="N|KEY=N",
                   help="runs per row: N for every row and/or KEY=N for one row (default: "
                   "the paper's: 100 PSO, 20 table-Q, 100 network-Q)")
    p.add_argument("--rows", nargs="+", choices=keys, default=None, metavar="KEY",
                   help=f"rows to run (default all): {' '.join(keys)}")
    p.add_argument("--seed", type=int, default=1, help="seed of every generator (default 1)")
    p.add_argument("--out", default="runs/table4", help="output folder (default runs/table4)")
    p.add_argument("--scale", type=float, default=1.0,
                   help="scale PSO iterations and Q episodes, for quick looks (default 1)")
    p.add_argument("--evaluation-steps", type=int, default=EVALUATION_STEPS,
                   help="scored control steps per evaluation / episode (default 625 = 20 s)")
    p.add_argument("--final-evaluations", type=int, default=FINAL_EVALUATIONS,
                   help="final evaluations of PSO's swarm best (default 40)")
    p.add_argument("--wheel-acceleration", type=float, default=0.0, metavar="A",
                   help="the world's wheel_acceleration, m/s^2 (default 0: speeds change within "
                        "a step; 7.6: Webots' torque-limited Khepera III motors)")
    p.add_argument("--qtable-schedule", choices=("step", "state"), default="step",
                   help="table-Q's alpha and T decay every control step (default, Table II) or "
                        "per state, each time it is learnt in (an experiment)")
    p.add_argument("--jobs", type=int, default=1,
                   help="parallel processes (default 1); long rows are split over them, the "
                        "numbers do not depend on it")
    p.add_argument("--cluster", default=None, metavar="ADDRESS",
                   help="run the rows (and splits of long rows) as tasks on the Dask "
                        "scheduler at ADDRESS (e.g. tcp://host:8786) instead of --jobs; "
                        "same numbers")
    p.add_argument("--resume", action="store_true",
                   help="keep rows already in OUT/rows made with the same settings")
    p.add_argument("--report-only", action="store_true",
                   help="only rewrite table4.md/csv and the figures from OUT/rows")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")


def _parse_runs(items: list[str] | None) -> tuple[int | None, tuple[tuple[str, int], ...]]:
    runs: int | None = None
    per_row: dict[str, int] = {}
    for item in items or []:
        key, _, value = item.rpartition("=")
        try:
            n = int(value)
        except ValueError:
            raise SystemExit(f"--runs {item!r}: expected N or KEY=N") from None
        if n < 1:
            raise SystemExit(f"--runs {item!r}: runs must be >= 1")
        if not key:
            runs = n
        elif key in ROW_BY_KEY:
            per_row[key] = n
        else:
            raise SystemExit(f"--runs {item!r}: unknown row {key!r}")
    return runs, tuple(sorted(per_row.items()))


def _load_matching(rows: list[Row], folder: Path, settings: Settings,
                   any_settings: bool = False) -> dict[str, RowResult]:
    """Rows already in `folder` made with `settings` (or any settings)."""
    found: dict[str, RowResult] = {}
    for row in rows:
        res = load_row(folder / f"{row.key}.npz")
        if res is not None and (any_settings or all(
                res.meta.get(k) == v for k, v in settings.row_meta(row).items())):
            found[row.key] = res
    return found


def table4_main(args: argparse.Namespace) -> int:
    runs, row_runs = _parse_runs(args.runs)
    try:
        WorldConfig(wheel_acceleration=args.wheel_acceleration)
    except ValueError as e:
        raise SystemExit(f"--wheel-acceleration: {e}") from None
    if not 0 < args.scale <= 10:
        raise SystemExit("--scale must be in (0, 10]")
    if args.evaluation_steps < 1 or args.final_evaluations < 1 or args.jobs < 1:
        raise SystemExit("--evaluation-steps, --final-evaluations and --jobs must be >= 1")
    settings = Settings(seed=args.seed, runs=runs, row_runs=row_runs, scale=args.scale,
                        evaluation_steps=args.evaluation_steps,
                        final_evaluations=args.final_evaluations,
                        wheel_acceleration=args.wheel_acceleration,
                        qtable_schedule=args.qtable_schedule)
    out = Path(args.out)
    folder = out / "rows"
    selected = [ROW_BY_KEY[k] for k in (args.rows or [r.key for r in ROWS])]
    argv = sys.argv[1:]
    if argv[:2] == ["repro", "table4"]:
        argv = argv[2:]
    command = " ".join(["./swarm repro table4", *argv])
    figures = not args.no_figures
    results: dict[str, RowResult] = {}
    if args.report_only or args.resume:
        results = _load_matching(selected, folder, settings, any_settings=args.report_only)
    if args.report_only:
        if not results:
            print(f"no row results in {folder}", file=sys.stderr)
            return 1
        print_summary(results)
        write_report(results, out, settings, command, figures=figures)
        print(f"wrote {out / 'table4.md'}")
        return 0
    todo = [r for r in selected if r.key not in results]
    start = time.perf_counter()
    print(f"[repro] {len(todo)} rows to run ({', '.join(r.key for r in todo) or 'none'}), "
          f"{len(results)} kept; settings {json.dumps(asdict(settings))}; out {out}",
          file=sys.stderr, flush=True)
    bar = ProgressBar(todo, settings) if todo else None

    def on_done(res: RowResult) -> None:
        save_row(res, folder)
        results[res.row.key] = res
        lead = "\n" if bar and bar.tty else ""
        mean = float(np.mean(res.arrays["final"]))
        print(f"{lead}[repro] {res.row.key}: mean {mean:.3f} over {res.meta['runs']} runs, "
              f"{res.meta['cpu_s']:.0f} CPU s in {res.meta['tasks']} task(s)", file=sys.stderr,
              flush=True)
        write_report(results, out, settings, command, time.perf_counter() - start,
                     figures=False)

    if todo:
        run_rows(todo, settings, args.jobs, on_done, bar, cluster=args.cluster)
        assert bar is not None
        bar.close()
    # Rows finished meanwhile by another invocation into the same folder, same settings.
    others = [r for r in ROWS if r.key not in results]
    results.update(_load_matching(others, folder, settings))
    results = {r.key: results[r.key] for r in ROWS if r.key in results}
    print_summary(results)
    write_report(results, out, settings, command, time.perf_counter() - start,
                 figures=figures)
    print(f"wrote {out / 'table4.md'}, {out / 'table4.csv'}")
    return 0
