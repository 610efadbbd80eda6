"""The lockstep messages' wire form (CDR, little endian), read and written with `struct`.

Every control step the world sends each robot a `ProximityScan` and gets a `WheelSpeeds`
back. rclpy turns a message into a Python object and back at ~10-50 us a message here
(the object's construction, field by field); the same bytes are read or written with
`struct` in about a microsecond. All four directions are here: the world writes scans
(`ScanWriter`), an agent reads them (`read_scan`) and writes its commands
(`WheelSpeedsWriter`), the world reads those (`read_wheels`).

The bytes are the ones rclpy's own serialisation gives for the same values, but for the
alignment padding after a frame_id, which rclpy leaves as its buffer held and these zero
(tests/fuzz/test_cdr.py compares both): every reader, the recorder and a bag see the same
messages as before. Only the plain case is handled here: a reader gets None for anything else
(big-endian CDR, a frame_id that is not plain ASCII, a size that is not the message's) and
the writer for values rclpy would check or convert (a speed outside [-1, 1] or not a float):
the caller then goes through rclpy, which decides as it always did.

Layout after the 4-byte encapsulation (offsets below are from the payload's start; each field
naturally aligned): stamp sec i32, nanosec u32; frame_id u32 length (its NUL included) and
chars; robot u32; then ProximityScan: step u64, proximity 9 x f32; WheelSpeeds: step u64,
left f32, right f32, evaluation u64.
"""

from __future__ import annotations

import struct

import numpy as np

__all__ = ["ScanWriter", "WheelSpeedsWriter", "read_scan", "read_wheels"]

_LITTLE = b"\x00\x01\x00\x00"  # CDR little endian, no options
_U32 = struct.Struct("<I")
_STAMP = struct.Struct("<iI")
_SCAN_TAIL = struct.Struct("<Q9f")  # step, proximity: contiguous (the step is 8-aligned)
_COMMAND_TAIL = struct.Struct("<QffQ")  # step, left, right, evaluation: contiguous
_F32_LE = np.dtype("<f4")
_U64_END = 1 << 64


def _align(offset: int, n: int) -> int:
    return (offset + n - 1) & ~(n - 1)


def _offsets(frame_length: int) -> tuple[int, int]:
    """(robot, step): their offsets in the payload after a frame_id of `frame_length`
    bytes (its NUL included); the same in both messages."""
    robot = _align(12 + frame_length, 4)
    return robot, _align(robot + 4, 8)


def _head_format(frame: bytes) -> str:
    """`struct` format of encapsulation, stamp, frame_id and robot, padded up to the step."""
    at_robot, at_step = _offsets(len(frame))
    return (f"<4siII{len(frame)}s{at_robot - 12 - len(frame)}x"
            f"I{at_step - at_robot - 4}x")


def _frame_bytes(frame_id: str) -> bytes:
    frame = frame_id.encode("ascii")
    if 0 in frame:
        raise ValueError(f"frame_id {frame_id!r}: a NUL inside")
    return frame + b"\x00"


def _plain_frame(raw: bytes) -> int | None:
    """The length (NUL included) of the frame_id of `raw`, a message in little-endian CDR,
    if that frame_id is plain ASCII, NUL-terminated and without a NUL inside; else None."""
    if len(raw) < 16 or raw[0] != 0 or raw[1] != 1:
        return None
    (length,) = _U32.unpack_from(raw, 12)
    if length == 0 or 16 + length > len(raw):
        return None
    frame = raw[16:15 + length]
    if raw[15 + length] != 0 or not frame.isascii() or 0 in frame:
        return None
    return length


def read_scan(raw: bytes) -> tuple[int, int, int, int, tuple[float, ...]] | None:
    """(robot, step, sec, nanosec, the nine proximities) of a ProximityScan in plain
    little-endian CDR of exactly its size (see the module's doc); None for anything else.

    The proximities are the float32 values widened to Python floats (exactly), the values
    of rclpy's float32 array.
    """
    length = _plain_frame(raw)
    if length is None:
        return None
    at_robot, at_step = _offsets(length)
    if len(raw) != 4 + at_step + _SCAN_TAIL.size:
        return None
    sec, nanosec = _STAMP.unpack_from(raw, 4)
    (robot,) = _U32.unpack_from(raw, 4 + at_robot)
    tail = _SCAN_TAIL.unpack_from(raw, 4 + at_step)
    return robot, tail[0], sec, nanosec, tail[1:]


def read_wheels(raw: bytes) -> tuple[int, int, float, float, int] | None:
    """(robot, step, left, right, evaluation) of a WheelSpeeds in plain little-endian CDR of
    exactly its size; None for anything else (the caller then decodes with rclpy).

    The speeds are the float32 values widened to Python floats (exactly), as rclpy gives.
    """
    length = _plain_frame(raw)
    if length is None:
        return None
    at_robot, at_step = _offsets(length)
    if len(raw) != 4 + at_step + _COMMAND_TAIL.size:
        return None
    (robot,) = _U32.unpack_from(raw, 4 + at_robot)
    step, left, right, evaluation = _COMMAND_TAIL.unpack_from(raw, 4 + at_step)
    return robot, step, left, right, evaluation


class ScanWriter:
    """The CDR bytes of one robot's ProximityScans (robot and frame_id fixed)."""

    def __init__(self, robot: int, frame_id: str) -> None:
        frame = _frame_bytes(frame_id)
        self._struct = struct.Struct(_head_format(frame) + "Q36s")
        self._head = (_LITTLE, len(frame), frame, robot)

    def pack(self, sec: int, nanosec: int, step: int, proximity: np.ndarray) -> bytes:
        """The scan of `step`, stamped (sec, nanosec), carrying `proximity` (nine values,
        as float32)."""
        values = np.ascontiguousarray(proximity, dtype=_F32_LE)
        if values.size != 9:
            raise ValueError(f"a ProximityScan carries 9 proximities, not {values.size}")
        encapsulation, length, frame, robot = self._head
        return self._struct.pack(encapsulation, sec, nanosec, length, frame, robot, step,
                                 values.tobytes())


class WheelSpeedsWriter:
    """The CDR bytes of one robot's WheelSpeeds (robot and frame_id fixed)."""

    def __init__(self, robot: int, frame_id: str) -> None:
        frame = _frame_bytes(frame_id)
        self._struct = struct.Struct(_head_format(frame) + "QffQ")
        self._head = (_LITTLE, len(frame), frame, robot)

    def pack(self, sec: int, nanosec: int, step: object, left: object, right: object,
             evaluation: object) -> bytes | None:
        """The command, or None when a value is not the plain case: speeds Python floats
        in [-1, 1] (NaN is not), step and evaluation ints in [0, 2**64); rclpy then
        converts (and checks) them as it always did."""
        if not (isinstance(left, float) and isinstance(right, float)
                and -1.0 <= left <= 1.0 and -1.0 <= right <= 1.0
                and type(step) is int and 0 <= step < _U64_END
                and type(evaluation) is int and 0 <= evaluation < _U64_END):
            return None
        encapsulation, length, frame, robot = self._head
        return self._struct.pack(encapsulation, sec, nanosec, length, frame, robot, step,
                                 left, right, evaluation)
