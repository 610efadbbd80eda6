"""Table IV's report: ``table4.md`` (rows beside the paper's, the Mann-Whitney tests with
what this run found, the cost) and ``table4.csv``, and the summary printed at the end."""

from __future__ import annotations

import csv
import io
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from swarm_batch.rows import EPISODES, ROWS, RowResult, Settings, row_samples
from swarmlab.repro.stats import COMPARISONS, compare, finding, summarise

__all__ = ["print_summary", "table_rows", "write_report"]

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
              "| comparison | rows | medians | p (ours) | ours | p (paper) | paper |",
              "|---|---|---|---|---|---|---|"]
    samples = row_samples(results)
    for c, p in tests:
        a, b = float(np.median(samples[c.a])), float(np.median(samples[c.b]))
        lines.append(f"| {c.name} | {c.a} vs {c.b} | {a:.3f} / {b:.3f} | {_fmt_p(p)} | "
                     f"{finding(c, p, a, b)} | {_fmt_p(c.paper_p)} | {c.paper_says} |")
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


def print_summary(results: dict[str, RowResult], stream: Any = None) -> None:
    stream = sys.stdout if stream is None else stream
    rows = table_rows(results)
    print(f"{'row':<12} {'runs':>4} {'mean':>6} {'std':>6} {'paper':>6} {'diff':>7} "
          f"{'wall s':>7}", file=stream)
    for r in rows:
        print(f"{r['key']:<12} {r['runs']:>4} {r['mean']:6.3f} {r['std']:6.3f} "
              f"{_fmt(r['paper_mean'], 2):>6} {_fmt(r['diff']):>7} {r['wall_s']:7.0f}",
              file=stream)
    samples = row_samples(results)
    for c, p in compare(samples):
        ours = finding(c, p, float(np.median(samples[c.a])), float(np.median(samples[c.b])))
        print(f"Mann-Whitney {c.name}: this run p = {_fmt_p(p)}, {ours}; the paper p = "
              f"{_fmt_p(c.paper_p)}, {c.paper_says}", file=stream)
