"""A scripted agent: fixed wheel speeds, answering every scan; for tests and benchmarks.

    python -m robot_agent.scripted --robot 0 --left 0.5 --right 0.5 [--steps N] [--log]

With --log it prints one JSON line per scan (step, proximity); with --steps it exits after
answering step N and prints the answer rate between its 10th and last scan.
"""

from __future__ import annotations

import argparse
import json
import sys
import time


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m robot_agent.scripted")
    p.add_argument("--robot", type=int, required=True)
    p.add_argument("--left", type=float, default=0.0)
    p.add_argument("--right", type=float, default=0.0)
    p.add_argument("--evaluation", type=int, default=1)
    p.add_argument("--steps", type=int, default=0, help="exit after answering this step")
    p.add_argument("--log", action="store_true", help="print every scan as a JSON line")
    args = p.parse_args(argv)

    import rclpy
    from rclpy.executors import ExternalShutdownException

    from swarm_ros.lockstep import RobotLink
    from swarm_ros.waiter import Waiter

    rclpy.init()
    node = rclpy.create_node(f"scripted_agent_{args.robot}")
    link = RobotLink(node, args.robot)  # the agents' own client: its scans in, commands out
    marks: dict[str, float] = {}
    done = []

    def answer() -> None:
        scan = link.take()
        if scan is None:
            return
        link.send(scan.step, scan.stamp, args.left, args.right, args.evaluation)
        if args.log:
            print(json.dumps({"step": scan.step, "proximity": [float(x) for x in scan.proximity]}),
                  flush=True)
        if scan.step >= 10 and "start" not in marks:
            marks["start"] = time.perf_counter()
        if args.steps and scan.step >= args.steps:
            marks["end"] = time.perf_counter()
            done.append(True)

    waiter = Waiter(node)
    try:
        while not done:
            waiter.wait(0.1)
            answer()
        if "start" in marks:
            rate = (args.steps - 10) / (marks["end"] - marks["start"])
            print(json.dumps({"steps_per_s": rate}), flush=True)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        waiter.close()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
