"""The teleop's keys (no ROS): teleop_twist_keyboard's layout, speeds, quitting."""

from __future__ import annotations

import pytest

from swarmlab.teleop import Motion


@pytest.mark.parametrize(("key", "twist"), [
    ("i", (0.2, 0.0)), ("w", (0.2, 0.0)), (",", (-0.2, 0.0)), ("s", (-0.2, 0.0)),
    ("j", (0.0, 2.0)), ("l", (0.0, -2.0)), ("u", (0.2, 2.0)), ("o", (0.2, -2.0)),
    ("k", (0.0, 0.0)), (" ", (0.0, 0.0))])
def test_each_key_sets_the_motion(key: str, twist: tuple[float, float]) -> None:
    m = Motion()
    m.key("o")
    assert m.key(key)
    assert m.twist() == pytest.approx(twist)


def test_speed_keys_scale_and_unknown_keys_change_nothing() -> None:
    m = Motion()
    m.key("i")
    m.key("+")
    assert m.twist() == pytest.approx((0.22, 0.0))
    m.key("-")
    m.key("z")
    assert m.twist() == pytest.approx((0.2, 0.0))


@pytest.mark.parametrize("key", ["q", "\x03", "\x04"])
def test_quit_keys(key: str) -> None:
    assert not Motion().key(key)
