"""Bags the lab did not write: which format a path is, and the checks each format allows.

The lab writes rosbag2 directories with one MCAP file (every chunk with its CRC, see
`swarmlab.bag.writer`); the bag tools read any bag rosbags reads as well:

- a rosbag2 directory with MCAP files from any writer (rosbags' own writer leaves every CRC
  at 0: `swarmlab.bag.scan` still checks its structure and indexes),
- a rosbag2 directory with sqlite3 databases (`*.db3`): no CRCs in the format; what can be
  checked is SQLite's own integrity check of each database and that metadata.yaml agrees
  with what the databases hold (topics, types, counts, time range),
- a ROS 1 bag (`NAME.bag`, format 2.0; rosbags reads it by its suffix): no CRCs either; its
  header, connections, chunk infos and index must parse, every chunk must decompress, every
  message be where the index says, and the counts of the chunk infos agree with the index.

`locate_bag(path)` tells the format; `check_sqlite` and `check_ros1` run the checks, never
raising for what is in the files (`swarmlab.bag.verify` turns them into a verdict).
"""

from __future__ import annotations

import re
import sqlite3
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from swarmlab.bag.errors import BagError
from swarmlab.bag.findings import Problem

__all__ = ["MCAP", "ROS1", "SQLITE3", "STORAGE_NAMES", "ForeignCheck", "check_ros1",
           "check_sqlite", "locate_bag", "one_line"]

MCAP, SQLITE3, ROS1 = "mcap", "sqlite3", "ros1"
STORAGE_NAMES = {MCAP: "MCAP", SQLITE3: "sqlite3", ROS1: "ROS 1"}
_SQLITE_MAGIC = b"SQLite format 3\x00"
_ZSTD_MAGIC = b"\x28\xb5\x2f\xfd"
_ROS1_MAGIC = b"#ROSBAG V"
_EXPECTED = ("expected a bag directory, a run folder with bag/ in it, an .mcap or .db3 file, "
             "or a ROS 1 .bag file")
_YAML_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


def one_line(text: object) -> str:
    """One line; rosbags' messages of the form "what: ('why',)" told as "what: why"."""
    return re.sub(r"\('([^']*)',\)", r"\1", " ".join(str(text).split()))


def _head(file: Path, n: int = 16) -> bytes:
    try:
        with file.open("rb") as f:
            return f.read(n)
    except OSError:
        return b""


def _storage_identifier(bag_dir: Path) -> str:
    """metadata.yaml's storage_identifier ('' if there is none or it does not parse)."""
    try:
        loaded = yaml.load((bag_dir / "metadata.yaml").read_text(), Loader=_YAML_LOADER)
        return str(loaded["rosbag2_bagfile_information"]["storage_identifier"])
    except Exception:  # missing, unreadable, not rosbag2 metadata: the MCAP path tells
        return ""


def locate_bag(path: Path | str) -> tuple[str, Path]:
    """(format, where) of the bag meant by `path`: for MCAP the path as given (resolved by
    `verify.locate_mcap` / `reader.resolve_bag`, which say what is wrong with it), for
    sqlite3 the rosbag2 directory, for ROS 1 the .bag file. BagError for a file that is no
    bag, or a missing path."""
    p = Path(path)
    try:
        if p.is_file():
            if p.suffix == ".mcap":
                return MCAP, p
            if p.suffix == ".db3":
                return SQLITE3, p.parent
            if p.suffix == ".bag":
                return ROS1, p
            head = _head(p)
            if head.startswith(_ROS1_MAGIC):
                raise BagError(f"{path}: a ROS 1 bag whose name does not end in .bag: rosbags "
                               f"tells ROS 1 bags by that suffix; rename it to {p.stem}.bag")
            if head.startswith(_SQLITE_MAGIC):
                raise BagError(f"{path}: an SQLite database whose name does not end in .db3: "
                               f"give its rosbag2 directory (with metadata.yaml)")
            return MCAP, p
        if not p.is_dir():
            raise BagError(f"{path}: no such bag ({_EXPECTED})")
        if not any(p.glob("*.mcap")) and not (p / "metadata.yaml").exists() and \
                not any(p.glob("*.db3")) and (p / "bag").is_dir():
            p = p / "bag"  # a run folder
        if any(p.glob("*.mcap")):
            return MCAP, p
        if any(p.glob("*.db3")) or any(p.glob("*.db3.*")) or \
                _storage_identifier(p) == SQLITE3:
            return SQLITE3, p
        ros1 = sorted(f for f in p.glob("*.bag") if f.is_file())
        if len(ros1) == 1 and not (p / "metadata.yaml").exists():
            return ROS1, ros1[0]
        if len(ros1) > 1:
            raise BagError(f"{p}: holds {len(ros1)} ROS 1 bags ({', '.join(f.name for f in ros1)})"
                           f": name one of them")
    except OSError as exc:
        raise BagError(f"{path}: cannot read it: {one_line(exc)}") from None
    return MCAP, Path(path)


