"""The whole suite: the nodes it starts probe for rivals with a 1 s discovery window
(`swarm_ros.liveliness.discovery_window`; 3.5 s by default), which takes ~2.5 s off every
node start. The tests of the rival checks themselves (`rival_window` below) use the default."""

from __future__ import annotations

import os
from collections.abc import Iterator

import pytest

from swarm_ros.liveliness import WINDOW_VARIABLE

os.environ.setdefault(WINDOW_VARIABLE, "1.0")  # inherited by every process a test starts


@pytest.fixture
def rival_window(monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    """The default discovery window for the processes this test starts: for tests that
    count on a rival being found."""
    monkeypatch.delenv(WINDOW_VARIABLE, raising=False)
    yield
