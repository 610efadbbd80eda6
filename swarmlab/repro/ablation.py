"""`./swarm repro ablation`: Table IV's rows under readings of the paper it leaves open.

    ./swarm repro ablation [--readings NAME|A+B ...] [--runs N] [--scale F] [--jobs J]
                           [--rows KEY ...] [--seed S] [--out DIR] [--resume]

A *reading* is one way of filling a gap of the paper (`READINGS`: learner settings, or a
world setting); a *cell* is the baseline (today's defaults) or one reading, or a
combination ``a+b`` of readings applied together. Every cell runs the selected Table IV
rows through Table IV's own machinery (`tasks.run_task` on `rows.Settings` carrying the
reading's options), so a cell's numbers depend on the seed, its settings and its runs, not
on ``--jobs`` or on which other cells run; every cell uses the same seed, so cells differ
by their reading only (common random numbers: paired comparisons).

A reading that changes the learners only leaves the PSO rows as they are (same seeds, same
code path): those rows are run once, in the baseline cell, and the other cells refer to
them; a cell with a world reading runs its own PSO rows.

Per cell and row: mean and std (ddof 0) over runs of the final performance, the std of the
single episodes' rewards in the final window (Q rows), the convergence episode (Q rows:
`convergence_episode`), the difference to the paper, and the runs that end below
`LOW_RUN` (Q rows; a policy no better than random driving: the stability count of the
step-size sweep). Written to ``OUT/ablation.md`` and ``OUT/ablation.csv``; each finished
row to ``OUT/cells/<cell>/<row>.npz`` (``--resume`` keeps those with the same settings).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import io
import json
import math
import multiprocessing as mp
import sys
import time
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from robot_agent.core import qnet, qtable
from swarm_batch.pso_batch import EVALUATION_STEPS, FINAL_EVALUATIONS
from swarm_batch.rows import (
    EPISODES,
    ROW_BY_KEY,
    ROWS,
    Row,
    RowResult,
    Settings,
    Task,
    load_row,
    merge_tasks,
    save_row,
)
from swarm_batch.tasks import SATURATED, run_task
from swarmlab.repro import figures
from swarmlab.repro.plan import plan_tasks, row_cost, task_share
from swarmlab.repro.stats import summarise

__all__ = ["READINGS", "Cell", "Reading", "ablation_main", "add_ablation_arguments",
           "cell_settings", "convergence_episode", "parse_cell", "run_cells", "summary_rows"]

# A Q run whose final performance is below this drives no better than at random: the 9
# actions of the network drawn uniformly give a mean speed term |v_l + v_r| / 2 of 4/9.
LOW_RUN = 0.4
DEFAULT_ROWS = ("pso-dd-1", "pso-cd-1", "pso-cc-1", "pso-dd-4", "pso-cd-4", "pso-cc-4",
                "qtable-1", "qnet-1", "qtable-4", "qnet-4")
TORQUE = 7.57  # m/s^2: Webots' Khepera III motors (docs/table4.md, "Sensitivity")


@dataclass(frozen=True)
class Reading:
    """A reading: learner settings over the defaults (table, network), and world settings."""

    name: str
    summary: str  # one line, for --help and the report
    qtable: tuple[tuple[str, Any], ...] = ()
    qnet: tuple[tuple[str, Any], ...] = ()
    # rows.Settings fields (wheel_acceleration, evaluation_steps) or WorldConfig settings
    world: tuple[tuple[str, Any], ...] = ()


READINGS: dict[str, Reading] = {r.name: r for r in (
    Reading("raw", "network: sigmoid outputs used as raw Q-values (no 1/(1-gamma) scaling), "
            "targets r + gamma max y' clipped to [0, 1]", qnet=(("outputs", "raw"),)),
    Reading("lr0.1x", "network: backprop step size 0.01 (0.1x ours)",
            qnet=(("learning_rate", 0.01),)),
    Reading("lr0.3x", "network: backprop step size 0.03 (0.3x)",
            qnet=(("learning_rate", 0.03),)),
    Reading("lr3x", "network: backprop step size 0.3 (3x)", qnet=(("learning_rate", 0.3),)),
    Reading("lr10x", "network: backprop step size 1.0 (10x)", qnet=(("learning_rate", 1.0),)),
    Reading("episode", "table and network: alpha and T decay once per episode (k counts "
            "episodes), not every control step", qtable=(("schedule", "episode"),),
            qnet=(("schedule", "episode"),)),
    Reading("state", "table: an alpha and a T per state, decayed when that state is learnt "
            "in (--qtable-schedule state)", qtable=(("schedule", "state"),)),
    Reading("zero-init", "network: all initial weights and biases 0 (the table starts at "
            "Q = 0 already)", qnet=(("init_scale", 0.0),)),
    Reading("small-init", "table: Q uniform in +-0.01; network: weights uniform in +-0.05",
            qtable=(("q_init_noise", 0.01),), qnet=(("init_scale", 0.05),)),
    Reading("optimistic", "table: Q = 2 = 1/(1-gamma), the largest reachable value; "
            "network: output biases +3 (Q ~ 1.9 at the start)",
            qtable=(("q_init", 2.0),), qnet=(("output_bias0", 3.0),)),
    Reading("torque", f"world: torque-limited motors, wheel_acceleration {TORQUE} m/s^2 "
            "(Webots' Khepera III; PSO rows run too)",
            world=(("wheel_acceleration", TORQUE),)),
    Reading("step64", "world: a 64 ms control step (312 steps = 20 s per episode/evaluation, "
            "physics substeps kept at 8 ms; PSO rows run too)",
            world=(("control_period", 0.064), ("physics_substeps", 8),
                   ("evaluation_steps", 312))),
    Reading("delay1", "world: one-step actuation delay, each command applied one control step "
            "later (actuation_delay 1; PSO rows run too)", world=(("actuation_delay", 1),)),
    Reading("friction", "world: contacts with Coulomb friction 1 (Webots' default contact): "
            "a robot pushing an obstacle within 45 degrees of its normal stays stuck "
            "(contact_friction 1; PSO rows run too)", world=(("contact_friction", 1.0),)),
    Reading("encoder", "reward and fitness speed term from the robot's realised motion "
            "(encoders of wheels that do not slip), not the commanded speeds (PSO rows too)",
            world=(("reward_speeds", "encoder"),)),
)}
DEFAULT_READINGS = tuple(READINGS)


@dataclass(frozen=True)
class Cell:
    """The baseline (no readings) or readings applied together."""

    readings: tuple[str, ...]

    @property
    def name(self) -> str:
        return "+".join(self.readings) or "baseline"

    @property
    def world(self) -> bool:
        """Whether a reading changes the world (then the PSO rows change too)."""
        return any(READINGS[r].world for r in self.readings)

    def touches(self, row: Row) -> bool:
        """Whether the cell's readings change the row's numbers: a world reading changes
        every row, a table (network) reading the table (network) rows; the baseline runs
        every row."""
        if not self.readings or self.world:
            return True
        part = {"qlearn-table": "qtable", "qlearn-nn": "qnet"}.get(row.algorithm)
        return part is not None and any(getattr(READINGS[r], part) for r in self.readings)


def parse_cell(text: str, flag: str = "--readings") -> Cell:
    """``a`` or ``a+b+...`` (reading names) -> a Cell; SystemExit on unknown names or on
    readings that set the same option differently."""
    names = tuple(n for n in text.split("+") if n)
    if text == "baseline":
        return Cell(())
    unknown = [n for n in names if n not in READINGS]
    if unknown or not names:
        raise SystemExit(f"{flag} {text!r}: unknown reading(s) {', '.join(unknown) or text}"
                         f"; known: {', '.join(READINGS)}")
    cell = Cell(names)
    cell_settings(cell, Settings())  # refuses conflicts
    return cell


def _merge(cell: Cell, part: str) -> dict[str, Any]:
    merged: dict[str, Any] = {}
    for name in cell.readings:
        for key, value in getattr(READINGS[name], part):
            if key in merged and merged[key] != value:
                raise SystemExit(f"--readings {cell.name!r}: {name} sets {part} {key} = "
                                 f"{value!r}, another reading {merged[key]!r}")
            merged[key] = value
    return merged


def cell_settings(cell: Cell, base: Settings) -> Settings:
    """``base`` (seed, runs, scale, ...) with the cell's readings applied."""
    table, net, world = (_merge(cell, part) for part in ("qtable", "qnet", "world"))
    schedule = table.pop("schedule", base.qtable_schedule)
    fields = {f.name for f in dataclasses.fields(Settings)}
    settings = dataclasses.replace(
        base, qtable_schedule=schedule, qtable_options=tuple(sorted(table.items())),
        qnet_options=tuple(sorted(net.items())),
        world_options=tuple(sorted((k, v) for k, v in world.items() if k not in fields)),
        **{k: v for k, v in world.items() if k in fields})
    qtable.QTableParams(**{"schedule": schedule, **table})  # ConfigError early, not in a worker
    qnet.QNetParams(**net)
    settings.world(ROW_BY_KEY["qnet-4"])
    return settings


