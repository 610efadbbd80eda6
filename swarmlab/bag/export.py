"""`./swarm bag export --csv DIR`: one CSV per kind of topic, every robot in one file.

Columns start with `time_s` (the message's simulated time, exact to the ns); float32 fields
are written with 9 significant digits and float64 ones in full, so both round-trip exactly.

A bag the lab did not record (`Bag.lab` false) is exported topic by topic instead: one CSV
per topic (`/robot/imu` -> `robot.imu.csv`), one row per message, `time_s` (its log time)
then every field of its type flattened by name (`header.stamp.sec`, `pose.position.x`);
a fixed-size array of numbers gets a column per element (`orientation_covariance.0` ...),
a sequence one cell (JSON; bytes as hex). A bag with nothing to export (no messages, or
only of types it does not define) is a `NothingToDoError`, and no folder is made.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.interfaces import Nodetype

from swarmlab.bag.errors import NothingToDoError
from swarmlab.bag.reader import RUN_INFO, Bag, stamp_ns

__all__ = ["TABLES", "export_csv"]

Rows = Callable[[int, Any], Iterable[list[Any]]]


def _t(ns: int) -> str:
    """Nanoseconds as exact decimal seconds."""
    return f"{ns // 1_000_000_000}.{ns % 1_000_000_000:09d}"


def _f32(v: float) -> str:
    return f"{float(v):.9g}"


def _weights(position: Any) -> list[Any]:
    return [repr(float(w)) for w in position] + [""] * (20 - len(position))


_W = [f"w{k}" for k in range(20)]


def _scan(t: int, m: Any) -> Iterable[list[Any]]:
    yield [_t(t), m.robot, m.step, *(_f32(p) for p in m.proximity)]


def _wheels(t: int, m: Any) -> Iterable[list[Any]]:
    yield [_t(t), m.robot, m.step, _f32(m.left), _f32(m.right), m.evaluation]


def _evaluation(t: int, m: Any) -> Iterable[list[Any]]:
    yield [_t(t), m.robot, m.algorithm, m.kind, m.evaluation, m.iteration, m.particle,
           repr(m.fitness), repr(m.f_v), repr(m.f_i), m.steps,
           *(_evaluation_steps(m) if hasattr(m, "first_step") else ("", "")),
           _t(stamp_ns(m.start)), _t(stamp_ns(m.end)), *_weights(m.position)]


def _evaluation_steps(m: Any) -> tuple[int, int]:
    return int(m.first_step), int(m.last_step)  # empty in bags of older lab versions


def _best(t: int, m: Any) -> Iterable[list[Any]]:
    yield [_t(t), m.particle, m.iteration, repr(m.fitness), m.evaluations,
           *_weights(m.position)]


def _poses(t: int, m: Any) -> Iterable[list[Any]]:
    for r, p in enumerate(m.poses):
        heading = 2.0 * math.atan2(p.orientation.z, p.orientation.w)
        yield [_t(t), r, repr(p.position.x), repr(p.position.y), repr(heading)]


def _run_info(t: int, m: Any) -> Iterable[list[Any]]:
    yield [m.run_id, m.seed, m.algorithm, m.robots, m.git_commit, m.config_yaml,
           m.versions_yaml]


# file name -> (message type, header, rows of one message)
TABLES: dict[str, tuple[str, list[str], Rows]] = {
    "run_info.csv": (RUN_INFO, ["run_id", "seed", "algorithm", "robots", "git_commit",
                                "config_yaml", "versions_yaml"], _run_info),
    "evaluations.csv": ("swarm_msgs/msg/Evaluation",
                        ["time_s", "robot", "algorithm", "kind", "evaluation", "iteration",
                         "particle", "fitness", "f_v", "f_i", "steps", "first_step", "last_step",
                         "start_s", "end_s", *_W],
                        _evaluation),
    "particle_bests.csv": ("swarm_msgs/msg/ParticleBest",
                           ["time_s", "particle", "iteration", "fitness", "evaluations", *_W],
                           _best),
    "proximity.csv": ("swarm_msgs/msg/ProximityScan",
                      ["time_s", "robot", "step", *(f"ds{k}" for k in range(9))], _scan),
    "wheels.csv": ("swarm_msgs/msg/WheelSpeeds",
                   ["time_s", "robot", "step", "left", "right", "evaluation"], _wheels),
    "poses.csv": ("geometry_msgs/msg/PoseArray", ["time_s", "robot", "x", "y", "heading"],
                  _poses),
}
_STATUS = "diagnostic_msgs/msg/DiagnosticStatus"


def _export_status(bag: Bag, path: Path) -> int:
    rows = [(t, {kv.key: kv.value for kv in m.values})
            for _, t, m in bag.messages(msgtypes=[_STATUS])]
    keys: list[str] = []
    for _, values in rows:
        keys += [k for k in values if k not in keys]
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["time_s", *keys])
        for t, values in rows:
            w.writerow([_t(t), *(values.get(k, "") for k in keys)])
    return len(rows)


def export_csv(bag: Bag, out_dir: Path | str, notes: list[str] | None = None
               ) -> dict[Path, int]:
    """Write the CSVs of every topic kind the bag has into `out_dir`: {file: rows}. A bag the
    lab did not record: one CSV per topic (the module docstring); what it cannot export goes
    into `notes`, one line each. NothingToDoError if there is nothing to export."""
    if not bag.lab:
        return export_topics(bag, Path(out_dir), notes if notes is not None else [])
    if not any(bag.has(msgtype) for msgtype, _, _ in TABLES.values()) and not bag.has(_STATUS):
        raise NothingToDoError(f"{bag.path}: nothing to export: it holds no message of the "
                               f"lab's tables ({', '.join(TABLES)}, status.csv)")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written: dict[Path, int] = {}
    for name, (msgtype, header, rows_of) in TABLES.items():
        if not bag.has(msgtype):
            continue
        n = 0
        with (out / name).open("w", newline="") as f:
            w = csv.writer(f)
            w.writerow(header)
            for _, t, m in bag.messages(msgtypes=[msgtype]):
                for row in rows_of(t, m):
                    w.writerow(row)
                    n += 1
        written[out / name] = n
    if bag.has(_STATUS):
        written[out / "status.csv"] = _export_status(bag, out / "status.csv")
    return written


# A generic export of any message type: columns from the type's definition.
Cell = Callable[[Any], Any]
_FLOAT32 = {"float32"}
_FLOATS = {"float32", "float64"}
_BYTES = {"uint8", "byte", "char", "int8"}
_EXPAND = 64  # fixed-size arrays of numbers up to this length get one column per element


def _base(kind: str) -> Cell:
    if kind in _FLOAT32:
        return _f32
    if kind in _FLOATS:
        return lambda v: repr(float(v))
    if kind == "bool":
        return lambda v: "true" if v else "false"
    if kind in ("string", "wstring"):
        return str
    return int


def _plain(value: Any, store: Any) -> Any:
    """A message, array or value as JSON-ready data (for one cell)."""
    if isinstance(value, np.ndarray):
        if value.dtype == np.uint8 or value.dtype == np.int8:
            return value.tobytes().hex()
        return value.tolist()
    if isinstance(value, (list, tuple)):
        return [_plain(v, store) for v in value]
    msgtype = getattr(value, "__msgtype__", None)
    if msgtype is not None and msgtype in store.fielddefs:
        return {name: _plain(getattr(value, name), store)
                for name, _ in store.fielddefs[msgtype][1]}
    if isinstance(value, np.generic):
        return value.item()
    return value


def _field(name: str, then: Cell) -> Cell:
    return lambda m: then(getattr(m, name))


def _element(k: int, then: Cell) -> Cell:
    return lambda v: then(v[k])


def _json(store: Any) -> Cell:
    return lambda v: json.dumps(_plain(v, store), separators=(",", ":"))


def _columns(store: Any, msgtype: str, prefix: str = "", depth: int = 0
             ) -> list[tuple[str, Cell]]:
    """(column name, value of a message -> cell) for every field of `msgtype`, flattened."""
    out: list[tuple[str, Cell]] = []
    for name, (node, detail) in store.fielddefs[msgtype][1]:
        column = f"{prefix}{name}"
        if node == Nodetype.BASE:
            out.append((column, _field(name, _base(detail[0]))))
        elif node == Nodetype.NAME and depth < 16:
            out += [(sub, _field(name, inner))
                    for sub, inner in _columns(store, detail, f"{column}.", depth + 1)]
        elif node == Nodetype.ARRAY and detail[0][0] == Nodetype.BASE and \
                detail[0][1][0] not in ("string", "wstring") and detail[1] <= _EXPAND:
            cell = _base(detail[0][1][0])
            out += [(f"{column}.{k}", _field(name, _element(k, cell)))
                    for k in range(detail[1])]
        else:  # a sequence, a long array, an array of messages or strings: one cell
            out.append((column, _field(name, _json(store))))
    return out


def _file_name(topic: str, taken: set[str]) -> str:
    stem = topic.strip("/").replace("/", ".") or "root"
    name, n = f"{stem}.csv", 2
    while name in taken:
        name, n = f"{stem}-{n}.csv", n + 1
    taken.add(name)
    return name


def export_topics(bag: Bag, out: Path, notes: list[str]) -> dict[Path, int]:
    """One CSV per topic of a bag the lab did not record (the module docstring)."""
    store = bag.reader.typestore
    topics: dict[tuple[str, str], int] = {}
    for summary in bag.topics():
        key = (summary.name, summary.msgtype)
        topics[key] = topics.get(key, 0) + summary.count
    plan = []
    for (topic, msgtype), count in topics.items():
        if not count:
            continue
        if msgtype not in store.fielddefs:
            notes.append(f"{topic}: the bag does not define its type {msgtype}, and it is "
                         f"not a standard ROS type")
            continue
        plan.append((topic, msgtype))
    if not plan:
        held = ", ".join(f"{topic} {n}" for (topic, _), n in topics.items())
        why = (f"its messages are of types it does not define ({held})" if any(
            topics.values()) else f"it holds no messages (topics: {held})" if topics
            else "it holds no topics and no messages")
        raise NothingToDoError(f"{bag.path}: nothing to export: {why}")
    out.mkdir(parents=True, exist_ok=True)
    written: dict[Path, int] = {}
    taken: set[str] = set()
    for topic, msgtype in plan:
        columns = _columns(store, msgtype)
        path = out / _file_name(topic, taken)
        n = 0
        with path.open("w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["time_s", *(name for name, _ in columns)])
            for _, t, m in bag.messages(topics=[topic]):
                if getattr(m, "__msgtype__", msgtype) != msgtype:
                    continue  # the same topic with another type: its own file
                w.writerow([_t(t), *(cell(m) for _, cell in columns)])
                n += 1
        written[path] = n
    return written
