"""The lockstep world keeps within `PACE_WINDOW` steps of the recorder.

The world's publishers keep their last 100 messages for a reader that falls behind; a
recorder further behind than that (starved of CPU on a loaded machine: it lost the scans and
commands of 22 of a run's 28 evaluations) loses the oldest for good. So the recorder
publishes its progress on `/recorder/progress` (the simulated time up to which it has
written every scan and /clock), and every `PACE_WINDOW` steps the world looks at it and, if
it is more than `PACE_WINDOW` steps behind, waits for it. A recorder that shows no progress
for `recorder_timeout` wall seconds (stopped, or dead but still in the graph) gets one
warning and is left behind until it catches up again. Until a recorder has said it records
(its first progress, time 0, once it sees every agent's publishers and subscribes to the
scans) nothing is waited for: no recorder, or a recorder still waiting for the agents. A
recorder of `--record learning` records nothing per step: its progress is the end of time,
never behind.

Before its first step, a world with `await_recorder` also waits (within its
`startup_timeout`) for that first progress (`heard`): a learning run can be over in a second,
and an agent's Evaluations reach only the readers matched before it exits, so a recorder
that discovered the agents late would keep a bag without them (seen: one of four robots'
Evaluations in a bag whose run had all forty).

Why a topic and not DDS acknowledgements (`wait_for_all_acked`): an acknowledgement comes
only on the writer's next heartbeat, so waiting for one every 50 steps cost 8-14 % of a
recorded run's wall time even with a keeping-up recorder; reading the latest progress costs
a take every 50 steps.

While it holds, the world answers its parameter and type-description services (the hold's
wait set has them), so `ros2 param get` works on a held run; it does not step, so it does not
check its agents' liveliness until the hold ends (at most `recorder_timeout`).
"""

from __future__ import annotations

import time

from rclpy.node import Node
from rosgraph_msgs.msg import Clock

from swarm_ros.topics import PACE_WINDOW, PROGRESS_QOS, RECORDER_PROGRESS
from swarm_ros.waiter import Waiter

__all__ = ["RecorderPace"]


class RecorderPace:
    """The world's side: `hold(time, period, timeout)` at every `PACE_WINDOW`-th step."""

    def __init__(self, node: Node) -> None:
        self.node = node
        self.progress = -1.0  # s of simulated time; -1: none heard yet
        self.sub = node.create_subscription(Clock, RECORDER_PROGRESS, self._on_progress,
                                            PROGRESS_QOS)
        # The node's services too: while the world holds, ROS tools still get answers (the
        # world's own wait set has them as well; one thread waits on one set at a time).
        self.waiter = Waiter(node, subscriptions=[self.sub])
        self.behind = False  # left behind after recorder_timeout, until it catches up
        self.holds = 0  # times the world waited
        self.held = 0.0  # wall seconds it waited in all

    def _on_progress(self, msg: Clock) -> None:
        self.progress = msg.clock.sec + msg.clock.nanosec * 1e-9

    def heard(self) -> bool:
        """Whether a recorder has said it records (takes what came)."""
        self.waiter.wait(0.0)
        return self.progress >= 0

    def hold(self, now: float, period: float, timeout: float) -> None:
        """Wait (up to `timeout` wall s; 0: never) until the recorder is within
        PACE_WINDOW steps of simulated time `now`."""
        self.waiter.wait(0.0)  # take the latest progress
        if not timeout or self.progress < 0:  # no recorder, or none recording yet
            return
        window = PACE_WINDOW * period * (1 - 1e-9)  # exactly 50 steps behind is within
        log = self.node.get_logger()
        if self.behind:
            if now - self.progress <= window:
                self.behind = False
                log.info("the recorder caught up: the run waits for it again")
            return
        if now - self.progress <= window:
            return
        start = time.monotonic()
        last, since = self.progress, start
        self.holds += 1
        while now - self.progress > window and self.waiter.ok():
            self.waiter.wait(0.05)
            t = time.monotonic()
            if self.progress != last:
                last, since = self.progress, t
            elif t - since > timeout:
                self.behind = True
                log.warning(
                    f"the recorder has shown no progress for recorder_timeout = {timeout} s "
                    f"(stopped, or gone?) at {self.progress:.3f} s of simulated time, "
                    f"{now - self.progress:.3f} s behind: the run steps on without waiting "
                    f"for it; it loses what falls out of the history until it catches up")
                break
        self.held += time.monotonic() - start

    def close(self) -> None:
        self.waiter.close()