def convergence_episode(reward: np.ndarray, window: tuple[int, int],
                        fraction: float = 0.95, smooth: int = 10) -> int | None:
    """The first episode at which the mean reward per episode (over runs and robots; a
    trailing mean of ``smooth`` episodes) reaches ``fraction`` of its level in the final
    ``window`` (first, end); None if it never does. reward: (runs, robots, episodes)."""
    curve = reward.mean(axis=(0, 1))
    level = float(curve[window[0]:window[1]].mean())
    k = max(1, min(smooth, curve.size))
    trailing = np.convolve(curve, np.ones(k) / k, mode="full")[:curve.size]
    trailing[:k - 1] = np.cumsum(curve[:k - 1]) / np.arange(1, k)
    hit = np.flatnonzero(trailing >= fraction * level)
    return int(hit[0]) if hit.size else None


# ----------------------------------------------------------------------------- running

def _rows_of(cell: Cell, rows: list[Row]) -> list[Row]:
    """The rows a cell runs: those its readings change (`Cell.touches`); the others are the
    baseline's (same seeds, same code path: the same numbers)."""
    return [r for r in rows if cell.touches(r)]


def _folder(out: Path, cell: Cell) -> Path:
    return out / "cells" / cell.name


def _matches(res: RowResult | None, settings: Settings) -> bool:
    if res is None:
        return False
    want = json.loads(json.dumps(settings.row_meta(res.row)))
    return all(res.meta.get(k) == v for k, v in want.items())


