"""Throughput of the batch world engine next to the PyBullet world core, in the same run.

    python -m benchmarks.batch_engine [--worlds 1 16 256 4096] [--robots 4 1] [--budget 1.5]

Work per control step and robot, on both backends: one `proximity()` scan and one `step()`
with the paper's defaults (sensor noise and wheel slip on, 4 substeps), the wheel commands
coming from a Braitenberg obstacle avoider (so robots meet walls and each other as in real
evaluations; the controller's own time is not counted), and a new random pose for every
arena each 625 steps (one 20 s evaluation). Printed: robot-steps/s by wall clock and per
process-CPU second (less disturbed by other processes on a shared machine), the share of the
time spent in `proximity()`, and the ratio to PyBullet with the same robots per arena.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from sim_server.world.batch import BatchWorld
from sim_server.world.config import WorldConfig
from swarm_common.paper import EVALUATION_STEPS

__all__ = ["AVOIDER", "measure_batch", "measure_pybullet"]

EVALUATION = EVALUATION_STEPS  # control steps of one 20 s evaluation

# Braitenberg weights (left bias, 9 left weights, right bias, 9 right weights): a hand-made
# avoider that scores ~0.7 with 4 robots (tests/world/test_agreement.py).
AVOIDER = np.zeros(20)
AVOIDER[0] = AVOIDER[10] = 1.0
AVOIDER[1:10] = 8.0 * np.array([0.0, 0.3, 0.6, 1.0, 0.0, -0.6, -0.3, 0.0, 0.0])
AVOIDER[11:20] = 8.0 * np.array([0.0, -0.3, -0.6, -2.0, 1.0, 0.6, 0.3, 0.0, 0.0])


def _wheels(proximity: np.ndarray) -> np.ndarray:
    w = AVOIDER
    vl = w[0] + proximity @ w[1:10]
    vr = w[10] + proximity @ w[11:20]
    return np.clip(np.stack([vl, vr], axis=-1), -1.0, 1.0)


def measure_batch(
    worlds: int, robots: int, steps: int, seed: int = 0, warmup: int = 20
) -> tuple[float, float, float]:
    """(wall, CPU) robot-steps/s of `BatchWorld` step + proximity over `steps` control
    steps, and the share of the time spent in proximity()."""
    world = BatchWorld(WorldConfig(robots=robots), worlds, seed)
    everyone = np.ones(worlds, dtype=bool)
    t_prox = t_all = c_all = 0.0
    for k in range(warmup + steps):
        if k % EVALUATION == 0 and k:
            world.reset_worlds(everyone)
        w0, c0 = time.perf_counter(), time.process_time()
        p = world.proximity()
        w1 = time.perf_counter()
        c1 = time.process_time()
        wheels = _wheels(p)
        w2, c2 = time.perf_counter(), time.process_time()
        world.step(wheels)
        w3, c3 = time.perf_counter(), time.process_time()
        if k >= warmup:
            t_prox += w1 - w0
            t_all += (w1 - w0) + (w3 - w2)
            c_all += (c1 - c0) + (c3 - c2)
    n = worlds * robots * steps
    return n / t_all, n / max(c_all, 1e-9), t_prox / t_all


def measure_pybullet(robots: int, steps: int, seed: int = 0, warmup: int = 20) -> float:
    """Wall-clock robot-steps/s of `PyBulletWorld` (one arena) step + proximity, same work."""
    from sim_server.world.pybullet_world import PyBulletWorld

    with PyBulletWorld(WorldConfig(robots=robots), seed) as world:
        t_all = 0.0
        for k in range(warmup + steps):
            if k % EVALUATION == 0 and k:
                world.randomise_poses()
            w0 = time.perf_counter()
            p = world.proximity()
            w1 = time.perf_counter()
            wheels = _wheels(p)
            w2 = time.perf_counter()
            world.step(wheels)
            w3 = time.perf_counter()
            if k >= warmup:
                t_all += (w1 - w0) + (w3 - w2)
    return robots * steps / t_all


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.batch_engine")
    p.add_argument("--worlds", type=int, nargs="+", default=[1, 16, 256, 4096])
    p.add_argument("--robots", type=int, nargs="+", default=[4, 1])
    p.add_argument("--budget", type=float, default=1.5e6,
                   help="robot-steps per batch measurement (default 1.5e6)")
    args = p.parse_args(argv)
    try:
        import sim_server.world.pybullet_world  # noqa: F401
        have_pybullet = True
    except ImportError:
        have_pybullet = False
    print(f"{'robots':>6} {'worlds':>6} {'steps':>6} {'robot-steps/s':>14} {'(per CPU s)':>12} "
          f"{'in prox':>8} {'x PyBullet':>11}")
    for robots in args.robots:
        ref = measure_pybullet(robots, max(200, 4000 // robots)) if have_pybullet else None
        if ref is not None:
            print(f"{robots:>6} {'PyB':>6} {max(200, 4000 // robots):>6} {ref:>14,.0f} "
                  f"{'':>12} {'':>8} {1.0:>11.2f}")
        for worlds in args.worlds:
            steps = int(min(2000, max(100, args.budget // (worlds * robots))))
            rate, cpu_rate, share = measure_batch(worlds, robots, steps)
            ratio = f"{rate / ref:>11.1f}" if ref else f"{'-':>11}"
            print(f"{robots:>6} {worlds:>6} {steps:>6} {rate:>14,.0f} {cpu_rate:>12,.0f} "
                  f"{share:>8.0%} {ratio}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
