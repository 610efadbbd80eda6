"""The suite's one rerun policy (`tests/conftest.py`, `DDS_RERUN`): which failures run once
more, checked against the messages the waits really raise and in a real pytest run."""

from __future__ import annotations

import re
import subprocess
import sys
import types
from pathlib import Path

import pytest

from tests.conftest import DDS_RERUN
from tests.ros.probe import Probe


def _reruns(message: str) -> bool:
    return any(re.search(p, message) for p in DDS_RERUN.kwargs["only_rerun"])


def test_a_wait_that_timed_out_reruns_and_an_assertion_about_what_came_does_not() -> None:
    stub = Probe.__new__(Probe)
    stub.executor = types.SimpleNamespace(  # type: ignore[assignment]
        spin_once=lambda timeout_sec: None)
    with pytest.raises(AssertionError) as caught:
        stub.spin_until(lambda: False, 0.05, "robot 1 back")
    assert _reruns(f"AssertionError: {caught.value}")
    assert _reruns("WorldServerError: the world server (pid 7) sent no scans within 30 s of "
                   "step 0 (it runs: stopped, or hung?)")
    assert not _reruns("AssertionError: assert 3 == 4")
    assert not _reruns("KeyError: '/robot_1/wheels'")
    assert DDS_RERUN.kwargs["reruns"] == 1


def test_the_ros_tests_carry_it_and_a_run_shows_the_rerun(tmp_path: Path) -> None:
    """pytest itself, with the suite's conftest: a ROS test whose first wait times out
    passes on its rerun (and says so); one that fails otherwise fails at once."""
    root = Path(__file__).resolve().parent.parent
    case = tmp_path / "test_case.py"
    count = tmp_path / "count"
    case.write_text(f'''
import pytest
from pathlib import Path
pytestmark = pytest.mark.ros
COUNT = Path({str(count)!r})
def test_flaky_wait():
    runs = int(COUNT.read_text()) if COUNT.exists() else 0
    COUNT.write_text(str(runs + 1))
    if runs == 0:
        raise AssertionError("timed out after 30 s waiting for 100 more steps")
def test_wrong_value():
    assert 3 == 4
''')
    done = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                           "-p", "tests.conftest", str(case)], cwd=root,
                          capture_output=True, text=True, timeout=120)
    last = done.stdout.strip().splitlines()[-1]
    assert all(part in last for part in ("1 failed", "1 passed", "1 rerun")), done.stdout
    assert "FAILED" in done.stdout and "test_wrong_value" in done.stdout
    assert count.read_text() == "2"
