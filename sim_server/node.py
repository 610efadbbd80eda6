"""The world server: the world model behind ROS 2 topics, in lockstep or real time.

Topics (robot i = 0 .. robots-1):
  /clock                 rosgraph_msgs/Clock      simulated time, every step (while subscribed)
  /robot_<i>/proximity   swarm_msgs/ProximityScan step k's nine proximities of robot i
  /robot_<i>/wheels      swarm_msgs/WheelSpeeds   robot i's command answering step k
  /robot_<i>/cmd_vel     geometry_msgs/Twist      real-time driving by any ROS client
  /world/alive           std_msgs/Empty           never published: this process's liveliness
  /world/poses           geometry_msgs/PoseArray  ground truth (x, y, heading), every
                                                  `poses_every` steps (while subscribed)
  /world/snapshot        swarm_msgs/WorldSnapshot poses and scans of one step, at most
                                                  `snapshot_rate` per wall second (while
                                                  subscribed): what viewers read
  /world/applied         swarm_msgs/AppliedCommands  the speeds applied to every robot at step k
                                                  and where they came from (while subscribed)
  /world/incidents       swarm_msgs/Incident      what was refused or noticed: rejected
                                                  messages, intruders, conflicting commands
  /world/status          diagnostic_msgs/DiagnosticStatus  step, misses, rejected commands, lost
  /diagnostics           diagnostic_msgs/DiagnosticArray   the same, with levels, per robot

Pacing (lockstep): every `PACE_WINDOW` steps the world waits while the recorder's progress
(/recorder/progress) is more than `PACE_WINDOW` steps behind, so that a recorder starved of
CPU loses nothing; see `sim_server.pacing` (and `recorder_timeout`).

A robot whose agent is gone (the liveliness of its `/robot_<i>/alive` writer lapsed, or the
agent left) is "lost": the world stops waiting for it and applies `on_robot_lost` (park, remove or
stop); its first valid command afterwards takes it back in (re-posed, as at an evaluation
start).

What the world applied is recorded apart from what the agents sent: /world/applied holds,
every step, the speeds that drove each robot and their source (the robot's command, none: a
miss, or lost), so a bag shows what the robots did even when a foreign participant commanded
them. Who sent a message is not in rclpy's MessageInfo (Jazzy: timestamps and sequence
numbers only), so intruders are found two ways: any publisher of a robot's command topic
other than that robot's agent node (the ROS graph, looked at every second), and two
different commands for one step of one robot (a `conflict`). Both become Incidents (and
counts in the status); the first command of a step is applied, as before.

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
from swarm_msgs.msg import AppliedCommands, Incident, ProximityScan, WheelSpeeds, WorldSnapshot

from sim_server.commands import CommandGate
from sim_server.configure import ros_settings
from sim_server.incidents import Incidents
from sim_server.pacing import RecorderPace
from sim_server.settings import NODE_NAME, ServerConfig
from sim_server.world.config import WorldConfig
from sim_server.world.interface import World
from sim_server.world.khepera import KHEPERA
from swarm_ros.cdr import ScanWriter, read_wheels
from swarm_ros.liveliness import LivelinessWatch, announce
from swarm_ros.process import wait_acked
from swarm_ros.topics import (
    APPLIED,
    DIAGNOSTICS,
    INCIDENTS,
    PACE_WINDOW,
    POSES,
    QOS,
    QOS_LIVE,
    SNAPSHOT,
    STATUS,
    WORLD_ALIVE,
    alive_topic,
    cmd_vel_topic,
    endpoint_node,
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
        # Its liveliness: a second world on the domain can tell this one is alive, an env
        # driving robots that it is gone.
        self.alive_pub = announce(self, WORLD_ALIVE)
        self.clock_pub = self.create_publisher(Clock, "/clock", QOS)
        self.clock = Clock()
        self.poses_pub = self.create_publisher(PoseArray, POSES, QOS)
        self.snapshot_pub = self.create_publisher(WorldSnapshot, SNAPSHOT, 1)
        self.snapshot = WorldSnapshot()
        self._next_snapshot = 0.0
        self.status_pub = self.create_publisher(DiagnosticStatus, STATUS, 10)
        self.applied_pub = self.create_publisher(AppliedCommands, APPLIED, QOS)
        self.applied = AppliedCommands()
        self.incidents = Incidents(self.create_publisher(Incident, INCIDENTS, QOS),
                                   self.get_logger(), lambda: self.world.step_count,
                                   self._stamp)
        # The latest accepted command of each robot: (step, left, right), as float32.
        self.accepted_at: list[tuple[int, float, float] | None] = [None] * n
        self.intruders: set[tuple[str, str, str]] = set()  # (topic, node, gid) seen
        self._next_graph_look = 0.0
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
        self._step_due = 0.0  # monotonic: when the next step may be published (step_rate)
        self.waiter = Waiter(self)  # the lockstep loop's lean wait on the command topics
        # Made after the waiter: its own readers stay out of the lean wait set.
        self.watch = LivelinessWatch(self, {i: alive_topic(i) for i in range(n)})
        self.pace = RecorderPace(self)  # waits on its own subscription only
        self.lost = np.zeros(n, dtype=bool)
        self.lapses_seen = np.zeros(n, dtype=np.int64)  # writer leases run out, as handled
        self.lost_events = np.zeros(n, dtype=np.int64)
        self.returns = np.zeros(n, dtype=np.int64)
        self.removed_at: dict[int, np.ndarray] = {}  # robot -> pose it left the arena from
        self.lost_since = np.full(n, math.inf)  # monotonic time each robot was lost, while it is
        self.silent = np.zeros(n, dtype=np.int64)  # steps in a row without a valid command
        self.last_rejected: list[str] = [""] * n  # the reason of each robot's last rejection
        self._misses_reported = 0

    # --- commands -------------------------------------------------------------------------
    def _warn(self, robot: int, reason: str, detail: str, topic: str = "wheels") -> None:
        self.last_rejected[robot] = f"{reason}: {detail}"
        if reason != "duplicate":  # an agent repeats its answer to a repeated step 0
            self.incidents.note(f"/robot_{robot}/{topic}", f"rejected_{reason}", detail)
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
            if verdict.reason in ("duplicate", "stale_step"):
                self._check_conflict(topic_robot, step, left, right)
            return
        self.accepted_at[topic_robot] = (step, left, right)
        self.wheels[topic_robot] = (left, right)
        self.received[topic_robot] = True
        self.silent[topic_robot] = 0
        if self.lost[topic_robot]:
            self._take_back(topic_robot)
        self.pending_eval[topic_robot] = evaluation
        self.last_command_time[topic_robot] = time.monotonic()

    def _check_conflict(self, robot: int, step: int, left: float, right: float) -> None:
        """A second command for a step already taken that says something else: two senders
        command this robot (an agent repeats the same command for a step it answered)."""
        taken = self.accepted_at[robot]
        if taken is None or taken[0] != step or taken[1:] == (left, right):
            return
        self.incidents.note(
            wheels_topic(robot), "conflict",
            f"two different commands for step {step} of robot {robot}: ({taken[1]:.4g}, "
            f"{taken[2]:.4g}) applied, ({left:.4g}, {right:.4g}) refused: another "
            f"participant commands this robot", warn=True)

    def look_at_graph(self) -> None:
        """Every second: publishers of the robots' command topics other than the robots'
        agents, and a second node named like this one, become Incidents (once each)."""
        now = time.monotonic()
        if now < self._next_graph_look:
            return
        self._next_graph_look = now + 1.0
        for i in range(self.config.robots):
            topic = wheels_topic(i)
            for info in self.get_publishers_info_by_topic(topic):
                node = endpoint_node(info)
                if node == f"/robot_{i}/agent" or "_UNKNOWN_" in node:
                    continue  # its agent, or a name not known yet (asked again next time)
                key = (topic, node, bytes(info.endpoint_gid).hex())
                if key not in self.intruders:
                    self.intruders.add(key)
                    self.incidents.note(topic, "intruder", f"{node} publishes on {topic}, "
                                        f"not robot {i}'s agent: its commands are not this "
                                        f"run's", sender=node, warn=True)
        names = self.get_node_names_and_namespaces()
        rivals = sum(1 for name, ns in names if name == NODE_NAME and ns in ("/", ""))
        key = ("", f"/{NODE_NAME}", str(rivals))
        if rivals > 1 and key not in self.intruders:
            self.intruders.add(key)
            self.incidents.note("", "world_rival", f"{rivals} nodes named /{NODE_NAME} on this "
                                f"domain: another world, or a node named like it, joined",
                                sender=f"/{NODE_NAME}", warn=True)

    def publish_applied(self) -> None:
        """The speeds about to drive every robot from this step on, and their source."""
        msg = self.applied
        msg.header.stamp.sec, msg.header.stamp.nanosec = self._stamp()
        msg.step = self.world.step_count
        msg.left = self.wheels[:, 0].astype(np.float32)
        msg.right = self.wheels[:, 1].astype(np.float32)
        msg.evaluation = [ev or 0 for ev in self.pending_eval]
        msg.source = np.where(self.lost, AppliedCommands.SOURCE_LOST,
                              np.where(self.received, AppliedCommands.SOURCE_COMMAND,
                                       AppliedCommands.SOURCE_MISSED)).astype(np.uint8)
        self.applied_pub.publish(msg)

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
        self.look_at_graph()
        self.incidents.flush()
        values: dict[str, Any] = {"step": self.world.step_count, "time": self.world.time,
                                  "accepted": self.gate.accepted,
                                  "misses": int(self.misses.sum())}
        values.update({f"misses_robot_{i}": int(m) for i, m in enumerate(self.misses)})
        values.update({f"rejected_{k}": v for k, v in sorted(self.gate.rejected.items())})
        values["lost"] = ",".join(map(str, np.flatnonzero(self.lost))) or "none"
        values.update({f"lost_robot_{i}": int(m) for i, m in enumerate(self.lost_events)})
        values.update({f"returned_robot_{i}": int(m) for i, m in enumerate(self.returns)})
        values.update({f"incidents_{k}": v for k, v in sorted(self.incidents.totals.items())})
        values["intruders"] = ",".join(sorted({n for _, n, _ in self.intruders})) or "none"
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

    def _lose(self, i: int, failed: bool, why: str = "") -> None:
        self.lost[i] = True
        self.lost_since[i] = time.monotonic()
        self.lost_events[i] += 1
        self.wheels[i] = 0.0
        self._last_status = -math.inf  # report it at once
        policy = self.server.on_robot_lost
        why = why or ("its commands' liveliness lapsed (killed, hung or cut off)" if failed
                      else "its agent left")
        if policy == "stop" and failed:
            raise RobotLost(f"robot {i} lost at step {self.world.step_count}: {why}; "
                            f"on_robot_lost = stop ends the run")
        if policy == "remove":
            poses = self.world.poses()
            self.removed_at[i] = poses[i].copy()
            self.world.place_robot(i, np.array([_OUTSIDE[0] + i, _OUTSIDE[1], 0.0]))
        self.incidents.note(wheels_topic(i), "lost", f"robot {i} lost: {why}")
        self.get_logger().warning(
            f"robot {i} lost at step {self.world.step_count}: {why}; the world steps on "
            f"without it ({'it left the arena' if policy == 'remove' else 'it parks'})")

    def _take_back(self, i: int) -> None:
        """The first accepted command of a lost robot: it is back from the next step on."""
        self.lost[i] = False
        self.lost_since[i] = math.inf
        self.returns[i] += 1
        self.evaluation[i] = None  # whatever id it sends is new: the world re-poses it
        pose = self.removed_at.pop(i, None)
        if pose is not None and not self.config.randomise_poses:
            self.world.place_robot(i, pose)
        self._last_status = -math.inf
        self.incidents.note(wheels_topic(i), "back", f"robot {i} is back")
        self.get_logger().info(f"robot {i} is back at step {self.world.step_count}")

    def all_gone(self) -> bool:
        """Every robot's agent has come and left (done). An agent whose liveliness lapsed is
        lost but may come back (a slow moment of a loaded machine, a restart): once, a
        healthy agent lapsed for a moment while the other robot's agent had been killed,
        and the world exited under both."""
        return all(self.watch.state[i].left for i in range(self.config.robots))

    # --- stepping -------------------------------------------------------------------------
    def advance(self) -> None:
        """Apply the commands in hand (new evaluation ids re-pose first), step the world."""
        if self.applied_pub.get_subscription_count():
            self.publish_applied()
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
            self.count_publishers(wheels_topic(i)) > 0 for i in range(self.config.robots)
        ) and self.recorder_ready()

    def recorder_ready(self) -> bool:
        """Whether a recorder said it records, if `await_recorder` (else True)."""
        return not self.server.await_recorder or self.pace.heard()

    def unconnected(self) -> str:
        """Which robots' agents are not connected yet, and how, in words."""
        readers = 1 + self.server.extra_subscribers
        silent = [i for i in range(self.config.robots)
                  if self.count_publishers(wheels_topic(i)) == 0]
        deaf = [i for i, p in enumerate(self.scan_pubs) if p.get_subscription_count() < readers]
        parts = []
        if silent:
            parts.append(f"no command publisher for robots {silent}")
        if deaf:
            extra = f" (with {self.server.extra_subscribers} extra readers: the recorder?)" \
                if self.server.extra_subscribers else ""
            parts.append(f"fewer than {readers} scan readers for robots {deaf}{extra}")
        if not self.recorder_ready():
            parts.append("no recorder has said it records yet (await_recorder = true; "
                         "started with the run's --record?)")
        return "; ".join(parts) or "every one is connected now"

    def run_lockstep(self) -> None:
        """Step k: publish scans, wait for every robot's command for k (or its timeout), step."""
        log = self.get_logger()
        deadline = time.monotonic() + self.server.startup_timeout
        while not self.agents_connected():
            self.waiter.wait(0.05)
            if time.monotonic() > deadline:
                raise TimeoutError(
                    f"not every agent connected within startup_timeout = "
                    f"{self.server.startup_timeout} s: {self.unconnected()}")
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
                rejected = "; ".join(f"robot {i}'s last command was rejected: "
                                     f"{self.last_rejected[i]}" for i in missing
                                     if self.last_rejected[i])
                raise TimeoutError(f"robots {missing} never answered step 0 validly within "
                                   f"startup_timeout = {self.server.startup_timeout} s"
                                   f"{f' ({rejected})' if rejected else ''}")
        max_steps = self.server.max_steps
        poll = self.watch.interval
        self._step_due = time.monotonic()
        while self.waiter.ok():  # rclpy.ok(), cheaper
            self.advance()
            if max_steps and self.world.step_count >= max_steps:
                break
            self.received.fill(False)
            self.expected_step = self.world.step_count
            self.pace_steps()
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
                self._give_up_on_lost()
                self.publish_status()
                until = time.monotonic() + 0.5
                while time.monotonic() < until and not self.received.any():
                    self.waiter.wait(poll)
                    self.check_agents(force=True)
                if self.received.any():
                    break
                self.publish_step()  # a returning agent answers the current step

    def pace_steps(self) -> None:
        """`step_rate` (live): wait, serving requests and messages, until this step's turn.
        A world that fell behind (slow agents) steps on from now, without a burst."""
        rate = self.server.step_rate
        now = time.monotonic()
        if rate <= 0:
            self._step_due = now
            return
        period = 1.0 / rate
        due = self._step_due + period
        while now < due:
            self.waiter.wait(min(due - now, self.watch.interval))
            self.check_agents()
            now = time.monotonic()
        self._step_due = due if now - due < period else now

    def _count_misses(self) -> None:
        self._last_status = -math.inf  # report every miss at once: the run's result counts them
        self.check_agents(force=True)  # a robot found lost now is not counted a miss
        limit = self.server.lost_after_misses
        for i in np.flatnonzero(~self.received & ~self.lost):
            self.misses[i] += 1
            self.silent[i] += 1
            self.wheels[i] = 0.0
            rejected = (f"; its last command was rejected ({self.last_rejected[i]})"
                        if self.last_rejected[i] else "")
            self.get_logger().warning(
                f"robot {i} sent no valid command for step {self.world.step_count} within "
                f"{self.server.command_timeout} s: it stands still this step "
                f"({self.misses[i]} misses so far){rejected}", throttle_duration_sec=2.0)
            if limit and self.silent[i] >= limit:  # alive (its lease holds) but no use
                self.silent[i] = 0
                self._lose(int(i), failed=True, why=(
                    f"its agent is alive but sent no valid command for {limit} steps in a "
                    f"row (lost_after_misses){rejected}"))

    def _give_up_on_lost(self) -> None:
        """Every robot is lost: raise RobotLost once those whose agent did not leave have
        been lost for `lost_timeout` wall seconds (frozen, hung or cut off for good)."""
        limit = self.server.lost_timeout
        if not limit:
            return
        state = self.watch.state
        waiting = [i for i in range(self.config.robots)  # all but those whose agent left
                   if not (state[i].gone and state[i].not_alive == 0)]
        now = time.monotonic()
        if waiting and all(now - self.lost_since[i] >= limit for i in waiting):
            raise RobotLost(
                f"robots {waiting} lost for over lost_timeout = {limit} s and not back (their "
                f"agents are frozen, hung or cut off; the others are done or gone): nothing "
                f"left to step for")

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
