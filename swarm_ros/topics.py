"""The lab's topic names and the QoS every lockstep topic uses."""

from __future__ import annotations

from rclpy.duration import Duration
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    LivelinessPolicy,
    QoSProfile,
    ReliabilityPolicy,
)

# Publishers: reliable, and deep enough that a lockstep exchange never loses a message to a
# slow reader; transient-local, so a reader that matches late (the recorder) still gets the
# last `depth` messages. Subscribers of the lockstep loop use volatile `QOS_LIVE` (they want
# only what is new); the recorder subscribes with `QOS` and so receives that history.
QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                 history=HistoryPolicy.KEEP_LAST, durability=DurabilityPolicy.TRANSIENT_LOCAL)
QOS_LIVE = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                      history=HistoryPolicy.KEEP_LAST, durability=DurabilityPolicy.VOLATILE)
# The lockstep publishers of the agents (commands, shared bests) also offer a liveliness lease:
# DDS asserts it while the process lives, so a reader learns within about a lease that a
# writer is gone (killed, or cut off), far sooner than the ROS graph (swarm_ros.liveliness).
# Readers keep the default (infinite) requested lease, so any publisher stays compatible.
LIVELINESS_LEASE = 0.5  # s
QOS_ALIVE = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                       history=HistoryPolicy.KEEP_LAST,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL,
                       liveliness=LivelinessPolicy.AUTOMATIC,
                       liveliness_lease_duration=Duration(seconds=LIVELINESS_LEASE))
# The reader that watches their liveliness (swarm_ros.liveliness): it must request a finite
# lease to hear of liveliness at all; best effort, depth 1, its messages are never taken.
WATCH_LEASE = 1.0  # s
QOS_WATCH = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT,
                       history=HistoryPolicy.KEEP_LAST, durability=DurabilityPolicy.VOLATILE,
                       liveliness=LivelinessPolicy.AUTOMATIC,
                       liveliness_lease_duration=Duration(seconds=WATCH_LEASE))
# Latched for late joiners (the recorder, a user's inspection tool).
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     history=HistoryPolicy.KEEP_LAST,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)

# An agent node lives in its robot's namespace and uses the relative names.
PROXIMITY_RELATIVE = "proximity"
WHEELS_RELATIVE = "wheels"
EVALUATION_RELATIVE = "evaluation"
PROXIMITY = "/robot_{}/proximity"
WHEELS = "/robot_{}/wheels"
EVALUATION = "/robot_{}/evaluation"
PARTICLE_BEST = "/pso/particle_{}/best"
POSES = "/world/poses"
SNAPSHOT = "/world/snapshot"
STATUS = "/world/status"
DIAGNOSTICS = "/diagnostics"
RUN_INFO = "/run/info"
# The recorder's progress: the simulated time up to which it has written every scan and
# /clock (rosgraph_msgs/Clock); the lockstep world keeps within PACE_WINDOW steps of it.
RECORDER_PROGRESS = "/recorder/progress"
PACE_WINDOW = 50  # steps: half the publishers' history (QOS depth 100)
PROGRESS_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                          history=HistoryPolicy.KEEP_LAST, durability=DurabilityPolicy.VOLATILE)


def proximity_topic(robot: int) -> str:
    return PROXIMITY.format(robot)


def wheels_topic(robot: int) -> str:
    return WHEELS.format(robot)


def cmd_vel_topic(robot: int) -> str:
    return f"/robot_{robot}/cmd_vel"


def evaluation_topic(robot: int) -> str:
    return EVALUATION.format(robot)


def particle_topic(particle: int) -> str:
    return PARTICLE_BEST.format(particle)
