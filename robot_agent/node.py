"""The agent node: one robot's learner behind its topics.

The node is `agent` in its robot's namespace, `/robot_<i>`, with relative topic names, so
ROS remapping works as usual (`--ros-args -r __ns:=/other`, `-r wheels:=...`):

  /robot_<i>/proximity   in   the world's scan of step k
  /robot_<i>/wheels      out  the command answering step k
  /robot_<i>/evaluation  out  one Evaluation per finished evaluation / episode
  /robot_<i>/alive       out  std_msgs/Empty, never published: this process's liveliness
  /pso/particle_<j>/best out  (PSO) the personal bests of the particles this robot owns
                         in   (PSO) the others' bests: the ring neighbours for the moves, all
                              of them for the final choice of the swarm's best
  /pso/particle_<j>/alive out (PSO) never published: the liveliness of the owner of j

Robustness: the node's writers on the liveliness-only topics offer a lease
(`swarm_ros.liveliness.announce`), so the world and the other agents notice within about a
second that this process is gone; this
agent in turn does not wait for the bests of a particle whose owner is gone (see
`wait_for_bests`). With `checkpoint_dir` set, the learner is checkpointed at every safe
point (PSO: each iteration boundary; Q-learning: each episode start) into
`checkpoint_dir/robot_<i>.npz`, atomically; `python -m robot_agent --resume` restores it.

The learner is a pure core, any `core.learner.Learner` (an installed plug-in: PSO, the two
Q-learners, or yours); the node turns messages into arrays, calls it, and turns its output
back into messages. The lockstep exchange itself (the scan gate, repeats, the command's wire
form, the liveliness writer) is `swarm_ros.lockstep.RobotLink`'s, the one client of it. A
learner that also speaks `core.learner.Sharing` gets a topic per channel it owns and
subscriptions to those it hears.
"""

from __future__ import annotations

import time
import traceback
from functools import partial
from pathlib import Path
from typing import Any, NoReturn

import numpy as np
from rclpy.node import Node
from swarm_msgs.msg import Evaluation, ParticleBest

from robot_agent.configure import ros_settings
from robot_agent.core.checkpoint import Checkpointable, save_checkpoint
from robot_agent.core.learner import (
    EvaluationResult,
    Learner,
    LearnerFailed,
    SharedBest,
    Sharing,
    StepOutput,
    best_problem,
    output_problem,
)
from robot_agent.settings import NODE_NAME, AgentConfig, robot_namespace
from swarm_common.config import ConfigError
from swarm_ros.liveliness import LivelinessWatch, announce
from swarm_ros.lockstep import RobotLink, Scan
from swarm_ros.process import wait_acked
from swarm_ros.topics import (
    EVALUATION_RELATIVE,
    QOS,
    channel_alive_topic,
    endpoint_node,
    particle_topic,
)
from swarm_ros.waiter import Waiter

__all__ = ["AgentNode"]


