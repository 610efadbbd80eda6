"""The world's incidents on /world/incidents (`swarm_msgs/Incident`): what it refused or
noticed (rejected commands and why, conflicts, intruders on its topics). The first of each
(topic, reason) goes out at once; the rest are counted and go out at most once a second,
with their count, so that a flood of bad commands never floods the bag."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from swarm_msgs.msg import Incident

__all__ = ["Incidents"]


class Incidents:
    """Incidents on /world/incidents: the first of each (topic, reason) at once, the rest
    counted and published at most once a second (`flush`); `totals` by reason."""

    def __init__(self, pub: Any, logger: Any, step: Callable[[], int],
                 stamp: Callable[[], tuple[int, int]]) -> None:
        self.pub, self._logger, self._step, self._stamp = pub, logger, step, stamp
        self.totals: dict[str, int] = {}
        self._pending: dict[tuple[str, str], list[Any]] = {}  # -> [count, sender, detail]
        self._seen: set[tuple[str, str]] = set()

    def note(self, topic: str, reason: str, detail: str, sender: str = "",
             warn: bool = False) -> None:
        self.totals[reason] = self.totals.get(reason, 0) + 1
        key = (topic, reason)
        if key not in self._seen:
            self._seen.add(key)
            self._publish(topic, reason, detail, sender, 1)
            if warn:
                self._logger.warning(f"incident ({reason}) on {topic}: {detail}")
            return
        pending = self._pending.setdefault(key, [0, sender, detail])
        pending[0] += 1
        pending[1:] = sender or pending[1], detail

    def flush(self) -> None:
        for (topic, reason), (count, sender, detail) in self._pending.items():
            self._publish(topic, reason, detail, sender, count)
        self._pending.clear()

    def _publish(self, topic: str, reason: str, detail: str, sender: str, count: int) -> None:
        if not self.pub.get_subscription_count():
            return
        msg = Incident(topic=topic, sender=sender, reason=reason, detail=detail[:500],
                       count=count, step=self._step())
        msg.header.stamp.sec, msg.header.stamp.nanosec = self._stamp()
        self.pub.publish(msg)
