"""`./swarm demo`: a short recorded distributed run whose learner learns, then what it
learnt (untrained against learnt) and its pictures: the learning curve, the last episode's
trajectories and a replay of it, in the run folder. The run itself is `./swarm run`'s."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from swarmlab import toolchain
from swarmlab.run import number_text, run_from_args, tell
from swarmlab.spec import add_run_arguments

__all__ = ["DEMO_ALGORITHM", "DEMO_EPISODES", "DEMO_ROBOTS", "DEMO_SEED", "demo",
           "demo_report", "run_demo"]


def default_demo_out() -> Path:
    return toolchain.ROOT / "runs" / time.strftime("demo-%Y%m%d-%H%M%S")


# The demo: distributed table Q-learning, which learns within ~12 episodes (its softmax
# temperature reaches its floor after 7,500 steps); 30 episodes of 20 s take about a minute.
DEMO_ALGORITHM, DEMO_ROBOTS, DEMO_EPISODES, DEMO_SEED = "qlearn-table", 4, 30, 7


def demo(args: argparse.Namespace) -> int:
    """`./swarm demo`: a short recorded distributed run whose learner learns (`run_demo`)."""
    return run_demo(args.out or str(default_demo_out()), seed=args.seed,
                    episodes=args.episodes, robots=args.robots)


def run_demo(out: str, seed: int = DEMO_SEED, episodes: int = DEMO_EPISODES,
             robots: int = DEMO_ROBOTS, evaluation_steps: int | None = None) -> int:
    """A recorded table Q-learning run of real processes (world, agents, recorder), then
    what it learnt: the untrained start (episode 0: an all-zero table, softmax at T = 20,
    i.e. nearly uniformly random actions) beside the final performance (the paper's: the
    mean reward of the last fifth of the episodes), both of this run; and, in the run
    folder, the learning curve (`bag curves`), the trajectories of the last episode
    (`bag trajectories`) and a replay of it (`bag replay`). Exit code as `./swarm run`."""
    parser = argparse.ArgumentParser(prog="./swarm demo")
    add_run_arguments(parser)  # every other flag of ./swarm run at its default
    argv = ["--algorithm", DEMO_ALGORITHM, "--robots", str(robots), "--seed", str(seed),
            "--episodes", str(episodes), "--record", "all", "--out", out]
    if evaluation_steps is not None:
        argv += ["--evaluation-steps", str(evaluation_steps)]
    ns = parser.parse_args(argv)
    steps = episodes * ((evaluation_steps or 625) + 1)
    print(f"demo: distributed table Q-learning, {robots} robots, {episodes} episodes of "
          f"{(evaluation_steps or 625) * 0.032:.0f} s ({steps} lockstep steps = "
          f"{steps * 0.032:.0f} s simulated); recorded to {out}", flush=True)
    code = run_from_args(ns)
    if code != 0:
        return code
    try:
        result = json.loads((Path(out).resolve() / "result.json").read_text())
        tell(demo_report(result), sys.stdout)
    except (OSError, ValueError, KeyError) as exc:  # result.json unreadable
        tell(f"./swarm demo: the run completed, but its result.json cannot be read: {exc}",
              sys.stderr)
        return 1
    return 0


def demo_report(result: dict[str, Any]) -> str:
    """The demo's ending: untrained vs learnt, and the pictures it writes into the run."""
    import numpy as np

    from swarmlab.bag.curves import plot_curves
    from swarmlab.bag.errors import BagError
    from swarmlab.bag.reader import open_bag
    from swarmlab.bag.series import load_evaluations
    from swarmlab.bag.trajectories import plot_trajectories

    out = Path(result["out"])
    first = [v for v in result["episodes"][0]["per_robot"] if v is not None]
    final = result["final"]
    base_mean, base_std = float(np.mean(first)), float(np.std(first))
    lines = [f"untrained: {base_mean:.3f} +- {base_std:.3f} (n = {len(first)}, episode 0: "
             f"Q = 0, softmax at T = 20, nearly random actions)",
             f"learnt:    {number_text(final['mean'])} +- {number_text(final['std'])} "
             f"(n = {final['n']}, {final['what']})"]
    if final["mean"] is not None:
        gain = final["mean"] - base_mean
        verdict = "learnt" if gain > 2 * base_std / max(len(first), 1) ** 0.5 else \
            "no clear improvement in this short run"
        lines.append(f"change:    {gain:+.3f} ({final['mean'] / base_mean:.1f} x the untrained "
                     f"reward): {verdict}")
    bag = result.get("bag")
    if not bag:
        return "\n".join(lines)
    try:
        curve = out / "learning_curve.png"
        plot_curves([bag], curve, title=f"{result['run_id']}: mean reward per episode "
                    f"(+-1 std over the {result['robots']} robots)")
        with open_bag(bag) as b:
            episodes = [e for e in load_evaluations(b) if e.kind == "episode"]
        last = max(e.iteration for e in episodes)
        start = min(e.start_ns for e in episodes if e.iteration == last) * 1e-9
        end = max(e.end_ns for e in episodes if e.iteration == last) * 1e-9
        trajectories = out / "trajectories.png"
        plot_trajectories(bag, trajectories, start, end)
        lines += [f"learning curve: {curve}",
                  f"trajectories:   {trajectories} (episode {last}, the learnt behaviour: "
                  f"t = {start:.1f} - {end:.1f} s)"]
        lines.append(_demo_replay(bag, out / "final_episode.mp4", start, end))
    except (BagError, OSError, ValueError) as exc:
        lines.append(f"pictures: not written: {' '.join(str(exc).split())}")
    return "\n".join(lines)


def _demo_replay(bag: str, video: Path, start: float, end: float) -> str:
    """A replay of the last episode, or why there is none (a bonus: it never fails the demo)."""
    from swarmlab.bag.replay import write_replay

    try:
        done = write_replay(bag, video, start, end, speed=1.0, fps=25.0)
    except Exception as exc:  # e.g. no ffmpeg on an unusual platform: the rest stands
        return f"replay:         not written ({type(exc).__name__}: {' '.join(str(exc).split())})"
    return (f"replay:         {video} ({done['frames']} frames, rendered in "
            f"{done['seconds']:.1f} s by ./swarm bag replay)")
