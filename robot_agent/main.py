"""`python -m robot_agent`: parse and check every setting, then learn until done or stopped.

The settings are `robot_agent.configure`'s; the process's life (start-up under a watchdog,
the check for a rival agent, serving, shutdown) is `swarm_ros.program`'s, the same as the
world's; this module says what is the agent's own: the resumed checkpoint, the loop that
answers the newest scan, and giving up when there is no world.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from robot_agent.configure import build_learner, checkpoint_file, describe, parse_arguments
from robot_agent.core.learner import LearnerFailed
from robot_agent.settings import AgentConfig
from swarm_ros.program import NodeProgram, one_line, run

__all__ = ["EXIT_LEARNER_FAILED", "EXIT_NO_WORLD", "AgentProgram", "WorldWatch", "main"]

# The exit code of an agent whose learner failed (returned what cannot be sent, or raised).
EXIT_LEARNER_FAILED = 4

# The exit code of an agent that found no world: none came within world_timeout, or the
# world it served went away.
EXIT_NO_WORLD = 3


class WorldWatch:
    """Whether this agent still has a world: its first scan within `timeout` wall seconds
    of the start, and, once scans came, a publisher of them (a world seen once whose scan
    publisher is gone for `GONE_GRACE` s exited, or is cut off beyond DDS's lease)."""

    GONE_GRACE = 10.0  # s
    CHECK_EVERY = 1.0  # s between looks at the graph while no scan comes

    def __init__(self, node: Any, timeout: float) -> None:
        import time

        self.node, self.timeout, self._clock = node, timeout, time.monotonic
        self.started = self.last_scan = self._clock()
        self.seen = False  # a scan came
        self.present = False  # a publisher of the scans was seen
        self.gone_since: float | None = None
        self._next_check = 0.0
        self._last_step = -1
        from swarm_msgs.msg import ProximityScan

        self.topic = next(s.topic_name for s in node.subscriptions
                          if s.msg_type is ProximityScan)  # as resolved (namespace, remapping)

    def heard(self, step: int) -> bool:
        """Note the newest step answered; whether a new one came since the last call."""
        if step == self._last_step:
            return False
        self._last_step, self.seen, self.last_scan = step, True, self._clock()
        self.gone_since = None
        return True

    def missing(self) -> str:
        """Why this agent has no world (a line), or "" while it may still come."""
        now = self._clock()
        if now < self._next_check:
            return ""
        self._next_check = now + self.CHECK_EVERY
        topic = self.topic
        domain = self.node.context.get_domain_id()
        if self.seen and now - self.last_scan < 2.0:
            return ""
        if self.node.count_publishers(topic):
            self.present, self.gone_since = True, None
        elif self.present:  # a world was there (scans or not yet) and has gone
            self.gone_since = self.gone_since or now
            if now - self.gone_since >= self.GONE_GRACE:
                last = f"last scan: step {self._last_step}" if self.seen else "no scan came"
                return (f"the world went away: no publisher of {topic} on ROS domain "
                        f"{domain} for {self.GONE_GRACE:g} s ({last})")
        if not self.seen and now - self.started >= self.timeout:
            return (f"no world on ROS domain {domain}: no scan on {topic} within "
                    f"world_timeout = {self.timeout:g} s (is the world running, on this "
                    f"domain, with this robot?)")
        return ""


class AgentProgram(NodeProgram):
    """One robot's agent process: its learner behind its node, until done or stopped."""

    prog = "robot_agent"

    def __init__(self) -> None:
        self.config: AgentConfig | None = None
        self.params: Any = None
        self.learner: Any = None
        self.resume: Path | None = None

    def configure(self, argv: list[str]) -> int | None:
        self.config, self.params, self.args = parse_arguments(argv)
        self.watchdog_timeout = self.config.watchdog_timeout
        if self.args.describe_params:
            print(describe(), end="")
            return 0
        if self.args.resume:
            self.resume = checkpoint_file(self.args.resume, self.config.robot)
        # The compiled Braitenberg controller, which PSO and plug-in learners call every
        # step: compiled (or loaded from numba's cache) before the agent joins the run.
        from robot_agent.core.controller import warm_up

        warm_up()
        self.learner = build_learner(self.config, self.params)
        return None

    @property
    def failures(self) -> Mapping[type[BaseException], int]:
        return {LearnerFailed: EXIT_LEARNER_FAILED}  # a restart would do the same again

    def make_node(self) -> Any:
        from robot_agent.node import AgentNode

        assert self.config is not None
        return AgentNode(self.config, self.params, self.learner)

    def prepare(self, node: Any) -> str | None:
        """Resume the checkpoint `--resume` named, if any."""
        if self.resume is None:
            return None
        from robot_agent.core.checkpoint import (
            Checkpointable,
            CheckpointError,
            load_checkpoint,
            restore,
        )

        learner = node.learner  # with the ROS parameters applied
        try:
            if not isinstance(learner, Checkpointable):
                raise CheckpointError(f"the learner {node.config.algorithm!r} does not take "
                                      f"checkpoints (no Checkpointable methods)")
            checkpoint = load_checkpoint(self.resume)
            restore(learner, checkpoint)
        except (CheckpointError, OSError) as exc:
            return f"--resume {self.resume}: {one_line(exc)}"
        label = ", ".join(f"{k} {v}" for k, v in checkpoint.label.items())
        node.get_logger().info(f"resumed from {self.resume} at {label}")
        return None

    def alive_topic(self, node: Any) -> str:
        return str(node.link.alive.topic_name)

    def rival(self, node: Any, holders: list[str]) -> str:
        return (f"robot {node.config.robot} is already driven on ROS domain "
                f"{node.context.get_domain_id()} by {', '.join(holders)}: give this agent "
                f"another --robot, or another ROS_DOMAIN_ID")

    def started(self, node: Any) -> None:
        config = node.config
        node.get_logger().info(f"robot {config.robot}/{config.robots}: {config.algorithm}, "
                               f"{node.learner.total_evaluations} evaluations to run")

    def serve(self, node: Any) -> int:
        """Answer the newest scan until the learner is done (and exit_when_done) or there is
        no world (EXIT_NO_WORLD)."""
        config, learner = node.config, node.learner  # with the ROS parameters applied
        log = node.get_logger()
        announced = False
        readers_by = math.inf  # done: when to exit though `exit_readers` are not all seen
        next_look = 0.0
        world = WorldWatch(node, config.world_timeout)
        while node.waiter.ok():  # rclpy.ok(), cheaper
            node.waiter.wait(0.5)
            node.tell_held_warning()
            scan = node.link.take()  # the newest: a rejoining agent finds a backlog, done
            if scan is not None:
                node.respond(scan)
            if learner.done and not announced:
                log.info(f"done after {node.answered} steps")
                announced = True
                readers_by = time.monotonic() + node.READERS_WAIT
            if announced and config.exit_when_done and time.monotonic() >= next_look:
                next_look = time.monotonic() + 0.1  # a graph query is not free
                missing = node.readers_missing()
                if not missing:
                    break
                if time.monotonic() > readers_by:
                    log.warning(f"exiting without {', '.join(missing)} reading this agent's "
                                f"Evaluations: not seen in {node.READERS_WAIT:g} s")
                    break
            if node.link.newest is not None or world.heard(node.last_step):
                continue
            gone = world.missing()
            if gone:  # no world to answer: exit 3, which a supervisor does not restart
                print(f"robot_agent: robot {config.robot}: {gone}", file=sys.stderr,
                      flush=True)
                return EXIT_NO_WORLD
        return 0

    def shut_down(self, node: Any) -> None:
        """The last messages to their readers (bounded), then ROS down."""
        import rclpy

        from swarm_ros.process import release_writers

        node.tell_held_warning(force=True)
        late = node.flush() if rclpy.ok() else []
        if late:
            node.get_logger().warning(f"not every subscriber acknowledged the last messages "
                                      f"on {', '.join(late)} within 3 s")
        node.waiter.close()
        release_writers(node)
        rclpy.try_shutdown()


def main(argv: list[str] | None = None) -> int:
    return run(AgentProgram(), argv)
