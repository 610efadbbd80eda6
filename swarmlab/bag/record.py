"""What a record misses: messages that do not decode, and steps the record lacks.

Two views of the same questions, with the same rules:

- the recorder's, written at its close (and at every flush that has news) into
  `BAG/recording.json`: the steps it wrote per paced topic, the gaps it saw, and the
  messages it did not write because they do not decode as their topic's declared type
  (counted per topic; the first few per topic kept in `BAG/undecodable.jsonl`).
  `recording_report(bag_dir)` reads it for the run's result.json ("record").
- the bag's own, from its file (`check_record`): the messages that do not decode (a bag
  recorded by an older lab version may hold some) and the gaps in the step sequence of
  each robot's scans and of /clock. `bag info` and `bag verify` tell both.

Decoding: a payload decodes when rosbags' CDR deserialiser (what every bag tool reads with)
takes it as the declared type, to its last byte (the recorder also asks rclpy). The per-step
types (scans, commands, /clock, /world/poses, /world/applied) are checked first by their
layout (`swarm_ros.cdr` for scans and commands: microseconds instead of tens); only a payload
that is not in that plain form goes to the deserialiser.

Gaps: a robot's scans start at step 0 (the recorder subscribes to them before the world
steps, and their publishers keep a history), so a first scan after step 0 is a gap; /clock is
volatile, so only gaps after its first message count. A step already seen (the world repeats
step 0 until every agent has answered it) is no gap. The step of a /clock message is its
stamp over the run's control period. Steps missing at the very end of a run are not seen by
either view (nothing comes after them).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from swarm_ros.cdr import read_scan, read_wheels

__all__ = ["CLOCK", "POSES", "PROXIMITY", "RECORDING_FILE", "UNDECODABLE_FILE", "WHEELS",
           "Gap", "RecordCheck", "StepTracker", "check_payload", "check_record",
           "clock_step", "gap_summary", "kept_apart_line", "missing_steps", "record_warning",
           "recording_report", "undecodable_summary"]

PROXIMITY = "swarm_msgs/msg/ProximityScan"
WHEELS = "swarm_msgs/msg/WheelSpeeds"
CLOCK = "rosgraph_msgs/msg/Clock"
POSES = "geometry_msgs/msg/PoseArray"
APPLIED = "swarm_msgs/msg/AppliedCommands"
RECORDING_FILE = "recording.json"
UNDECODABLE_FILE = "undecodable.jsonl"
_LITTLE = b"\x00\x01\x00\x00"  # CDR little endian, no options: what our nodes write
_POSE_BYTES = 7 * 8  # Point (3 x f64) and Quaternion (4 x f64)


def _plain_frame(data: bytes) -> int:
    """The length (NUL included) of the plain ASCII frame_id of a header-first message in
    little-endian CDR, 0 if it is not that."""
    if len(data) < 20 or data[:4] != _LITTLE:
        return 0
    length = int.from_bytes(data[12:16], "little")
    if length == 0 or 16 + length > len(data):
        return 0
    frame = data[16:15 + length]
    if data[15 + length] != 0 or not frame.isascii() or 0 in frame:
        return 0
    return length


def _plain_applied(data: bytes) -> bool:
    """An AppliedCommands in plain little-endian CDR of exactly its size: header, step, and
    its four sequences (float32, float32, uint64, uint8), each walked to its end."""
    length = _plain_frame(data)
    if not length:
        return False
    n = len(data) - 4  # offsets in the payload, after the encapsulation
    pos = ((12 + length + 7) & ~7) + 8  # past the step (uint64)
    for size in (4, 4, 8, 1):
        pos = (pos + 3) & ~3
        if pos + 4 > n:
            return False
        count = int.from_bytes(data[4 + pos:8 + pos], "little")
        pos += 4
        if count and size > 4:
            pos = (pos + size - 1) & ~(size - 1)
        pos += count * size
        if pos > n:
            return False
    return pos == n


def _plain_pose_array(data: bytes) -> bool:
    """A PoseArray in plain little-endian CDR of exactly its size: an ASCII frame_id, then
    at least one pose."""
    length = _plain_frame(data)
    if not length:
        return False
    at_count = (12 + length + 3) & ~3  # offsets in the payload, after the encapsulation
    if 4 + at_count + 4 > len(data):
        return False
    count = int.from_bytes(data[4 + at_count:8 + at_count], "little")
    at_poses = (at_count + 4 + 7) & ~7
    return count > 0 and len(data) == 4 + at_poses + count * _POSE_BYTES


def check_payload(msgtype: str, data: bytes,
                  decode: Callable[[str, bytes], Any]) -> tuple[bool, int]:
    """(whether `data` decodes as `msgtype`, its step: scans and commands; else -1).

    The plain per-step layouts are accepted at once; anything else is given to
    `decode(msgtype, data)`, which raises if it does not decode."""
    if msgtype == PROXIMITY:
        scan = read_scan(data)
        if scan is not None:
            return True, scan[1]
    elif msgtype == WHEELS:
        wheels = read_wheels(data)
        if wheels is not None:
            return True, wheels[1]
    elif msgtype == CLOCK:
        if len(data) == 12 and data[:4] == _LITTLE:
            return True, -1
    elif msgtype == POSES and _plain_pose_array(data):
        return True, -1
    elif msgtype == APPLIED and _plain_applied(data):
        return True, -1
    try:
        message = decode(msgtype, data)
    except Exception:  # whatever a deserialiser raises for bytes that are not the type
        return False, -1
    if msgtype in (PROXIMITY, WHEELS):
        return True, int(message.step)
    return True, -1


@dataclass(frozen=True)
class Gap:
    """Steps `first`..`last` (inclusive) missing from a topic, between the messages stamped
    `after_ns` (None: the topic's start) and `before_ns`."""

    topic: str
    first: int
    last: int
    after_ns: int | None
    before_ns: int

    @property
    def steps(self) -> int:
        return self.last - self.first + 1

    def as_dict(self) -> dict[str, Any]:
        return {"topic": self.topic, "first_step": self.first, "last_step": self.last,
                "steps": self.steps,
                "after_s": None if self.after_ns is None else self.after_ns * 1e-9,
                "before_s": self.before_ns * 1e-9}


class StepTracker:
    """The step sequence of one topic, message by message, and the gaps in it."""

    def __init__(self, topic: str, from_zero: bool) -> None:
        self.topic = topic
        self.last: int | None = -1 if from_zero else None  # the latest step seen
        self.last_ns: int | None = None
        self.gaps: list[Gap] = []
        self.messages = 0

    def see(self, step: int, stamp_ns: int) -> Gap | None:
        """Take the message of `step` stamped `stamp_ns`; the gap it ends, if any."""
        self.messages += 1
        gap = None
        if self.last is None:
            self.last, self.last_ns = step, stamp_ns
            return None
        if step > self.last + 1:
            gap = Gap(self.topic, self.last + 1, step - 1, self.last_ns, stamp_ns)
            self.gaps.append(gap)
        if step > self.last:
            self.last, self.last_ns = step, stamp_ns
        return gap

    @property
    def missing(self) -> int:
        return sum(g.steps for g in self.gaps)

    def as_dict(self) -> dict[str, Any]:
        return {"messages": self.messages, "last_step": self.last, "missing_steps":
                self.missing, "gaps": len(self.gaps)}


def _windows(gaps: list[Gap]) -> list[tuple[int, int, int | None, int]]:
    """The gaps of every topic merged by steps: (first, last, after_ns, before_ns)."""
    merged: list[list[Any]] = []
    for g in sorted(gaps, key=lambda g: (g.first, g.last)):
        if merged and g.first <= merged[-1][1] + 1:
            m = merged[-1]
            if g.last > m[1]:
                m[1], m[3] = g.last, g.before_ns
        else:
            merged.append([g.first, g.last, g.after_ns, g.before_ns])
    return [(int(a), int(b), c, int(d)) for a, b, c, d in merged]


def missing_steps(gaps: list[Gap]) -> int:
    """Steps missing on at least one topic (every robot misses the same steps: counted once)."""
    return sum(b - a + 1 for a, b, _, _ in _windows(gaps))


def _seconds(ns: int | None) -> str:
    return "the start" if ns is None else f"{ns * 1e-9:.3f} s"


def gap_summary(gaps: list[Gap], most: int = 3) -> str:
    """'N steps missing (steps a-b, between t = x and y; ...) on topics' ('' if none)."""
    if not gaps:
        return ""
    windows = _windows(gaps)
    steps = missing_steps(gaps)
    parts = [f"steps {a}-{b} after {_seconds(after)}, before {_seconds(before)}"
             for a, b, after, before in windows[:most]]
    if len(windows) > most:
        parts.append(f"{len(windows) - most} more")
    topics = sorted({g.topic for g in gaps})
    return (f"{steps} step{'s' * (steps != 1)} missing in {len(windows)} "
            f"gap{'s' * (len(windows) != 1)} ({'; '.join(parts)}) on {', '.join(topics)}")


def undecodable_summary(counts: dict[str, int]) -> str:
    """'N messages that do not decode (topic n, ...)' ('' if none)."""
    total = sum(counts.values())
    if not total:
        return ""
    per = ", ".join(f"{t} {n}" for t, n in sorted(counts.items()) if n)
    return f"{total} message{'s' * (total != 1)} that do{'es' * (total == 1)} not decode " \
           f"as their topic's type ({per})"


@dataclass
class RecordCheck:
    """What `check_record` found in a bag's file."""

    undecodable: dict[str, int] = field(default_factory=dict)
    gaps: list[Gap] = field(default_factory=list)
    paced: list[str] = field(default_factory=list)  # the topics whose steps were checked
    messages: int = 0
    # topic -> (its type, messages) for types the bag does not define and that are not
    # standard ones (a bag the lab did not record, without definitions): not decoded
    undefined: dict[str, tuple[str, int]] = field(default_factory=dict)

    @property
    def complete(self) -> bool:
        return not self.undecodable and not self.gaps

    def lines(self) -> list[str]:
        lines = []
        if self.gaps:
            lines.append("the record is incomplete: " + gap_summary(self.gaps))
        if self.undecodable:
            lines.append("the bag holds " + undecodable_summary(self.undecodable)
                         + "; the readers skip them")
        if self.undefined:
            total = sum(n for _, n in self.undefined.values())
            per = ", ".join(f"{topic} {msgtype} {n}"
                            for topic, (msgtype, n) in sorted(self.undefined.items()))
            lines.append(f"{total} message{'s' * (total != 1)} of types the bag does not "
                         f"define, nor ROS's standard ones ({per}): not decoded")
        return lines


def clock_step(stamp_ns: int, period_ns: int) -> int:
    return (stamp_ns + period_ns // 2) // period_ns


def check_record(bag: Any) -> RecordCheck:
    """Read every message of `bag` (a `swarmlab.bag.reader.Bag`) once: which do not decode,
    and the gaps in the steps of each robot's scans and of /clock."""
    store = bag.reader.typestore
    decode = store.deserialize_cdr if bag.reader.is2 else store.deserialize_ros1  # ROS 1 bags

    def deserialize(msgtype: str, data: bytes) -> Any:
        return decode(data, msgtype)

    period_ns = max(1, round(bag.control_period * 1e9))
    out = RecordCheck()
    topics = [t.name for t in bag.topics()]
    trackers: dict[str, StepTracker] = {}
    for t in bag.topics():
        if t.msgtype == PROXIMITY or (t.msgtype == CLOCK and t.name == "/clock"):
            trackers[t.name] = StepTracker(t.name, from_zero=t.msgtype == PROXIMITY)
    out.paced = sorted(trackers)
    known = store.fielddefs
    for topic, msgtype, stamp, data in bag.raw(topics=topics):
        out.messages += 1
        if msgtype not in known:
            out.undefined[topic] = (msgtype, out.undefined.get(topic, ("", 0))[1] + 1)
            continue
        ok, step = check_payload(msgtype, data, deserialize)
        if not ok:
            out.undecodable[topic] = out.undecodable.get(topic, 0) + 1
            continue
        tracker = trackers.get(topic)
        if tracker is not None:
            tracker.see(step if msgtype == PROXIMITY else clock_step(stamp, period_ns), stamp)
    out.gaps = [g for tr in trackers.values() for g in tr.gaps]
    return out


def recording_report(bag_dir: Path | str,
                     received: dict[str, int] | None = None) -> dict[str, Any]:
    """What the record of a run misses, from its recorder's `recording.json` (for the run's
    result.json): {"complete": bool, "missing_steps", "gaps", "undecodable", ...}; with
    "complete": None and "why" when the recorder left none (killed, an older lab version).
    `received`: the messages the run's monitor took per topic (its Evaluations); a topic
    with fewer in the bag is named in "missing_messages" ({topic: how many fewer}), and the
    record is incomplete (a recorder that discovered an agent after it had gone). Never
    raises."""
    path = Path(bag_dir) / RECORDING_FILE
    try:
        recording = json.loads(path.read_text())
    except FileNotFoundError:
        return {"complete": None, "why": f"no {path} (the recorder did not close the bag, "
                f"or an older lab version recorded it)"}
    except (OSError, ValueError) as exc:
        return {"complete": None, "why": f"cannot read {path}: {' '.join(str(exc).split())}"}
    if not isinstance(recording, dict):
        return {"complete": None, "why": f"{path}: not a mapping"}
    gaps = recording.get("gaps") or []
    undecodable = recording.get("undecodable") or {}
    missing = recording.get("missing_steps", 0)
    written = recording.get("topics")
    have = {t: int(n) for t, n in written.items()} if isinstance(written, dict) else None
    short = {topic: n - have.get(topic, 0) for topic, n in (received or {}).items()
             if n > have.get(topic, 0)} if have is not None else {}
    return {"complete": not gaps and not short and bool(recording.get("closed")),
            "closed": bool(recording.get("closed")), "missing_steps": missing,
            "gaps": gaps, "missing_messages": short, "undecodable": undecodable,
            "undecodable_kept": recording.get("undecodable_kept"), "file": str(path)}


def record_warning(report: dict[str, Any]) -> str:
    """One line on what a run's record (`recording_report`) misses; "" if it is complete."""
    if report.get("complete") is not False:
        return ""
    if not report.get("closed"):
        return "warning: the recorder did not close the bag (./swarm bag repair recovers it)"
    said = []
    if report.get("missing_steps"):
        said.append(f"{report['missing_steps']} steps never reached the recorder")
    short = report.get("missing_messages") or {}
    if short:
        said.append("the bag has fewer messages than the run received on " + ", ".join(
            f"{topic} ({n} fewer)" for topic, n in sorted(short.items())))
    return "warning: the bag is incomplete: " + "; ".join(said or ["see " + report["file"]])


def kept_apart_line(bag_dir: Path | str) -> str:
    """One line on what the bag's recorder did not write because it does not decode, from
    its recording.json ('' if nothing, or no recording.json)."""
    report = recording_report(bag_dir)
    counts = report.get("undecodable") or {}
    if not isinstance(counts, dict) or not counts:
        return ""
    text = undecodable_summary({str(k): int(v) for k, v in counts.items()})
    kept = report.get("undecodable_kept")
    return (f"the recorder did not write {text}" +
            (f"; the first of each topic are in {Path(bag_dir) / str(kept)}" if kept else ""))
