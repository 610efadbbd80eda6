"""What a scan of an MCAP file found: its chunks, its definitions, its problems."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from swarmlab.bag.records import ChunkIndex, Statistics

__all__ = ["CUT", "DAMAGED", "OK", "UNVERIFIED", "ChunkCheck", "Definition", "FileScan",
           "Problem", "index_counts"]

OK, UNVERIFIED, DAMAGED, CUT = "ok", "unverified", "damaged", "cut off"


@dataclass(frozen=True)
class Definition:
    """A schema (`name`, `encoding`, `text`) or a channel (`topic`, `schema`, `metadata`)."""

    id: int
    name: str
    encoding: str
    text: str = ""
    schema: int = 0
    metadata: tuple[tuple[str, str], ...] = ()


@dataclass
class Problem:
    where: str  # "chunk 3", "summary", "footer", "header", "data section", ...
    what: str
    offset: int | None = None
    chunk: int | None = None  # the chunk's file offset, when it concerns one

    def text(self) -> str:
        at = f" at byte {self.offset}" if self.offset is not None else ""
        return f"{self.where}{at}: {self.what}"


@dataclass
class ChunkCheck:
    offset: int
    status: str  # ok (CRC matches), unverified (no CRC), damaged, cut off
    why: str = ""
    index: int = -1  # position among the file's chunks, from 0 (set at the end)
    end: int = 0  # file offset after the record
    start_ns: int | None = None
    end_ns: int | None = None
    crc: int = 0
    counts: dict[int, int] | None = None  # channel id -> messages
    counts_from: str = ""  # "records", "message index", "chunk index"
    codec: str = ""
    data_start: int = 0
    data_size: int = 0
    size: int = 0  # uncompressed bytes
    messages: list[tuple[int, int, int]] = field(default_factory=list)  # channel, time, offset
    message_index: dict[int, list[tuple[int, int]]] = field(default_factory=dict)

    @property
    def readable(self) -> bool:
        return self.status in (OK, UNVERIFIED)

    @property
    def message_count(self) -> int | None:
        return None if self.counts is None else sum(self.counts.values())


@dataclass
class FileScan:
    file: Path
    size: int
    unreadable: str = ""  # why nothing could be checked ("" if the file is an MCAP file)
    profile: str = ""
    library: str = ""  # the header's library: which writer wrote the file
    chunks: list[ChunkCheck] = field(default_factory=list)
    problems: list[Problem] = field(default_factory=list)
    schemas: dict[int, Definition] = field(default_factory=dict)
    channels: dict[int, Definition] = field(default_factory=dict)
    complete: bool = False  # a valid footer and closing magic
    data_crc: str = "absent"  # ok, absent, mismatch, unknown (no data end record)
    summary_crc: str = "absent"
    statistics: Statistics | None = None
    tail: int = 0  # bytes at the end that belong to no complete record
    skipped: int = 0  # bytes elsewhere that do not parse
    loose_messages: int = 0  # messages outside chunks (not recovered)

    def problem(self, where: str, what: str, offset: int | None = None,
                chunk: int | None = None) -> None:
        self.problems.append(Problem(where, what, offset, chunk))


def index_counts(entry: ChunkIndex) -> dict[int, int] | None:
    """Messages per channel of a chunk, from its chunk index entry (the lengths of its
    message indexes: 15 bytes and 16 per message each), None if it has none."""
    if not entry.message_index_offsets:
        return None
    ends = sorted(entry.message_index_offsets.items(), key=lambda kv: kv[1])
    stop = entry.offset + entry.length + entry.message_index_length
    counts = {}
    for i, (cid, at) in enumerate(ends):
        nxt = ends[i + 1][1] if i + 1 < len(ends) else stop
        counts[cid] = max(0, (nxt - at - 15) // 16)
    return counts
