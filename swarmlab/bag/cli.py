"""`./swarm bag ...`: inspect, plot, export, re-score and repair a run's bag.

    ./swarm bag info PATH                         what the bag holds, which run, final result
    ./swarm bag verify PATH                       every CRC and record: intact, or what is damaged;
                                                  warnings: steps missing, undecodable messages
    ./swarm bag curves PATH [PATH ...] -o curves.png   learning curves (several: mean +- std)
    ./swarm bag trajectories PATH -o traj.png [--start S --end S]   ground-truth paths
    ./swarm bag replay PATH -o run.mp4 [--start S --end S --speed X --fps N]   a video
    ./swarm bag export PATH --csv DIR             one CSV per kind of topic
    ./swarm bag rescore PATH                      recompute every fitness from scans + commands
    ./swarm bag repair PATH [--out DIR]           a valid bag from every intact chunk

PATH is a bag directory, a run folder holding `bag/`, or the bag's .mcap file; info,
verify, export, curves and trajectories also take bags the lab did not write, as far as
rosbags reads them: a rosbag2 directory of sqlite3 databases (or its .db3 file), MCAP from
any writer, a ROS 1 .bag file. Exit codes: 0 done (verify: intact, or as far as the
format allows), 1 a failed check (verify, info: damaged; rescore: a fitness differs;
export, curves, trajectories: nothing in the bag to work on, e.g. not a lab run), 2 an
error, told in one line that names the file.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import types
from typing import Any

from swarm_common.params import OneLineParser
from swarmlab.bag.errors import BagError, NothingToDoError

__all__ = ["add_bag_arguments", "bag_main", "main"]


def add_bag_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the bag subcommands to `parser` (the `bag` subparser of ./swarm)."""
    parser.description = __doc__.split("\n\n")[0] if __doc__ else None
    sub = parser.add_subparsers(dest="bag_command", required=True, metavar="BAG_COMMAND")
    p = sub.add_parser("info", help="duration, topics, run, final performance")
    p.add_argument("path", help="bag directory, run folder, .mcap or .db3 file, or ROS 1 .bag")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")

    p = sub.add_parser("verify", help="check every CRC and record; say what is damaged")
    p.add_argument("path", help="bag directory, run folder, .mcap or .db3 file, or ROS 1 .bag")

    p = sub.add_parser("curves", help="learning curves (paper's Fig. 4/5 and 7-10) as a PNG")
    p.add_argument("paths", nargs="+", metavar="PATH", help="one or more bags")
    p.add_argument("-o", "--output", required=True, help="PNG file to write")
    p.add_argument("--time", choices=["total", "simulated"], default="total",
                   help="x axis: total evaluation time of all robots (PSO, as the paper; "
                        "Q-learning: per robot) or simulated time (default total)")
    p.add_argument("--smooth", type=int, default=1, metavar="N",
                   help="moving average over N points (default 1: none)")
    p.add_argument("--title", help="plot title")

    p = sub.add_parser("trajectories", help="the arena with the robots' ground-truth paths")
    p.add_argument("path")
    p.add_argument("-o", "--output", required=True, help="PNG file to write")
    p.add_argument("--start", type=float, help="window start, simulated s (default: bag start)")
    p.add_argument("--end", type=float, help="window end, simulated s (default: bag end)")

    p = sub.add_parser("replay", help="the arena from above as a video (.mp4 or .gif): "
                       "robots, headings, IR rays, trails, evaluations")
    p.error = types.MethodType(OneLineParser.error, p)  # type: ignore[method-assign]
    p.add_argument("path", help="bag directory, run folder, or .mcap file")
    p.add_argument("-o", "--output", required=True, help="video file to write: .mp4 or .gif")
    p.add_argument("--start", type=float, help="from this simulated time, s (default: the "
                   "first pose)")
    p.add_argument("--end", type=float, help="to this simulated time, s (default: the last "
                   "pose)")
    p.add_argument("--speed", type=float, default=1.0,
                   help="playback factor: simulated s per s of video (default 1: real time)")
    p.add_argument("--fps", type=float, default=25.0, help="frames per second of video "
                   "(default 25; at most 50 for .gif)")
    p.add_argument("--trail", type=float, default=20.0, metavar="S",
                   help="seconds of path drawn behind each robot (default 20: one "
                        "evaluation; 0: none)")

    p = sub.add_parser("export", help="one CSV per kind of topic")
    p.add_argument("path")
    p.add_argument("--csv", required=True, metavar="DIR", help="folder for the CSV files")

    p = sub.add_parser("rescore", help="recompute every evaluation's fitness from the bag")
    p.add_argument("path")
    p.add_argument("--tolerance", type=float, default=1e-9,
                   help="largest accepted |recorded - recomputed| (default 1e-9)")

    p = sub.add_parser("repair", help="a valid bag from every intact chunk of a damaged one")
    p.add_argument("path")
    p.add_argument("--out", metavar="DIR",
                   help="write the recovered bag to DIR (new) and leave the original as it is "
                        "(default: in place, the original kept as <name>.mcap.damaged)")
    p.add_argument("--force", action="store_true", help="rewrite even a readable bag")


