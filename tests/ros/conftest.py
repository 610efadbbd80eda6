"""Fixtures for tests that spawn real ROS 2 processes on an isolated domain."""

from __future__ import annotations

import os
from collections.abc import Iterator

import pytest

from swarmlab.procs import DomainLease, ProcessGroup, ros_environment
from tests.ros.probe import Probe


@pytest.fixture
def ros_env() -> Iterator[dict[str, str]]:
    """The lab's environment on a ROS domain of this test's own, localhost discovery only."""
    with DomainLease() as lease:
        yield ros_environment(lease.domain)


@pytest.fixture
def processes(ros_env: dict[str, str], tmp_path) -> Iterator[ProcessGroup]:
    """A process group whose members are all stopped, by pid, when the test ends."""
    group = ProcessGroup(env=ros_env, log_dir=tmp_path / "logs")
    try:
        yield group
    finally:
        group.stop()
        for member in group.members:
            assert member.popen.poll() is not None, f"{member.name} (pid {member.pid}) left behind"
            with pytest.raises(ProcessLookupError):
                os.kill(member.pid, 0)


@pytest.fixture
def probe(ros_env: dict[str, str]) -> Iterator[Probe]:
    """An in-test node on the same isolated domain as `processes`."""
    p = Probe(int(ros_env["ROS_DOMAIN_ID"]))
    try:
        yield p
    finally:
        p.close()
