"""Per-step cost of each learner inside an agent (the pure core an agent calls per scan).

    ./swarm bench learners [--steps 20000] [--repeats 5]

Prints steps/s of `PsoAgent.on_scan` (CC, CD and DD), `QAgent.on_scan` with the table and
with the network, on random scans, to compare with the lockstep budget (the world's 4-robot
step rate, ``./swarm bench lockstep``). Each row is the median over ``--repeats`` runs of a
fresh agent: wall time, and the thread's CPU time (less sensitive to other processes on a
loaded machine).
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import numpy as np

from robot_agent.core import pso, qnet, qtable
from robot_agent.core.pso_agent import PsoAgent
from robot_agent.core.q_agent import QAgent, q_agent
from swarm_common.rng import generator


def _seconds(agent: PsoAgent | QAgent, scans: np.ndarray) -> tuple[float, float]:
    """(wall, CPU) seconds of feeding `scans` to `agent`."""
    start, cpu = time.perf_counter(), time.thread_time()
    for k, scan in enumerate(scans):
        agent.on_scan(k, scan)
    return time.perf_counter() - start, time.thread_time() - cpu


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="./swarm bench learners")
    p.add_argument("--steps", type=int, default=20000)
    p.add_argument("--repeats", type=int, default=1, help="runs per learner (median)")
    args = p.parse_args(argv)
    rng = np.random.default_rng(1)
    scans = rng.uniform(0.0, 1.0, (args.steps, 9)) ** 4  # mostly far, sometimes near
    params = pso.PsoParams(iterations=1000)
    rows: list[tuple[str, Callable[[], PsoAgent | QAgent]]] = [
        ("pso cc", lambda: PsoAgent(0, 4, params, "cc", generator(1, "bench", 0))),
        ("pso cd", lambda: PsoAgent(0, 4, params, "cd", generator(1, "bench", 4))),
        ("pso dd", lambda: PsoAgent(0, 4, params, "dd", generator(1, "bench", 1))),
        ("qlearn-table", lambda: q_agent("qlearn-table", qtable.QTableParams(),
                                        generator(1, "bench", 2), episodes=10**6)),
        ("qlearn-nn", lambda: q_agent("qlearn-nn", qnet.QNetParams(), generator(1, "bench", 3),
                                     episodes=10**6)),
    ]
    print(f"{'learner':14s} {'steps/s':>10s} {'us/step':>8s} {'cpu us':>8s}")
    for name, make in rows:
        times = [_seconds(make(), scans) for _ in range(max(1, args.repeats))]
        wall = statistics.median(t[0] for t in times) / len(scans)
        cpu = statistics.median(t[1] for t in times) / len(scans)
        print(f"{name:14s} {1 / wall:10.0f} {1e6 * wall:8.1f} {1e6 * cpu:8.1f}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
