"""Compile the lab's numba kernels once, before the test suite starts its processes.

With an empty numba cache (`SWARM_JIT_CACHE` on a clean machine, e.g. CI's), every process
that needs a kernel before another process has written it to the cache compiles it itself.
The suite's first worlds and agents start at once, on both workers, so a cold suite compiled
the same kernels many times over: measured, a cold run spent about 200 CPU s more than a warm
one, four times what one compilation of every kernel costs. `./swarm test` (the whole suite)
therefore calls `warm()` first: a few small jobs, in two processes, that use every compiled
kernel the nodes, runs and tests use, with the argument types they use. When the cache is
current they only load it (a few seconds).

Written by hand: numba has no ahead-of-time "compile everything of this package" (its AOT
compiler `numba.pycc` is deprecated and builds an extension module, not the cache).
"""

from __future__ import annotations

import subprocess
import sys
import time

from swarmlab import toolchain

__all__ = ["JOBS", "warm"]

# Two shares of similar cost that compile different kernels (what both use, the batch
# engine's step, comes first in the first share and last in the second).
JOBS = {
    "batch engine and its learners": """
from swarm_batch.rows import ROW_BY_KEY, Settings
from swarm_batch.tasks import run_row
settings = Settings(seed=1, runs=1, scale=0.002, evaluation_steps=5, final_evaluations=1)
for key in ("pso-cc-1", "qtable-1", "qnet-1"):
    run_row(ROW_BY_KEY[key], settings)
""",
    "agents, the PyBullet world and the environments": """
import numpy as np
from robot_agent.core import q_agent
from robot_agent.core.controller import warm_up
from robot_agent.core import fitness
from robot_agent.core.fitness import FitnessAccumulator, step_fitness
warm_up()
fitness.warm_up()
q_agent.warm_up("qlearn-table")
q_agent.warm_up("qlearn-nn")
FitnessAccumulator((2,)).add(np.zeros((2, 9)), np.zeros((2, 2)))
step_fitness(np.zeros((3, 9)), np.zeros((3, 2)))
import gymnasium
import swarmlab.envs  # noqa: F401  (registers the environments)
env = gymnasium.make("swarmlab/ObstacleAvoidance-v0", robots=2)
env.reset(seed=1)
env.action_space.seed(1)
for _ in range(3):
    env.step(env.action_space.sample())
env.close()
from sim_server.world.config import WorldConfig
from sim_server.world.pybullet_world import PyBulletWorld
world = PyBulletWorld(WorldConfig(robots=2), seed=1)
for _ in range(3):
    world.step(np.zeros((2, 2)))
    world.proximity()
""",
}
TIMEOUT = 900.0  # s: a cold compilation of everything takes about a minute on one core


def warm(say: bool = True) -> float:
    """Run `JOBS` in parallel, one process each, in the lab's environment; the wall seconds
    taken. A job that fails or overruns `TIMEOUT` raises RuntimeError naming it."""
    env = toolchain.environment()
    python = str(toolchain.venv_dir() / "bin" / "python")
    start = time.monotonic()
    if say:
        print("[swarm] compiling the numba kernels (or loading them from the cache)...",
              file=sys.stderr, flush=True)
    running = {name: subprocess.Popen([python, "-c", job], cwd=toolchain.ROOT, env=env,
                                      stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
               for name, job in JOBS.items()}
    failed = []
    try:
        for name, proc in running.items():
            left = max(1.0, TIMEOUT - (time.monotonic() - start))
            try:
                _, err = proc.communicate(timeout=left)
            except subprocess.TimeoutExpired:
                failed.append(f"{name}: not done within {TIMEOUT:g} s")
                continue
            if proc.returncode != 0:
                tail = err.decode(errors="replace").strip().splitlines()[-1:] or ["no output"]
                failed.append(f"{name}: exit code {proc.returncode}: {tail[0]}")
    finally:
        for proc in running.values():
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    if failed:
        raise RuntimeError("the kernels' warm-up failed: " + "; ".join(failed))
    wall = time.monotonic() - start
    if say:
        print(f"[swarm] kernels ready in {wall:.0f} s", file=sys.stderr, flush=True)
    return wall


if __name__ == "__main__":  # ./swarm exec python -m swarmlab.jitwarm: the kernels, ahead
    try:
        warm()
    except RuntimeError as exc:
        print(f"jitwarm: {exc}", file=sys.stderr)
        sys.exit(1)
