"""`./swarm bag curves`: learning curves as the paper draws them, from one bag or many.

PSO (Fig. 4/5): after each iteration, the swarm's best fitness = the largest personal-best
(aggregated) fitness of any particle, from the ParticleBest messages; x = the total
evaluation time so far (t_e x evaluations of every robot, the paper's axis) or the simulated
time at the iteration's end (`--time simulated`: what the robots, in parallel, spent).
Q-learning (Fig. 7-10): the mean reward of each episode over the robots; x = the learning
time per robot (t_e x episodes). Several bags of one kind: the mean curve and a +-1 std band
over bags (one bag of several Q-learning robots: the band is over robots).
"""

from __future__ import annotations

import textwrap
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from robot_agent.core.learner import learner
from swarm_common.config import ConfigError
from swarm_common.series import moving_mean
from swarmlab.bag.errors import MissingDataError, NothingToDoError
from swarmlab.bag.reader import Bag, open_bag
from swarmlab.bag.series import load_bests, load_evaluations

__all__ = ["Curve", "learning_curve", "moving_mean", "plot_curves"]

_TITLES = {"best fitness": "PSO best fitness", "mean reward per episode": "Q-learning mean reward"}


@dataclass(frozen=True)
class Curve:
    """One run's learning curve: x (s), y, and a spread over robots (or zeros)."""

    label: str  # the group it belongs to, e.g. "pso cc, 4 robots"
    algorithm: str
    x: np.ndarray
    y: np.ndarray
    spread: np.ndarray
    xlabel: str
    ylabel: str


