"""Which publishers of a few topics are alive: DDS liveliness, polled without an executor.

The ROS graph is no use for noticing a dead process: Fast DDS keeps a killed participant's
endpoints in the graph until its participant lease (20 s) runs out. Liveliness is per
writer: each lockstep process `announce`s itself with a writer on a liveliness-only topic
(`/world/alive`, `/robot_<i>/alive`, `/pso/particle_<j>/alive`; std_msgs/Empty, never
published) that offers `LIVELINESS_LEASE` (`topics.QOS_ALIVE`); DDS asserts it on the
process's behalf while it lives, and a reader's liveliness-changed status says within about
a lease when a writer is gone. The watch readers are on those topics only: a reader that
hears of liveliness requests a finite lease, which a default-QoS publisher (infinite lease)
does not offer, so on a data topic it would be an incompatible reader that such a publisher
(`ros2 topic pub`) warns about. A writer that is destroyed cleanly (the process
exits) leaves `alive_count` without entering `not_alive_count`; one whose lease ran out (a
killed process, a cut link) enters `not_alive_count`.

The lockstep loops wait in `Waiter` on their subscriptions only; this module takes the
liveliness status of its watch readers when asked (at most every `interval` wall seconds),
without a wait set: rcl hands out an event's current status at any time, and a wait set
polled with a zero timeout is a timed futex wait, which costs ~60 us here and, on a busy
machine, the rest of the caller's time slice. The take goes through each rclpy
`EventHandler`'s Waitable API (`add_to_wait_set`, `is_ready`, `take_data`) with `_READY`, a
stand-in wait set that reports the event ready, so rclpy still owns the events' lifetime.
That is rclpy's internal protocol (Jazzy's): a watch checks at its creation that a take
returns a status, and any later take that does not is an error, not a silent "nobody is
lost" (`WatchBroken`).
"""

from __future__ import annotations

import math
import os
import time
import weakref
from collections.abc import Hashable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from rclpy.event_handler import (
    QoSSubscriptionEventType,
    SubscriptionEventCallbacks,
)
from rclpy.node import Node
from rclpy.publisher import Publisher
from std_msgs.msg import Empty

from swarm_common.config import ConfigError
from swarm_ros.topics import QOS_ALIVE, QOS_WATCH, WATCH_LEASE, endpoint_node

__all__ = ["WINDOW", "WINDOW_VARIABLE", "Liveliness", "LivelinessWatch", "WatchBroken",
           "announce", "discovery_window", "live_writers", "others_alive"]

_CAP = 10.0  # s: the longest a watch for live writers waits (`_wait_alive`)
WINDOW = 3.5  # s: the probes' default discovery window (`others_alive`)
# s: a writer the graph shows whose liveliness has not come this long after it was first seen
# is a dead one that lingers in the graph (a live one asserts it every LIVELINESS_LEASE,
# 0.5 s): a node restarted after a crash waited the whole cap for its predecessor (10 s).
_LINGER = 3.0
WINDOW_VARIABLE = "SWARM_DISCOVERY_WINDOW"


def discovery_window() -> float:
    """The probes' discovery window (s): `WINDOW`, or the environment's
    ``SWARM_DISCOVERY_WINDOW`` (0.5-30 s; ConfigError, one line, otherwise). A shorter one
    starts every node sooner and may miss a rival that is discovered late (see
    `others_alive`); the test suite uses 1 s except where it tests rivals."""
    text = os.environ.get(WINDOW_VARIABLE, "")
    if not text:
        return WINDOW
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not 0.5 <= value <= 30.0:
        raise ConfigError(f"{WINDOW_VARIABLE} = {text!r}: expected seconds in [0.5, 30]")
    return value


class _Ready:
    """A stand-in for a wait set in which every event is ready (see the module's doc)."""

    def add_event(self, _event: Any) -> int:
        return 0

    def is_ready(self, _kind: str, _index: int) -> bool:
        return True


_READY = _Ready()


class WatchBroken(RuntimeError):
    """rclpy's event handlers no longer hand out a liveliness status this way."""


