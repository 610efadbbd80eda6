"""ROS glue shared by the nodes: topic names and QoS (the layer between msgs and nodes)."""

from swarm_ros.topics import (
    EVALUATION,
    PARTICLE_BEST,
    POSES,
    PROXIMITY,
    QOS,
    QOS_LIVE,
    RUN_INFO,
    STATUS,
    WHEELS,
    cmd_vel_topic,
    evaluation_topic,
    particle_topic,
    proximity_topic,
    wheels_topic,
)

__all__ = [
    "EVALUATION", "PARTICLE_BEST", "POSES", "PROXIMITY", "QOS", "QOS_LIVE", "RUN_INFO", "STATUS",
    "WHEELS",
    "cmd_vel_topic", "evaluation_topic", "particle_topic", "proximity_topic", "wheels_topic",
]
