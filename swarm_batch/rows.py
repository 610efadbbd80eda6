"""The rows of the paper's Table IV (and Fig. 6's control experiment), the settings their
numbers depend on, and their records.

Rows (keys), in the paper's order, plus the control experiment of Fig. 6:

    pso-dd-1 pso-cd-1 pso-cc-1 pso-dd-4 pso-cd-4 pso-cc-4   PSO, controller, robots
    qtable-1 qnet-1 qtable-4 qnet-4                         Q-learning, robots
    pso-cc-1+3                                              1 CC learner + 3 avoiders

A row's runs are cut into blocks (`Row.block`; one block unless the row is long), and a
`Task` is a run of consecutive blocks of one row: the unit of work of a process or a
cluster worker (`swarm_batch.tasks.run_task`). Its records (`RowResult`) merge in block
order (`merge_tasks`) and are saved one ``rows/<key>.npz`` per row.
"""

from __future__ import annotations

import itertools
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from robot_agent.core import pso, qnet, qtable
from robot_agent.core.controller import Control
from robot_agent.core.learner import learner
from sim_server.world.config import WorldConfig
from swarm_batch.pso_batch import EVALUATION_STEPS, FINAL_EVALUATIONS, pso_steps
from swarm_batch.q_batch import q_steps

__all__ = [
    "EPISODES",
    "ROWS",
    "ROW_BY_KEY",
    "Algorithm",
    "Row",
    "RowResult",
    "Settings",
    "Task",
    "blocks_of",
    "load_row",
    "merge_tasks",
    "row_samples",
    "save_row",
    "tasks_of",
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



# Records of a row's runs, concatenated in run order when its tasks are merged.
_PER_RUN = ("final", "final_per_robot", "reward", "f_v", "f_i", "final_evaluations",
            "best_position", "evaluations", "hidden_saturation", "output_saturation",
            "diverged")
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