def _take(handler: Any, topic: str) -> Any:
    handler.is_ready(_READY)  # lets take_data take the current status
    info = handler.take_data()
    if info is None:
        import rclpy

        version = getattr(rclpy, "__version__", "?")
        raise WatchBroken(
            f"the liveliness watch took no status for {topic} from rclpy's EventHandler "
            f"(rclpy {version}): its Waitable protocol changed, so lost robots could not be "
            f"noticed; swarm_ros/liveliness.py needs updating for this rclpy")
    return info


@dataclass(frozen=True)
class Liveliness:
    """The writers of one watched topic, as DDS last reported them."""

    alive: int = 0  # writers asserting liveliness
    not_alive: int = 0  # writers whose lease ran out (killed, unreachable)
    seen: bool = False  # some writer was alive at some point
    # Leases that ran out so far (only grows): a writer can fail while another is alive, e.g.
    # an agent restarted at once, whose new writer shows up before the old one's lease ends.
    lapses: int = 0

    @property
    def gone(self) -> bool:
        """No writer alive any more: they left, or their leases lapsed."""
        return self.seen and self.alive == 0

    @property
    def left(self) -> bool:
        """Every writer left (destroyed its writer, as a process that ends does): gone, and
        none of them lapsed, i.e. none may come back (DDS drops a lapsed writer only when
        its participant's lease runs out)."""
        return self.gone and self.not_alive == 0


def announce(node: Node, topic: str) -> Publisher:
    """A writer on the liveliness-only `topic` that says, while this process lives, that it
    does (keep a reference: it is never published on)."""
    return node.create_publisher(Empty, topic, QOS_ALIVE)


# Each node's watch readers, by topic: the liveliness-changed event handler of its reader
# (`LivelinessWatch`).
_READERS: weakref.WeakKeyDictionary[Node, dict[str, Any]] = weakref.WeakKeyDictionary()


class LivelinessWatch:
    """Liveliness of the writers of each watched liveliness-only topic (key -> topic).

    Each topic gets a reader that requests `WATCH_LEASE`: only such a reader hears of
    liveliness, and only writers offering at most that lease (`announce`) match it. Nothing
    is ever taken (history depth 1); create the watch after the node's `Waiter` so that the
    lean wait set does not include these readers. A node has one reader per topic, which
    its watches share (`_READERS`): Fast DDS reports a writer alive to the readers of a
    participant that were there when it first heard the writer alive, and never to one made
    later (measured: a second reader made once the first counted the world's writer alive
    counted 0 for 5 s, and a part's check of its robots would have missed them).
    """

    def __init__(self, node: Node, topics: Mapping[Hashable, str],
                 interval: float = 0.05) -> None:
        self.node, self.interval = node, interval
        self.state: dict[Hashable, Liveliness] = {k: Liveliness() for k in topics}
        callbacks = SubscriptionEventCallbacks(liveliness=lambda _info: None,
                                               incompatible_qos=lambda _info: None)
        self._handlers: list[tuple[Hashable, Any]] = []
        self._topics: dict[Hashable, str] = {}
        readers = _READERS.setdefault(node, {})
        for key, topic in topics.items():
            handler = readers.get(topic)
            if handler is None:
                sub = node.create_subscription(Empty, topic, lambda _m: None, QOS_WATCH,
                                               event_callbacks=callbacks, raw=True)
                handlers: list[Any] = list(sub.event_handlers)  # type: ignore[call-overload]
                handler = next(h for h in handlers if h.event_type ==
                               QoSSubscriptionEventType.RCL_SUBSCRIPTION_LIVELINESS_CHANGED)
                handler.add_to_wait_set(_READY)
                readers[topic] = handler
            _take(handler, topic)  # fails here, at start-up, if rclpy's protocol changed
            self._handlers.append((key, handler))
            self._topics[key] = topic
        self._next = 0.0

    def poll(self, force: bool = False) -> list[Hashable]:
        """Take each watched topic's liveliness status (without blocking); the keys whose
        state changed.

        Does nothing until `interval` wall seconds have passed since the last poll, unless
        `force`.
        """
        now = time.monotonic()
        if not self._handlers or (not force and now < self._next):
            return []
        self._next = now + self.interval
        changed = []
        for key, handler in self._handlers:
            info = _take(handler, self._topics[key])
            old = self.state[key]
            alive, not_alive = int(info.alive_count), int(info.not_alive_count)
            lapses = old.lapses + max(0, not_alive - old.not_alive)
            new = Liveliness(alive, not_alive, old.seen or alive > 0 or not_alive > 0, lapses)
            if new != old:
                self.state[key] = new
                changed.append(key)
        return changed


