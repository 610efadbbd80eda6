"""The lockstep messages read and written with struct (`swarm_ros.cdr`) against rclpy's own
serialisation, with any field values and any bytes.

Properties:
- `ScanWriter` and `WheelSpeedsWriter` give bytes of the size rclpy gives, which rclpy
  decodes to the same message as its own bytes (the alignment padding after a frame_id is
  the only difference: rclpy leaves it as its buffer held), for any frame_id, robot, stamp,
  step and values; the command writer declines (None) exactly the values outside its plain
  case (speeds not in [-1, 1], NaN included);
- `read_scan` of rclpy's bytes of any ProximityScan with a plain ASCII frame_id gives its
  values exactly (the proximities as rclpy's float32 array widened); of anything else (any
  frame_id, the bytes cut, padded, overwritten, big-endian or random) it gives either
  exactly what rclpy decodes from the same bytes or None, never an exception.

- `read_wheels` (the world's reader of commands) likewise: of any bytes on a wheels topic
  (rclpy's, damaged, big-endian or random), rclpy's values exactly or None.

Examples per property in the ci profile: 300 (scan writer), 300 (command writer), 300
(reading rclpy's scans), 300 (reading any bytes), 300 (reading any commands).
"""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from rclpy.serialization import deserialize_message, serialize_message
from swarm_msgs.msg import ProximityScan, WheelSpeeds

from swarm_ros.cdr import ScanWriter, WheelSpeedsWriter, read_scan, read_wheels
from tests.fuzz.profiles import examples
from tests.fuzz.wire import damage

U32, U64 = 2**32 - 1, 2**64 - 1
float32s = st.floats(width=32)  # every float32: NaN, +-inf, subnormals, the extremes
ascii_frames = st.text(st.characters(min_codepoint=1, max_codepoint=127), max_size=24)
frame_ids = st.text(st.characters(codec="utf-8", exclude_characters="\0"), max_size=24)
stamps = st.tuples(st.integers(-(2**31), 2**31 - 1), st.integers(0, U32))


@st.composite
def scans(draw: st.DrawFn, frames: st.SearchStrategy[str] = ascii_frames) -> ProximityScan:
    msg = ProximityScan(robot=draw(st.integers(0, 3) | st.integers(0, U32)),
                        step=draw(st.integers(0, 20) | st.integers(0, U64)))
    msg.header.frame_id = draw(frames)
    msg.header.stamp.sec, msg.header.stamp.nanosec = draw(stamps)
    values = draw(st.lists(st.floats(0, 1, width=32) | float32s, min_size=9, max_size=9))
    msg.proximity = np.array(values, dtype=np.float32)
    return msg


def _same(a: ProximityScan, b: ProximityScan) -> bool:
    """Equal field by field, NaN equal to NaN (bit for bit)."""
    return (a.header == b.header and (a.robot, a.step) == (b.robot, b.step)
            and a.proximity.tobytes() == b.proximity.tobytes())


@settings(max_examples=examples(300))
@given(scans())
def test_scan_writer_gives_what_rclpy_reads_as_the_message(msg: ProximityScan) -> None:
    writer = ScanWriter(msg.robot, msg.header.frame_id)
    raw = writer.pack(msg.header.stamp.sec, msg.header.stamp.nanosec, msg.step, msg.proximity)
    ours = serialize_message(msg)
    assert len(raw) == len(ours)
    assert _same(deserialize_message(raw, ProximityScan), msg)
    assert _same(deserialize_message(raw, ProximityScan), deserialize_message(ours, ProximityScan))


@settings(max_examples=examples(300))
@given(ascii_frames, st.integers(0, 3) | st.integers(0, U32), stamps,
       st.integers(0, 20) | st.integers(0, U64), st.floats(-1, 1) | st.floats(),
       st.floats(-1, 1, width=32) | float32s, st.integers(0, 3) | st.integers(0, U64))
