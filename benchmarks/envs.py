"""Steps/s of the native vector environment against the batch engine it drives, same run.

    ./swarm bench envs [--envs 1 64 1024] [--robots 1] [--budget 2e5] [--repeats 3]

For each number of arenas N: `gymnasium.make_vec("swarmlab/ObstacleAvoidance-v0",
num_envs=N)` stepped with random continuous actions (drawn beforehand, not timed), and a bare
`BatchWorld` of N arenas stepped directly with the same actions: one `proximity()` and one
`step()` per control step, a `reset_worlds` of every arena each 625 steps (one evaluation),
and, with more than one robot per arena, the same avoider controller for the other robots.
The environment adds what a learner gets on top: action checks, rewards, float32
observations, truncation and autoreset. Printed: arena-steps/s by wall clock and per
process-CPU second (steadier on a shared machine), best of ``--repeats`` alternating runs,
and the ratio env / engine of each (the goal: at least 0.5 at 1024 arenas).
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import gymnasium
import numpy as np

import swarmlab.envs
from robot_agent.core.controller import braitenberg
from sim_server.world.batch import BatchWorld
from sim_server.world.config import WorldConfig
from swarm_batch.pso_batch import AVOIDER, EVALUATION_STEPS

__all__ = ["measure_engine", "measure_env"]


def _timed(run: Callable[[], None]) -> tuple[float, float]:
    w, c = time.perf_counter(), time.process_time()
    run()
    return time.perf_counter() - w, time.process_time() - c


def measure_env(envs: int, robots: int, actions: np.ndarray, seed: int = 0,
                warmup: int = 20) -> tuple[float, float]:
    """(wall, CPU) arena-steps/s of the vector environment over ``actions`` (steps, envs, 2)."""
    env = gymnasium.make_vec(swarmlab.envs.ENV_ID, num_envs=envs, robots=robots)
    env.reset(seed=seed)
    for a in actions[:warmup]:
        env.step(a)

    def run() -> None:
        for a in actions:
            env.step(a)

    wall, cpu = _timed(run)
    env.close()
    n = envs * len(actions)
    return n / wall, n / max(cpu, 1e-9)


def measure_engine(envs: int, robots: int, actions: np.ndarray, seed: int = 0,
                   warmup: int = 20) -> tuple[float, float]:
    """(wall, CPU) arena-steps/s of a `BatchWorld` of ``envs`` arenas stepped directly."""
    world = BatchWorld(WorldConfig(robots=robots), envs, seed)
    scan = np.empty((envs, robots, 9))
    wheels = np.zeros((envs, robots, 2))
    everyone = np.ones(envs, dtype=bool)

    def play(steps: np.ndarray) -> None:
        for k, a in enumerate(steps):
            if k and k % EVALUATION_STEPS == 0:
                world.reset_worlds(everyone)
            world.proximity(out=scan)
            wheels[:, 0] = a
            if robots > 1:
                wheels[:, 1:] = braitenberg(AVOIDER, scan[:, 1:])
            world.step(wheels)

    play(actions[:warmup])
    wall, cpu = _timed(lambda: play(actions))
    n = envs * len(actions)
    return n / wall, n / max(cpu, 1e-9)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="./swarm bench envs")
    p.add_argument("--envs", type=int, nargs="+", default=[1, 64, 1024])
    p.add_argument("--robots", type=int, default=1, help="robots per arena (1 learns)")
    p.add_argument("--budget", type=float, default=2e5,
                   help="arena-steps per measurement (default 2e5; 1252 to 20000 steps)")
    p.add_argument("--repeats", type=int, default=3, help="alternating runs; best is shown")
    args = p.parse_args(argv)
    rng = np.random.default_rng(1)
    print(f"{'envs':>6} {'steps':>6} {'engine/s':>12} {'env/s':>12} {'ratio':>6}   "
          f"{'engine/CPU s':>12} {'env/CPU s':>12} {'ratio':>6}")
    for envs in args.envs:
        steps = int(min(20_000, max(2 * (EVALUATION_STEPS + 1), args.budget // envs)))
        actions = rng.uniform(-1.0, 1.0, (steps, envs, 2)).astype(np.float32)
        engine, env = (0.0, 0.0), (0.0, 0.0)
        for _ in range(args.repeats):
            e = measure_engine(envs, args.robots, actions)
            v = measure_env(envs, args.robots, actions)
            engine = (max(engine[0], e[0]), max(engine[1], e[1]))
            env = (max(env[0], v[0]), max(env[1], v[1]))
        print(f"{envs:>6} {steps:>6} {engine[0]:>12,.0f} {env[0]:>12,.0f} "
              f"{env[0] / engine[0]:>6.2f}   {engine[1]:>12,.0f} {env[1]:>12,.0f} "
              f"{env[1] / engine[1]:>6.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