def _info(args: argparse.Namespace) -> int:
    from swarmlab.bag.info import format_summary, summarise, summarise_scan
    from swarmlab.bag.reader import open_bag
    from swarmlab.bag.record import check_record, kept_apart_line
    from swarmlab.bag.verify import DAMAGED, UNREADABLE, verify_bag

    integrity = verify_bag(args.path)
    if integrity.verdict == UNREADABLE:
        raise BagError(integrity.why)
    record = None
    try:
        with open_bag(args.path, report_skipped=False) as bag:
            summary = summarise(bag)
            record = check_record(bag)
    except BagError as exc:
        if integrity.verdict != DAMAGED:
            raise
        if integrity.scan is None:  # a damaged sqlite3 or ROS 1 bag: no chunks to count
            return _unread(args, integrity, str(exc))
        summary = summarise_scan(integrity, str(exc))
    summary.integrity = integrity.summary_line()
    if record is not None:
        summary.record = record.lines()
        summary.paced = record.paced
        summary.decoded = not record.undecodable and not record.undefined
        if record.gaps:  # the file is intact, the record is not: no "verified" alone
            summary.integrity += "; but the record is incomplete (steps missing, see record:)"
    if integrity.bag_dir is not None:
        summary.kept_apart = kept_apart_line(integrity.bag_dir)
    if args.json:
        print(json.dumps(dataclasses.asdict(summary), indent=2))
    else:
        print(format_summary(summary))
    return integrity.exit_code


def _unread(args: argparse.Namespace, integrity: Any, why: str) -> int:
    """`bag info` of a damaged bag without chunks to count (sqlite3, ROS 1) that does not
    open: where it is, the verdict, why it cannot be read."""
    from swarmlab.bag.formats import STORAGE_NAMES

    where, verdict = str(integrity.bag_dir), integrity.summary_line()
    if args.json:
        print(json.dumps({"path": where, "storage": STORAGE_NAMES[integrity.storage],
                          "integrity": verdict, "unread": _one_line(why)}, indent=2))
    else:
        print(f"bag:         {where}  ({STORAGE_NAMES[integrity.storage]})\n"
              f"integrity:   {verdict}\n"
              f"not read:    topics, messages, the run (the bag cannot be read: "
              f"{_one_line(why)})")
    return integrity.exit_code


def _verify(args: argparse.Namespace) -> int:
    from swarmlab.bag.verify import UNREADABLE, verify_bag

    integrity = verify_bag(args.path)
    if integrity.verdict == UNREADABLE:
        raise BagError(integrity.report())
    print(integrity.report())
    for line in _record_lines(integrity):
        print(f"warning: {line}")
    return integrity.exit_code


def _record_lines(integrity: Any) -> list[str]:
    """What the record misses (steps, undecodable messages) for a bag whose file reads."""
    from swarmlab.bag.reader import open_bag
    from swarmlab.bag.record import check_record, kept_apart_line
    from swarmlab.bag.verify import DAMAGED

    if integrity.bag_dir is None:
        return []
    lines = []
    if integrity.verdict != DAMAGED:
        try:
            with open_bag(integrity.bag_dir, report_skipped=False) as bag:
                lines += check_record(bag).lines()
        except BagError as exc:
            lines.append(f"the record was not checked: {_one_line(str(exc))}")
    kept = kept_apart_line(integrity.bag_dir)
    return lines + ([kept] if kept else [])


