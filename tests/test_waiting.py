"""The run's "still waiting for X because Y" lines (swarmlab.waiting), from a monitor's view."""

from __future__ import annotations

from dataclasses import dataclass, field

from swarmlab.waiting import StallWatch

CONFIG = {"server": {"startup_timeout": 120.0, "watchdog_timeout": 60.0, "lost_timeout": 30.0,
                     "command_timeout": 2.0, "lost_after_misses": 5, "recorder_timeout": 10.0},
          "agent": {"world_timeout": 180.0}}


@dataclass
class Graph:
    """The ROS graph as the monitor's node counts it."""
    publishers: dict[str, int] = field(default_factory=dict)
    subscribers: dict[str, int] = field(default_factory=dict)

    def count_publishers(self, topic: str) -> int:
        return self.publishers.get(topic, 0)

    def count_subscribers(self, topic: str) -> int:
        return self.subscribers.get(topic, 0)


@dataclass
class Seen:
    """What a run's Monitor has heard: the world's status, the evaluations, the graph."""
    robots: int = 2
    status: dict[str, str] = field(default_factory=dict)
    count: int = 0
    node: Graph = field(default_factory=Graph)

    def received(self) -> int:
        return self.count


def _watch(seen: Seen, part: str = "all") -> tuple[StallWatch, list[str]]:
    said: list[str] = []
    watch = StallWatch(seen, CONFIG, part, said.append, after=10.0)  # type: ignore[arg-type]
    return watch, said


def test_nothing_is_said_while_the_run_moves() -> None:
    seen = Seen(status={"step": "0"})
    watch, said = _watch(seen)
    t0 = watch.moved
    for k in range(1, 40):
        seen.status = {"step": str(k * 10)}
        watch.check(t0 + k)
    assert said == []


def test_a_world_not_started_names_the_robots_not_connected() -> None:
    seen = Seen(node=Graph(publishers={"/robot_0/wheels": 1},
                           subscribers={"/robot_0/proximity": 1, "/robot_1/proximity": 1}))
    watch, said = _watch(seen)
    t0 = watch.moved
    assert watch.check(t0 + 5) == ""
    line = watch.check(t0 + 11)
    assert line.startswith("still waiting for the world to start stepping because robots [1] "
                           "have no command publisher yet"), line
    assert "startup_timeout = 120 s" in line
    assert watch.check(t0 + 15) == ""  # once per 10 s
    assert len(said) == 1 and watch.check(t0 + 22) and len(said) == 2


def test_an_agents_part_without_a_world_says_so() -> None:
    watch, _ = _watch(Seen(), part="agents")
    line = watch.check(watch.moved + 12)
    assert "the world part" in line and "world_timeout = 180 s" in line, line


def test_lost_robots_and_missed_commands_are_named() -> None:
    seen = Seen(status={"step": "7", "lost": "1"})
    watch, _ = _watch(seen)
    line = watch.check(watch.moved + 10)
    assert line.startswith("still waiting for robots 1: the world has lost them"), line
    assert "lost_timeout = 30 s" in line
    # Steps that crawl (every one waits command_timeout for robot 0) are told too.
    seen = Seen(status={"step": "0", "misses_robot_0": "0", "misses_robot_1": "0"})
    watch, said = _watch(seen)
    t0 = watch.moved
    for k in range(1, 12):
        seen.status = {"step": str(k), "misses_robot_0": str(k), "misses_robot_1": "0"}
        watch.check(t0 + k)
    assert len(said) == 1 and "the commands of robots 0:" in said[0], said
    assert "command_timeout = 2 s" in said[0]


def test_a_world_stopped_at_a_step_is_told() -> None:
    seen = Seen(status={"step": "300", "lost": "none"})
    watch, _ = _watch(seen)
    line = watch.check(watch.moved + 10)
    assert "at step 300 for 10 s" in line and "recorder_timeout = 10 s" in line, line


