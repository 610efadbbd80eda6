"""`swarmlab.parts.LostWatch`: when a lost robot's live agent counts as frozen or hung.

The watch reads the world's status (`lost`) and the part's agents (when each was started);
the clock is the test's, so each rule is checked to the second without waiting for it."""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import pytest

from swarmlab import parts
from swarmlab.parts import START_ALLOWANCE, LostWatch

LOST_TIMEOUT = 4.0
WATCHDOG = 15.0  # the agents' watchdog_timeout: their start-up's bound


class Crew:
    """The part's agents as the watch sees them: when each was started, and the kill."""

    def __init__(self, spawned_at: dict[int, float]) -> None:
        self.spawned_at = dict(spawned_at)
        self.killed: list[tuple[int, str]] = []

    def kill_frozen(self, robot: int, why: str) -> bool:
        self.killed.append((robot, why))
        return True


@pytest.fixture
def clock(monkeypatch: pytest.MonkeyPatch) -> list[float]:
    now = [1000.0]
    monkeypatch.setattr(parts.time, "monotonic", lambda: now[0])
    return now


def _watch(crew: Crew) -> tuple[LostWatch, Any]:
    monitor = SimpleNamespace(status={}, robot_complete=lambda robot: False)
    return LostWatch(monitor, crew, LOST_TIMEOUT, lambda line: None, WATCHDOG), monitor  # type: ignore[arg-type]


def _run_until_killed(watch: LostWatch, crew: Crew, clock: list[float], end: float) -> float:
    """Check every 0.5 s up to `end`; when the first kill came (inf: none)."""
    while clock[0] <= end:
        watch.check()
        if crew.killed:
            return clock[0]
        clock[0] += 0.5
    return float("inf")


def _seen(watch: LostWatch, monitor: Any, clock: list[float], at: float, lost: str) -> None:
    """At `at` the world's status says robots `lost` ("none", or ids) are lost; a check."""
    monitor.status = {"lost": lost}
    clock[0] = at
    watch.check()


def test_an_agent_that_drove_its_robot_and_froze_is_killed_after_lost_timeout(
        clock: list[float]) -> None:
    crew = Crew({0: 1000.0, 1: 1000.0})
    watch, monitor = _watch(crew)
    _seen(watch, monitor, clock, 1005.0, "none")  # both driven by the agents started at 1000
    _seen(watch, monitor, clock, 1006.0, "1")  # robot 1's agent froze at 1006
    killed = _run_until_killed(watch, crew, clock, 1100.0)
    assert killed == 1006.0 + LOST_TIMEOUT  # not the start-up grace: it had come up
    assert crew.killed[0][0] == 1 and "frozen or hung" in crew.killed[0][1]


def test_a_restarted_agent_gets_its_start_up_before_its_lost_robot_counts(
        clock: list[float]) -> None:
    crew = Crew({0: 1000.0, 1: 1000.0})
    watch, monitor = _watch(crew)
    _seen(watch, monitor, clock, 1005.0, "none")
    crew.spawned_at[1] = 1010.0  # robot 1's agent died; a new one starts at 1010
    _seen(watch, monitor, clock, 1010.0, "1")
    killed = _run_until_killed(watch, crew, clock, 1200.0)
    # Lost from before its start: judged only from its start-up's end on.
    assert killed == 1010.0 + WATCHDOG + START_ALLOWANCE + LOST_TIMEOUT


def test_a_restarted_agent_that_came_up_and_froze_is_judged_by_lost_timeout_alone(
        clock: list[float]) -> None:
    crew = Crew({0: 1000.0, 1: 1010.0})
    watch, monitor = _watch(crew)
    _seen(watch, monitor, clock, 1011.0, "1")  # starting: lost, within its grace
    _seen(watch, monitor, clock, 1014.0, "none")  # it drives its robot
    _seen(watch, monitor, clock, 1020.0, "1")
    assert _run_until_killed(watch, crew, clock, 1200.0) == 1020.0 + LOST_TIMEOUT
