"""The world server: the world model behind ROS 2 topics, in lockstep or real time.

Topics (robot i = 0 .. robots-1):
  /clock                 rosgraph_msgs/Clock      simulated time, every step
  /robot_<i>/proximity   swarm_msgs/ProximityScan step k's nine proximities of robot i
  /robot_<i>/wheels      swarm_msgs/WheelSpeeds   robot i's command answering step k
  /robot_<i>/cmd_vel     geometry_msgs/Twist      real-time driving by any ROS client
  /world/poses           geometry_msgs/PoseArray  ground truth (x, y, heading)
  /world/status          diagnostic_msgs/DiagnosticStatus  step, misses, rejected commands

The node only turns messages into arrays and back; the model is `sim_server.world`.
"""

from __future__ import annotations

import math
import time
from functools import partial
from typing import Any

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from geometry_msgs.msg import Pose, PoseArray, Twist
from rclpy.node import Node
from rclpy.serialization import deserialize_message
from rosgraph_msgs.msg import Clock
from swarm_msgs.msg import ProximityScan, WheelSpeeds

from sim_server.commands import CommandGate
from sim_server.settings import NODE_NAME, ServerConfig
from sim_server.world.config import WorldConfig
from sim_server.world.interface import World
from sim_server.world.khepera import KHEPERA
from swarm_ros.topics import (
    POSES,
    QOS,
    QOS_LIVE,
    STATUS,
    cmd_vel_topic,
    proximity_topic,
    wheels_topic,
)
from swarm_ros.waiter import Waiter

__all__ = ["WorldServer"]


