"""The world server: the world model behind ROS 2 topics, in lockstep or real time.

Topics (robot i = 0 .. robots-1):
  /clock                 rosgraph_msgs/Clock      simulated time, every step (while subscribed)
  /robot_<i>/proximity   swarm_msgs/ProximityScan step k's nine proximities of robot i
  /robot_<i>/wheels      swarm_msgs/WheelSpeeds   robot i's command answering step k
  /robot_<i>/cmd_vel     geometry_msgs/Twist      real-time driving by any ROS client
  /world/poses           geometry_msgs/PoseArray  ground truth (x, y, heading), every
                                                  `poses_every` steps (while subscribed)
  /world/snapshot        swarm_msgs/WorldSnapshot poses and scans of one step, at most
                                                  `snapshot_rate` per wall second (while
                                                  subscribed): what viewers read
  /world/status          diagnostic_msgs/DiagnosticStatus  step, misses, rejected commands, lost
  /diagnostics           diagnostic_msgs/DiagnosticArray   the same, with levels, per robot

Pacing (lockstep): every `PACE_WINDOW` steps the world waits while the recorder's progress
(/recorder/progress) is more than `PACE_WINDOW` steps behind, so that a recorder starved of
CPU loses nothing; see `sim_server.pacing` (and `recorder_timeout`).

A robot whose agent is gone (the liveliness of its command publisher lapsed, or the agent
left) is "lost": the world stops waiting for it and applies `on_robot_lost` (park, remove or
stop); its first valid command afterwards takes it back in (re-posed, as at an evaluation
start).

The node only turns messages into arrays and back; the model is `sim_server.world`.
"""

from __future__ import annotations

import math
import time
from functools import partial
from typing import Any

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Pose, PoseArray, Twist
from rclpy.node import Node
from rclpy.serialization import deserialize_message
from rosgraph_msgs.msg import Clock
from swarm_msgs.msg import ProximityScan, WheelSpeeds, WorldSnapshot

from sim_server.commands import CommandGate
from sim_server.main import ros_settings
from sim_server.pacing import RecorderPace
from sim_server.settings import NODE_NAME, ServerConfig
from sim_server.world.config import WorldConfig
from sim_server.world.interface import World
from sim_server.world.khepera import KHEPERA
from swarm_ros.cdr import ScanWriter, read_wheels
from swarm_ros.liveliness import LivelinessWatch
from swarm_ros.process import wait_acked
from swarm_ros.topics import (
    DIAGNOSTICS,
    PACE_WINDOW,
    POSES,
    QOS,
    QOS_ALIVE,
    QOS_LIVE,
    SNAPSHOT,
    STATUS,
    cmd_vel_topic,
    proximity_topic,
    wheels_topic,
)
from swarm_ros.waiter import Waiter

__all__ = ["RobotLost", "WorldServer"]

# Where a removed robot waits for its agent: far outside the arena, one metre apart.
_OUTSIDE = (5.0, 5.0)


def _every(mask: np.ndarray) -> bool:
    """`mask.all()` of a small bool array in a third of the time (a numpy reduction costs
    ~2 us a call here, and the lockstep loop asks two or three times a step)."""
    return 0 not in mask.tobytes()


class RobotLost(RuntimeError):
    """A robot's agent was lost and `on_robot_lost` is `stop`."""


