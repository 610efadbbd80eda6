"""CPU time per row of `./swarm repro table4`, and the full table's time on --jobs processes.

    ./swarm bench repro_rows [--runs N] [--rows KEY ...] [--episodes 2] [--steps 60] [--jobs 2]
    ./swarm bench repro_rows --full [--scale F] [--rows KEY ...]    # run the rows themselves

Every row's cost is its number of sequential control steps (PSO: (N_i (N_re + 1) + 1) x 626
for the learning rounds and the final evaluations; Q: episodes x 626 + 1) times the cost of
one step of its whole batch. The default measures that per-step cost on the row's real batch
shape (worlds x robots at the given runs per row, the controller or the learner included):
PSO over `--steps` steps of each phase on the stacked engine, Q over `--episodes`
whole episodes (the network also with learning switched off, as after its 1000 learning
episodes), and multiplies out. Printed per row: CPU ms per step and the extrapolated row
(process CPU: what the row costs whatever else runs on the machine), then the whole table's
CPU and its time on `--jobs` processes as `table4` schedules it (long rows split into tasks,
longest first). `--full` runs each row (`tasks.run_row`, at `--scale`) and prints its CPU and
wall seconds: the figures of docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from sim_server.world.config import WorldConfig
from swarm_batch.pso_batch import AVOIDER, evaluate_arenas, round_layout
from swarm_batch.q_batch import run_q_batch
from swarm_batch.rows import ROW_BY_KEY, ROWS, Row, Settings
from swarm_batch.stacked import StackedWorlds
from swarm_batch.tasks import run_row
from swarm_common.rng import generator
from swarmlab.repro.plan import plan_tasks, task_share

__all__ = ["measure_row", "schedule"]


def _cpu(fn: object, *args: object, **kwargs: object) -> float:
    c0 = time.process_time()
    fn(*args, **kwargs)  # type: ignore[operator]
    return time.process_time() - c0


def measure_row(row: Row, settings: Settings, steps: int = 60,
                episodes: int = 2) -> dict[str, float]:
    """CPU seconds per step of the row's phases and its extrapolated CPU seconds."""
    runs = settings.runs_of(row)
    config = WorldConfig(robots=row.robots)
    if row.algorithm == "pso":
        assert row.control is not None
        params = settings.pso_params()
        rounds = round_layout(params.particles, row.learners).shape[0]
        out: dict[str, float] = {}
        total = 0.0
        phases = (("learn", runs * rounds), ("final", runs * settings.final_evaluations))
        for name, worlds in phases:
            world = StackedWorlds(config, [worlds], [1])
            weights = np.random.default_rng(0).uniform(-20, 20, (worlds, row.robots, 20))
            weights[:, row.learners:] = AVOIDER
            per_step = _cpu(evaluate_arenas, world, weights, row.control, None, steps) / (steps + 1)
            out[f"{name}_ms"] = 1e3 * per_step
            evaluations = params.iterations * (params.reevaluations + 1) if name == "learn" else 1
            total += per_step * evaluations * (settings.evaluation_steps + 1)
        out["row_s"] = total
        return out
    per = episodes * (settings.evaluation_steps + 1) + 1
    full = settings.episodes(row)
    learner = settings.qtable_params() if row.algorithm == "qlearn-table" else \
        settings.qnet_params()
    learn = _cpu(run_q_batch, row.algorithm, config, runs, episodes, generator(0, "bench"), 1,
                 params=learner, episode_steps=settings.evaluation_steps) / per
    out = {"learn_ms": 1e3 * learn}
    if row.algorithm == "qlearn-table":
        out["row_s"] = learn * (full * (settings.evaluation_steps + 1) + 1)
        return out
    frozen = settings.qnet_params().__class__(learning_episodes=0)
    after = _cpu(run_q_batch, row.algorithm, config, runs, episodes, generator(0, "bench"), 1,
                 params=frozen, episode_steps=settings.evaluation_steps) / per
    learning = min(full, settings.qnet_params().learning_episodes)
    out["after_ms"] = 1e3 * after
    out["row_s"] = (learning * learn + (full - learning) * after) * (settings.evaluation_steps + 1)
    return out


def schedule(costs: dict[str, float], rows: list[Row], settings: Settings, jobs: int) -> float:
    """Makespan of `table4`'s plan on `jobs` processes for these row costs (longest first)."""
    load = [0.0] * max(1, jobs)
    for task in plan_tasks(rows, settings, jobs):
        load[load.index(min(load))] += costs[task.key] * task_share(task, settings)
    return max(load)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=None,
                    help="runs per row (default: the paper's per row)")
    ap.add_argument("--rows", nargs="+", choices=list(ROW_BY_KEY), default=None)
    ap.add_argument("--steps", type=int, default=60, help="PSO: control steps per phase")
    ap.add_argument("--episodes", type=int, default=2, help="Q: episodes measured")
    ap.add_argument("--jobs", type=int, default=2, help="processes for the table estimate")
    ap.add_argument("--full", action="store_true", help="run every row (at --scale)")
    ap.add_argument("--scale", type=float, default=1.0, help="with --full: table4's --scale")
    args = ap.parse_args()
    rows = [ROW_BY_KEY[k] for k in args.rows] if args.rows else list(ROWS)
    settings = Settings(runs=args.runs, scale=args.scale if args.full else 1.0)
    print(f"load average at start {os.getloadavg()[0]:.1f} (2 cores: above 2 others are "
          "running too, which inflates wall times; the CPU figures are per process)")
    costs: dict[str, float] = {}
    if args.full:
        print(f"{'row':<12} {'runs':>4} {'CPU s':>8} {'wall s':>8} {'mean':>7}")
        for row in rows:
            c0, w0 = time.process_time(), time.perf_counter()
            res = run_row(row, settings)
            costs[row.key] = time.process_time() - c0
            print(f"{row.key:<12} {settings.runs_of(row):>4} {costs[row.key]:>8.1f} "
                  f"{time.perf_counter() - w0:>8.1f} {float(np.mean(res.arrays['final'])):>7.3f}",
                  flush=True)
    else:
        for row in rows:  # compile the kernels (or load them from numba's cache) first
            measure_row(row, Settings(runs=1, scale=0.01), 2, 1)
        print(f"{'row':<12} {'runs':>4} {'CPU ms/step':>12} {'after learning':>15} "
              f"{'final ms/step':>14} {'row CPU s':>10}")
        for row in rows:
            m = measure_row(row, settings, args.steps, args.episodes)
            costs[row.key] = m["row_s"]
            step = m.get("learn_ms", 0.0)
            after = f"{m['after_ms']:.3f}" if "after_ms" in m else "-"
            final = f"{m['final_ms']:.2f}" if "final_ms" in m else "-"
            print(f"{row.key:<12} {settings.runs_of(row):>4} {step:>12.3f} {after:>15} "
                  f"{final:>14} {m['row_s']:>10.0f}", flush=True)
    total = sum(costs.values())
    print(f"table: {total:.0f} CPU s ({total / 60:.1f} min) on 1 process; on {args.jobs} "
          f"processes as table4 plans it: {schedule(costs, rows, settings, args.jobs):.0f} s "
          f"(longest task first; an unloaded machine)")


if __name__ == "__main__":
    main()
