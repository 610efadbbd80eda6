"""`./swarm repro leaderboard`: every installed learner under the paper's protocol, ranked.

    ./swarm repro leaderboard [--learners NAME ...] [--robots 1 4] [--runs N] [--seed S]
                              [--scale F] [--set NAME:KEY=VALUE ...] [--out DIR]

For each learner and robot count, `runs` independent runs on the batch engine, each robot
learning with the learner's own schedule, then its final performance as the learner defines
it (`LearnerSpec.final`), one value per run. A learner runs through the batched form its spec
declares (`LearnerSpec.batched`) where it has one that covers the job, and otherwise through
the generic driver (`swarm_batch.generic`), one instance per robot. The paper's three
declare theirs here: their Table IV rows, run exactly as `repro table4` runs them (same seeds
policy, same numbers: pso is the CC row, qlearn-table and qlearn-nn the Q rows), at their
default settings (with `--set`, or a robot count without a row, the generic driver runs
them).

Per entry: final performance (mean +- std over runs), the evaluation time each robot spent
learning (its budget; the paper's PSO and Q rows are the yardstick), the learning curve of the
learner's own kind (`Scoring.curve`: "mean", the moving mean of its learning evaluations'
fitness; "shared-best", the best shared value after each iteration) against evaluation time
per robot, the time at which that curve first reaches 90 % of the final level, and the
Mann-Whitney p-value against the paper's best row of the same robot count (PSO CC: 0.82 with
1 robot, 0.73 with 4), which is always run. Writes `leaderboard.md`, `leaderboard.csv` and
`leaderboard.png` into `--out`.

Seeds: paper rows as `repro table4` (``--seed``); any other learner's run r takes the agents'
streams of a ROS run with seed ``seed + r`` and the engine ``generator(seed,
"leaderboard.world.<name>", robots)`` (`generic.BatchJob`), batched or not.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from robot_agent.core.learner import learner, learners
from sim_server.world.config import WorldConfig
from swarm_batch.generic import BatchedRuns, BatchJob, run_generic
from swarm_common.config import ConfigError
from swarm_common.paper import EVALUATION_STEPS
from swarm_common.params import parse_overrides
from swarmlab.repro.stats import mann_whitney, summarise

__all__ = ["Entry", "add_leaderboard_arguments", "job_of", "leaderboard_main", "run_entry"]

_PERIOD = WorldConfig().control_period  # s: the batch engine's worlds use the default


@dataclass
class Entry:
    """One learner with one robot count: per-run final values and its mean learning curve."""

    name: str
    robots: int
    final: np.ndarray  # one value per run
    curve_t: np.ndarray  # evaluation time per robot (s)
    curve_y: np.ndarray  # the learner's own curve there (`curve`), mean over runs
    budget_s: float  # evaluation time per robot, learning and tests
    how: str  # "batched (table4 row pso-cc-4)" or "generic driver"
    curve: str = "mean"  # its kind, Scoring.curve: "mean" or "shared-best"

    @property
    def time_to_90(self) -> float:
        """Evaluation time per robot at which the learner's own curve first reaches 90 % of
        the mean final performance (NaN if it never does)."""
        if not np.isfinite(self.final).any():
            return math.nan
        hit = np.nonzero(self.curve_y >= 0.9 * float(np.nanmean(self.final)))[0]
        return float(self.curve_t[hit[0]]) if len(hit) else math.nan


# --- one entry ----------------------------------------------------------------------------------
def job_of(name: str, robots: int, runs: int | None, seed: int, scale: float,
           overrides: dict[str, Any], evaluation_steps: int = EVALUATION_STEPS) -> BatchJob:
    """The `BatchJob` of one entry (ConfigError for a bad learner or setting)."""
    spec = learner(name)
    return BatchJob(spec, spec.settings_from(overrides), not overrides, robots, runs, seed,
                    scale, evaluation_steps)


def run_entry(name: str, robots: int, runs: int | None, seed: int, scale: float,
              overrides: dict[str, Any], evaluation_steps: int = EVALUATION_STEPS) -> Entry:
    """One learner at one robot count: through its batched form where it declares one that
    covers the job, else through the generic driver (ConfigError for a bad learner, setting
    or batched form)."""
    job = job_of(name, robots, runs, seed, scale, overrides, evaluation_steps)
    form = job.spec.batched_form()
    res = form(job) if form is not None else None
    if res is None:
        res = run_generic(job)
    elif not isinstance(res, BatchedRuns):
        raise ConfigError(f"learner {name!r}: its batched form returned a "
                          f"{type(res).__name__}, not a BatchedRuns")
    return Entry(name, robots, np.asarray(res.final, dtype=np.float64),
                 np.asarray(res.curve_t, dtype=np.float64),
                 np.asarray(res.curve_y, dtype=np.float64), float(res.budget_s), res.how,
                 job.spec.scoring.curve)


def _fmt(x: float, digits: int = 3) -> str:
    return "-" if not math.isfinite(x) else f"{x:.{digits}f}"


def _fmt_p(p: float) -> str:
    return "-" if not math.isfinite(p) else f"{p:.2g}"


def write_report(entries: list[Entry], references: dict[int, Entry], out: Path,
                 command: str, figures: bool = True) -> None:
    out.mkdir(parents=True, exist_ok=True)
    rows: list[dict[str, Any]] = []
    for e in sorted(entries, key=lambda e: (e.robots, -np.nanmean(e.final)
                                            if np.isfinite(e.final).any() else math.inf)):
        s, ref = summarise(e.final), references.get(e.robots)
        p = mann_whitney(e.final, ref.final) if ref is not None and ref is not e else math.nan
        rows.append({"learner": e.name, "robots": e.robots, "runs": s.n,
                     "final_mean": s.mean, "final_std": s.std,
                     "budget_s_per_robot": e.budget_s, "time_to_90_s": e.time_to_90,
                     "curve": e.curve, "p_vs_paper_best": p, "how": e.how})
    with open(out / "leaderboard.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    lines = ["# Leaderboard: multi-robot obstacle avoidance", "",
             f"`{command}`", "",
             "Final performance as each learner defines it (PSO: its swarm best's final tests;"
             " Q-learning: the mean reward of the last episodes), one value per run. p: "
             "two-sided Mann-Whitney U against the paper's best row of the same robot count "
             "(PSO CC). Budget: evaluation time per robot, learning and final tests. Time to "
             "90 %: when the learner's own curve (mean: the moving mean of its learning "
             "evaluations; shared-best: the best shared value per iteration) first reaches "
             "90 % of its final level.", "",
             "| rank | learner | robots | runs | final (mean +- std) | budget per robot (s) "
             "| time to 90 % (s) | curve | p vs PSO CC | run by |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    rank: dict[int, int] = {}
    for r in rows:
        rank[r["robots"]] = rank.get(r["robots"], 0) + 1
        lines.append(f"| {rank[r['robots']]} | {r['learner']} | {r['robots']} | {r['runs']} | "
                     f"{_fmt(r['final_mean'])} +- {_fmt(r['final_std'])} | "
                     f"{_fmt(r['budget_s_per_robot'], 0)} | {_fmt(r['time_to_90_s'], 0)} | "
                     f"{r['curve']} | {_fmt_p(r['p_vs_paper_best'])} | {r['how']} |")
    (out / "leaderboard.md").write_text("\n".join(lines) + "\n\n![curves](leaderboard.png)\n")
    if figures:
        _figure(entries, out / "leaderboard.png")


def _figure(entries: list[Entry], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    counts = sorted({e.robots for e in entries})
    fig, axes = plt.subplots(2, len(counts), figsize=(6.4 * len(counts), 8), squeeze=False)
    for col, n in enumerate(counts):
        mine = [e for e in entries if e.robots == n]
        ax = axes[0][col]
        for e in mine:
            ax.plot(e.curve_t, e.curve_y, label=e.name)
        ax.set_xlabel("evaluation time per robot (s)")
        ax.set_ylabel("fitness")
        ax.set_title(f"learning, {n} robot{'s' * (n != 1)}")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        ax = axes[1][col]
        ax.boxplot([e.final[np.isfinite(e.final)] for e in mine])
        ax.set_xticks(range(1, len(mine) + 1), [e.name for e in mine])
        ax.set_ylabel("final performance")
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def add_leaderboard_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--learners", nargs="+", metavar="NAME",
                   help="learners to rank (default: every installed one, ./swarm learners)")
    p.add_argument("--robots", nargs="+", type=int, default=[1, 4], metavar="N",
                   help="robot counts (default 1 4)")
    p.add_argument("--runs", type=int, default=None,
                   help="runs per entry (default: the paper's per row; 20 for a plug-in)")
    p.add_argument("--seed", type=int, default=1, help="seed of every generator (default 1)")
    p.add_argument("--scale", type=float, default=1.0,
                   help="scale the paper's iterations and episodes, for quick looks (default 1)")
    p.add_argument("--evaluation-steps", type=int, default=625,
                   help="scored steps per evaluation / episode (default 625 = 20 s)")
    p.add_argument("--set", action="append", default=[], metavar="NAME:KEY=VALUE",
                   help="a learner's setting, e.g. --set cma-es:generations=10 (repeatable)")
    p.add_argument("--out", default="runs/leaderboard", help="output folder")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figure")


def _overrides(items: list[str], names: list[str]) -> dict[str, dict[str, Any]]:
    per: dict[str, list[str]] = {}
    for item in items:
        name, sep, rest = item.partition(":")
        if not sep or name not in names:
            raise ConfigError(f"--set {item}: expected NAME:KEY=VALUE with NAME one of "
                              f"{', '.join(names)}")
        per.setdefault(name, []).append(rest)
    out: dict[str, dict[str, Any]] = {n: parse_overrides(v, f"--set {n}:")
                                      for n, v in per.items()}
    for n, values in out.items():
        learner(n).settings_from(values)  # checked before anything runs
    return out


def leaderboard_main(args: argparse.Namespace) -> int:
    try:
        names = list(args.learners or learners())
        for n in dict.fromkeys(["pso", *names]):
            learner(n).batched_form()  # a declared form that does not load: one line, now
        for n in args.robots:
            try:
                WorldConfig(robots=n)  # the world's own bound
            except ConfigError as exc:
                raise ConfigError(f"--robots {n}: {exc}") from None
        if args.runs is not None and args.runs < 1:
            raise ConfigError(f"--runs {args.runs}: expected 1 or more")
        if not 0 < args.scale <= 10:
            raise ConfigError(f"--scale {args.scale}: expected a factor in (0, 10]")
        overrides = _overrides(args.set, names)
    except ConfigError as exc:
        print(f"swarm repro leaderboard: {exc}", file=sys.stderr)
        return 2
    entries, references = [], {}
    for n in args.robots:
        for name in dict.fromkeys(["pso", *names]):  # the paper's best row is always run
            print(f"{name}, {n} robot{'s' * (n != 1)} ...", file=sys.stderr, flush=True)
            e = run_entry(name, n, args.runs, args.seed, args.scale, overrides.get(name, {}),
                          args.evaluation_steps)
            if name == "pso" and not overrides.get("pso"):
                references[n] = e
            if name in names:
                entries.append(e)
    command = "./swarm repro leaderboard " + " ".join(sys.argv[3:] if len(sys.argv) > 3 else [])
    write_report(entries, references, Path(args.out), command.strip(), not args.no_figures)
    print((Path(args.out) / "leaderboard.md").read_text().split("\n\n![")[0])
    return 0
