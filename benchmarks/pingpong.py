"""The transport limit: a bare rclpy ping-pong shaped exactly like the lockstep world.

    python -m benchmarks.pingpong --robots 4 --steps 3000 [--wait executor|events|waiter]

Publishes a ProximityScan on every /robot_<i>/proximity, waits for every robot's
WheelSpeeds answer, repeats; no world, no model. Prints its steps/s as JSON. It waits for
the answers as `--wait` says: rclpy's SingleThreadedExecutor (the default), rclpy's
EventsExecutor (`rclpy.experimental`, public since rclpy 7.1), or the lockstep loops' own
`swarm_ros.waiter.Waiter` (`./swarm bench lockstep --waits` compares them).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable
from functools import partial
from typing import Any

WAITS = ("executor", "events", "waiter")


def _mark(got: Any, robot: int, _msg: Any) -> None:
    got[robot] = True


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.pingpong")
    p.add_argument("--robots", type=int, default=4)
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--wait", choices=WAITS, default="executor")
    args = p.parse_args(argv)

    import numpy as np
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from swarm_msgs.msg import ProximityScan, WheelSpeeds

    from swarm_ros.topics import QOS, QOS_LIVE, proximity_topic, wheels_topic

    rclpy.init()
    node = rclpy.create_node("pingpong")
    n = args.robots
    pubs = [node.create_publisher(ProximityScan, proximity_topic(i), QOS) for i in range(n)]
    scans = [ProximityScan(robot=i) for i in range(n)]
    got = np.zeros(n, dtype=bool)
    subs = [node.create_subscription(WheelSpeeds, wheels_topic(i), partial(_mark, got, i),
                                     QOS_LIVE) for i in range(n)]
    spin_once: Callable[[float], object]
    if args.wait == "waiter":
        from swarm_ros.waiter import Waiter

        spin_once = Waiter(node, subs, services=[]).wait
    else:
        if args.wait == "events":
            from rclpy.experimental import EventsExecutor

            executor: Any = EventsExecutor()
        else:
            executor = SingleThreadedExecutor()
        executor.add_node(node)

        def spin_once(timeout: float) -> None:
            executor.spin_once(timeout_sec=timeout)

    while not all(pb.get_subscription_count() > 0 for pb in pubs) or not all(
            node.count_publishers(wheels_topic(i)) > 0 for i in range(n)):
        spin_once(0.05)
    start = 0.0
    proximity = np.zeros(9, dtype=np.float32)
    for step in range(args.steps + 1):
        if step == 10:
            start = time.perf_counter()
        got[:] = False
        for pub, scan in zip(pubs, scans, strict=True):
            scan.step = step
            scan.proximity = proximity
            pub.publish(scan)
        resend = time.monotonic() + 0.5
        while not got.all():
            spin_once(0.1)
            if step == 0 and time.monotonic() > resend:  # discovery is not delivery
                for pub, scan in zip(pubs, scans, strict=True):
                    pub.publish(scan)
                resend = time.monotonic() + 0.5
    rate = (args.steps - 10) / (time.perf_counter() - start)
    print(json.dumps({"steps_per_s": rate}), flush=True)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