def test_command_writer_gives_what_rclpy_sends_or_declines(
        frame: str, robot: int, stamp: tuple[int, int], step: int, left: float, right: float,
        evaluation: int) -> None:
    raw = WheelSpeedsWriter(robot, frame).pack(*stamp, step, left, right, evaluation)
    plain = -1 <= left <= 1 and -1 <= right <= 1
    assert (raw is not None) == plain
    if raw is None:
        return
    msg = WheelSpeeds(robot=robot, step=step, left=left, right=right, evaluation=evaluation)
    msg.header.frame_id = frame
    msg.header.stamp.sec, msg.header.stamp.nanosec = stamp
    ours = serialize_message(msg)
    assert len(raw) == len(ours)
    assert deserialize_message(raw, WheelSpeeds) == deserialize_message(ours, WheelSpeeds)


def test_command_writer_declines_what_rclpy_would_check() -> None:
    writer = WheelSpeedsWriter(0, "robot_0")
    assert writer.pack(0, 0, 1, 0.5, 0.5, 1) is not None
    for left, step, evaluation in ((math.nan, 1, 1), (1.5, 1, 1), (1, 1, 1), (0.5, -1, 1),
                                   (0.5, 2**64, 1), (0.5, 1, 2**64), (0.5, 1, 1.0)):
        assert writer.pack(0, 0, step, left, 0.5, evaluation) is None


@settings(max_examples=examples(300))
@given(scans())
def test_read_scan_gives_rclpys_values(msg: ProximityScan) -> None:
    raw = serialize_message(msg)
    fields = read_scan(raw)
    assert fields is not None
    robot, step, sec, nanosec, proximity = fields
    back = deserialize_message(raw, ProximityScan)
    assert (robot, step, sec, nanosec) == (back.robot, back.step, back.header.stamp.sec,
                                           back.header.stamp.nanosec)
    assert np.array(proximity, dtype=np.float64).tobytes() == \
        np.asarray(back.proximity, dtype=np.float64).tobytes()


@st.composite
def raw_scans(draw: st.DrawFn) -> bytes:
    """Bytes on a proximity topic: a serialised ProximityScan (any frame_id), as it is,
    damaged or big-endian, or any bytes."""
    return damage(draw, serialize_message(draw(scans(frame_ids))),
                  ("cut", "padded", "overwritten", "big", "random"))


@settings(max_examples=examples(300))
@given(raw_scans())
def test_read_scan_of_any_bytes_is_rclpys_or_none(raw: bytes) -> None:
    fields = read_scan(raw)  # never raises
    if fields is None:
        return
    back = deserialize_message(raw, ProximityScan)  # what it reads, rclpy reads alike
    robot, step, sec, nanosec, proximity = fields
    assert (robot, step, sec, nanosec) == (back.robot, back.step, back.header.stamp.sec,
                                           back.header.stamp.nanosec)
    assert np.array(proximity, dtype=np.float32).tobytes() == back.proximity.tobytes()


@st.composite
def raw_commands(draw: st.DrawFn) -> bytes:
    """Bytes on a wheels topic: a serialised WheelSpeeds (any values and frame_id), as it
    is, damaged or big-endian, or any bytes."""
    msg = WheelSpeeds(robot=draw(st.integers(0, U32)), step=draw(st.integers(0, U64)),
                      left=draw(float32s), right=draw(float32s),
                      evaluation=draw(st.integers(0, U64)))
    msg.header.frame_id = draw(frame_ids)
    msg.header.stamp.sec, msg.header.stamp.nanosec = draw(stamps)
    return damage(draw, serialize_message(msg),
                  ("cut", "padded", "overwritten", "big", "random"))


@settings(max_examples=examples(300))
@given(raw_commands())
def test_read_wheels_of_any_bytes_is_rclpys_or_none(raw: bytes) -> None:
    fields = read_wheels(raw)  # never raises
    if fields is None:
        return
    back = deserialize_message(raw, WheelSpeeds)
    robot, step, left, right, evaluation = fields
    assert (robot, step, evaluation) == (back.robot, back.step, back.evaluation)
    assert np.array([left, right]).tobytes() == np.array([back.left, back.right]).tobytes()
