"""The lab's topic names and the QoS every lockstep topic uses."""

from __future__ import annotations

from typing import Any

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
# Liveliness: every lockstep process (the world, each agent, anything else that drives a
# robot) holds a writer on a liveliness-only topic of its own (`WORLD_ALIVE`, `alive_topic`,
# `channel_alive_topic`) that offers a lease and never publishes: DDS asserts it while the
# process lives, so a reader learns within about a lease that the process is gone (killed, or
# cut off), far sooner than the ROS graph (swarm_ros.liveliness). Only a reader that requests
# a finite lease hears of liveliness, and such a reader does not match a writer offering a
# longer one (the default: infinite), so the watch readers are on these topics alone: the
# data topics' readers keep the default requested lease, and a publisher with any QoS (a
# user's `ros2 topic pub` on a robot's command topic) matches every one of them.
LIVELINESS_LEASE = 0.5  # s
QOS_ALIVE = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                       history=HistoryPolicy.KEEP_LAST, durability=DurabilityPolicy.VOLATILE,
                       liveliness=LivelinessPolicy.AUTOMATIC,
                       liveliness_lease_duration=Duration(seconds=LIVELINESS_LEASE))
# The reader that watches their liveliness (swarm_ros.liveliness): it must request a finite
# lease to hear of liveliness at all; best effort, depth 1 (nothing is ever published).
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
ALIVE_RELATIVE = "alive"
PROXIMITY = "/robot_{}/proximity"
WHEELS = "/robot_{}/wheels"
EVALUATION = "/robot_{}/evaluation"
PARTICLE_BEST = "/pso/particle_{}/best"
# The liveliness-only topics (std_msgs/Empty, never published; see QOS_ALIVE).
WORLD_ALIVE = "/world/alive"
ALIVE = "/robot_{}/alive"
CHANNEL_ALIVE = "/pso/particle_{}/alive"
POSES = "/world/poses"
SNAPSHOT = "/world/snapshot"
STATUS = "/world/status"
# What the world applied to each robot every step, and what it refused or noticed
# (swarm_msgs/AppliedCommands, swarm_msgs/Incident): the record of what happened.
APPLIED = "/world/applied"
INCIDENTS = "/world/incidents"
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


def alive_topic(robot: int) -> str:
    """The liveliness-only topic of whatever drives `robot` (its agent)."""
    return ALIVE.format(robot)


def channel_alive_topic(channel: int) -> str:
    """The liveliness-only topic of the owner of shared channel `channel` (a PSO particle)."""
    return CHANNEL_ALIVE.format(channel)


def endpoint_node(info: Any) -> str:
    """The full name (/namespace/name) of the node of an endpoint the graph lists
    (`get_publishers_info_by_topic`, `get_subscriptions_info_by_topic`)."""
    return f"{info.node_namespace.rstrip('/')}/{info.node_name}"
