"""The whole suite: the nodes it starts probe for rivals with a 1 s discovery window
(`swarm_ros.liveliness.discovery_window`; 3.5 s by default), which takes ~2.5 s off every
node start. The tests of the rival checks themselves (`rival_window` below) use the default.

The longest files run first (`LONGEST_FIRST`): pytest-xdist hands the workers whole files
(`--dist loadfile`) in collection order, and the Docker test (up to minutes while its image
builds) and the fault tests came last, the other workers idle while they finished."""

from __future__ import annotations

import os
from collections.abc import Iterator

import pytest

from swarm_ros.liveliness import WINDOW_VARIABLE

os.environ.setdefault(WINDOW_VARIABLE, "1.0")  # inherited by every process a test starts

# Test files by wall time, longest first (`./swarm bench suite_cpu`, 2026-12-24, 3 workers);
# the rest follow in collection order. A stale list only costs time, never a result.
LONGEST_FIRST = (
    "tests/test_docker.py", "tests/ros/test_robot_loss.py", "tests/ros/test_multihost.py",
    "tests/ros/test_hangs.py", "tests/ros/test_parts.py", "tests/ros/test_plugins.py",
    "tests/ros/test_qlearning_run.py", "tests/bag/test_corruption.py",
    "tests/ros/test_signals.py", "tests/ros/test_restarts.py", "tests/ros/test_view.py",
    "tests/envs/test_ros_backend.py", "tests/ros/test_control_period.py",
    "tests/ros/test_pso_run.py", "tests/repro/test_cluster.py", "tests/ros/test_intruders.py",
)


# A ROS test that failed because a message it waited for never came runs once more, on a
# fresh domain with fresh processes (pytest-rerunfailures; the summary counts the reruns).
# Fast DDS's shared-memory transport, which rmw_fastrtps always adds with localhost
# discovery, can stop delivering to a process after a peer was killed or stopped
# (eProsima/Fast-DDS#5469, #5053): seen here about once in five suite runs, never twice in a
# row, e.g. a SIGSTOPped scripted agent never heard again after its SIGCONT, and a world
# whose scans never reached the next test's environment on the same worker after a kill.
# Only these failures rerun (a wait that timed out, a world whose scans never came); an
# assertion about what did arrive fails at once, and a test that fails twice fails.
DDS_RERUN = pytest.mark.flaky(reruns=1, only_rerun=[r"timed out after [\d.]+ s waiting for",
                                                    r"sent no scans within"])


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        if item.get_closest_marker("ros") is not None:
            item.add_marker(DDS_RERUN)
    rank = {name: k for k, name in enumerate(LONGEST_FIRST)}
    root = config.rootpath

    def key(item: pytest.Item) -> int:
        try:
            name = item.path.relative_to(root).as_posix()
        except ValueError:
            return len(rank)
        return rank.get(name, len(rank))

    items.sort(key=key)  # stable: each file's tests keep their order


@pytest.fixture
def rival_window(monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    """The default discovery window for the processes this test starts: for tests that
    count on a rival being found."""
    monkeypatch.delenv(WINDOW_VARIABLE, raising=False)
    yield
