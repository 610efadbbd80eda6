"""What a run waits for, in words, while it waits: "still waiting for X because Y".

The run's loop calls `StallWatch.check` a few times a second. When nothing has moved for
`after` wall seconds (no new Evaluation and no new world step), or the world steps but keeps
missing commands, it says once per `after` seconds what is missing and why, from what the
run's monitor sees: the world's status (step, misses per robot, lost robots) and the ROS
graph (which robots' scan readers and command publishers are there). Each line names the
deadline that will end the wait, so no wait is silent and none looks endless.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from swarm_ros.topics import proximity_topic, wheels_topic
from swarmlab.monitor import Monitor

AFTER = 10.0  # s without progress before the run says what it waits for


class StallWatch:
    """Tells, at most once per `after` seconds, what the run is waiting for when it stalls."""

    def __init__(self, monitor: Monitor, config: dict[str, Any], part: str,
                 say: Callable[[str], None], after: float = AFTER) -> None:
        self.monitor, self.config, self.part, self.say, self.after = (
            monitor, config, part, say, after)
        now = time.monotonic()
        self.moved = now  # when the evaluations or the world's step last changed
        self.told = now
        self.seen: tuple[int, str | None] | None = None  # what had moved, when first looked
        self.misses: list[tuple[float, list[int]]] = []  # (when, misses per robot)

    def check(self, now: float | None = None) -> str:
        """The line said now ("" if none was due)."""
        now = time.monotonic() if now is None else now
        status = self.monitor.status
        seen = (self.monitor.received(), status.get("step"))
        if self.seen is None:
            self.seen = seen
        elif seen != self.seen:
            self.seen, self.moved = seen, now
        robots = self.monitor.robots
        misses = [int(status.get(f"misses_robot_{i}", 0)) for i in range(robots)]
        self.misses = [(t, m) for t, m in self.misses if now - t <= self.after] + [(now, misses)]
        missing = [i for i in range(robots) if misses[i] > self.misses[0][1][i]]
        stalled = now - self.moved >= self.after
        if now - self.told < self.after or not (stalled or missing):
            return ""
        self.told = now
        line = f"still waiting for {self.what(now - self.moved, missing)}"
        self.say(line)
        return line

    def what(self, still: float, missing: list[int]) -> str:
        """X because Y, from the world's status and the graph."""
        server, agent = self.config["server"], self.config["agent"]
        status = self.monitor.status
        if not status:
            if self.part == "agents":
                return (f"the world part: nothing of it heard on this domain for {still:.0f} s "
                        f"because its host has not started it yet, or it is cut off (each "
                        f"agent gives up after world_timeout = {agent['world_timeout']:g} s)")
            unconnected = self.unconnected()
            why = (f"because {unconnected}" if unconnected
                   else "because it is still starting (it has not stepped yet)")
            return (f"the world to start stepping {why} (it gives up after startup_timeout = "
                    f"{server['startup_timeout']:g} s; a stuck start-up after "
                    f"watchdog_timeout = {server['watchdog_timeout']:g} s)")
        lost = status.get("lost", "none")
        if lost not in ("", "none"):
            return (f"robots {lost}: the world has lost them (no live agent) and parks them "
                    f"(on_robot_lost) because their agents are frozen, hung, cut off or "
                    f"restarting; the run gives up after lost_timeout = "
                    f"{server['lost_timeout']:g} s")
        if missing:
            return (f"the commands of robots {', '.join(map(str, missing))}: their agents "
                    f"missed steps in the last {self.after:g} s, because they are slow or "
                    f"their commands are rejected, and each missed step waits command_timeout "
                    f"= {server['command_timeout']:g} s (a robot is lost after "
                    f"lost_after_misses = {server['lost_after_misses']} misses in a row)")
        step = status.get("step", "?")
        return (f"the world to step: it has been at step {step} for {still:.0f} s because it "
                f"waits for the recorder (recorder_timeout = {server['recorder_timeout']:g} s) "
                f"or is stuck (the run's lost_timeout and the world's watchdog end that)")

    def unconnected(self) -> str:
        """Robots whose agents are not on the graph yet, in words ("" if all are)."""
        node = self.monitor.node
        robots = range(self.monitor.robots)
        silent = [i for i in robots if node.count_publishers(wheels_topic(i)) == 0]
        deaf = [i for i in robots if node.count_subscribers(proximity_topic(i)) == 0]
        parts = []
        if silent:
            parts.append(f"robots {silent} have no command publisher yet")
        if deaf:
            parts.append(f"robots {deaf} have no scan reader yet")
        if parts:
            return " and ".join(parts) + " (their agents are starting, or not started)"
        return ""
