"""`./swarm bag info`: what a bag holds and what run it is.

Any bag rosbags reads gets the generic facts (format, topics, types, counts, duration, time
range); the lab's own (the run, evaluations, final performance, the record's steps) only
where the bag has them, and a bag the lab did not record is said to be none of its runs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from datetime import datetime, timezone
from typing import Any

import numpy as np

from robot_agent.core.learner import learner
from swarm_common.config import ConfigError
from swarmlab.bag.reader import Bag
from swarmlab.bag.series import load_evaluations, skipped_ids
from swarmlab.bag.verify import Integrity

__all__ = ["BagSummary", "final_performance", "format_summary", "summarise", "summarise_scan"]


def final_performance(bag: Bag, evaluations: list[Any], algorithm: str,
                      robots: int) -> dict[str, Any] | None:
    """Mean/std/n of the final performance from Evaluation records, computed as the learner
    defines it (`LearnerSpec.final`; None if not there yet or the learner is not installed).

    The planned number of evaluations per robot comes from the run's result.json, else from
    what the bag holds; `what` says "partial" when fewer than planned are in.
    """
    try:
        spec = learner(algorithm)
        settings = bag.learner_settings(spec)
    except ConfigError:
        return None
    per_robot: list[list[Any]] = [[] for _ in range(max(robots, 1))]
    for e in evaluations:
        if 0 <= e.robot < len(per_robot):
            per_robot[e.robot].append(e)
    planned = (bag.result or {}).get("evaluations_expected")
    if not (isinstance(planned, list) and len(planned) == len(per_robot)
            and all(isinstance(n, int) for n in planned)):
        planned = [len(v) for v in per_robot]
    final = spec.scoring.final(per_robot, settings, planned)
    if not final.values:
        return None
    what = final.what + (f"; partial: {len(final.values)} of {final.expected_n}"
                         if final.partial else "")
    return {"mean": float(np.mean(final.values)), "std": float(np.std(final.values)),
            "n": len(final.values), "what": what}


def _has_setting(algorithm: str, key: str) -> bool:
    try:
        return key in learner(algorithm).setting_names()
    except ConfigError:
        return False


@dataclass
class BagSummary:
    path: str
    size_bytes: int
    duration_s: float
    start_s: float
    end_s: float
    messages: int
    topics: list[tuple[str, str, int]]
    run: dict[str, Any] = field(default_factory=dict)
    evaluations: dict[str, int] = field(default_factory=dict)
    final: dict[str, Any] | None = None
    result_final: dict[str, Any] | None = None
    integrity: str = ""  # the verify verdict in one line
    unread: str = ""  # why the bag could not be read as a whole (then: the intact chunks)
    chunks: str = ""  # "K of N chunks" when only the intact chunks were counted
    record: list[str] = field(default_factory=list)  # what the record misses (`bag.record`)
    paced: list[str] = field(default_factory=list)  # the topics whose steps were checked
    kept_apart: str = ""  # what the recorder did not write (recording.json)
    # robot -> evaluation ids it never reported: interrupted (a freeze, a park) and run again
    interrupted: dict[int, list[int]] = field(default_factory=dict)
    storage: str = "MCAP"  # the bag's format: MCAP, sqlite3, ROS 1
    lab: bool = True  # the lab recorded it (it defines the lab's swarm_msgs types)
    decoded: bool = False  # every message was read and decodes as its topic's type


def summarise(bag: Bag) -> BagSummary:
    info = bag.run_info
    run: dict[str, Any] = {}
    if info is not None:
        run = {"run_id": info.run_id, "algorithm": info.algorithm, "robots": int(info.robots),
               "seed": int(info.seed), "git_commit": info.git_commit}
        control = bag.setting("learner", "control", bag.setting("agent", "control", None))
        if control and _has_setting(info.algorithm, "control"):  # old bags: every agent's
            run["control"] = control
    evaluations = load_evaluations(bag)
    kinds: dict[str, int] = {}
    ids: dict[int, list[int]] = {}
    for e in evaluations:
        kinds[e.kind] = kinds.get(e.kind, 0) + 1
        ids.setdefault(e.robot, []).append(e.evaluation)
    interrupted = {r: skipped for r, got in sorted(ids.items()) if (skipped := skipped_ids(got))}
    algorithm = run.get("algorithm") or (evaluations[0].algorithm if evaluations else "")
    result = bag.result
    start = bag.start_ns * 1e-9 if bag.message_count else math.nan
    lab = bag.lab
    topics = [(t.name, t.msgtype, t.count) for t in bag.topics()]
    if not lab:  # e.g. a ROS 1 bag: one topic may have several connections
        merged: dict[tuple[str, str], int] = {}
        for name, msgtype, count in topics:
            merged[name, msgtype] = merged.get((name, msgtype), 0) + count
        topics = [(name, msgtype, count) for (name, msgtype), count in merged.items()]
    return BagSummary(
        str(bag.path), bag.size_bytes, bag.duration_s, start, start + bag.duration_s,
        bag.message_count, topics, run, kinds,
        final_performance(bag, evaluations, algorithm, int(run.get("robots", 0)) or
                          1 + max((e.robot for e in evaluations), default=0))
        if algorithm else None,
        result.get("final") if result else None, interrupted=interrupted,
        storage=bag.storage_name, lab=lab)


def summarise_scan(integrity: Integrity, unread: str) -> BagSummary:
    """What the intact chunks of a bag hold, from `verify_bag` alone (for a bag that cannot
    be read as a whole)."""
    scan = integrity.scan
    assert scan is not None and integrity.file is not None
    intact = [c for c in scan.chunks if c.readable]
    counts: dict[int, int] = {}
    for c in intact:
        for cid, n in (c.counts or {}).items():
            counts[cid] = counts.get(cid, 0) + n
    topics = []
    for cid, d in sorted(scan.channels.items()):
        schema = scan.schemas.get(d.schema)
        topics.append((d.name, schema.name if schema else "?", counts.get(cid, 0)))
    times = [t for c in intact if c.counts for t in (c.start_ns, c.end_ns) if t is not None]
    start, end = (min(times) * 1e-9, max(times) * 1e-9) if times else (math.nan, math.nan)
    return BagSummary(str(integrity.bag_dir), scan.size, end - start, start, end,
                      sum(counts.values()), topics, unread=unread,
                      chunks=f"{len(intact)} of {len(scan.chunks)} chunks")


def _clock(seconds: float) -> str:
    """A log time as UTC date and time (for bags stamped with wall-clock time)."""
    return datetime.fromtimestamp(seconds, timezone.utc).strftime("%Y-%m-%d %H:%M:%S.%f")[:-3]


def _duration_line(s: BagSummary) -> str:
    if not s.messages:
        return "duration:    none: the bag holds no messages"
    if s.lab:
        return (f"duration:    {s.duration_s:.2f} s simulated ({s.start_s:.2f} - {s.end_s:.2f} "
                f"s), {s.messages} messages")
    span = f"{s.start_s:.3f} - {s.end_s:.3f} s"
    if s.start_s > 1e8:  # stamped with wall-clock time (the lab's bags: simulated time)
        span += f", {_clock(s.start_s)} - {_clock(s.end_s)} UTC"
    return f"duration:    {s.duration_s:.2f} s (log time {span}), {s.messages} messages"


def format_summary(s: BagSummary) -> str:
    lines = [f"bag:         {s.path}  ({s.size_bytes / 1e6:.2f} MB, {s.storage})"]
    if s.integrity:
        lines.append(f"integrity:   {s.integrity}")
    if s.unread:
        lines.append(f"readable:    {s.messages} messages in the intact {s.chunks}, t = "
                     f"{s.start_s:.2f} - {s.end_s:.2f} s")
        width = max((len(t[0]) for t in s.topics), default=10)
        lines.append("topics (in the intact chunks):")
        for name, msgtype, count in s.topics:
            lines.append(f"  {name:<{width}}  {msgtype:<38} {count:>9}")
        lines.append(f"not read:    the run, its evaluations and final performance (the bag "
                     f"cannot be read as a whole); ./swarm bag repair {s.path} salvages the "
                     f"intact chunks")
        return "\n".join(lines)
    if s.run:
        r = s.run
        lines.append(f"run:         {r['run_id']}  algorithm {r['algorithm']}"
                     + (f" ({r['control']})" if "control" in r else "")
                     + f", {r['robots']} robots, seed {r['seed']}, commit {r['git_commit']}")
    elif s.lab:
        lines.append("run:         unknown (the bag has no /run/info)")
    else:
        lines.append("run:         not a lab run: no /run/info, none of the lab's swarm_msgs "
                     "types")
    lines.append(_duration_line(s))
    if s.record:
        lines += [f"record:      {line}" for line in s.record]
    elif s.paced:
        lines.append(f"record:      no step missing on {', '.join(s.paced)}; every message "
                     f"decodes")
    elif s.decoded and not s.lab and s.messages:
        lines.append("record:      every message decodes as its topic's type")
    if s.kept_apart:
        lines.append(f"kept apart:  {s.kept_apart}")
    width = max((len(t[0]) for t in s.topics), default=10)
    lines.append("topics:")
    for name, msgtype, count in s.topics:
        lines.append(f"  {name:<{width}}  {msgtype:<38} {count:>9}")
    if s.evaluations:
        kinds = ", ".join(f"{k} {n}" for k, n in sorted(s.evaluations.items()))
        lines.append(f"evaluations: {sum(s.evaluations.values())} ({kinds})")
    if s.interrupted:
        which = "; ".join(f"robot {r}: {', '.join(map(str, ids))}"
                          for r, ids in s.interrupted.items())
        lines.append(f"interrupted: evaluation ids never reported ({which}): cut short by a "
                     f"freeze or a park, not scored, run again under a later id")
    for label, final in (("final:", s.final), ("result.json:", s.result_final)):
        if final and isinstance(final.get("mean"), float) and math.isfinite(final["mean"]):
            lines.append(f"{label:<12} {final['mean']:.3f} +- {final['std']:.3f} "
                         f"(n = {final['n']}, {final['what']})")
    if s.final is None and s.result_final is None and not s.lab:
        lines.append("final:       none: not a lab run (no Evaluation messages)")
    elif s.final is None and s.result_final is None:
        lines.append("final:       not in this bag (the run did not finish?)")
    return "\n".join(lines)
