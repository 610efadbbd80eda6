"""How Table IV's rows are cut into tasks for J workers, from a cost model of each row.

Cost model: CPU seconds per sequential step of a row's whole batch, a fixed part plus a part
per robot stepped (measured on this machine, 2026-12, `./swarm bench repro_rows`): for the
progress bar's ETA and for splitting long rows into tasks, never for results. With one
worker every row is one task; with J workers rows that can be split are cut into tasks of
about half a worker's share of the whole, and tasks run longest first, so that the workers
finish together.
"""

from __future__ import annotations

import itertools
import math

from robot_agent.core import qnet_kernel
from swarm_batch.rows import ROW_BY_KEY, Row, Settings, Task, blocks_of, tasks_of

__all__ = ["makespan", "plan_tasks", "row_cost", "task_cost", "task_share"]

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