def run_cells(cells: list[Cell], rows: list[Row], base: Settings, jobs: int = 1,
              out: Path | None = None, resume: bool = False,
              log: Any = None) -> dict[str, dict[str, RowResult]]:
    """Every cell's rows (``{cell: {row key: result}}``): all (cell, task) pairs in one pool
    of ``jobs`` processes, longest first; the numbers do not depend on ``jobs``. A row whose
    settings (`Settings.row_meta`) are another cell's runs once for both (e.g. the PSO rows
    of ``delay1`` and ``delay1+raw``)."""
    log = sys.stderr if log is None else log  # the stream of the call, not of the import
    results: dict[str, dict[str, RowResult]] = {c.name: {} for c in cells}
    work: list[tuple[Cell, Settings, Task, float]] = []
    expected: dict[tuple[str, str], int] = {}
    first: dict[str, tuple[str, str]] = {}  # a row's settings -> the (cell, row) running it
    copies: dict[tuple[str, str], list[Cell]] = {}  # (cell, row) -> cells given its result
    for cell in cells:
        settings = cell_settings(cell, base)
        todo = []
        for row in _rows_of(cell, rows):
            same = json.dumps(settings.row_meta(row), sort_keys=True)
            if same in first:
                copies.setdefault(first[same], []).append(cell)
                continue
            first[same] = (cell.name, row.key)
            if resume and out is not None:
                res = load_row(_folder(out, cell) / f"{row.key}.npz")
                if res is not None and _matches(res, settings):
                    results[cell.name][row.key] = res
                    continue
            todo.append(row)
        if not todo:
            continue
        for task in plan_tasks(todo, settings, jobs):
            cost = row_cost(ROW_BY_KEY[task.key], settings) * task_share(
                task, settings)
            work.append((cell, settings, task, cost))
            expected[cell.name, task.key] = expected.get((cell.name, task.key), 0) + 1
    work.sort(key=lambda w: -w[3])
    parts: dict[tuple[str, str], list[tuple[Task, RowResult]]] = {k: [] for k in expected}
    start = time.perf_counter()
    print(f"[ablation] {len(cells)} cells, {len(work)} tasks on {jobs} process(es); "
          f"estimated {sum(w[3] for w in work):.0f} CPU s", file=log, flush=True)

    def add(cell: Cell, task: Task, res: RowResult) -> None:
        key = (cell.name, task.key)
        parts[key].append((task, res))
        if len(parts[key]) < expected[key]:
            return
        merged = merge_tasks(parts[key])
        for owner in (cell, *copies.get(key, [])):
            results[owner.name][task.key] = merged
            if out is not None:
                save_row(merged, _folder(out, owner))
        print(f"[ablation] {time.perf_counter() - start:6.0f} s  {cell.name:<22} "
              f"{task.key:<9} mean {float(np.mean(merged.arrays['final'])):.3f}",
              file=log, flush=True)

    if jobs <= 1 or len(work) <= 1:
        for cell, settings, task, _ in work:
            add(cell, task, run_task(task, settings))
    else:
        ctx = mp.get_context("spawn")
        with ProcessPoolExecutor(max_workers=jobs, mp_context=ctx) as pool:
            futures: dict[Future[RowResult], tuple[Cell, Task]] = {
                pool.submit(run_task, task, settings): (cell, task)
                for cell, settings, task, _ in work}
            pending = set(futures)
            while pending:
                done, pending = wait(pending, return_when=FIRST_COMPLETED)
                for fut in done:
                    add(*futures[fut], fut.result())
    for (name, key), others in copies.items():  # rows kept from an earlier run (--resume)
        for cell in others:
            if key in results[name]:
                results[cell.name].setdefault(key, results[name][key])
    return {c.name: {r.key: results[c.name][r.key] for r in ROWS if r.key in results[c.name]}
            for c in cells}


