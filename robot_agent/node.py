"""The agent node: one robot's learner behind its topics.

  /robot_<i>/proximity   in   the world's scan of step k
  /robot_<i>/wheels      out  the command answering step k
  /robot_<i>/evaluation  out  one Evaluation per finished evaluation / episode
  /pso/particle_<j>/best out  (PSO) the personal bests of the particles this robot owns
                         in   (PSO) the others' bests: the ring neighbours for the moves, all
                              of them for the final choice of the swarm's best

The learner is a pure core (`core.pso_agent.PsoAgent`, `core.q_agent.QAgent`); the node turns
messages into arrays, calls it, and turns its output back into messages.
"""

from __future__ import annotations

import time
from collections import deque
from typing import Any

import numpy as np
from rclpy.node import Node
from swarm_msgs.msg import Evaluation, ParticleBest, ProximityScan, WheelSpeeds

from robot_agent.core.pso_agent import EvaluationResult, PsoAgent, SharedBest, StepOutput
from robot_agent.core.q_agent import QAgent
from robot_agent.settings import AgentConfig, node_name
from swarm_ros.topics import (
    QOS,
    QOS_LIVE,
    evaluation_topic,
    particle_topic,
    proximity_topic,
    wheels_topic,
)
from swarm_ros.waiter import Waiter

__all__ = ["AgentNode"]

_CONTROL_PERIOD_NS = 32_000_000


class AgentNode(Node):
    """Answers every scan of its robot with the learner's command."""

    def __init__(self, config: AgentConfig, learner: PsoAgent | QAgent) -> None:
        super().__init__(node_name(config.robot))
        self.config, self.learner = config, learner
        i = config.robot
        self.scans: deque[ProximityScan] = deque()
        self.wheels_pub = self.create_publisher(WheelSpeeds, wheels_topic(i), QOS)
        self.eval_pub = self.create_publisher(Evaluation, evaluation_topic(i), QOS)
        self.command = WheelSpeeds(robot=i)
        self.command.header.frame_id = f"robot_{i}"
        self.create_subscription(ProximityScan, proximity_topic(i),
                                 lambda scan: self.scans.append(scan), QOS_LIVE)
        self.best_pubs: dict[int, Any] = {}
        if isinstance(learner, PsoAgent):
            for j in learner.block:
                self.best_pubs[j] = self.create_publisher(ParticleBest, particle_topic(j), QOS)
            for j in range(learner.params.particles):
                if j not in learner.block:
                    self.create_subscription(ParticleBest, particle_topic(j),
                                             self._on_best, QOS)
        self.answered = 0
        self.last_step = -1
        self.waiter = Waiter(self)  # a lean wait on the scan (and best) subscriptions

    def _on_best(self, msg: ParticleBest) -> None:
        assert isinstance(self.learner, PsoAgent)
        self.learner.receive_best(SharedBest(msg.particle, msg.iteration,
                                             np.asarray(msg.position), msg.fitness,
                                             msg.evaluations))

    def wait_for_bests(self) -> None:
        """Before an iteration starts: spin (wall-bounded) until the neighbours' bests are in."""
        missing = self.learner.missing_bests()
        if not missing:
            return
        deadline = time.monotonic() + self.config.neighbour_timeout
        while missing and time.monotonic() < deadline:
            self.waiter.wait(min(0.05, max(0.0, deadline - time.monotonic())))
            missing = self.learner.missing_bests()
        if missing:
            self.get_logger().warning(
                f"no personal best from particles {missing} within "
                f"{self.config.neighbour_timeout} s (their robot is gone?): going on with the "
                f"last known ones")
            assert isinstance(self.learner, PsoAgent)
            self.learner.proceed_without_missing()

    def answer(self, scan: ProximityScan) -> None:
        """Answer one scan: evaluations and bests first, then the command.

        A scan the agent already answered (the world repeats step 0 until every agent is
        heard) gets the same command again; the learner sees every step once.
        """
        if scan.step <= self.last_step:
            self.wheels_pub.publish(self.command)
            return
        self.last_step = scan.step
        self.wait_for_bests()
        out = self.learner.on_scan(scan.step, np.asarray(scan.proximity, dtype=np.float64))
        self._publish_results(out, scan)
        cmd = self.command
        cmd.header.stamp = scan.header.stamp
        cmd.step = scan.step
        cmd.left, cmd.right, cmd.evaluation = out.left, out.right, out.evaluation
        self.wheels_pub.publish(cmd)
        self.answered += 1

    def _publish_results(self, out: StepOutput, scan: ProximityScan) -> None:
        for best in out.share:
            msg = ParticleBest(particle=best.particle, iteration=best.iteration,
                               position=best.position.tolist(), fitness=best.fitness,
                               evaluations=best.evaluations)
            msg.header.stamp = scan.header.stamp
            self.best_pubs[best.particle].publish(msg)
        for result in out.finished:
            self.eval_pub.publish(self._evaluation_message(result, scan))

    def _evaluation_message(self, r: EvaluationResult, scan: ProximityScan) -> Evaluation:
        msg = Evaluation(robot=self.config.robot, algorithm=self.config.algorithm, kind=r.kind,
                         evaluation=r.evaluation, iteration=r.iteration, particle=r.particle,
                         fitness=r.fitness, f_v=r.f_v, f_i=r.f_i, steps=r.steps,
                         position=r.position.tolist())
        msg.header.stamp = scan.header.stamp
        msg.header.frame_id = f"robot_{self.config.robot}"
        for stamp, step in ((msg.start, r.start_step), (msg.end, r.end_step + 1)):
            ns = step * _CONTROL_PERIOD_NS
            stamp.sec, stamp.nanosec = ns // 1_000_000_000, ns % 1_000_000_000
        return msg