class AgentNode(Node):
    """Answers every scan of its robot with the learner's command."""

    def __init__(self, config: AgentConfig, params: Any, learner: Learner) -> None:
        super().__init__(NODE_NAME, namespace=robot_namespace(config.robot))
        config, params, learner = ros_settings(self, config, params, learner)  # parameters
        self.config, self.params, self.learner = config, params, learner
        i = config.robot
        # Its scans in and commands out, and /robot_<i>/alive, which the world watches.
        self.link = RobotLink(self, i, namespaced=True, on_refused=self._reject)
        self.eval_pub = self.create_publisher(Evaluation, EVALUATION_RELATIVE, QOS)
        self.sharing: Sharing | None = learner if isinstance(learner, Sharing) else None
        # Protocol checks are slow (they look up every method): once here, not per scan.
        self.checkpointable: Checkpointable | None = (
            learner if isinstance(learner, Checkpointable) else None)
        self.best_pubs: dict[int, Any] = {}
        self.channel_alive: list[Any] = []  # the other agents watch these
        heard: list[int] = []
        # What a best of this learner's swarm keeps (`learner.best_problem`): the learner's
        # own bounds if it declares them (PSO: `best_limits`), else its settings' dimension.
        limits = getattr(learner, "best_limits", None)
        self.best_limits: dict[str, int | None] = (
            dict(limits()) if callable(limits)
            else {"dimension": getattr(params, "dimensions", None)})
        self.rejected_bests = 0  # bests heard that were malformed, dropped
        self._best_warned = -float("inf")  # monotonic time of the last warning about one
        # A warning held back until the graph names its sender: (due, topic, info, problem),
        # and when the graph may be asked again (not on every step of the serving loop).
        self._held_warning: tuple[float, str, Any, str] | None = None
        self._next_name_look = 0.0
        if self.sharing is not None:
            for j in self.sharing.owned_channels():
                self.best_pubs[j] = self.create_publisher(ParticleBest, particle_topic(j), QOS)
                self.channel_alive.append(announce(self, channel_alive_topic(j)))
            heard = [int(j) for j in self.sharing.heard_channels()]
            for j in heard:
                self.create_subscription(ParticleBest, particle_topic(j),
                                         partial(self._on_best, j), QOS)
        self.owned = set(self.best_pubs)
        self.heard = set(heard)
        # The learner's name in what the agent says of it, and its optional methods.
        self.learner_name = config.algorithm
        interrupt = getattr(learner, "interrupt", None)
        self._interrupt = interrupt if callable(interrupt) else None
        self.interruptions = 0  # gaps in the scans' steps mid-run (the robot was away)
        self._strict_until = -1  # up to this step, any missed scan is an interruption
        self.answered = 0
        self.last_step = -1  # the last step the learner saw
        # Stamps (sec, nanosec) by step of the scans since the last Evaluation ended: an
        # Evaluation carries the stamps of its first and last step's scans.
        self._stamps: dict[int, tuple[int, int]] = {}
        self.waiter = Waiter(self)  # a lean wait on the scan (and best) subscriptions
        # Made after the waiter: the watch's own readers stay out of the lean wait set.
        self.watch = LivelinessWatch(self, {j: channel_alive_topic(j) for j in heard})
        self.once_gone: set[int] = set()  # particles whose owner was gone at some point
        # Particle -> when (monotonic) its owner's lease was first seen lapsed, while it is.
        self._lapsed_since: dict[int, float] = {}
        # Did this agent join a swarm under way (its first scan's step > 0: restarted, or
        # late in real time)? None until the first scan. Only then can an owner have left
        # before this agent could see it: after `_seen_by`, such a one is taken to be gone
        # (e.g. done before we restarted). An agent there from step 0 waits for every owner:
        # in lockstep each answered step 0, and one not seen yet is only not discovered yet
        # (across hosts, two agents may find each other after the world found both).
        self._joined_late: bool | None = None
        self._seen_by = time.monotonic() + 2.0
        self._unseen_told: set[int] = set()
        self.checkpoint_path = (Path(config.checkpoint_dir) / f"robot_{i}.npz"
                                if config.checkpoint_dir else None)
        if self.checkpoint_path is not None:
            try:
                self.checkpoint_path.parent.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise ConfigError(f"checkpoint_dir = {config.checkpoint_dir!r}: cannot make "
                                  f"it ({exc.strerror or exc})") from None
        self._saved_label: dict[str, int] | None = None
        self.checkpoints = 0

    def _on_best(self, channel: int, msg: ParticleBest, info: Any) -> None:
        """A best heard on channel `channel`'s topic: checked (`learner.best_problem`: the
        channel it came on, its shape, finiteness, ranges) before the learner sees it; a
        malformed one is dropped, counted and warned about (at most every 2 s)."""
        assert self.sharing is not None
        best = SharedBest(int(msg.particle), int(msg.iteration),
                          np.asarray(msg.position, dtype=np.float64), float(msg.fitness),
                          int(msg.evaluations))
        problem = best_problem(best, (channel,), **self.best_limits)
        if problem is None:
            try:
                self.sharing.receive_best(best)
                return
            except ValueError as exc:  # the learner's own check refused it
                problem = str(exc)
        self.rejected_bests += 1
        now = time.monotonic()
        if now - self._best_warned >= 2.0:
            self._best_warned = now
            self._held_warning = (now + self.NAMES_GRACE, particle_topic(channel), info,
                                  problem)
            self.tell_held_warning()

    # Wall s a warning about a malformed best waits for the ROS graph to name its sender:
    # node names reach the graph a little after the endpoints (a publisher seen for the
    # first time is "_NODE_NAME_UNKNOWN_" for a moment).
    NAMES_GRACE = 1.0
    NAMES_LOOK_EVERY = 0.1  # s between the graph queries for the name meanwhile

    def tell_held_warning(self, force: bool = False) -> None:
        """Log the held warning about a malformed best once the graph names its sender, or
        its `NAMES_GRACE` is over, or with `force` (the serving loop calls this every turn,
        and once more on the way out)."""
        if self._held_warning is None:
            return
        now = time.monotonic()
        if now < self._next_name_look and not force:
            return
        self._next_name_look = now + self.NAMES_LOOK_EVERY
        due, topic, info, problem = self._held_warning
        sender = self._sender(topic, info)
        if "_UNKNOWN_" in sender and now < due and not force:
            return
        self._held_warning = None
        self.get_logger().warning(
            f"dropped a malformed best on {topic} from {sender}: {problem} "
            f"({self.rejected_bests} dropped so far)")

    def _sender(self, topic: str, info: Any) -> str:
        """Who published on `topic`: the node of the message's publisher gid, if rclpy gives
        it (`publisher_gid` in the message info; its hex if no node has it), else the nodes
        publishing on the topic (rclpy 7.1 gives no gid)."""
        gid = info.get("publisher_gid") if isinstance(info, dict) else None
        data = gid.get("data") if isinstance(gid, dict) else gid
        try:
            found = self.get_publishers_info_by_topic(topic)
        except Exception:  # the graph is not there (shutting down)
            found = []
        names = {bytes(e.endpoint_gid): endpoint_node(e)
                 for e in found}
        if data is not None:
            key = bytes(data)
            return names.get(key[:16]) or names.get(key) or f"publisher gid {key.hex()}"
        others = sorted(set(names.values()))
        return f"one of its publishers: {', '.join(others)}" if others else \
            "a publisher no longer there"

    # Wall s an owner's lease may stay lapsed before the owner counts as gone. A lease
    # (`topics.LIVELINESS_LEASE`, 0.5 s) also lapses when a live owner's process or the
    # network is only slow for a moment (2 busy cores): its liveliness comes back, and in
    # lockstep it is in step with the swarm, so it is waited for. Killed, hung or cut off
    # for longer, it is gone; a healthy robot holds its command at most about this long for
    # it, well within the world's `command_timeout` (2 s).
    LAPSE_GRACE = 1.0

    def _note_owners_gone(self, force: bool = True) -> None:
        """Poll the owners' liveliness; note in `once_gone` the particles whose owner is
        gone: it left (its writer is no more), or its lease stayed lapsed for
        `LAPSE_GRACE` (killed, hung, cut off; or replaced at once by a restarted owner,
        whose new writer is alive beside the lapsed one)."""
        changed = self.watch.poll(force=force)
        if not changed and not self._lapsed_since:
            return
        now = time.monotonic()
        for key in changed:
            j = int(key)  # type: ignore[call-overload]
            if j in self.once_gone:
                continue
            state = self.watch.state[key]
            if state.not_alive > 0:  # a lease lapsed: gone, or only slow for a moment
                self._lapsed_since.setdefault(j, now)
                continue
            since = self._lapsed_since.pop(j, None)
            if state.gone:  # its writer left without a lapse: the owner exited
                self._gone(j, "left")
            elif since is not None:
                self.get_logger().info(
                    f"the owner of particle {j} is back after its liveliness lapsed for "
                    f"{now - since:.2f} s (slow, not gone): still waited for")
        for j, since in list(self._lapsed_since.items()):
            if now - since >= self.LAPSE_GRACE:
                del self._lapsed_since[j]
                self._gone(j, f"is gone (its liveliness lapsed for over {self.LAPSE_GRACE} s)")

    def _gone(self, particle: int, why: str) -> None:
        self.once_gone.add(particle)
        self.get_logger().warning(
            f"the owner of particle {particle} {why}: its last known best stands in")

    def _worth_waiting(self, particle: int) -> bool:
        """Wait for `particle`'s best? Not if its owner is gone or was gone once (see
        `_note_owners_gone`): a robot restarted from a checkpoint, or cut off for a while,
        runs behind the swarm, and in lockstep a healthy robot holding its command back
        would keep it behind; its bests are used as they arrive. Nor, for an agent that
        joined a swarm under way, if the owner was never seen alive since this agent
        started. An owner whose lease lapsed less than `LAPSE_GRACE` ago is waited for."""
        if particle in self.once_gone:
            return False
        state = self.watch.state[particle]
        if state.gone and state.not_alive == 0:
            return False  # it left
        if not state.seen and self._joined_late and time.monotonic() > self._seen_by:
            if particle not in self._unseen_told:  # never alive since this agent started:
                self._unseen_told.add(particle)  # its owner left before (or is far off)
                self.get_logger().warning(
                    f"the owner of particle {particle} was not seen since this agent joined "
                    f"the swarm under way: its last known best stands in")
            return False
        return True

    def wait_for_bests(self) -> None:
        """Before an iteration starts: wait (wall-bounded) for the neighbours' bests.

        Bests are published before the command that ends an iteration, so in a healthy
        swarm they are in (or a few ms away) when the next scan arrives: the wait keeps runs
        reproducible. A particle whose owner is gone (liveliness lapsed for `LAPSE_GRACE`,
        within about 1.5 s) is not waited for, so a lost neighbour never makes a healthy
        robot miss its command; the ring goes on with the last known best. An owner that is
        only slow (its lease lapsed for a moment) or not discovered yet (other hosts) is
        waited for. `neighbour_timeout` bounds the wait for an owner that is alive but
        silent, or never found.
        """
        sharing = self.sharing
        missing = sharing.missing_bests() if sharing is not None else []
        if not missing:
            return
        assert sharing is not None
        deadline = time.monotonic() + self.config.neighbour_timeout
        while missing:
            self._note_owners_gone()
            if not any(self._worth_waiting(j) for j in missing):
                break
            left = deadline - time.monotonic()
            if left <= 0:
                self.get_logger().warning(
                    f"no personal best from particles {missing} within "
                    f"{self.config.neighbour_timeout} s (their robot is silent?): going on "
                    f"with the last known ones")
                for j in missing:  # never found: not waited for again
                    if not self.watch.state[j].seen:
                        self.once_gone.add(j)
                break
            self.waiter.wait(min(0.05, left))
            missing = sharing.missing_bests()
        if missing:
            sharing.proceed_without_missing()

    def save_checkpoint(self) -> None:
        """At a safe point of the learner, once per safe point: write its checkpoint."""
        learner = self.checkpointable
        if self.checkpoint_path is None or learner is None or not learner.at_safe_point():
            return
        label = learner.safe_point_label()
        if label == self._saved_label:
            return
        try:
            save_checkpoint(learner, self.checkpoint_path)
        except OSError as exc:
            self.get_logger().error(
                f"cannot write the checkpoint {self.checkpoint_path} ({exc.strerror or exc}): "
                f"going on without checkpoints", once=True)
            return
        self._saved_label = label
        self.checkpoints += 1

    # Wall s a done agent with `exit_readers` waits for them before it exits all the same.
    READERS_WAIT = 10.0

    def readers_missing(self) -> list[str]:
        """Of `exit_readers`, those the graph does not show reading this agent's Evaluations
        (one entry per missing reader, as many times as it is missing), and "matching" while
        the publisher is matched with fewer readers than the graph shows.

        A reader that matches after the publisher is gone never gets what it published: a
        restarted agent's part's monitor, on another host or merely slow to discover it,
        missed the Evaluations of an agent that was done within 3 s (transient-local history
        lives as long as its writer)."""
        wanted = list(self.config.exit_readers)
        if not wanted:
            return []
        try:
            infos = self.get_subscriptions_info_by_topic(self.eval_pub.topic_name)
        except Exception:  # the graph is not there (shutting down)
            return wanted
        seen = [endpoint_node(i) for i in infos]
        for name in seen:
            if name in wanted:
                wanted.remove(name)
        if not wanted and self.eval_pub.get_subscription_count() < len(seen):
            wanted.append("matching")
        return wanted

    def flush(self, timeout: float = 3.0) -> list[str]:
        """Before exiting: make sure the last command and Evaluation reached their readers
        (bounded); the topics still unacknowledged after `timeout` wall seconds.

        The command publisher is acknowledged at once (it is busy), then destroyed with the
        liveliness writer the world watches (`/robot_<i>/alive`), so the world sees this robot
        leave at once instead of waiting `command_timeout` for its next command. An
        Evaluation is acknowledged only at its publisher's next heartbeat (up to 3 s here).
        The personal bests are not waited for: the last ones were received before the final
        tests began.
        """
        link = self.link
        late = wait_acked([link.publisher], min(0.5, timeout))
        self.destroy_publisher(link.publisher)
        self.destroy_publisher(link.alive)
        return late + wait_acked([self.eval_pub], timeout)

    @property
    def rejected_scans(self) -> int:
        """Scans refused at the gate (malformed, another robot's, out of range): never
        answered."""
        return self.link.gate.rejected

    def respond(self, scan: Scan) -> None:
        """Answer a new scan (checked at the gate, `swarm_ros.lockstep`): evaluations and
        bests first, then the command. The learner sees every step once: a repeat of an
        answered step gets the same command again from the link."""
        step, stamp = scan.step, scan.stamp
        missed = step - self.last_step - 1 if self.last_step >= 0 else 0
        self.last_step = step
        if self._joined_late is None:
            self._joined_late = step > 0
        self._remember_stamp(step, stamp)
        if missed and not self.learner.done and (
                missed > self.MISSED_TOLERATED or step <= self._strict_until):
            self._interrupted(step, missed)
        if self.sharing is not None and not self.learner.done:  # done: needs no more bests
            self._note_owners_gone(force=False)  # keep the neighbours' liveliness current
            self.wait_for_bests()
        try:
            out = self.learner.on_scan(step, np.array(scan.proximity, dtype=np.float64))
        except Exception as exc:
            self._learner_raised(exc, step)
        problem = output_problem(out, self.owned, self.best_limits.get("dimension"))
        if problem is not None:
            raise LearnerFailed(f"robot {self.config.robot}: learner {self.learner_name!r} "
                                f"returned {problem} at step {step}; stopping")
        self._publish_results(out, stamp)
        self.link.send(step, stamp, out.left, out.right, out.evaluation)
        self.answered += 1
        self.save_checkpoint()  # after the command: the world steps meanwhile

    # Scans a robot may miss (the newest is answered, older ones skipped) before the agent
    # takes it to have been away: a world in real time steps on without a slow agent; one
    # in lockstep waits for it up to `command_timeout`, then misses one step. Away longer
    # (frozen, cut off), the world parks the robot and re-poses it on its return.
    # Back from an interruption, the robot is taken back in by the world a step or two
    # later: for `STRICT_AFTER` steps, any missed scan is an interruption too.
    MISSED_TOLERATED = 3
    STRICT_AFTER = 100

    def _interrupted(self, step: int, missed: int) -> None:
        """The scans of `missed` steps before `step` never came (this process was frozen or
        cut off): the learner is told (`Interruptible.interrupt`), if it listens."""
        self.interruptions += 1
        self._strict_until = step + self.STRICT_AFTER
        what = ("the learner is told" if self._interrupt is not None
                else f"the learner {self.learner_name!r} does not take interruptions")
        self.get_logger().warning(
            f"scan of step {step} after step {step - missed - 1}: {missed} steps missed "
            f"(this agent was frozen or cut off; the world parked its robot): {what}")
        if self._interrupt is not None:
            try:
                self._interrupt(step)
            except Exception as exc:
                self._learner_raised(exc, step)

    def _learner_raised(self, exc: Exception, step: int) -> NoReturn:
        """The learner raised: its traceback to the log (debug level), LearnerFailed with
        one line naming learner and exception."""
        self.get_logger().debug("".join(traceback.format_exception(exc)))
        text = str(exc).strip().splitlines()
        raise LearnerFailed(
            f"robot {self.config.robot}: learner {self.learner_name!r} raised "
            f"{type(exc).__name__}{': ' + text[0] if text else ''} at step {step}; "
            f"stopping") from None

    def _reject(self, what: str) -> None:
        self.get_logger().warning(
            f"rejected {what} ({self.rejected_scans} so far; a publisher other than the "
            f"world?)", throttle_duration_sec=2.0)

    def _publish_results(self, out: StepOutput, stamp: tuple[int, int]) -> None:
        for best in out.share:
            msg = ParticleBest(particle=best.particle, iteration=best.iteration,
                               position=best.position.tolist(), fitness=best.fitness,
                               evaluations=best.evaluations)
            msg.header.stamp.sec, msg.header.stamp.nanosec = stamp
            self.best_pubs[best.particle].publish(msg)
        for result in out.finished:
            self.eval_pub.publish(self._evaluation_message(result, stamp))
        if out.finished:  # the next Evaluation starts after this one's last step
            last = max(r.end_step for r in out.finished)
            self._stamps = {k: s for k, s in self._stamps.items() if k > last}

    _STAMPS_KEPT = 100_000  # steps; a learner that never ends an evaluation stays bounded

    def _remember_stamp(self, step: int, stamp: tuple[int, int]) -> None:
        stamps = self._stamps
        stamps[int(step)] = stamp
        if len(stamps) > self._STAMPS_KEPT:
            del stamps[next(iter(stamps))]  # the oldest: steps arrive in order

    def _evaluation_message(self, r: EvaluationResult, stamp: tuple[int, int]) -> Evaluation:
        msg = Evaluation(robot=self.config.robot, algorithm=self.config.algorithm, kind=r.kind,
                         evaluation=r.evaluation, iteration=r.iteration, particle=r.particle,
                         fitness=r.fitness, f_v=r.f_v, f_i=r.f_i, steps=r.steps,
                         first_step=r.start_step, last_step=r.end_step,
                         position=r.position.tolist())
        msg.header.stamp.sec, msg.header.stamp.nanosec = stamp
        msg.header.frame_id = f"robot_{self.config.robot}"
        for at, step in ((msg.start, r.start_step), (msg.end, r.end_step)):
            # The world's own stamps: no control period is assumed here. A step whose scan
            # never came (none in lockstep) takes the answering scan's stamp.
            at.sec, at.nanosec = self._stamps.get(step, stamp)
        return msg
