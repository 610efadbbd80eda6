"""`./swarm bag export --csv DIR`: one CSV per kind of topic, every robot in one file.

Columns start with `time_s` (the message's simulated time, exact to the ns); float32 fields
are written with 9 significant digits and float64 ones in full, so both round-trip exactly.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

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


def export_csv(bag: Bag, out_dir: Path | str) -> dict[Path, int]:
    """Write the CSVs of every topic kind the bag has into `out_dir`: {file: rows}."""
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