# ----------------------------------------------------------------------------- report

def _row_stats(res: RowResult) -> dict[str, Any]:
    row = res.row
    final = res.arrays["final"]
    s = summarise(final)
    out: dict[str, Any] = {"runs": int(final.size), "mean": s.mean, "std": s.std,
                           "std_episodes": math.nan, "convergence": None, "low_runs": None,
                           "hidden_saturation": math.nan, "output_saturation": math.nan,
                           "diverged": None}
    if "hidden_saturation" in res.arrays:  # network rows (made since session 6)
        out["hidden_saturation"] = float(np.mean(res.arrays["hidden_saturation"]))
        out["output_saturation"] = float(np.mean(res.arrays["output_saturation"]))
        out["diverged"] = int(np.sum(res.arrays["diverged"]))
    if row.algorithm != "pso":
        first, end = (int(x) for x in res.arrays["window"])
        out["std_episodes"] = float(np.std(res.arrays["reward"][:, :, first:end]))
        out["convergence"] = convergence_episode(res.arrays["reward"], (first, end))
        out["low_runs"] = int(np.sum(final < LOW_RUN))
    out["diff"] = s.mean - row.paper_mean if row.paper_mean is not None else math.nan
    return out


def summary_rows(results: dict[str, dict[str, RowResult]]) -> list[dict[str, Any]]:
    """One record per (cell, row); rows a cell's readings do not change (`Cell.touches`)
    are the baseline's (``source`` "baseline")."""
    base = results.get("baseline", {})
    out = []
    for cell, rows in results.items():
        for row in ROWS:
            res, source = rows.get(row.key), cell
            if not parse_cell(cell).touches(row) and row.key in base:
                res, source = base[row.key], "baseline"
            if res is None:
                continue
            out.append({"cell": cell, "row": row.key, "source": source,
                        "paper_mean": row.paper_mean, "paper_std": row.paper_std,
                        **_row_stats(res)})
    return out


def _f(x: Any, digits: int = 3, sign: bool = False) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "—"
    if isinstance(x, int):
        return str(x)
    return f"{x:+.{digits}f}" if sign else f"{x:.{digits}f}"


def _cell_rows(cells: Sequence[str], keys: Sequence[str], by: dict[tuple[str, str], dict[str, Any]],
               fmt: Callable[[dict[str, Any]], str]) -> list[str]:
    """One table line per cell: ``fmt`` of its record per row key, "=" where the record is
    the baseline's (the cell does not change that row), "—" where there is none."""
    lines = []
    for c in cells:
        cols = []
        for k in keys:
            rec = by.get((c, k))
            cols.append("—" if rec is None else "=" if rec["source"] != c else fmt(rec))
        lines.append(f"| {c} | " + " | ".join(cols) + " |")
    return lines


