"""The rival probes' discovery window (`swarm_ros.liveliness.discovery_window`)."""

from __future__ import annotations

import pytest

from swarm_common.config import ConfigError
from swarm_ros.liveliness import WINDOW, WINDOW_VARIABLE, discovery_window


def test_the_default_and_a_set_window(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(WINDOW_VARIABLE, raising=False)
    assert discovery_window() == WINDOW == 3.5
    monkeypatch.setenv(WINDOW_VARIABLE, "1.25")
    assert discovery_window() == 1.25


def test_the_suite_probes_with_a_short_window_and_rival_tests_with_the_default(
        rival_window: None) -> None:
    assert discovery_window() == WINDOW  # tests/conftest.py's rival_window: the default


@pytest.mark.parametrize("text", ["fast", "0.1", "31", "nan", "-1"])
def test_a_bad_window_is_one_line_naming_it(monkeypatch: pytest.MonkeyPatch, text: str) -> None:
    monkeypatch.setenv(WINDOW_VARIABLE, text)
    with pytest.raises(ConfigError) as caught:
        discovery_window()
    assert str(caught.value) == (f"SWARM_DISCOVERY_WINDOW = {text!r}: expected seconds in "
                                 "[0.5, 30]")
