"""A setting's description and range live in its field's metadata (`swarm_common.config.
setting`): the checks and the ROS parameters read them there, and nothing is parsed from the
source (a comment is just a comment)."""

from __future__ import annotations

from dataclasses import dataclass

import pytest

from swarm_common.config import ConfigError, check_ranges, setting
from swarm_common.params import field_specs


@dataclass(frozen=True)
class Schedule:
    start: float = setting(0.5, "the first step size", low=0.0, low_open=True)
    floor: float = setting(0.01, "the last one", low=0.0, high="start")
    steps: int = setting(10, "how many", low=1, high=1000)
    plain: int = 3  # a comment, not a description

    def __post_init__(self) -> None:
        check_ranges(self)


def test_the_ranges_are_checked_from_the_metadata() -> None:
    Schedule(start=0.2, floor=0.2)  # a bound may be another field, inclusive
    with pytest.raises(ConfigError, match=r"Schedule\.floor.*\[0\.0, 0\.2\]"):
        Schedule(start=0.2, floor=0.3)
    with pytest.raises(ConfigError, match=r"Schedule\.start"):
        Schedule(start=0.0)
    with pytest.raises(ConfigError, match=r"Schedule\.steps"):
        Schedule(steps=1001)


def test_the_parameters_read_description_and_range_from_the_metadata() -> None:
    specs = {s.name: s for s in field_specs(Schedule)}
    assert (specs["start"].description, specs["start"].interval) == (
        "the first step size", "(0.0, inf]")
    assert (specs["start"].low, specs["start"].high) == (0.0, None)
    assert specs["floor"].interval == "[0.0, start]" and specs["floor"].high is None
    assert (specs["steps"].low, specs["steps"].high, specs["steps"].interval) == (1, 1000,
                                                                               "[1, 1000]")
    assert (specs["plain"].description, specs["plain"].interval) == ("", "")