def _watchable(node: Node, topic: str) -> int:
    """How many publishers of `topic` in `node`'s graph offer a lease a watch hears of."""
    lease = WATCH_LEASE * 1e9
    return sum(1 for info in node.get_publishers_info_by_topic(topic)
               if info.qos_profile.liveliness_lease_duration.nanoseconds <= lease)


def live_writers(node: Node, topics: Sequence[str],
                 window: float | None = None) -> dict[str, list[str]]:
    """The live writers of each of `topics` (graph names; only topics that have some) that
    `node`'s own participant hears within `window` wall seconds (None: `discovery_window()`;
    see `others_alive`): for refusing to start agents for robots that live agents already
    drive (`./swarm run --part agents`, asked from its monitor's node, which has been on the
    domain since the part started)."""
    alive = _wait_alive(node, list(topics), window, own=0)
    return {topic: _writer_names(node, topic) or ["a node"]
            for topic, count in alive.items() if count}


def others_alive(node: Node, topic: str, window: float | None = None) -> list[str]:
    """The other live writers of the liveliness-only `topic` (this node `announce`s itself
    there) seen within `window` wall seconds (None: `discovery_window()`): for refusing a
    second world on a domain, or a second agent for a robot. Returns the graph's names of
    the other publishers (empty: none).

    The watch is a reader of this node's own participant: DDS does not report a
    participant's own writers' liveliness to its readers, so a writer it hears alive is
    someone else's. The probe was once a second participant in a child process: ~0.4 CPU s
    and 1-3 wall s more at every node's start, and a teardown that had been seen to spin
    inside Fast DDS (`DomainParticipant::set_listener`, 100 % CPU, holding the GIL), which
    the child avoided by ending with `os._exit`. Without a second participant there is
    nothing to tear down; the reader stays with the node, never taken from.
    """
    alive = _wait_alive(node, [topic], window, own=1)[topic]
    if not alive:
        return []
    names = _writer_names(node, topic)
    me = node.get_fully_qualified_name()
    if me in names:
        names.remove(me)  # one of them is this node (the other may have the same name)
    return names or [f"{alive} other node(s)"]


def _wait_alive(node: Node, topics: list[str], window: float | None,
                own: int) -> dict[str, int]:
    """How many writers of each of `topics` `node` hears alive, once every topic has one or
    `window` s have passed (`own`: the node's own writers on each topic, which DDS does not
    report to it).

    A participant learns of some of the others only from their periodic announcements,
    every 3 s in Fast DDS (measured: a second agent found its rival 2.8-3.0 s after its
    probe started, so a 2 s window missed it about one time in two). Writers of killed
    processes linger in the ROS graph but not in liveliness, so a node restarted after a
    crash is not refused: while the graph shows a writer whose liveliness has not come, the
    wait goes on until `_LINGER` s after the graph first showed it (a live one asserts it
    every 0.5 s, a dead one never), `_CAP` s in all."""
    window = discovery_window() if window is None else window
    watch = LivelinessWatch(node, dict(enumerate(topics)), interval=0.0)
    start = time.monotonic()
    deadline, cap = start + window, start + _CAP
    lingering: float | None = None  # since when the graph shows a writer not alive
    while True:
        watch.poll(force=True)
        alive = {topic: watch.state[k].alive for k, topic in enumerate(topics)}
        now = time.monotonic()
        if all(alive.values()) or now >= min(deadline, cap):
            return alive
        if any(_watchable(node, t) > alive[t] + own for t in topics):  # on its way, or dead
            lingering = now if lingering is None else lingering
            deadline = max(deadline, lingering + _LINGER)
        time.sleep(0.02)


def _writer_names(node: Node, topic: str) -> list[str]:
    """The graph's names of `topic`'s publishers (node names arrive a little after the
    endpoints: up to 1 s more for them)."""
    named_by = time.monotonic() + 1.0
    while True:
        infos = node.get_publishers_info_by_topic(topic)
        names = [endpoint_node(i) for i in infos
                 if "_UNKNOWN_" not in i.node_name + i.node_namespace]
        if len(names) == len(infos) or time.monotonic() > named_by:
            return names
        time.sleep(0.05)
