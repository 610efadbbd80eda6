"""Per-step cost of each learner inside an agent (the pure core an agent calls per scan).

    ./swarm bench learners [--steps 20000]

Prints steps/s of `PsoAgent.on_scan` (CC and DD), `QAgent.on_scan` with the table and with
the network, on random scans, next to the lockstep budget (the world's 4-robot step rate).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from robot_agent.core import pso, qnet, qtable
from robot_agent.core.pso_agent import PsoAgent
from robot_agent.core.q_agent import QAgent
from swarm_common.rng import generator


def _rate(agent: PsoAgent | QAgent, scans: np.ndarray) -> float:
    start = time.perf_counter()
    for k, scan in enumerate(scans):
        agent.on_scan(k, scan)
    return len(scans) / (time.perf_counter() - start)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="./swarm bench learners")
    p.add_argument("--steps", type=int, default=20000)
    args = p.parse_args(argv)
    rng = np.random.default_rng(1)
    scans = rng.uniform(0.0, 1.0, (args.steps, 9)) ** 4  # mostly far, sometimes near
    params = pso.PsoParams(iterations=1000)
    rows: list[tuple[str, PsoAgent | QAgent]] = [
        ("pso cc", PsoAgent(0, 4, params, "cc", generator(1, "bench", 0))),
        ("pso dd", PsoAgent(0, 4, params, "dd", generator(1, "bench", 1))),
        ("qlearn-table", QAgent("qlearn-table", qtable.QTableParams(), generator(1, "bench", 2),
                                episodes=10**6)),
        ("qlearn-nn", QAgent("qlearn-nn", qnet.QNetParams(), generator(1, "bench", 3),
                             episodes=10**6)),
    ]
    print(f"{'learner':14s} {'steps/s':>10s} {'us/step':>8s}")
    for name, agent in rows:
        rate = _rate(agent, scans)
        print(f"{name:14s} {rate:10.0f} {1e6 / rate:8.1f}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