@dataclass
class ForeignCheck:
    """What the checks of a sqlite3 or ROS 1 bag found."""

    storage: str
    path: Path  # the rosbag2 directory, or the ROS 1 .bag file
    files: list[Path] = field(default_factory=list)
    unreadable: str = ""  # why nothing could be checked
    problems: list[Problem] = field(default_factory=list)
    topics: int = 0
    messages: int = 0
    chunks: int = 0  # ROS 1
    compressed: list[str] = field(default_factory=list)  # sqlite3 files compressed as a whole
    counted: bool = True  # every database told its messages (else: counts unknown)

    def problem(self, where: str, what: str) -> None:
        self.problems.append(Problem(where, what))


def _metadata(bag_dir: Path) -> tuple[dict[str, Any] | None, str]:
    """(the rosbag2 metadata, '') or (None, what is wrong with metadata.yaml)."""
    path = bag_dir / "metadata.yaml"
    if not path.exists():
        return None, ("missing (rosbag2 writes it when a recording is closed: killed?); "
                      f"`ros2 bag reindex {bag_dir}` writes it anew")
    try:
        loaded = yaml.load(path.read_text(), Loader=_YAML_LOADER)
        info = loaded["rosbag2_bagfile_information"]
        meta = {
            "files": [Path(str(f)).name for f in info["relative_file_paths"]],
            "topics": {str(t["topic_metadata"]["name"]): (str(t["topic_metadata"]["type"]),
                                                          int(t["message_count"]))
                       for t in info["topics_with_message_count"]},
            "total": int(info["message_count"]),
            "start": int(info["starting_time"]["nanoseconds_since_epoch"]),
            "duration": int(info["duration"]["nanoseconds"]),
        }
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        return None, f"does not parse: {one_line(exc)[:200]}"
    except Exception as exc:  # KeyError, TypeError, ...: not rosbag2 metadata
        return None, f"is not rosbag2 metadata ({type(exc).__name__}: {one_line(exc)[:200]})"
    return meta, ""


def _connect(file: Path) -> sqlite3.Connection:
    """The database read-only; on a read-only folder, where SQLite cannot make the files a
    database in WAL mode needs beside it, as an immutable file."""
    uri = file.resolve().as_uri()
    con = sqlite3.connect(f"{uri}?mode=ro", uri=True)
    try:
        con.execute("SELECT count(*) FROM sqlite_master").fetchone()
    except sqlite3.OperationalError:
        con.close()
        con = sqlite3.connect(f"{uri}?mode=ro&immutable=1", uri=True)
    except sqlite3.Error:
        pass  # a damaged database: its checks say so
    return con


def _database(file: Path, out: ForeignCheck, topics: dict[str, list[Any]],
              times: list[int]) -> bool:
    """Check one sqlite3 file of a rosbag2 bag; add what it holds to `topics` (name ->
    [type, count]) and `times`. False if it is not a database that can be read."""
    head = _head(file)
    if head.startswith(_ZSTD_MAGIC):
        out.compressed.append(file.name)
        return False
    if not head.startswith(_SQLITE_MAGIC):
        out.problem(file.name, "not an SQLite database (it does not start with the SQLite "
                    "magic)" if head else "empty, not an SQLite database")
        return False
    try:
        con = _connect(file)
    except sqlite3.Error as exc:
        out.problem(file.name, f"cannot be opened: {one_line(exc)}")
        return False
    try:
        try:
            rows = [str(r[0]) for r in con.execute("PRAGMA integrity_check(5)").fetchall()]
        except sqlite3.Error as exc:
            rows = [one_line(exc)]
        if rows != ["ok"]:
            out.problem(file.name, "fails SQLite's integrity check: " + "; ".join(rows))
        names = {int(i): (str(n), str(t)) for i, n, t in
                 con.execute("SELECT id, name, type FROM topics")}
        for name, msgtype in names.values():
            topics.setdefault(name, [msgtype, 0])
        stray = 0
        for tid, n, lo, hi in con.execute("SELECT topic_id, COUNT(*), MIN(timestamp), "
                                          "MAX(timestamp) FROM messages GROUP BY topic_id"):
            if int(tid) not in names:
                stray += int(n)
                continue
            topics[names[int(tid)][0]][1] += int(n)
            times += [int(lo), int(hi)]
        if stray:
            out.problem(file.name, f"{stray} messages of a topic id the topics table does "
                        f"not define")
    except sqlite3.Error as exc:
        out.counted = False
        if not out.problems or out.problems[-1].where != file.name:
            out.problem(file.name, f"does not read as a rosbag2 database: {one_line(exc)}")
    finally:
        con.close()
    return True


