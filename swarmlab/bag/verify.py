"""`./swarm bag verify`: is a bag intact, and if not, what exactly is damaged.

A bag is *intact* when its MCAP file passes every check of `swarmlab.bag.scan` (every
chunk's CRC, every record, the data section and summary CRCs, the indexes against the
chunks) and its metadata.yaml agrees with the file. A file written without CRCs that
passes the structural checks is *not verifiable*: a bag of an older lab version, or one of
another writer (rosbags' own MCAP writer leaves every CRC at 0), for which the report says
which checks it allowed. A *damaged* bag is told chunk by chunk: index, byte offset, time
range, and what it held (topics and counts, from its records, its message index or the
chunk index). An *unreadable* one is not an MCAP file at all (or not there).

Bags the lab did not write in other formats (`swarmlab.bag.formats`): a sqlite3 rosbag2
gets SQLite's integrity check and metadata.yaml against its databases, a ROS 1 bag its
index and chunks read through; neither format has CRCs, so passing is *not verifiable*
too, with the checks done named, and failing is *damaged*.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml
from rosbags.interfaces import ConnectionExtRosbag2
from rosbags.rosbag2.metadata import parse_qos

from swarmlab.bag.errors import BagError
from swarmlab.bag.findings import CUT, ChunkCheck, FileScan, Problem
from swarmlab.bag.formats import (
    MCAP,
    ROS1,
    SQLITE3,
    STORAGE_NAMES,
    ForeignCheck,
    check_ros1,
    check_sqlite,
    locate_bag,
)
from swarmlab.bag.scan import scan_mcap

__all__ = ["DAMAGED", "INTACT", "UNREADABLE", "UNVERIFIABLE", "Contents", "Integrity",
           "file_contents", "locate_mcap", "metadata_problem", "verify_bag"]

INTACT, UNVERIFIABLE, DAMAGED, UNREADABLE = "intact", "not verifiable", "damaged", "unreadable"
_YAML_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)  # libyaml: 20x faster
EXIT_CODES = {INTACT: 0, UNVERIFIABLE: 0, DAMAGED: 1, UNREADABLE: 2}
_LAB_TYPES = "swarm_msgs/"  # a bag with any of these types is one the lab recorded


def locate_mcap(path: Path | str) -> tuple[Path, Path]:
    """(bag directory, its .mcap file) for a bag directory, a run folder with bag/, or the
    .mcap file itself; BagError if there is none, or several."""
    p = Path(path)
    if p.is_file():
        if p.suffix != ".mcap":
            raise BagError(f"{path}: not an .mcap file (expected a bag directory, a run folder "
                           f"with bag/ in it, or an .mcap file)")
        return p.parent, p
    if p.is_dir() and not any(p.glob("*.mcap")) and (p / "bag").is_dir():
        p = p / "bag"
    if not p.is_dir():
        raise BagError(f"{path}: no such bag (expected a bag directory, a run folder with bag/ "
                       f"in it, or an .mcap file)")
    files = sorted(f for f in p.glob("*.mcap") if f.is_file())
    if not files:
        raise BagError(f"{p}: not a bag (no .mcap, .db3 or ROS 1 .bag file in it)")
    if len(files) > 1:
        raise BagError(f"{p}: expected one .mcap file, found {[f.name for f in files]}")
    return p, files[0]


def _count(n: int, what: str) -> str:
    return f"{n} {what}{'' if n == 1 else 's'}"


def _seconds(ns: int | None) -> str:
    return "?" if ns is None else f"{ns * 1e-9:.3f}"


@dataclass
class Integrity:
    """What `verify_bag` found: the verdict, every chunk, every problem."""

    bag_dir: Path | None
    file: Path | None
    verdict: str
    scan: FileScan | None = None
    problems: list[Problem] = field(default_factory=list)
    why: str = ""  # for an unreadable bag
    storage: str = MCAP  # mcap, sqlite3 or ros1 (swarmlab.bag.formats)
    foreign: ForeignCheck | None = None  # what the checks of a sqlite3 or ROS 1 bag found

    @property
    def exit_code(self) -> int:
        return EXIT_CODES[self.verdict]

    @property
    def lab(self) -> bool:
        """Whether the lab recorded the bag (an MCAP file that defines the lab's types)."""
        return self.storage == MCAP and self.scan is not None and any(
            d.name.startswith(_LAB_TYPES) for d in self.scan.schemas.values())

    @property
    def writer(self) -> str:
        """Who wrote an MCAP file, as its header says."""
        library = self.scan.library if self.scan else ""
        return library or "a writer that does not name itself"

    def checks(self) -> str:
        """The checks this bag's format allows (for a bag without CRCs)."""
        if self.storage == SQLITE3:
            return "SQLite's integrity check and metadata.yaml against the databases"
        if self.storage == ROS1:
            return ("the header, connections, chunk infos and index parse, every chunk "
                    "decompresses, every message is where the index says")
        return "structure and index checks only"

    @property
    def chunks(self) -> list[ChunkCheck]:
        return self.scan.chunks if self.scan else []

    @property
    def damaged_chunks(self) -> list[ChunkCheck]:
        return [c for c in self.chunks if not c.readable]

    def topic(self, channel: int) -> str:
        d = self.scan.channels.get(channel) if self.scan else None
        return d.name if d else f"channel {channel}"

    def held(self, check: ChunkCheck) -> str:
        """What a chunk held: 'topic n, ...' (from where), or that it is unknown."""
        if check.counts is None:
            return "messages unknown"
        parts = [f"{self.topic(cid)} {n}" for cid, n in sorted(
            check.counts.items(), key=lambda kv: self.topic(kv[0]))]
        return (", ".join(parts) or "no messages") + f" (from its {check.counts_from})"

    def chunk_text(self, check: ChunkCheck) -> str:
        span = f"t = {_seconds(check.start_ns)} - {_seconds(check.end_ns)} s"
        cut = " cut off" if check.status == CUT else ""
        return (f"chunk {check.index} at byte {check.offset} ({span}){cut}: {check.why}; it "
                f"held {self.held(check)}")

    def lines(self) -> list[str]:
        """The problems, one line each (damaged chunks first)."""
        lines = [self.chunk_text(c) for c in self.damaged_chunks]
        for p in self.problems:
            if p.chunk is None or not any(c.offset == p.chunk for c in self.damaged_chunks):
                lines.append(p.text())
        return lines

    def summary_line(self) -> str:
        """One line for `bag info`: verified / damaged / not verifiable."""
        if self.verdict == UNREADABLE:
            return f"unreadable: {self.why}"
        n = len(self.chunks)
        if self.verdict == INTACT:
            return f"verified ({n} chunk{'' if n == 1 else 's'}, CRCs ok)"
        if self.verdict == UNVERIFIABLE and self.storage != MCAP:
            return (f"checked as far as a {STORAGE_NAMES[self.storage]} bag allows (it has "
                    f"no CRCs): {self.checks()}: all pass")
        if self.verdict == UNVERIFIABLE and not self.lab:
            return (f"not verifiable by CRC: written by {self.writer} without CRCs; "
                    f"{self.checks()}: they pass")
        if self.verdict == UNVERIFIABLE:
            return "not verifiable: written without CRCs (older lab version)"
        lines = self.lines()
        first = lines[0]
        if self.damaged_chunks:  # in short: which chunk, when, how much
            c = self.damaged_chunks[0]
            held = c.message_count
            first = (f"chunk {c.index} at byte {c.offset} (t = {_seconds(c.start_ns)} - "
                     f"{_seconds(c.end_ns)} s){' cut off' if c.status == CUT else ''}: "
                     f"{c.why.split(' (')[0]}; "
                     + (f"{held} messages on {len(c.counts or {})} topics lost"
                        if held is not None else "its messages are lost"))
        more = (f"; {len(lines) - 1} more: see ./swarm bag verify {self.bag_dir}"
                if len(lines) > 1 else f"; see ./swarm bag verify {self.bag_dir}")
        return f"damaged: {first}{more}"

    def salvage_line(self) -> str:
        chunks = self.chunks
        kept = [c for c in chunks if c.readable]
        known = self.scan.channels if self.scan else {}
        counts = [(cid in known, n) for c in kept for cid, n in (c.counts or {}).items()]
        total = sum(n for ok, n in counts if ok)
        undefined = sum(n for ok, n in counts if not ok)
        lost = [c for c in chunks if not c.readable]
        text = (f"salvage: ./swarm bag repair {self.bag_dir} keeps {len(kept)} of {len(chunks)} "
                f"chunks ({total} messages"
                + (f"; not {undefined} whose channel is not defined" if undefined else "")
                + ")")
        if lost:
            held = [c.message_count for c in lost]
            n = "an unknown number of" if None in held else str(sum(k or 0 for k in held))
            spans = ", ".join(f"{_seconds(c.start_ns)} - {_seconds(c.end_ns)} s" for c in lost)
            text += f" and drops {n} messages (t = {spans})"
        return text

    def report(self) -> str:
        """The text of `./swarm bag verify`."""
        where = self.file or self.bag_dir
        if self.verdict == UNREADABLE:  # (the why names the path when there is none)
            return f"{where}: unreadable: {self.why}" if where else f"unreadable: {self.why}"
        if self.storage != MCAP:
            return self._foreign_report()
        scan = self.scan
        assert scan is not None
        messages = sum(c.message_count or 0 for c in scan.chunks)
        crcs = f"data section CRC {scan.data_crc}, summary CRC {scan.summary_crc}"
        if self.verdict == INTACT:
            return (f"{where}: intact: {len(scan.chunks)} chunk"
                    f"{'' if len(scan.chunks) == 1 else 's'} verified (CRCs ok), "
                    f"{messages} messages; {crcs}; metadata.yaml agrees")
        if self.verdict == UNVERIFIABLE and not self.lab:
            return (f"{where}: not verifiable by CRC: written by {self.writer} without CRCs, "
                    f"so the checks it allows are {self.checks()}; they pass: its "
                    f"{len(scan.chunks)} chunk{'' if len(scan.chunks) == 1 else 's'} and "
                    f"{messages} messages are well-formed, the indexes agree with them, "
                    f"metadata.yaml agrees ({crcs}). ./swarm bag repair --force "
                    f"{self.bag_dir} rewrites it with CRCs")
        if self.verdict == UNVERIFIABLE:
            return (f"{where}: not verifiable: written without CRCs (older lab version); its "
                    f"{len(scan.chunks)} chunks and {messages} messages are well-formed "
                    f"({crcs}). ./swarm bag repair --force rewrites it with CRCs")
        lines = self.lines()
        out = [f"{where}: damaged ({len(lines)} problem{'s' if len(lines) > 1 else ''}; chunks "
               f"are numbered from 0 in file order)"]
        out += [f"  {line}" for line in lines]
        out.append(self.salvage_line())
        return "\n".join(out)

    def _foreign_report(self) -> str:
        """`./swarm bag verify` of a sqlite3 or ROS 1 bag."""
        found = self.foreign
        assert found is not None
        kind = "sqlite3 rosbag2" if self.storage == SQLITE3 else "ROS 1 bag"
        if self.verdict == UNVERIFIABLE:
            if self.storage == SQLITE3:
                files = ", ".join(f.name for f in found.files)
                done = (f"SQLite integrity check ok ({files}); metadata.yaml agrees with the "
                        f"databases ({_count(found.topics, 'topic')}, "
                        f"{_count(found.messages, 'message')}, their time range)")
                if found.compressed:
                    done = (f"not checked: {', '.join(found.compressed)} (compressed as a "
                            f"whole: decompress to check); metadata.yaml parses")
            else:
                done = (f"header, connections and index parse; {_count(found.chunks, 'chunk')}"
                        f" decompress{'es' if found.chunks == 1 else ''}; all "
                        f"{_count(found.messages, 'message')} of "
                        f"{_count(found.topics, 'topic')} are where the index says, as many as "
                        f"the chunk infos count")
            return (f"{found.path}: {kind}, a format without CRCs, checked as far as it "
                    f"allows: {done}. (A byte changed inside a message cannot be seen.)")
        lines = self.lines()
        out = [f"{found.path}: damaged ({len(lines)} problem{'s' if len(lines) > 1 else ''}; "
               f"a {kind})"]
        out += [f"  {line}" for line in lines]
        out.append("salvage: " + ("sqlite3's .recover may rescue rows of a damaged database; "
                                  if self.storage == SQLITE3 else
                                  "`rosbag reindex` rebuilds a ROS 1 bag's index; ")
                   + "./swarm bag repair rebuilds MCAP bags only")
        return "\n".join(out)


@dataclass(frozen=True)
class Contents:
    """What an MCAP file holds, as metadata.yaml must describe it."""

    topics: dict[str, tuple[str, int]]  # topic -> (type, messages)
    total: int
    start_ns: int
    duration_ns: int
    # topic -> its serialization format and offered QoS, which a reader matches (rosbags
    # reads nothing of a topic whose metadata.yaml entry says otherwise than the file)
    formats: dict[str, ConnectionExtRosbag2] = field(default_factory=dict)


def file_contents(scan: FileScan, from_summary: bool = False) -> Contents | None:
    """From every chunk (all must be readable), or from the statistics of a summary scan;
    None if the file does not tell."""
    counts: dict[int, int] = {}
    if from_summary:
        if scan.statistics is None:
            return None
        counts = dict(scan.statistics.channel_message_counts)
        start, end = scan.statistics.start_ns, scan.statistics.end_ns
    else:
        if not all(c.readable for c in scan.chunks) or scan.tail:
            return None
        times = []
        for c in scan.chunks:
            for cid, n in (c.counts or {}).items():
                counts[cid] = counts.get(cid, 0) + n
            if c.counts:
                times += [c.start_ns or 0, c.end_ns or 0]
        start, end = (min(times), max(times)) if times else (0, 0)
    topics, formats = {}, {}
    for cid, d in scan.channels.items():
        schema = scan.schemas.get(d.schema)
        topics[d.name] = (schema.name if schema else "?", counts.get(cid, 0))
        formats[d.name] = _format(d.encoding, dict(d.metadata).get("offered_qos_profiles", ""))
    total = sum(counts.values())
    return Contents(topics, total, start if total else 0, end - start if total else 0,
                    formats)


def _format(serialization: Any, qos: Any) -> ConnectionExtRosbag2:
    """What rosbags matches a topic of metadata.yaml and a channel of the file by: the
    serialization format and the offered QoS (a list of profiles, or a channel's YAML of it,
    read here with libyaml: rosbags' own reader of it takes ~7 ms a topic)."""
    try:
        if isinstance(qos, str):
            qos = yaml.load(qos, Loader=_YAML_LOADER) if qos else []
        profiles = parse_qos(qos)
    except Exception:  # not QoS profiles: what rosbags cannot parse either
        profiles = [repr(qos)]  # type: ignore[list-item]
    return ConnectionExtRosbag2(serialization, profiles)


def metadata_problem(bag_dir: Path, file: Path, contents: Contents | None) -> Problem | None:
    """metadata.yaml: there, parses, names the file, and agrees with `contents`."""
    path = bag_dir / "metadata.yaml"
    where = "metadata.yaml"
    if not path.exists():
        return Problem(where, "missing (the recorder did not close the bag, or it was "
                       "deleted); ./swarm bag repair writes it anew")
    try:
        loaded = yaml.load(path.read_text(), Loader=_YAML_LOADER)
        info: dict[str, Any] = loaded["rosbag2_bagfile_information"]
        files = [Path(str(f)).name for f in info["relative_file_paths"]]
        topics = {t["topic_metadata"]["name"]: (t["topic_metadata"]["type"],
                                                int(t["message_count"]))
                  for t in info["topics_with_message_count"]}
        total, start = int(info["message_count"]), int(
            info["starting_time"]["nanoseconds_since_epoch"])
        duration = int(info["duration"]["nanoseconds"])
        storage = info["storage_identifier"]
        formats = {t["topic_metadata"]["name"]: _format(
            t["topic_metadata"]["serialization_format"],
            t["topic_metadata"].get("offered_qos_profiles", []))
            for t in info["topics_with_message_count"]}
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        return Problem(where, f"does not parse: {' '.join(str(exc).split())[:200]}")
    except Exception as exc:  # KeyError, TypeError, ...; what PyYAML raises for a value it
        # cannot build (`!!int` of nothing: IndexError), int() of a count of .inf (Overflow)
        return Problem(where, f"is not rosbag2 metadata ({type(exc).__name__}: "
                       f"{' '.join(str(exc).split())[:200]})")
    wrong = []
    if storage != "mcap" or file.name not in files:
        wrong.append(f"it names {storage} files {files}, not {file.name}")
    if contents is not None:
        if topics != contents.topics:
            bad = sorted(str(t) for t in set(topics) | set(contents.topics)  # any YAML key
                         if topics.get(t) != contents.topics.get(t))
            wrong.append(f"topics, types or counts differ for {', '.join(bad[:4])}"
                         + (" ..." if len(bad) > 4 else ""))
        unread = sorted(str(t) for t, f in contents.formats.items()
                        if t in formats and formats[t] != f)
        if unread:
            wrong.append(f"the serialization format or offered QoS of {', '.join(unread[:4])}"
                         + (" ..." if len(unread) > 4 else "") + " differ (a reader would "
                         "skip their messages)")
        if total != contents.total:
            wrong.append(f"message_count {total}, the file holds {contents.total}")
        elif total and (start, duration) != (contents.start_ns, contents.duration_ns):
            # (an empty bag has no start: rosbags writes 2^63 - 1, we compute 0)
            wrong.append("starting_time or duration differ from the file's messages")
    if wrong:
        return Problem(where, "disagrees with the MCAP file: " + "; ".join(wrong)
                       + "; ./swarm bag repair writes it anew")
    return None


def verify_bag(path: Path | str) -> Integrity:
    """Check the bag at `path` (bag directory, run folder or .mcap file). Never raises for a
    damaged or missing bag: that is the verdict."""
    try:
        storage, where = locate_bag(path)
    except BagError as exc:
        return Integrity(None, None, UNREADABLE, why=str(exc))
    if storage != MCAP:
        return _verify_foreign(storage, where)
    try:
        bag_dir, file = locate_mcap(path)
    except BagError as exc:
        return Integrity(None, None, UNREADABLE, why=str(exc))
    try:
        scan = scan_mcap(file)
    except OSError as exc:
        return Integrity(bag_dir, file, UNREADABLE, why=f"cannot read {file}: {exc}")
    if scan.unreadable:
        return Integrity(bag_dir, file, UNREADABLE, scan, why=scan.unreadable)
    problems = list(scan.problems)
    meta = metadata_problem(bag_dir, file, file_contents(scan))
    if meta is not None:
        problems.append(meta)
    if problems:
        verdict = DAMAGED
    elif scan.chunks and all(c.crc for c in scan.chunks):
        verdict = INTACT
    elif not scan.chunks and scan.summary_crc == "ok":
        verdict = INTACT
    else:
        verdict = UNVERIFIABLE
    return Integrity(bag_dir, file, verdict, scan, problems)


def _verify_foreign(storage: str, where: Path) -> Integrity:
    """The verdict on a sqlite3 rosbag2 (`where`: its directory) or a ROS 1 bag (the file)."""
    try:
        found = check_sqlite(where) if storage == SQLITE3 else check_ros1(where)
    except OSError as exc:
        return Integrity(None, None, UNREADABLE, why=f"cannot read {where}: {exc}",
                         storage=storage)
    file = found.files[0] if found.files else None
    if found.unreadable:
        return Integrity(where, None, UNREADABLE, why=found.unreadable, storage=storage,
                         foreign=found)
    verdict = DAMAGED if found.problems else UNVERIFIABLE
    return Integrity(where, file, verdict, problems=found.problems, storage=storage,
                     foreign=found)