def write_report(results: dict[str, dict[str, RowResult]], out: Path, command: str,
                 base: Settings, wall_s: float | None = None) -> str:
    """OUT/ablation.md and OUT/ablation.csv; returns the md."""
    out.mkdir(parents=True, exist_ok=True)
    records = summary_rows(results)
    fields = ["cell", "row", "source", "runs", "mean", "std", "std_episodes", "convergence",
              "low_runs", "hidden_saturation", "output_saturation", "diverged", "paper_mean",
              "paper_std", "diff"]
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=fields, lineterminator="\n", extrasaction="ignore")
    writer.writeheader()
    for r in records:
        writer.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})
    (out / "ablation.csv").write_text(buf.getvalue())

    by = {(r["cell"], r["row"]): r for r in records}
    cells = list(results)
    q_keys = [k for k in ("qtable-1", "qnet-1", "qtable-4", "qnet-4")
              if any((c, k) in by for c in cells)]
    pso_keys = [r.key for r in ROWS if r.algorithm == "pso" and r.paper_mean is not None
                and any((c, r.key) in by for c in cells)]
    lines = [
        "# Ablation of the paper's open readings (Table IV rows, batch engine)", "",
        f"Command: `{command}`  ",
        f"Seed {base.seed} (the same in every cell); runs per row {base.runs}; scale "
        f"{base.scale:g} (PSO iterations {base.pso_params().iterations}, episodes "
        f"{EPISODES['qlearn-table']}/{EPISODES['qlearn-nn']} x scale, network "
        f"learning episodes {base.qnet_params().learning_episodes}).  ",
        f"Written {time.strftime('%Y-%m-%d %H:%M:%S')}"
        + (f"; wall time {wall_s:.0f} s" if wall_s is not None else "") + ".", "",
        "## Q rows: mean ± std over runs [std of single episodes] (diff to the paper)", "",
        "`=`: the baseline's numbers (the cell's readings do not change that row).", "",
        "| cell | " + " | ".join(q_keys) + " |",
        "|---|" + "---|" * len(q_keys),
        "| paper | " + " | ".join(
            f"{ROW_BY_KEY[k].paper_mean:.2f} ± {ROW_BY_KEY[k].paper_std:.2f}" for k in q_keys)
        + " |",
    ]
    lines += _cell_rows(cells, q_keys, by, lambda rec: (
        f"{_f(rec['mean'])} ± {_f(rec['std'])} [{_f(rec['std_episodes'])}] "
        f"({_f(rec['diff'], 3, True)})"))
    lines += ["", "## Q rows: convergence episode (95 % of the final level, 10-episode "
              f"trailing mean) and runs ending below {LOW_RUN}", "",
              "| cell | " + " | ".join(q_keys) + " |", "|---|" + "---|" * len(q_keys)]
    lines += _cell_rows(cells, q_keys, by,
                        lambda rec: f"{_f(rec['convergence'])} / {rec['low_runs']}")
    net_keys = [k for k in ("qnet-1", "qnet-4") if k in q_keys]
    if net_keys:
        lines += ["", "## Network rows: saturated hidden / output units, diverged runs", "",
                  f"Fractions of pre-activations beyond +-{SATURATED:g} (a sigmoid "
                  "slope below 0.0066) on a fixed probe set of scans, mean over runs; runs "
                  "with non-finite weights. `—`: not recorded (rows made before session 6).",
                  "", "| cell | " + " | ".join(net_keys) + " |",
                  "|---|" + "---|" * len(net_keys)]
        lines += _cell_rows(cells, net_keys, by, lambda rec: (
            f"{_f(rec['hidden_saturation'])} / {_f(rec['output_saturation'])} / "
            f"{_f(rec['diverged'])}"))
    if pso_keys:
        lines += ["", "## PSO rows: mean ± std over runs (diff to the paper); `=` the "
                  "baseline's rows (a learner-side reading leaves PSO as it is)", "",
                  "| cell | " + " | ".join(pso_keys) + " |", "|---|" + "---|" * len(pso_keys),
                  "| paper | " + " | ".join(
                      f"{ROW_BY_KEY[k].paper_mean:.2f} ± {ROW_BY_KEY[k].paper_std:.2f}"
                      for k in pso_keys) + " |"]
        lines += _cell_rows(cells, pso_keys, by, lambda rec: (
            f"{_f(rec['mean'])} ± {_f(rec['std'])} ({_f(rec['diff'], 3, True)})"))
    lines += ["", "## Readings", "", "| reading | what it does |", "|---|---|"]
    used = {n for c in cells for n in c.split("+") if n in READINGS}
    lines += [f"| `{n}` | {r.summary} |" for n, r in READINGS.items() if n in used]
    text = "\n".join(lines) + "\n"
    (out / "ablation.md").write_text(text)
    return text


