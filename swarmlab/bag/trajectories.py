"""`./swarm bag trajectories`: the arena from above with the robots' ground-truth paths."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np

from sim_server.world.khepera import KHEPERA
from swarmlab.bag.errors import MissingDataError, NothingToDoError
from swarmlab.bag.reader import open_bag
from swarmlab.bag.series import load_poses
from swarmlab.picture import repose_jumps

__all__ = ["plot_trajectories"]

_RADIUS = KHEPERA.body_radius


def _segments(x: np.ndarray, y: np.ndarray, stamps: np.ndarray) -> list[slice]:
    """Pieces of one path between re-poses (a jump no wheel could make)."""
    if len(x) < 2:
        return [slice(0, len(x))]
    jump = repose_jumps(x, y, stamps)[1:]
    cuts = [0, *(np.flatnonzero(jump) + 1).tolist(), len(x)]
    return [slice(a, b) for a, b in itertools.pairwise(cuts) if b > a]


def plot_trajectories(path: Path | str, out: Path | str, start_s: float | None = None,
                      end_s: float | None = None) -> dict[str, float | int]:
    """Draw the paths in [start_s, end_s] (simulated s) into the PNG `out`.

    Returns what was drawn: robots, poses, the time window, the re-poses seen.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle, Rectangle

    with open_bag(path) as bag:
        if not bag.lab:
            raise NothingToDoError(f"{path}: no trajectories: not a lab run (no /run/info, "
                                   f"no /world/poses of the robots' ground truth: none of "
                                   f"the lab's swarm_msgs types)")
        poses = load_poses(bag, start_s, end_s)
        half = 0.5 * float(bag.setting("world", "arena_size", 1.0))
        run_id = bag.run_info.run_id if bag.run_info is not None else Path(path).name
    if len(poses.stamps) == 0:
        window = "" if start_s is None and end_s is None else (
            f" in the window {'start' if start_s is None else start_s} - "
            f"{'end' if end_s is None else end_s} s")
        raise MissingDataError(
            f"{path}: no /world/poses{window} (recorded with --record learning, or a window "
            f"outside the bag?)")
    t0, t1 = poses.stamps[0] * 1e-9, poses.stamps[-1] * 1e-9
    fig, ax = plt.subplots(figsize=(7.2, 6.0))
    ax.add_patch(Rectangle((-half, -half), 2 * half, 2 * half, fill=False, lw=2.0,
                           color="0.2"))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    repose = 0
    for r in range(poses.x.shape[1]):
        colour = colours[r % len(colours)]
        x, y = poses.x[:, r], poses.y[:, r]
        pieces = _segments(x, y, poses.stamps)
        repose += len(pieces) - 1
        for k, piece in enumerate(pieces):
            ax.plot(x[piece], y[piece], color=colour, lw=1.0, alpha=0.8,
                    label=f"robot {r}" if k == 0 else None)
            ax.plot(x[piece][:1], y[piece][:1], "o", color=colour, markersize=3)
        heading = poses.heading[-1, r]
        ax.add_patch(Circle((x[-1], y[-1]), _RADIUS, fill=False, color=colour, lw=1.5))
        ax.plot([x[-1], x[-1] + _RADIUS * np.cos(heading)],
                [y[-1], y[-1] + _RADIUS * np.sin(heading)], color=colour, lw=1.5)
    margin = 0.05 * half
    ax.set_xlim(-half - margin, half + margin)
    ax.set_ylim(-half - margin, half + margin)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"{run_id}: t = {t0:.1f} - {t1:.1f} s (dots: starts, circles: last poses)",
                 fontsize=9)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return {"robots": int(poses.x.shape[1]), "poses": len(poses.stamps), "start_s": t0,
            "end_s": t1, "reposes": repose}
