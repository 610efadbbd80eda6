"""The paper's Figs. 3-10 from the rows of a `table4` run (PNG, matplotlib's Agg backend)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from swarm_batch.rows import RowResult

__all__ = ["PAPER_CONVERGENCE", "q_comparison", "write_figures"]

_PSO_BOXES = (("pso-cc-1", "CC 1"), ("pso-cd-1", "CD 1"), ("pso-dd-1", "DD 1"),
              ("pso-cc-4", "CC 4"), ("pso-cd-4", "CD 4"), ("pso-dd-4", "DD 4"))
_FIG6 = (("pso-cc-1", "1 robot\nlearning"), ("pso-cc-1+3", "1 learning\n3 avoiding"),
         ("pso-cc-4", "4 robots\nlearning"))
_Q_FIGS = (("fig7_qtable_1robot.png", "qtable-1",
            "Fig. 7: table Q-learning, 1 robot"),
           ("fig8_qtable_4robots.png", "qtable-4",
            "Fig. 8: table Q-learning, 4 robots (mean of the robots)"),
           ("fig9_qnet_1robot.png", "qnet-1", "Fig. 9: network Q-learning, 1 robot"),
           ("fig10_qnet_4robots.png", "qnet-4",
            "Fig. 10: network Q-learning, 4 robots (mean of the robots)"))


# What the paper's text says of its Q curves' convergence (s of evaluation time): Fig. 7
# "converges at around 8000 seconds" (episode 400), Fig. 9 "after the first 25000 seconds",
# Fig. 10 "nearly the same as in the single robot case"; Fig. 8 keeps improving after 8000 s.
PAPER_CONVERGENCE = {"qtable-1": 8000.0, "qnet-1": 25000.0, "qnet-4": 25000.0}


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _boxes(results: dict[str, RowResult], spec: tuple[tuple[str, str], ...], title: str,
           path: Path) -> bool:
    present = [(k, label) for k, label in spec if k in results]
    if not present:
        return False
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    data = [np.asarray(results[k].arrays["final"], dtype=float) for k, _ in present]
    ax.boxplot(data, flierprops={"marker": "+"})
    ax.set_xticks(range(1, len(present) + 1), [label for _, label in present])
    ax.set_ylabel("final performance")
    ax.set_title(title)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return True


def _pso_progress(results: dict[str, RowResult], robots: int, path: Path) -> bool:
    keys = [k for k in (f"pso-cc-{robots}", f"pso-cd-{robots}", f"pso-dd-{robots}")
            if k in results]
    if not keys:
        return False
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for k in keys:
        a = results[k].arrays
        # 1 robot: total evaluation time (Eq. 7); 4 robots: wall-clock time per robot (Eq. 8),
        # as the paper's Fig. 5, where the distributed runs end at a quarter of the time.
        x = a["evaluation_time"] if robots == 1 else a["wall_clock_time"]
        h = np.asarray(a["history"], dtype=float)  # (iterations, runs)
        style = "--" if "-cd-" in k else "-"
        ax.errorbar(x, h.mean(axis=1), yerr=h.std(axis=1), marker="o", markersize=3,
                    capsize=2, linestyle=style, label=k.split("-")[1].upper())
    if robots == 1:
        ax.set_xlabel("evaluation time (s)")
    else:
        ax.set_xlabel("wall-clock evaluation time per robot (s)")
        top = ax.secondary_xaxis("top", functions=(lambda t: t * robots,
                                                   lambda t: t / robots))
        top.set_xlabel("total evaluation time, all robots (s)")
    ax.set_ylabel("fitness of the swarm's best")
    fig_no = 4 if robots == 1 else 5
    ax.set_title(f"Fig. {fig_no}: PSO best fitness, {robots} robot{'s' if robots > 1 else ''}"
                 " (mean, std over runs)", fontsize=10)
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return True


def _q_curve(res: RowResult, title: str, path: Path) -> None:
    plt = _pyplot()
    a = res.arrays
    per_run = np.asarray(a["reward"], dtype=float).mean(axis=1)  # (runs, episodes)
    x = np.asarray(a["episode_time"], dtype=float)
    mean, std = per_run.mean(axis=0), per_run.std(axis=0)
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    ax.plot(x, mean, lw=1, label=f"mean of {per_run.shape[0]} runs")
    ax.fill_between(x, mean - std, mean + std, alpha=0.25, lw=0, label="± 1 std")
    first = int(a["window"][0])
    ax.axvline(x[first] - (x[0] if len(x) else 0), color="k", lw=0.6, ls=":",
               label="final window")
    ax.set_xlabel("evaluation time (s)")
    ax.set_ylabel("mean reward per episode")
    ax.set_ylim(0, 1)
    ax.set_title(title, fontsize=10)
    ax.legend(loc="lower right")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def write_figures(results: dict[str, RowResult], out: Path) -> list[str]:
    """Write the figures whose rows are in `results` into `out`; returns their file names."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    names: list[str] = []
    if _boxes(results, _PSO_BOXES, "Fig. 3: PSO final performance (per run)",
              out / "fig3_pso_final.png"):
        names.append("fig3_pso_final.png")
    if _pso_progress(results, 1, out / "fig4_pso_1robot.png"):
        names.append("fig4_pso_1robot.png")
    if _pso_progress(results, 4, out / "fig5_pso_4robots.png"):
        names.append("fig5_pso_4robots.png")
    if _boxes(results, _FIG6, "Fig. 6: CC PSO final performance (per run)",
              out / "fig6_pso_cc_learning_robots.png"):
        names.append("fig6_pso_cc_learning_robots.png")
    for name, key, title in _Q_FIGS:
        if key in results:
            _q_curve(results[key], title, out / name)
            names.append(name)
    return names


