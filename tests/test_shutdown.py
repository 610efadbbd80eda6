"""Which unclean exits at the end of a complete run keep its results (swarmlab.run)."""

from __future__ import annotations

import signal

from swarmlab.run import lenient_shutdown

AGENTS = {"agent_0", "agent_1"}
TERM, KILL = -signal.SIGTERM, -signal.SIGKILL


def test_a_world_or_agent_killed_at_the_end_keeps_the_results() -> None:
    note = lenient_shutdown({"world": KILL, "agent_1": TERM}, AGENTS, bag_closed=False)
    assert note.startswith("world (SIGKILL), agent_1 (SIGTERM): did not stop on SIGINT")
    assert "the results are complete" in note and "bag" not in note


def test_a_recorder_killed_after_closing_its_bag_keeps_them_too() -> None:
    note = lenient_shutdown({"recorder": TERM}, AGENTS, bag_closed=True)
    assert "recorder (SIGTERM)" in note and "the bag was closed first" in note


def test_a_recorder_killed_before_closing_or_any_real_failure_fails_the_run() -> None:
    assert lenient_shutdown({"recorder": TERM}, AGENTS, bag_closed=False) == ""
    assert lenient_shutdown({"agent_0": 1}, AGENTS, bag_closed=True) == ""  # it failed
    assert lenient_shutdown({"world": KILL, "viewer": KILL}, AGENTS, bag_closed=True) == ""
    assert lenient_shutdown({"agent_7": KILL}, AGENTS, bag_closed=True) == ""  # not ours
