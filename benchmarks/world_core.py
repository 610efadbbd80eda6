"""Throughput of the PyBullet world core alone: robot-steps/s of step + proximity.

    python -m benchmarks.world_core [--steps 5000] [--robots 1 4]

One control step = `PyBulletWorld.step` plus one `proximity()` scan, with the paper's
defaults (sensor noise and wheel slip on) and random wheel commands that change every step.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from sim_server.world.config import WorldConfig
from sim_server.world.pybullet_world import PyBulletWorld

__all__ = ["measure"]


def measure(robots: int, steps: int, seed: int = 0) -> float:
    """Robot-steps per second (robots * control steps / wall s) of step + proximity over
    `steps` control steps, after a short warm-up; noise and slip on."""
    return _measure(robots, steps, seed)[0]


def _measure(robots: int, steps: int, seed: int = 0) -> tuple[float, float]:
    """(wall-clock, process-CPU) robot-steps/s. The CPU rate is less disturbed by other
    processes on a shared machine (not entirely: they share caches and cores)."""
    commands = np.random.default_rng(seed).uniform(-1.0, 1.0, size=(steps, robots, 2))
    with PyBulletWorld(WorldConfig(robots=robots, sensor_noise=True, wheel_slip=0.1), seed) as w:
        for k in range(min(100, steps)):
            w.step(commands[k])
            w.proximity()
        wall = time.perf_counter()
        cpu = time.process_time()
        for k in range(steps):
            w.step(commands[k])
            w.proximity()
        wall = time.perf_counter() - wall
        cpu = time.process_time() - cpu
    return robots * steps / wall, robots * steps / cpu


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.world_core")
    p.add_argument("--steps", type=int, default=5000)
    p.add_argument("--robots", type=int, nargs="+", default=[1, 4])
    args = p.parse_args(argv)
    print(f"{'robots':>6} {'control steps/s':>16} {'robot-steps/s':>14} {'(per CPU s)':>12}")
    for n in args.robots:
        rate, cpu_rate = _measure(n, args.steps)
        print(f"{n:>6} {rate / n:>16.0f} {rate:>14.0f} {cpu_rate:>12.0f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