def _curves(args: argparse.Namespace) -> int:
    from swarmlab.bag.curves import plot_curves

    if args.smooth < 1:
        raise BagError(f"--smooth {args.smooth}: expected a window of at least 1")
    curves = plot_curves(args.paths, args.output, args.time, args.smooth, args.title)
    labels = sorted({c.label for c in curves})
    print(f"wrote {args.output}: {len(curves)} run(s) of {', '.join(labels)}")
    return 0


def _trajectories(args: argparse.Namespace) -> int:
    from swarmlab.bag.trajectories import plot_trajectories

    if args.start is not None and args.end is not None and args.end < args.start:
        raise BagError(f"--end {args.end} is before --start {args.start}")
    drawn = plot_trajectories(args.path, args.output, args.start, args.end)
    print(f"wrote {args.output}: {drawn['robots']} robots, {drawn['poses']} poses, "
          f"t = {drawn['start_s']:.1f} - {drawn['end_s']:.1f} s, {drawn['reposes']} re-poses")
    return 0


def _replay(args: argparse.Namespace) -> int:
    from swarmlab.bag.replay import check_options, write_replay

    check_options(args.output, args.start, args.end, args.speed, args.fps, args.trail)
    done = write_replay(args.path, args.output, args.start, args.end, args.speed, args.fps,
                        args.trail)
    print(f"wrote {args.output}: {done['frames']} frames ({done['video_s']:.1f} s of video at "
          f"{done['fps']:g} fps, x{done['speed']:g}), t = {done['start_s']:.1f} - "
          f"{done['end_s']:.1f} s, {done['robots']} robots, in {done['seconds']:.1f} s")
    return 0


def _export(args: argparse.Namespace) -> int:
    from swarmlab.bag.export import export_csv
    from swarmlab.bag.reader import open_bag

    notes: list[str] = []
    with open_bag(args.path) as bag:
        written = export_csv(bag, args.csv, notes)
    for path, rows in written.items():
        print(f"{path}: {rows} rows")
    for note in notes:
        print(f"not exported: {note}", file=sys.stderr)
    return 0


def _rescore(args: argparse.Namespace) -> int:
    from swarmlab.bag.applied import compare_applied
    from swarmlab.bag.reader import open_bag
    from swarmlab.bag.rescore import format_report, rescore

    with open_bag(args.path) as bag:
        report = rescore(bag)
        applied = compare_applied(bag)  # the agents' commands are what drove the robots
    print(format_report(report, args.tolerance))
    print(applied.format())
    return 0 if report.ok(args.tolerance) and applied.ok else 1


def _repair(args: argparse.Namespace) -> int:
    from swarmlab.bag.repair import repair_bag

    report = repair_bag(args.path, force=args.force, out=args.out)
    print(report.format())
    return 0


_COMMANDS = {"info": _info, "verify": _verify, "curves": _curves,
             "trajectories": _trajectories, "replay": _replay, "export": _export,
             "rescore": _rescore, "repair": _repair}


def _one_line(text: str) -> str:
    return " ".join(text.split())


def bag_main(args: argparse.Namespace) -> int:
    """Run the bag subcommand in `args`; 0 on success, 1 on a failed check, 2 on an error."""
    try:
        return _COMMANDS[args.bag_command](args)
    except BrokenPipeError:  # `./swarm bag info PATH | head`: the reader left, fine
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except (BagError, OSError) as exc:
        message = _one_line(str(exc))
        paths = [str(p) for p in getattr(args, "paths", None) or [getattr(args, "path", "")]]
        if not any(p and p in message for p in paths) and paths[0]:
            message = f"{', '.join(paths)}: {message}"
        print(f"./swarm bag {args.bag_command}: {message}", file=sys.stderr)
        return 1 if isinstance(exc, NothingToDoError) else 2
    except Exception as exc:  # never a traceback: a damaged bag can surprise any decoder
        paths = getattr(args, "paths", None) or [getattr(args, "path", "")]
        print(f"./swarm bag {args.bag_command}: {', '.join(map(str, paths))}: "
              f"{type(exc).__name__}: {_one_line(str(exc))}; the bag may be damaged: "
              f"./swarm bag verify {paths[0]}", file=sys.stderr)
        return 2


def main(argv: list[str] | None = None) -> int:
    """`python -m swarmlab.bag.cli ...`, the same commands without the rest of ./swarm."""
    parser = argparse.ArgumentParser(prog="python -m swarmlab.bag.cli")
    add_bag_arguments(parser)
    return bag_main(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