class WorldServer(Node):
    """Publishes every robot's scan of step k, applies their commands, steps the world."""

    def __init__(self, world: World, config: WorldConfig, server: ServerConfig) -> None:
        super().__init__(NODE_NAME)
        self.world, self.config, self.server = world, config, server
        n = config.robots
        self.gate = CommandGate(n)
        self.wheels = np.zeros((n, 2))
        self.received = np.zeros(n, dtype=bool)
        self.evaluation: list[int | None] = [None] * n
        self.pending_eval: list[int | None] = [None] * n
        self.last_command_time = np.full(n, -math.inf)
        self.misses = np.zeros(n, dtype=np.int64)
        self.expected_step: int | None = 0 if server.clock == "lockstep" else None
        self.clock_pub = self.create_publisher(Clock, "/clock", QOS)
        self.poses_pub = self.create_publisher(PoseArray, POSES, QOS)
        self.status_pub = self.create_publisher(DiagnosticStatus, STATUS, 10)
        self.scan_pubs = [self.create_publisher(ProximityScan, proximity_topic(i), QOS)
                          for i in range(n)]
        self.scans = [ProximityScan(robot=i) for i in range(n)]
        for i in range(n):
            self.scans[i].header.frame_id = f"robot_{i}"
            self.create_subscription(
                WheelSpeeds, wheels_topic(i), partial(self._on_wheels, i), QOS_LIVE, raw=True)
            if server.clock == "realtime":  # lockstep waits only for agents' WheelSpeeds
                self.create_subscription(Twist, cmd_vel_topic(i), partial(self._on_twist, i), 10)
        self._last_status = 0.0
        self.pose_array = PoseArray()
        self.pose_array.header.frame_id = "arena"
        self.pose_array.poses = [Pose() for _ in range(n)]
        self.waiter = Waiter(self)  # the lockstep loop's lean wait on the command topics

    # --- commands -------------------------------------------------------------------------
    def _warn(self, robot: int, reason: str, detail: str) -> None:
        self.get_logger().warning(
            f"rejected a command on /robot_{robot}/wheels ({reason}): {detail}",
            throttle_duration_sec=2.0)

    def _on_wheels(self, topic_robot: int, raw: bytes) -> None:
        verdict = self.gate.check_size(raw)
        if not verdict.accepted:
            self._warn(topic_robot, verdict.reason, verdict.detail)
            return
        try:
            msg = deserialize_message(raw, WheelSpeeds)
        except Exception as exc:  # a foreign or corrupt message must never stop the world
            self.gate.reject("malformed", str(exc))
            self._warn(topic_robot, "malformed", str(exc))
            return
        verdict = self.gate.check(topic_robot, msg.robot, msg.step, self.expected_step,
                                  msg.left, msg.right, bool(self.received[topic_robot])
                                  and self.expected_step is not None)
        if not verdict.accepted:
            self._warn(topic_robot, verdict.reason, verdict.detail)
            return
        self.wheels[topic_robot] = (msg.left, msg.right)
        self.received[topic_robot] = True
        self.pending_eval[topic_robot] = msg.evaluation
        self.last_command_time[topic_robot] = time.monotonic()

    def _on_twist(self, robot: int, msg: Twist) -> None:
        v, w = msg.linear.x, msg.angular.z
        if not (math.isfinite(v) and math.isfinite(w)):
            self.gate.reject("not_finite", f"cmd_vel linear.x {v}, angular.z {w}")
            self._warn(robot, "not_finite", f"cmd_vel linear.x {v}, angular.z {w}")
            return
        half = 0.5 * w * KHEPERA.wheel_separation
        left = np.clip((v - half) / KHEPERA.max_speed, -1.0, 1.0)
        right = np.clip((v + half) / KHEPERA.max_speed, -1.0, 1.0)
        self.wheels[robot] = (left, right)
        self.last_command_time[robot] = time.monotonic()

    # --- publishing -----------------------------------------------------------------------
    def _stamp(self) -> tuple[int, int]:
        t = self.world.time
        sec = int(t)
        return sec, round((t - sec) * 1e9)

    def publish_step(self) -> None:
        """Publish the clock, the scans of the current step and (if due) the poses."""
        sec, nsec = self._stamp()
        clock = Clock()
        clock.clock.sec, clock.clock.nanosec = sec, nsec
        self.clock_pub.publish(clock)
        proximity = self.world.proximity().astype(np.float32)
        step = self.world.step_count
        for i, (pub, scan) in enumerate(zip(self.scan_pubs, self.scans, strict=True)):
            scan.header.stamp.sec, scan.header.stamp.nanosec = sec, nsec
            scan.step = step
            scan.proximity = proximity[i]
            pub.publish(scan)
        every = self.server.poses_every
        if every and step % every == 0:
            self.poses_pub.publish(self._poses_message(sec, nsec))

    def _poses_message(self, sec: int, nsec: int) -> PoseArray:
        msg = self.pose_array
        msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nsec
        poses = self.world.poses()
        half = 0.5 * poses[:, 2]
        rows = np.column_stack([poses[:, 0], poses[:, 1], np.sin(half), np.cos(half)]).tolist()
        for p, (x, y, qz, qw) in zip(msg.poses, rows, strict=True):
            p.position.x, p.position.y = x, y
            p.orientation.z, p.orientation.w = qz, qw
        return msg

    def publish_status(self, force: bool = False) -> None:
        now = time.monotonic()
        if not force and now - self._last_status < 1.0:
            return
        self._last_status = now
        values: dict[str, Any] = {"step": self.world.step_count, "time": self.world.time,
                                  "accepted": self.gate.accepted,
                                  "misses": int(self.misses.sum())}
        values.update({f"misses_robot_{i}": int(m) for i, m in enumerate(self.misses)})
        values.update({f"rejected_{k}": v for k, v in sorted(self.gate.rejected.items())})
        status = DiagnosticStatus(name=NODE_NAME, hardware_id="world",
                                  message=f"step {self.world.step_count}")
        status.values = [KeyValue(key=k, value=str(v)) for k, v in values.items()]
        self.status_pub.publish(status)

    # --- stepping -------------------------------------------------------------------------
    def advance(self) -> None:
        """Apply the commands in hand (new evaluation ids re-pose first), step the world."""
        new = np.zeros(self.config.robots, dtype=bool)
        for i, ev in enumerate(self.pending_eval):
            if ev is not None and ev != self.evaluation[i]:
                new[i] = True
                self.evaluation[i] = ev
            self.pending_eval[i] = None
        if new.any():
            self.world.randomise_poses(new)
        self.world.step(self.wheels)
        self.publish_status()

    def agents_connected(self) -> bool:
        readers = 1 + self.server.extra_subscribers
        return all(p.get_subscription_count() >= readers for p in self.scan_pubs) and all(
            self.count_publishers(wheels_topic(i)) > 0 for i in range(self.config.robots))

    def run_lockstep(self) -> None:
        """Step k: publish scans, wait for every robot's command for k (or its timeout), step."""
        log = self.get_logger()
        deadline = time.monotonic() + self.server.startup_timeout
        while not self.agents_connected():
            self.waiter.wait(0.05)
            if time.monotonic() > deadline:
                raise TimeoutError(
                    f"not every agent connected within startup_timeout = "
                    f"{self.server.startup_timeout} s")
        log.info(f"all {self.config.robots} agents connected; stepping in lockstep")
        # Step 0 is repeated until every agent answered once: discovery is not delivery.
        resend = 0.0
        while not self.received.all():
            now = time.monotonic()
            if now >= resend:
                self.publish_step()
                resend = now + 0.5
            self.waiter.wait(0.05)
            if now > deadline:
                missing = [i for i in range(self.config.robots) if not self.received[i]]
                raise TimeoutError(f"robots {missing} never answered step 0")
        timeout = self.server.command_timeout
        max_steps = self.server.max_steps
        while rclpy.ok():
            self.advance()
            if max_steps and self.world.step_count >= max_steps:
                break
            self.received[:] = False
            self.expected_step = self.world.step_count
            self.publish_step()
            until = time.monotonic() + timeout
            while not self.received.all():
                left = until - time.monotonic()
                if left <= 0:
                    self._count_misses()
                    break
                self.waiter.wait(left)

    def _count_misses(self) -> None:
        self._last_status = -math.inf  # report every miss at once: the run's result counts them
        for i in np.flatnonzero(~self.received):
            self.misses[i] += 1
            self.wheels[i] = 0.0
            self.get_logger().warning(
                f"robot {i} sent no command for step {self.world.step_count} within "
                f"{self.server.command_timeout} s: it stands still this step "
                f"({self.misses[i]} misses so far)", throttle_duration_sec=2.0)

    def run_realtime(self) -> None:
        """Step at wall rate with the latest commands; a robot silent for too long stops."""
        period = self.config.control_period
        next_tick = time.monotonic()
        while rclpy.ok():
            now = time.monotonic()
            stale = now - self.last_command_time > self.server.command_expiry
            self.wheels[stale] = 0.0
            self.publish_step()
            self.advance()
            if self.server.max_steps and self.world.step_count >= self.server.max_steps:
                break
            next_tick += period
            while (left := next_tick - time.monotonic()) > 0:
                self.waiter.wait(left)
            if time.monotonic() - next_tick > 1.0:  # fell behind (suspended?): don't sprint
                next_tick = time.monotonic()

    def summary(self) -> str:
        rejected = ", ".join(f"{k} {v}" for k, v in sorted(self.gate.rejected.items())) or "none"
        return (f"stopped at step {self.world.step_count} (t = {self.world.time:.2f} s); "
                f"misses {self.misses.tolist()}; rejected commands: {rejected}")