class WorldServer(Node):
    """Publishes every robot's scan of step k, applies their commands, steps the world."""

    def __init__(self, world: World, config: WorldConfig, server: ServerConfig) -> None:
        super().__init__(NODE_NAME)
        world, config, server = ros_settings(self, world, config, server)  # declared parameters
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
        # With a liveliness lease: a second world on the domain can tell this one is alive.
        self.clock_pub = self.create_publisher(Clock, "/clock", QOS_ALIVE)
        self.clock = Clock()
        self.poses_pub = self.create_publisher(PoseArray, POSES, QOS)
        self.snapshot_pub = self.create_publisher(WorldSnapshot, SNAPSHOT, 1)
        self.snapshot = WorldSnapshot()
        self._next_snapshot = 0.0
        self.status_pub = self.create_publisher(DiagnosticStatus, STATUS, 10)
        self.diagnostics_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS, 10)
        self.scan_pubs = [self.create_publisher(ProximityScan, proximity_topic(i), QOS)
                          for i in range(n)]
        # Each robot's scans are written as CDR with struct (swarm_ros.cdr): the bytes rclpy
        # would send for a ProximityScan, without building one (~10 us a scan less).
        self.scan_writers = [ScanWriter(i, f"robot_{i}") for i in range(n)]
        for i in range(n):
            self.create_subscription(
                WheelSpeeds, wheels_topic(i), partial(self._on_wheels, i), QOS_LIVE, raw=True)
            if server.clock == "realtime":  # lockstep waits only for agents' WheelSpeeds
                self.create_subscription(Twist, cmd_vel_topic(i), partial(self._on_twist, i), 10)
        self._last_status = 0.0
        self.pose_array = PoseArray()
        self.pose_array.header.frame_id = "arena"
        self.pose_array.poses = [Pose() for _ in range(n)]
        self.waiter = Waiter(self)  # the lockstep loop's lean wait on the command topics
        # Made after the waiter: its own readers stay out of the lean wait set.
        self.watch = LivelinessWatch(self, {i: (WheelSpeeds, wheels_topic(i)) for i in range(n)})
        self.pace = RecorderPace(self)  # waits on its own subscription only
        self.lost = np.zeros(n, dtype=bool)
        self.lapses_seen = np.zeros(n, dtype=np.int64)  # writer leases run out, as handled
        self.lost_events = np.zeros(n, dtype=np.int64)
        self.returns = np.zeros(n, dtype=np.int64)
        self.removed_at: dict[int, np.ndarray] = {}  # robot -> pose it left the arena from
        self._misses_reported = 0

    # --- commands -------------------------------------------------------------------------
    def _warn(self, robot: int, reason: str, detail: str, topic: str = "wheels") -> None:
        self.get_logger().warning(
            f"rejected a command on /robot_{robot}/{topic} ({reason}): {detail}",
            throttle_duration_sec=2.0)

    def _on_wheels(self, topic_robot: int, raw: bytes) -> None:
        verdict = self.gate.check_size(raw)
        if not verdict.accepted:
            self._warn(topic_robot, verdict.reason, verdict.detail)
            return
        fields = read_wheels(raw)  # ~100x faster than rclpy's message
        if fields is None:
            try:
                msg = deserialize_message(raw, WheelSpeeds)
            except Exception as exc:  # a foreign or corrupt message must never stop the world
                self.gate.reject("malformed", str(exc))
                self._warn(topic_robot, "malformed", str(exc))
                return
            fields = msg.robot, msg.step, msg.left, msg.right, msg.evaluation
        robot, step, left, right, evaluation = fields
        verdict = self.gate.check(topic_robot, robot, step, self.expected_step, left, right,
                                  bool(self.received[topic_robot])
                                  and self.expected_step is not None)
        if not verdict.accepted:
            self._warn(topic_robot, verdict.reason, verdict.detail)
            return
        self.wheels[topic_robot] = (left, right)
        self.received[topic_robot] = True
        if self.lost[topic_robot]:
            self._take_back(topic_robot)
        self.pending_eval[topic_robot] = evaluation
        self.last_command_time[topic_robot] = time.monotonic()

    def _on_twist(self, robot: int, msg: Twist) -> None:
        v, w = msg.linear.x, msg.angular.z
        if not (math.isfinite(v) and math.isfinite(w)):
            self.gate.reject("not_finite", f"cmd_vel linear.x {v}, angular.z {w}")
            self._warn(robot, "not_finite", f"linear.x {v}, angular.z {w}", topic="cmd_vel")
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
        """Publish the scans of the current step, then the clock and (if due) the poses.

        The scans go first: they are what the agents wait for, and the rest is published
        while they work. /clock and /world/poses are built and published only while some
        reader is matched (a late reader of either gets no history from before it came).
        """
        sec, nsec = self._stamp()
        proximity = self.world.proximity().astype(np.float32)
        step = self.world.step_count
        for pub, writer, row in zip(self.scan_pubs, self.scan_writers, proximity, strict=True):
            pub.publish(writer.pack(sec, nsec, step, row))
        if self.clock_pub.get_subscription_count():
            self.clock.clock.sec, self.clock.clock.nanosec = sec, nsec
            self.clock_pub.publish(self.clock)
        every = self.server.poses_every
        if every and step % every == 0 and self.poses_pub.get_subscription_count():
            self.poses_pub.publish(self._poses_message(sec, nsec))
        rate = self.server.snapshot_rate
        if rate and (now := time.monotonic()) >= self._next_snapshot:
            self._next_snapshot = now + 1.0 / rate  # throttled by the wall clock: what is
            if self.snapshot_pub.get_subscription_count():  # published, not the run
                snap = self.snapshot
                snap.header.stamp.sec, snap.header.stamp.nanosec = sec, nsec
                snap.step = step
                snap.poses = self.world.poses()[:, :3].ravel().tolist()
                snap.proximity = proximity.ravel()
                self.snapshot_pub.publish(snap)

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
        values["lost"] = ",".join(map(str, np.flatnonzero(self.lost))) or "none"
        values.update({f"lost_robot_{i}": int(m) for i, m in enumerate(self.lost_events)})
        values.update({f"returned_robot_{i}": int(m) for i, m in enumerate(self.returns)})
        status = DiagnosticStatus(name=NODE_NAME, hardware_id="world",
                                  message=f"step {self.world.step_count}")
        status.values = [KeyValue(key=k, value=str(v)) for k, v in values.items()]
        self.status_pub.publish(status)
        self.diagnostics_pub.publish(self._diagnostics(status))

    def _diagnostics(self, world_status: DiagnosticStatus) -> DiagnosticArray:
        """The status with levels for ROS tools: WARN while robots miss commands or are lost."""
        misses = int(self.misses.sum())
        missing = misses > self._misses_reported
        self._misses_reported = misses
        array = DiagnosticArray()
        sec, nsec = self._stamp()
        array.header.stamp.sec, array.header.stamp.nanosec = sec, nsec
        world = DiagnosticStatus(name=f"{NODE_NAME}: world", hardware_id="world",
                                 values=world_status.values)
        lost = np.flatnonzero(self.lost).tolist()
        if lost:
            world.level, world.message = DiagnosticStatus.WARN, f"robots {lost} lost"
        elif missing:
            world.level, world.message = DiagnosticStatus.WARN, "robots miss commands"
        else:
            world.level, world.message = DiagnosticStatus.OK, f"step {self.world.step_count}"
        array.status.append(world)
        for i in range(self.config.robots):
            robot = DiagnosticStatus(name=f"{NODE_NAME}: robot_{i}", hardware_id=f"robot_{i}")
            robot.values = [KeyValue(key="misses", value=str(int(self.misses[i]))),
                            KeyValue(key="lost", value=str(bool(self.lost[i])).lower())]
            if self.lost[i]:
                robot.level, robot.message = DiagnosticStatus.WARN, "lost: its agent is gone"
            else:
                robot.level, robot.message = DiagnosticStatus.OK, "stepping"
            array.status.append(robot)
        return array

    # --- robots lost and back --------------------------------------------------------------
    def check_agents(self, force: bool = False) -> None:
        """Notice agents that are gone (liveliness; polled at most every 50 ms) and lose
        their robots. Raises RobotLost when `on_robot_lost` is `stop` and one was lost."""
        for key in self.watch.poll(force):
            state = self.watch.state[key]
            i = int(key)  # type: ignore[call-overload]
            # A lease that ran out loses the robot even if another writer is alive: an agent
            # restarted at once is there before its killed predecessor's lease ends.
            lapsed = state.lapses > self.lapses_seen[i]
            self.lapses_seen[i] = state.lapses
            if (state.gone or lapsed) and not self.lost[i]:
                self._lose(i, failed=lapsed)  # gone without a lapse: it left cleanly

    def _lose(self, i: int, failed: bool) -> None:
        self.lost[i] = True
        self.lost_events[i] += 1
        self.wheels[i] = 0.0
        self._last_status = -math.inf  # report it at once
        policy = self.server.on_robot_lost
        why = ("its commands' liveliness lapsed (killed, hung or cut off)" if failed
               else "its agent left")
        if policy == "stop" and failed:
            raise RobotLost(f"robot {i} lost at step {self.world.step_count}: {why}; "
                            f"on_robot_lost = stop ends the run")
        if policy == "remove":
            poses = self.world.poses()
            self.removed_at[i] = poses[i].copy()
            self.world.place_robot(i, np.array([_OUTSIDE[0] + i, _OUTSIDE[1], 0.0]))
        self.get_logger().warning(
            f"robot {i} lost at step {self.world.step_count}: {why}; the world steps on "
            f"without it ({'it left the arena' if policy == 'remove' else 'it parks'})")

    def _take_back(self, i: int) -> None:
        """The first accepted command of a lost robot: it is back from the next step on."""
        self.lost[i] = False
        self.returns[i] += 1
        self.evaluation[i] = None  # whatever id it sends is new: the world re-poses it
        pose = self.removed_at.pop(i, None)
        if pose is not None and not self.config.randomise_poses:
            self.world.place_robot(i, pose)
        self._last_status = -math.inf
        self.get_logger().info(f"robot {i} is back at step {self.world.step_count}")

    def all_gone(self) -> bool:
        """Every robot's agent has come and gone (done or lost)."""
        return all(self.watch.state[i].gone for i in range(self.config.robots))

    # --- stepping -------------------------------------------------------------------------
    def advance(self) -> None:
        """Apply the commands in hand (new evaluation ids re-pose first), step the world."""
        new = [False] * self.config.robots
        for i, ev in enumerate(self.pending_eval):
            if ev is not None and ev != self.evaluation[i]:
                new[i] = True
                self.evaluation[i] = ev
            self.pending_eval[i] = None
        if any(new):
            self.world.randomise_poses(np.array(new))
        self.world.step(self.wheels)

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
        max_steps = self.server.max_steps
        poll = self.watch.interval
        while self.waiter.ok():  # rclpy.ok(), cheaper
            self.advance()
            if max_steps and self.world.step_count >= max_steps:
                break
            self.received.fill(False)
            self.expected_step = self.world.step_count
            self.publish_step()
            self.publish_status()  # (at most once a second) while the agents work
            if self.world.step_count % PACE_WINDOW == 0:  # keep within reach of the recorder
                self.pace.hold(self.world.time, self.config.control_period,
                               self.server.recorder_timeout)
            until = time.monotonic() + self.server.command_timeout  # settable live
            while not _every(self.received | self.lost):
                left = until - time.monotonic()
                if left <= 0:
                    self._count_misses()
                    break
                self.waiter.wait(min(left, poll))
                self.check_agents()
            while _every(self.lost) and rclpy.ok():  # nobody to step for: wait for a return
                if self.server.exit_when_done and self.all_gone():
                    log.info("every robot's agent is done or gone: exiting")
                    return
                self.publish_status()
                until = time.monotonic() + 0.5
                while time.monotonic() < until and not self.received.any():
                    self.waiter.wait(poll)
                    self.check_agents(force=True)
                if self.received.any():
                    break
                self.publish_step()  # a returning agent answers the current step

    def _count_misses(self) -> None:
        self._last_status = -math.inf  # report every miss at once: the run's result counts them
        self.check_agents(force=True)  # a robot found lost now is not counted a miss
        for i in np.flatnonzero(~self.received & ~self.lost):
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
            self.check_agents()
            if self.server.exit_when_done and self.all_gone():
                self.get_logger().info("every robot's agent is done or gone: exiting")
                break
            self.publish_step()
            self.advance()
            self.publish_status()
            if self.server.max_steps and self.world.step_count >= self.server.max_steps:
                break
            next_tick += period
            while (left := next_tick - time.monotonic()) > 0:
                self.waiter.wait(left)
            if time.monotonic() - next_tick > 1.0:  # fell behind (suspended?): don't sprint
                next_tick = time.monotonic()

    def flush(self, timeout: float = 2.0) -> None:
        """Wait (bounded) until the readers acknowledged the last scans, clock, poses and
        status (the last status holds the run's final miss counts)."""
        late = wait_acked((*self.scan_pubs, self.clock_pub, self.poses_pub, self.status_pub,
                           self.diagnostics_pub), timeout)
        if late:
            self.get_logger().warning(
                f"not every reader acknowledged the last messages on {', '.join(late)} "
                f"within {timeout} s (a reader is gone?)")

    def summary(self) -> str:
        rejected = ", ".join(f"{k} {v}" for k, v in sorted(self.gate.rejected.items())) or "none"
        lost = f"; robots lost {self.lost_events.tolist()}, back {self.returns.tolist()}" \
            if self.lost_events.any() else ""
        waited = (f"; waited for the recorder {self.pace.holds} times, {self.pace.held:.1f} s"
                  if self.pace.holds else "")
        return (f"stopped at step {self.world.step_count} (t = {self.world.time:.2f} s); "
                f"misses {self.misses.tolist()}; rejected commands: {rejected}{lost}{waited}")