def q_comparison(curves: dict[str, dict[str, RowResult]], path: Path,
                 paper: dict[str, tuple[float, float]]) -> bool:
    """Figs. 7-10 side by side (2 x 2 panels), one mean reward curve per entry of ``curves``
    ({label: {row key: result}}; runs and robots averaged, a 10-episode trailing mean), with
    what the paper reports beside them: its Table IV mean +- std (``paper``: {row key: (mean,
    std)}) as a band over the final window, and its convergence time (`PAPER_CONVERGENCE`)."""
    keys = [key for _, key, _ in _Q_FIGS]
    if not any(key in rows for rows in curves.values() for key in keys):
        return False
    plt = _pyplot()
    fig, axes = plt.subplots(2, 2, figsize=(11, 7.5))
    for ax, (_, key, title) in zip(axes.ravel(), _Q_FIGS, strict=True):
        window: tuple[float, float] | None = None
        for i, (label, rows) in enumerate(curves.items()):
            res = rows.get(key)
            if res is None:
                continue
            a = res.arrays
            curve = np.asarray(a["reward"], dtype=float).mean(axis=(0, 1))
            x = np.asarray(a["episode_time"], dtype=float)
            k = min(10, curve.size)
            smooth = np.convolve(curve, np.ones(k) / k, mode="valid")
            ax.plot(x[k - 1:], smooth, lw=1.2 if i == 0 else 1.0, label=label,
                    color="0.35" if i == 0 else f"C{(i - 1) % 10}")  # a label's colour
            first = int(a["window"][0])
            window = (float(x[first] - x[0]), float(x[-1]))
        if key in paper and window is not None:
            mean, std = paper[key]
            ax.fill_between(window, mean - std, mean + std, color="tab:red", alpha=0.12, lw=0)
            ax.hlines(mean, *window, color="tab:red", lw=1.5,
                      label=f"paper: {mean:.2f} +- {std:.2f}")
        if key in PAPER_CONVERGENCE:
            ax.axvline(PAPER_CONVERGENCE[key], color="tab:red", lw=0.8, ls="--",
                       label="paper: converged by")
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("evaluation time (s)")
        ax.set_ylabel("mean reward per episode")
        ax.set_ylim(0, 1)
        ax.grid(alpha=0.3)
        if window is None:
            ax.text(0.5, 0.5, "row not run", ha="center", transform=ax.transAxes)
        else:
            ax.legend(loc="lower right", fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return True
