"""One robot's end of the world's lockstep exchange: the one client of it, which the agent node
drives its robot through and the ROS environment (`swarmlab.envs.ros`) every robot it drives.

The exchange: the world publishes robot i's scan of step k on ``/robot_<i>/proximity`` and
waits, up to its ``command_timeout``, for the command of step k on ``/robot_<i>/wheels``,
stamped with the scan's stamp. A world that has not heard the command repeats the scan of
step k (discovery is not delivery): a repeated scan of a step already answered gets the same
command again, at once. ``/robot_<i>/alive`` (a liveliness writer) tells the world, and any
rival client, that the robot is driven.

Every scan is checked where it arrives (`ScanGate`, no ROS): one that does not decode, names
another robot or carries proximities outside [0, 1] (NaN included) is refused, counted and
never answered; a repeat of an answered step is answered again; of the new ones the newest is
kept, to be taken by the client (`RobotLink.take`). Scans are read as they came off the wire
(`swarm_ros.cdr.read_scan`: ~50 us a step less than rclpy's message; rclpy decodes anything
else) and commands go out as CDR bytes (`WheelSpeedsWriter`; rclpy's message for the values it
does not write plainly).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from rclpy.node import Node
from rclpy.serialization import deserialize_message
from swarm_msgs.msg import ProximityScan, WheelSpeeds

from swarm_ros.cdr import WheelSpeedsWriter, read_scan
from swarm_ros.liveliness import announce
from swarm_ros.topics import (
    ALIVE_RELATIVE,
    PROXIMITY_RELATIVE,
    QOS,
    QOS_LIVE,
    WHEELS_RELATIVE,
    alive_topic,
    proximity_topic,
    wheels_topic,
)

__all__ = ["SENSORS", "RobotLink", "Scan", "ScanGate"]

SENSORS = 9  # proximities of a scan


@dataclass(frozen=True)
class Scan:
    """A checked scan of one robot: its world step, the world's stamp (sec, nanosec) and the
    nine proximities in [0, 1]."""

    step: int
    stamp: tuple[int, int]
    proximity: Sequence[float]


class ScanGate:
    """What arrives for one robot, sorted: a new scan, a repeat of an answered step, an old
    or repeated unanswered one (nothing to do), or a refusal (pure: no ROS)."""

    def __init__(self, robot: int) -> None:
        self.robot = robot
        self.reset()

    def reset(self) -> None:
        """A new world: steps start again from 0."""
        self.answered = -1  # the last step answered
        self.newest = -1  # the newest step of a scan that passed
        self.rejected = 0  # scans refused

    def check(self, raw: bytes) -> Scan | str:
        """The scan in `raw` (a ProximityScan's CDR), or why it is refused (one line)."""
        fields = read_scan(raw)
        if fields is None:
            try:
                msg = deserialize_message(raw, ProximityScan)
            except Exception as exc:  # not a ProximityScan: never fed to a learner
                return f"a malformed scan ({len(raw)} bytes: {exc})"
            stamp = msg.header.stamp
            fields = (msg.robot, msg.step, stamp.sec, stamp.nanosec,
                      tuple(float(v) for v in msg.proximity))
        robot, step, sec, nanosec, proximity = fields
        if robot != self.robot:
            return f"a scan of step {step} for robot {robot} on robot {self.robot}'s topic"
        if len(proximity) != SENSORS or not all(0.0 <= p <= 1.0 for p in proximity):
            # Not the world's (its proximities are in [0, 1]; NaN is not).
            return f"a scan of step {step} with proximities outside [0, 1]"
        return Scan(int(step), (int(sec), int(nanosec)), proximity)

    def sort(self, raw: bytes) -> tuple[str, Scan | str | None]:
        """("new", the scan), ("repeat", None: answer it again), ("old", None) or
        ("refused", why)."""
        scan = self.check(raw)
        if isinstance(scan, str):
            self.rejected += 1
            return "refused", scan
        if scan.step <= self.answered:
            return "repeat", None
        if scan.step <= self.newest:
            return "old", None
        self.newest = scan.step
        return "new", scan


class RobotLink:
    """One robot's scans in and commands out, on `node`: its scan subscription, command
    publisher and liveliness writer. Topics relative to the node's namespace (``namespaced``:
    the agent's node lives in /robot_<i>) or absolute.

    Callbacks run in the node's waits (`swarm_ros.waiter.Waiter`): a repeat is answered there
    and then, a new scan is kept (the newest) for `take`, a refusal goes to `on_refused` (its
    text) and is counted in `gate.rejected`."""

    def __init__(self, node: Node, robot: int, *, namespaced: bool = False,
                 on_refused: Callable[[str], None] | None = None) -> None:
        self.gate = ScanGate(robot)
        names = ((PROXIMITY_RELATIVE, WHEELS_RELATIVE, ALIVE_RELATIVE) if namespaced
                 else (proximity_topic(robot), wheels_topic(robot), alive_topic(robot)))
        self.alive = announce(node, names[2])
        self.publisher = node.create_publisher(WheelSpeeds, names[1], QOS)
        self.subscription = node.create_subscription(
            ProximityScan, names[0], self._arrived, QOS_LIVE, raw=True)  # type: ignore[arg-type]
        frame = f"robot_{robot}"
        self._writer = WheelSpeedsWriter(robot, frame)
        self._message = WheelSpeeds(robot=robot)
        self._message.header.frame_id = frame
        self._on_refused = on_refused
        self.last_command: bytes | WheelSpeeds | None = None
        self.newest: Scan | None = None  # the newest new scan not yet taken
        self.latest: Scan | None = None  # the newest new scan, taken or not

    def reset(self) -> None:
        """A new world on the same topics: forget the old one's steps and commands."""
        self.gate.reset()
        self.last_command = self.newest = self.latest = None

    def _arrived(self, raw: bytes) -> None:
        kind, scan = self.gate.sort(raw)
        if kind == "new":
            assert isinstance(scan, Scan)
            self.newest = self.latest = scan
        elif kind == "repeat":
            self.resend()
        elif kind == "refused" and self._on_refused is not None:
            assert isinstance(scan, str)
            self._on_refused(scan)

    def take(self) -> Scan | None:
        """The newest new scan since the last take (older ones are done), or None."""
        scan, self.newest = self.newest, None
        return scan

    def send(self, step: int, stamp: tuple[int, int], left: Any, right: Any,
             evaluation: Any) -> None:
        """Answer the scan of `step`, stamped `stamp`, with wheel speeds `left`, `right` and
        the evaluation id: the command a repeat of that scan gets again."""
        sec, nanosec = stamp
        command: bytes | WheelSpeeds | None = self._writer.pack(
            sec, nanosec, step, left, right, evaluation)
        if command is None:  # values rclpy converts (or refuses) its own way: the message
            command = msg = self._message
            msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nanosec
            msg.step = step
            msg.left, msg.right, msg.evaluation = left, right, evaluation
        self.publisher.publish(command)
        self.last_command = command
        self.gate.answered = max(self.gate.answered, int(step))

    def resend(self) -> None:
        """The last command again (the world repeats a step it has not heard answered)."""
        if self.last_command is not None:
            self.publisher.publish(self.last_command)
