"""Lockstep throughput of the world server against the transport limit, in the same run.

    ./swarm bench lockstep [--steps 3000] [--robots 1 4]

For each robot count: (a) a bare rclpy ping-pong between one process and N trivial agents,
(b) the PyBullet world server with the same N trivial agents. Prints steps/s of both and
their ratio (world / ping-pong); each system on a ROS domain of its own.
"""

from __future__ import annotations

import argparse
import json

from swarmlab.procs import DomainLease, ProcessGroup, ros_environment


def _measure(server: list[str], robots: int, steps: int) -> float:
    with DomainLease() as lease:
        group = ProcessGroup(env=ros_environment(lease.domain))
        try:
            group.spawn("server", server)
            agents = [group.spawn(f"agent_{i}", ["robot_agent.scripted", "--robot", str(i),
                                                 "--left", "0.5", "--right", "0.4",
                                                 "--steps", str(steps)], capture=True)
                      for i in range(robots)]
            out, _ = agents[0].popen.communicate(timeout=600)
            return float(json.loads(out.decode().strip().splitlines()[-1])["steps_per_s"])
        finally:
            group.stop()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="./swarm bench lockstep")
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--robots", type=int, nargs="+", default=[1, 4])
    args = p.parse_args(argv)
    print(f"{'robots':>6} {'ping-pong steps/s':>18} {'world steps/s':>14} {'ratio':>6} "
          f"{'world robot-steps/s':>20}")
    for n in args.robots:
        bare = _measure(["benchmarks.pingpong", "--robots", str(n), "--steps",
                         str(args.steps + 20)], n, args.steps)
        world = _measure(["sim_server", "--robots", str(n), "--seed", "1", "--set",
                          f"max_steps={args.steps + 20}"], n, args.steps)
        print(f"{n:>6} {bare:>18.0f} {world:>14.0f} {world / bare:>6.2f} {world * n:>20.0f}",
              flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