def _pso_curve(bag: Bag, time_axis: str,
               learning: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
    bests = load_bests(bag)
    if not bests:
        raise MissingDataError(f"{bag.path}: no ParticleBest messages to draw PSO curves from")
    evaluations = [e for e in load_evaluations(bag) if e.kind in learning]
    per_iteration: dict[int, dict[int, float]] = defaultdict(dict)
    for b in bests:
        per_iteration[b.iteration][b.particle] = b.fitness
    latest: dict[int, float] = {}
    xs, ys = [], []
    for it in sorted(per_iteration):
        latest.update(per_iteration[it])  # a particle not heard of keeps its last best
        of_it = [e for e in evaluations if e.iteration <= it]
        if time_axis == "simulated":
            x = max((e.end_ns for e in of_it if e.iteration == it), default=0) * 1e-9
        else:
            x = sum(e.duration_s for e in of_it)
        xs.append(x)
        ys.append(max(latest.values()))
    return np.array(xs), np.array(ys)


def _q_curve(bag: Bag, time_axis: str,
             learning: Sequence[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    per_robot: dict[int, list[tuple[float, float]]] = defaultdict(list)
    for e in load_evaluations(bag):
        if not learning or e.kind in learning:
            t = e.end_ns * 1e-9 if time_axis == "simulated" else e.duration_s
            per_robot[e.robot].append((t, e.fitness))
    if not per_robot:
        raise MissingDataError(f"{bag.path}: no episode Evaluations to draw Q-learning curves")
    n = min(len(v) for v in per_robot.values())
    times = np.array([[p[0] for p in v[:n]] for v in per_robot.values()])
    if time_axis != "simulated":  # learning time per robot: its episodes so far
        times = np.cumsum(times, axis=1)
    rewards = np.array([[p[1] for p in v[:n]] for v in per_robot.values()])
    return times.mean(axis=0), rewards.mean(axis=0), rewards.std(axis=0)


def learning_curve(bag: Bag, time_axis: str = "total") -> Curve:
    """The learning curve of one bag (`time_axis`: "total" or "simulated")."""
    if not bag.lab:
        raise NothingToDoError(f"{bag.path}: no learning curve: not a lab run (no /run/info, "
                               f"no Evaluation or ParticleBest messages: none of the lab's "
                               f"swarm_msgs types)")
    info = bag.run_info
    evaluations = load_evaluations(bag) if info is None else []
    algorithm = info.algorithm if info is not None else (
        evaluations[0].algorithm if evaluations else "")
    robots = int(info.robots) if info is not None else len({e.robot for e in evaluations})
    if not algorithm:
        raise MissingDataError(f"{bag.path}: no /run/info and no Evaluation messages: which "
                               f"learner ran is unknown, no curve to draw")
    try:
        spec = learner(algorithm)
    except ConfigError:
        raise MissingDataError(f"{bag.path}: learner {algorithm!r} is not installed here (no "
                               f"/run/info and no Evaluations, or a plug-in missing?)") from None
    plural = "s" * (robots != 1)
    if spec.scoring.curve == "shared-best":
        control = bag.setting("learner", "control", bag.setting("agent", "control", ""))
        x, y = _pso_curve(bag, time_axis, spec.scoring.learning_kinds)
        xlabel = ("total evaluation time (s)" if time_axis == "total"
                  else "simulated time (s)")
        label = f"{algorithm} {control}".strip()
        return Curve(f"{label}, {robots} robot{plural}", algorithm, x, y, np.zeros_like(y),
                     xlabel, "best fitness")
    x, y, spread = _q_curve(bag, time_axis, spec.scoring.learning_kinds)
    xlabel = ("learning time per robot (s)" if time_axis == "total" else "simulated time (s)")
    return Curve(f"{algorithm}, {robots} robot{plural}", algorithm, x, y, spread, xlabel,
                 "mean fitness per evaluation" if algorithm not in ("qlearn-table", "qlearn-nn")
                 else "mean reward per episode")


def _combine(curves: list[Curve]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean and std over runs, on the x grid of the shortest run."""
    if len(curves) == 1:
        c = curves[0]
        return c.x, c.y, c.spread
    grid = min((c.x for c in curves), key=lambda x: x[-1] if len(x) else 0.0)
    ys = np.array([np.interp(grid, c.x, c.y) for c in curves])
    return grid, ys.mean(axis=0), ys.std(axis=0)


def plot_curves(paths: Sequence[Path | str], out: Path | str, time_axis: str = "total",
                smooth: int = 1, title: str | None = None) -> list[Curve]:
    """Draw the learning curves of `paths` into the PNG `out`; the curves drawn."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    curves = []
    for p in paths:
        with open_bag(p) as bag:
            curves.append(learning_curve(bag, time_axis))
    groups: dict[str, list[Curve]] = defaultdict(list)
    for c in curves:
        groups[c.label].append(c)
    panels = sorted({c.ylabel for c in curves}, key=lambda y: (y != "best fitness", y))
    fig, axes = plt.subplots(1, len(panels), figsize=(6.4 * len(panels), 4.2), squeeze=False)
    for ax, ylabel in zip(axes[0], panels, strict=True):
        best = ylabel == "best fitness"  # one point per iteration: marked
        for label, members in groups.items():
            if members[0].ylabel != ylabel:
                continue
            x, y, spread = _combine(members)
            y, spread = moving_mean(y, smooth), moving_mean(spread, smooth)
            name = f"{label} (n = {len(members)})" if len(members) > 1 else label
            line, = ax.plot(x, y, marker="o" if best and len(x) <= 60 else None,
                            markersize=3, label=name)
            if np.any(spread > 0):
                ax.fill_between(x, y - spread, y + spread, color=line.get_color(), alpha=0.2)
        ax.set_xlabel(next(c.xlabel for c in curves if c.ylabel == ylabel))
        ax.set_ylabel(ylabel)
        ax.set_ylim(bottom=0.0)
        ax.grid(alpha=0.3)
        ax.legend(loc="lower right", fontsize=8)
        # Wrapped to the panel (6.4 in holds ~60 characters at the default size): a long
        # run id would otherwise cut the title off at the figure's edges.
        ax.set_title(textwrap.fill(title or _TITLES.get(ylabel, ylabel), 60))
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return curves
