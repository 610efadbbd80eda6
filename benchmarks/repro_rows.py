"""Wall time per row of `./swarm repro table4`, and the extrapolated full-table time.

    python -m benchmarks.repro_rows [--runs N] [--rows KEY ...] [--steps 60] [--jobs 2]
    ./swarm bench repro_rows --runs 100

Every row's cost is its number of sequential control steps (PSO: (N_i (N_re + 1) + 1) x 626
for the learning rounds and the final evaluations; Q: episodes x 626) times the cost of one
step of its whole batch. This measures that per-step cost on the row's real batch shape
(worlds x robots at the given runs per row, the controller or the learner included), over
`--steps` control steps of each phase, and multiplies out. Printed per row: ms per step
(wall and process CPU), the extrapolated row time (wall, and by CPU: what an unloaded
machine would take), and the whole table's time on one process and on `--jobs` processes
(longest-first scheduling; rows are independent).
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from robot_agent.core import pso
from sim_server.world.batch import BatchWorld
from sim_server.world.config import WorldConfig
from swarm_common.rng import generator
from swarmlab.repro.pso_batch import AVOIDER, evaluate_arenas, round_layout
from swarmlab.repro.q_batch import run_q_batch
from swarmlab.repro.table4 import ROW_BY_KEY, ROWS, Row, Settings

__all__ = ["measure_row"]


def _timed(fn: object, *args: object, **kwargs: object) -> tuple[float, float]:
    w0, c0 = time.perf_counter(), time.process_time()
    fn(*args, **kwargs)  # type: ignore[operator]
    return time.perf_counter() - w0, time.process_time() - c0


def measure_row(row: Row, runs: int, steps: int) -> dict[str, float]:
    """Per-step wall/CPU seconds of the row's phases and its extrapolated full time (s)."""
    settings = Settings(runs=runs)
    config = WorldConfig(robots=row.robots)
    if row.algorithm == "pso":
        assert row.control is not None
        params = pso.PsoParams()
        rounds = round_layout(params.particles, row.learners).shape[0]
        phases = {"learn": runs * rounds, "final": runs * settings.final_evaluations}
        out: dict[str, float] = {}
        total = total_cpu = 0.0
        for name, worlds in phases.items():
            world = BatchWorld(config, worlds, 1)
            rng = np.random.default_rng(0)
            weights = rng.uniform(-20, 20, (worlds, row.robots, 20))
            weights[:, row.learners:] = AVOIDER
            wall, cpu = _timed(evaluate_arenas, world, weights, row.control, None, steps)
            out[f"{name}_wall_ms"] = 1e3 * wall / (steps + 1)
            out[f"{name}_cpu_ms"] = 1e3 * cpu / (steps + 1)
            evaluations = params.iterations * (params.reevaluations + 1) if name == "learn" \
                else 1
            total += wall / (steps + 1) * evaluations * (settings.evaluation_steps + 1)
            total_cpu += cpu / (steps + 1) * evaluations * (settings.evaluation_steps + 1)
        out["row_s"], out["row_cpu_s"] = total, total_cpu
        return out
    episodes = max(1, math.ceil(steps / (settings.evaluation_steps + 1)))
    wall, cpu = _timed(run_q_batch, row.algorithm, config, runs, episodes,
                       generator(0, "bench"), 1, episode_steps=steps)
    per = episodes * (steps + 1) + 1
    full = settings.episodes(row) * (settings.evaluation_steps + 1) + 1
    return {"learn_wall_ms": 1e3 * wall / per, "learn_cpu_ms": 1e3 * cpu / per,
            "row_s": wall / per * full, "row_cpu_s": cpu / per * full}


def _schedule(times: list[float], jobs: int) -> float:
    """Makespan of longest-first scheduling of `times` on `jobs` processes."""
    load = [0.0] * max(1, jobs)
    for t in sorted(times, reverse=True):
        load[load.index(min(load))] += t
    return max(load)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=None,
                    help="runs per row (default: the paper's per row)")
    ap.add_argument("--rows", nargs="+", choices=list(ROW_BY_KEY), default=None)
    ap.add_argument("--steps", type=int, default=60, help="control steps measured per phase")
    ap.add_argument("--jobs", type=int, default=2, help="processes for the table estimate")
    args = ap.parse_args()
    rows = [ROW_BY_KEY[k] for k in args.rows] if args.rows else list(ROWS)
    print(f"{'row':<12} {'runs':>4} {'ms/step wall':>13} {'ms/step cpu':>12} "
          f"{'final ms/step':>14} {'row (min)':>10} {'row cpu (min)':>14}")
    for row in rows:  # compile the kernels (or load them from numba's cache) before timing
        measure_row(row, 1, 2)
    times, cpu_times = [], []
    for row in rows:
        runs = row.runs if args.runs is None else args.runs
        m = measure_row(row, runs, args.steps)
        times.append(m["row_s"])
        cpu_times.append(m["row_cpu_s"])
        final = f"{m['final_wall_ms']:.2f}" if "final_wall_ms" in m else "-"
        print(f"{row.key:<12} {runs:>4} {m['learn_wall_ms']:>13.2f} {m['learn_cpu_ms']:>12.2f} "
              f"{final:>14} {m['row_s'] / 60:>10.1f} {m['row_cpu_s'] / 60:>14.1f}", flush=True)
    print(f"table: {sum(times) / 60:.1f} min on 1 process, "
          f"{_schedule(times, args.jobs) / 60:.1f} min on {args.jobs} (longest row "
          f"{max(times) / 60:.1f} min)")
    print(f"by process CPU (what a free machine would take): {sum(cpu_times) / 60:.1f} min on 1 "
          f"process, {_schedule(cpu_times, args.jobs) / 60:.1f} min on {args.jobs}")


if __name__ == "__main__":
    main()