def check_sqlite(bag_dir: Path) -> ForeignCheck:
    """SQLite's integrity check of every database of the rosbag2 bag `bag_dir`, and
    metadata.yaml against what they hold."""
    out = ForeignCheck(SQLITE3, bag_dir)
    meta, why = _metadata(bag_dir)
    if meta is None:
        out.problem("metadata.yaml", why)
        names = sorted(f.name for f in bag_dir.glob("*.db3"))
    else:
        names = meta["files"]
    topics: dict[str, list[Any]] = {}
    times: list[int] = []
    read = 0
    for name in names:
        file = bag_dir / name
        out.files.append(file)
        if not file.is_file():
            out.problem("metadata.yaml", f"names {name}, which is missing")
            continue
        read += _database(file, out, topics, times)
    if not read and not out.compressed:
        out.unreadable = ("no readable sqlite3 database in it"
                          + (f" ({out.problems[0].text()})" if out.problems else ""))
        return out
    out.topics = len(topics)
    out.messages = sum(n for _, n in topics.values())
    if meta is not None and not out.compressed and out.counted:
        held = {name: (t, n) for name, (t, n) in topics.items()}
        wrong = []
        if meta["topics"] != held:
            bad = sorted(t for t in set(meta["topics"]) | set(held)
                         if meta["topics"].get(t) != held.get(t))
            wrong.append(f"topics, types or counts differ for {', '.join(bad[:4])}"
                         + (" ..." if len(bad) > 4 else ""))
        if meta["total"] != out.messages:
            wrong.append(f"message_count {meta['total']}, the databases hold {out.messages}")
        elif out.messages and (meta["start"], meta["duration"]) != (
                min(times), max(times) - min(times)):
            wrong.append("starting_time or duration differ from the databases' messages")
        if wrong:
            out.problem("metadata.yaml", "disagrees with the databases: " + "; ".join(wrong))
    return out


def check_ros1(file: Path) -> ForeignCheck:
    """Read the ROS 1 bag `file` as far as its format can be checked (see the module
    docstring)."""
    from rosbags.rosbag1 import Reader

    out = ForeignCheck(ROS1, file, [file])
    head = _head(file, 13)
    if not head.startswith(_ROS1_MAGIC):
        out.unreadable = "not a ROS 1 bag (it does not start with #ROSBAG V2.0)"
        return out
    if head != b"#ROSBAG V2.0\n":
        version = one_line(head[len(_ROS1_MAGIC):].decode(errors="replace"))
        out.unreadable = f"a ROS 1 bag of format {version}: rosbags reads format 2.0"
        return out
    try:
        reader = Reader(file)
        reader.open()
    except Exception as exc:  # rosbags' ReaderError, or what a damaged header makes it raise
        text = one_line(exc) or type(exc).__name__
        index_at, size = _ros1_index_pos(file), file.stat().st_size
        if index_at is not None and index_at > size:
            out.problem("end of file", f"the file ends at byte {size}, before its index at "
                        f"byte {index_at}: it was cut off (recorder killed?); `rosbag reindex` "
                        f"rebuilds the index")
        elif "not indexed" in text:
            out.problem("index", "the bag has no index (its recorder was killed before it "
                        "closed it?); `rosbag reindex` rebuilds it")
        else:
            out.problem("header and index", f"do not read: {text}")
        return out
    try:
        conns = {c.id: c for c in reader.connections}
        out.topics = len({c.topic for c in conns.values()})
        out.chunks = len(reader.chunk_infos)
        listed: dict[int, int] = {}
        for info in reader.chunk_infos:
            for cid, n in info.connection_counts.items():
                listed[cid] = listed.get(cid, 0) + int(n)
        bad = sorted({conns[cid].topic if cid in conns else f"connection {cid}"
                      for cid in set(listed) | set(conns)
                      if listed.get(cid, 0) != (conns[cid].msgcount if cid in conns else 0)})
        if bad:
            out.problem("index", f"the chunk infos and the index count different messages "
                        f"for {', '.join(bad[:4])}" + (" ..." if len(bad) > 4 else ""))
        expected = sum(c.msgcount for c in conns.values())
        last = None
        try:
            for _, t, _ in reader.messages():
                out.messages += 1
                last = t
        except Exception as exc:  # a chunk that does not decompress, a record not where
            what = one_line(exc)  # the index says
            after = f" (t = {last * 1e-9:.3f} s)" if last is not None else ""
            out.problem("messages", f"reading stops after {out.messages} of {expected}"
                        f"{after}: {type(exc).__name__}" + (f": {what}" if what else ""))
    finally:
        reader.close()
    return out


def _ros1_index_pos(file: Path) -> int | None:
    """The index_pos field of a ROS 1 bag's header record (None if it does not parse)."""
    data = _head(file, 13 + 4 + 4096)[13:]
    if len(data) < 4:
        return None
    length = int.from_bytes(data[:4], "little")
    header, at = data[4:4 + length], 0
    while at + 4 <= len(header):
        n = int.from_bytes(header[at:at + 4], "little")
        name, _, value = header[at + 4:at + 4 + n].partition(b"=")
        if name == b"index_pos" and len(value) == 8:
            return int.from_bytes(value, "little")
        at += 4 + n
    return None
