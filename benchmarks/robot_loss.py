"""One of the swarm's agents killed mid-run: does the rest go on at full speed?

    ./swarm bench robot_loss [--robots 4] [--before 8] [--after 8] [--policy park]

World and agents started as by hand (lockstep PSO, one process each). After `--before`
wall seconds, agent `robots - 1` gets SIGKILL. Printed: the world's steps/s before and after
the kill (from its /world/status, a ratio against the before figure of the same run), the
time from the kill to the world reporting the robot lost, and the misses counted per robot
(goal: only the dead robot's own, and the healthy ones' none).
"""

from __future__ import annotations

import argparse
import os
import signal
import tempfile
import time
from pathlib import Path
from typing import Any

import rclpy
from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor

from swarm_ros.topics import STATUS
from swarmlab.procs import DomainLease, ProcessGroup, ros_environment


def _status_box(domain: int) -> tuple[Context, SingleThreadedExecutor, list]:
    context = Context()
    rclpy.init(context=context, domain_id=domain)
    node = rclpy.create_node("robot_loss_bench", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    box: list[tuple[float, dict[str, str]]] = []
    node.create_subscription(
        DiagnosticStatus, STATUS,
        lambda m: box.append((time.monotonic(), _values(m))), 10)
    return context, executor, box


def _values(msg: Any) -> dict[str, str]:
    return {kv.key: kv.value for kv in msg.values}


def _rate(box: list, start: float, end: float) -> float:
    inside = [(t, int(v["step"])) for t, v in box if start <= t <= end]
    if len(inside) < 2:
        return float("nan")
    (t0, s0), (t1, s1) = inside[0], inside[-1]
    return (s1 - s0) / (t1 - t0)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="./swarm bench robot_loss")
    p.add_argument("--robots", type=int, default=4)
    p.add_argument("--before", type=float, default=8.0, help="wall s before the kill")
    p.add_argument("--after", type=float, default=8.0, help="wall s measured after it")
    p.add_argument("--policy", default="park", choices=["park", "remove"])
    args = p.parse_args(argv)
    n, victim = args.robots, args.robots - 1
    logs = Path(tempfile.mkdtemp(prefix="robot-loss-"))
    with DomainLease() as lease:
        group = ProcessGroup(env=ros_environment(lease.domain), log_dir=logs)
        context, executor, box = _status_box(lease.domain)
        try:
            group.spawn("world", ["sim_server", "--robots", str(n), "--seed", "1",
                                  "--set", f"on_robot_lost={args.policy}"])
            agents = [group.spawn(f"agent_{i}", [
                "robot_agent", "--robot", str(i), "--robots", str(n), "--seed", "1",
                "--particles", "8", "--iterations", "200"]) for i in range(n)]
            deadline = time.monotonic() + 120
            while not any(int(v["step"]) > 100 for _, v in box):
                executor.spin_once(timeout_sec=0.1)
                if time.monotonic() > deadline:
                    raise SystemExit(f"the run did not start; logs in {logs}")
            t_start = time.monotonic()
            while time.monotonic() < t_start + args.before:
                executor.spin_once(timeout_sec=0.1)
            os.kill(agents[victim].pid, signal.SIGKILL)
            t_kill = time.monotonic()
            noticed = None
            while time.monotonic() < t_kill + max(args.after, 3.0) + 2.0:
                executor.spin_once(timeout_sec=0.05)
                if noticed is None:
                    noticed = next((t for t, v in box if t >= t_kill
                                    and str(victim) in v.get("lost", "").split(",")), None)
            before = _rate(box, t_start, t_kill)
            after_from = (noticed or t_kill) + 1.0
            after = _rate(box, after_from, after_from + args.after)
            last = box[-1][1]
            misses = [int(last.get(f"misses_robot_{i}", 0)) for i in range(n)]
        finally:
            executor.shutdown()
            rclpy.try_shutdown(context=context)
            group.stop()
    print(f"{n} robots, agent {victim} killed (SIGKILL), on_robot_lost = {args.policy}")
    print(f"world steps/s before the kill: {before:.0f}")
    print(f"world steps/s after it:        {after:.0f}  (ratio {after / before:.2f}; goal >= 0.9)")
    seen = f"{noticed - t_kill:.2f} s" if noticed is not None else "never"
    print(f"kill -> world reports it lost: {seen}")
    print(f"misses per robot: {misses} (robot {victim} is the dead one)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
