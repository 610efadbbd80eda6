"""`./swarm repro table4`: the ten rows of the paper's Table IV, their tests and figures.

The rows and their settings are `swarm_batch.rows`'s, a task's computation
`swarm_batch.tasks`'s (how a row's final performance is computed, and its seeds), the
runner (processes, cluster) `swarmlab.repro.runner`'s, the report `swarmlab.repro.report`'s.

Results: one ``rows/<key>.npz`` per row in the output folder (written as soon as the row is
done; ``--resume`` keeps those made with the same settings), then ``table4.md``,
``table4.csv`` and the figures, regenerated after every row.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from sim_server.world.config import WorldConfig
from swarm_batch.pso_batch import EVALUATION_STEPS, FINAL_EVALUATIONS
from swarm_batch.rows import ROW_BY_KEY, ROWS, Row, RowResult, Settings, load_row, save_row
from swarmlab.repro.progress import ProgressBar
from swarmlab.repro.report import print_summary, write_report
from swarmlab.repro.runner import run_rows

__all__ = ["add_table4_arguments", "table4_main"]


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