# ----------------------------------------------------------------------------- CLI

def _epilog() -> str:
    width = max(len(n) for n in READINGS)
    return "readings (combine with +, e.g. raw+episode):\n" + "\n".join(
        f"  {n:<{width}}  {r.summary}" for n, r in READINGS.items())


def add_ablation_arguments(p: argparse.ArgumentParser) -> None:
    p.formatter_class = argparse.RawDescriptionHelpFormatter
    p.epilog = _epilog()
    p.add_argument("--readings", nargs="+", default=None, metavar="NAME",
                   help="cells besides the baseline: readings (below) or combinations "
                   "a+b (default: every reading alone)")
    p.add_argument("--runs", type=int, default=20, help="runs per row and cell (default 20)")
    p.add_argument("--scale", type=float, default=1.0,
                   help="PSO iterations and Q episodes x F (default 1); the schedules are "
                   "per step, so short runs end hotter")
    p.add_argument("--jobs", type=int, default=1,
                   help="parallel processes (default 1); the numbers do not depend on it")
    keys = [r.key for r in ROWS if r.paper_mean is not None]
    p.add_argument("--rows", nargs="+", choices=keys, default=None, metavar="KEY",
                   help="Table IV rows per cell (default the ten): " + " ".join(keys))
    p.add_argument("--seed", type=int, default=1, help="seed of every cell (default 1)")
    p.add_argument("--out", default="runs/ablation", help="output folder (default "
                   "runs/ablation)")
    p.add_argument("--evaluation-steps", type=int, default=EVALUATION_STEPS,
                   help="scored control steps per evaluation / episode (default 625 = 20 s)")
    p.add_argument("--final-evaluations", type=int, default=FINAL_EVALUATIONS,
                   help="final evaluations of PSO's swarm best (default 40)")
    p.add_argument("--resume", action="store_true",
                   help="keep rows already in OUT/cells made with the same settings")
    p.add_argument("--figures", nargs="*", default=[], metavar="CELL",
                   help="cells (of those run) whose Q curves OUT/q_curves.png draws beside "
                   "the baseline's and the paper's reported levels (Figs. 7-10)")


def ablation_main(args: argparse.Namespace) -> int:
    if not 0 < args.scale <= 10:
        raise SystemExit("--scale must be in (0, 10]")
    if min(args.runs, args.jobs, args.evaluation_steps, args.final_evaluations) < 1:
        raise SystemExit("--runs, --jobs, --evaluation-steps and --final-evaluations must "
                         "be >= 1")
    cells = [Cell(())]
    for text in args.readings or DEFAULT_READINGS:
        cell = parse_cell(text)
        if cell not in cells:
            cells.append(cell)
    drawn = [parse_cell(text, "--figures").name for text in args.figures]
    missing = [name for name in drawn if name not in {c.name for c in cells}]
    if missing:
        raise SystemExit(f"--figures {' '.join(missing)}: not among the cells run "
                         f"(add them to --readings)")
    rows = [ROW_BY_KEY[k] for k in (args.rows or DEFAULT_ROWS)]
    base = Settings(seed=args.seed, runs=args.runs, scale=args.scale,
                    evaluation_steps=args.evaluation_steps,
                    final_evaluations=args.final_evaluations)
    out = Path(args.out)
    argv = sys.argv[1:]
    if argv[:2] == ["repro", "ablation"]:
        argv = argv[2:]
    command = " ".join(["./swarm repro ablation", *argv])
    start = time.perf_counter()
    results = run_cells(cells, rows, base, args.jobs, out, args.resume)
    text = write_report(results, out, command, base, time.perf_counter() - start)
    print(text)
    print(f"wrote {out / 'ablation.md'}, {out / 'ablation.csv'}", file=sys.stderr)
    paper = {r.key: (r.paper_mean, r.paper_std) for r in rows
             if r.paper_mean is not None and r.paper_std is not None}
    # The baseline's rows, and the rows each drawn cell changes (the others are the
    # baseline's curves).
    curves = {"ours (baseline)": results["baseline"]}
    by_name = {c.name: c for c in cells}
    for name in drawn:
        curves[name] = {key: res for key, res in results[name].items()
                        if by_name[name].touches(ROW_BY_KEY[key])}
    if figures.q_comparison(curves, out / "q_curves.png", paper):
        print(f"wrote {out / 'q_curves.png'}", file=sys.stderr)
    return 0
