"""The end of an MCAP file: its footer and summary (schemas, channels, chunk index,
statistics, summary offsets), read defensively and checked against their CRC and against
the chunks the data section holds."""

from __future__ import annotations

from swarmlab.bag.findings import Definition, FileScan, index_counts
from swarmlab.bag.records import (
    FOOTER_SIZE,
    MAGIC,
    Buffer,
    ChunkIndex,
    Cursor,
    Op,
    RecordError,
    crc32,
    op_name,
    parse_channel,
    parse_chunk_index,
    parse_schema,
    parse_statistics,
)

__all__ = ["Summary", "u64"]


def u64(buf: Buffer, at: int) -> int:
    return int.from_bytes(buf[at:at + 8], "little")


class Summary:
    """The footer and summary of the file in `buf`; problems go into `scan`."""

    def __init__(self, buf: Buffer, scan: FileScan) -> None:
        self.buf, self.scan, self.size = buf, scan, scan.size
        self.index: dict[int, ChunkIndex] = {}  # chunk offset -> its chunk index entry
        self.ok = False  # the summary is there and its CRC does not fail
        self.schemas: dict[int, Definition] = {}
        self.channels: dict[int, Definition] = {}
        self.footer_at: int | None = None
        self.summary_end: int | None = None  # where the footer is, even a damaged one
        self.start = 0  # summary_start, 0 if unknown
        self.offset_start = 0
        self.groups: dict[int, list[tuple[int, int]]] = {}  # summary opcode -> record spans
        self.offsets: list[tuple[int, int, int, int]] = []  # summary offset records

    @property
    def closed(self) -> bool:
        """Whether the file has its footer (else it was cut off, or the footer is damaged)."""
        return self.footer_at is not None

    def locate(self) -> int:
        """Read the footer and the summary it points to; where the data section ends."""
        self.footer()
        if self.footer_at is not None and self.start:
            self.ok = self.scan.summary_crc != "mismatch"
            if self.offset_start:
                self.read(self.offset_start, self.footer_at)
            self.read(self.start, self.offset_start or self.footer_at)
            return self.start
        return self.footer_at if self.footer_at is not None else self.size

    def footer(self) -> None:
        buf, size, scan = self.buf, self.size, self.scan
        at = size - FOOTER_SIZE
        if at < 8 + 9:
            return
        record_ok = buf[at] == Op.FOOTER and u64(buf, at + 1) == 20
        magic_ok = buf[size - 8:size] == MAGIC
        if not record_ok:
            if magic_ok:  # the file is whole; only its footer is damaged
                scan.problem("footer", "the footer record is damaged", at)
                self.summary_end = at
            return
        if not magic_ok:
            scan.problem("footer", "the closing magic is damaged", size - 8)
        self.footer_at = self.summary_end = at
        c = Cursor(buf, at + 9, at + 29)
        start, offsets, crc = c.u64(), c.u64(), c.u32()
        scan.complete = magic_ok
        if crc and 8 < start <= at and crc32(buf[start:at + 25]) == crc:
            # the CRC proves the footer and summary right: a damaged data end is the data's
            scan.summary_crc = "ok"
            self.start, self.offset_start = start, offsets
            return
        if start and not 8 < start <= at:
            scan.problem("footer", f"summary_start {start} lies outside the file's summary "
                         f"part (8 - {at})", at + 9)
            start = 0
        elif start and not (start >= 13 and buf[start - 13] == Op.DATA_END
                            and u64(buf, start - 12) == 4):
            scan.problem("footer", f"summary_start {start} does not follow a data end record",
                         at + 9)
            start = 0
        if offsets and not (start or 8) <= offsets <= at:
            scan.problem("footer", f"summary_offset_start {offsets} lies outside the summary",
                         at + 17)
            offsets = 0
        self.start, self.offset_start = start, offsets
        if crc:
            computed = crc32(buf[start or at:at + 25])
            scan.summary_crc = "ok" if computed == crc else "mismatch"
            if computed != crc:
                scan.problem("summary", f"fails its CRC (stored 0x{crc:08x}, computed "
                             f"0x{computed:08x})", start or at)

    def read(self, start: int, end: int) -> None:
        """Parse the summary records in [start, end) (the summary offsets first)."""
        buf, scan = self.buf, self.scan
        groups, offsets = self.groups, self.offsets
        pos = start
        while pos < end:
            if end - pos < 9:
                scan.problem("summary", f"{end - pos} stray bytes at its end", pos)
                break
            op, length = buf[pos], u64(buf, pos + 1)
            if pos + 9 + length > end:
                scan.problem("summary", f"a {op_name(op)} record of {length} bytes runs past "
                             f"the summary's end ({end}){self._group(pos, offsets)}", pos)
                # go on at the next group the summary offsets know of
                later = [g[2] for g in offsets if pos < g[2] < end and g[3]]
                if not later:
                    break
                pos = min(later)
                continue
            c = Cursor(buf, pos + 9, pos + 9 + length)
            try:
                if op == Op.SCHEMA:
                    sid, name, encoding, text = parse_schema(c)
                    self.schemas[sid] = Definition(sid, name, encoding, text)
                elif op == Op.CHANNEL:
                    cid, sid, topic, encoding, meta = parse_channel(c)
                    self.channels[cid] = Definition(cid, topic, encoding, "", sid,
                                                            tuple(sorted(meta.items())))
                elif op == Op.CHUNK_INDEX:
                    entry = parse_chunk_index(c)
                    self.index[entry.offset] = entry
                elif op == Op.STATISTICS:
                    scan.statistics = parse_statistics(c)
                elif op == Op.SUMMARY_OFFSET:
                    group_op = c.u8()
                    group = (pos, group_op, c.u64(), c.u64())
                    if group not in offsets:
                        offsets.append(group)
                elif op not in (Op.METADATA_INDEX, Op.ATTACHMENT_INDEX):
                    raise RecordError(f"unexpected {op_name(op)} in the summary")
            except RecordError as exc:
                scan.problem("summary", f"{op_name(op)} record does not parse: {exc}"
                             f"{self._group(pos, offsets)}", pos)
            groups.setdefault(op, []).append((pos, pos + 9 + length))
            pos += 9 + length

    def check_groups(self) -> None:
        """Each summary offset against where its group's records are."""
        scan, groups = self.scan, self.groups
        for at, group_op, group_start, group_length in self.offsets:
            spans = groups.get(group_op)
            if spans and (spans[0][0], spans[-1][1] - spans[0][0]) != (group_start,
                                                                      group_length):
                scan.problem("summary", f"the summary offset of the {op_name(group_op)} group "
                             f"says bytes {group_start} + {group_length}, the records lie at "
                             f"{spans[0][0]} + {spans[-1][1] - spans[0][0]}", at)
            elif not spans and group_length:
                scan.problem("summary", f"the summary offset names a {op_name(group_op)} group "
                             f"that is not there", at)

    def _group(self, pos: int, offsets: list[tuple[int, int, int, int]]) -> str:
        for _, group_op, start, length in offsets:
            if start <= pos < start + length:
                return f" (in the {op_name(group_op)} group)"
        return ""

    def check_index(self) -> None:
        scan = self.scan
        unlisted = [c.index for c in scan.chunks if c.offset not in self.index]
        if unlisted:
            which = (f"chunk {unlisted[0]}" if len(unlisted) == 1 else
                     f"{len(unlisted)} chunks ({', '.join(map(str, unlisted[:8]))}"
                     f"{' ...' if len(unlisted) > 8 else ''})")
            scan.problem("summary", f"the chunk index does not list {which}")
        for check in scan.chunks:
            entry = self.index.get(check.offset)
            if entry is None or not check.readable:
                continue
            wrong = []
            if (entry.start_ns, entry.end_ns) != (check.start_ns, check.end_ns):
                wrong.append("times")
            if entry.offset + entry.length != check.end:
                wrong.append("length")
            if (entry.compressed_size, entry.uncompressed_size) != (check.data_size,
                                                                    check.size):
                wrong.append("sizes")
            if entry.compression != check.codec:
                wrong.append("compression")
            counts = {cid: len(e) for cid, e in check.message_index.items()}
            # (a chunk without messages has no message index to list: rosbags writes one
            # for a bag with no messages)
            if check.counts is not None and (index_counts(entry) or {}) != check.counts and \
                    counts == check.counts:
                wrong.append("message index offsets")
            if wrong:
                scan.problem("summary", f"the chunk index entry of chunk {check.index} "
                             f"disagrees with the chunk ({', '.join(wrong)})")

    def check_statistics(self) -> None:
        scan, stats = self.scan, self.scan.statistics
        if stats is None:
            scan.problem("summary", "no statistics record")
            return
        if any(c.counts is None for c in scan.chunks):
            return  # nothing to compare with
        counts: dict[int, int] = {}
        for c in scan.chunks:
            for cid, n in (c.counts or {}).items():
                counts[cid] = counts.get(cid, 0) + n
        wrong = []
        if stats.message_count != sum(counts.values()):
            wrong.append(f"message_count {stats.message_count} (the chunks hold "
                         f"{sum(counts.values())})")
        if {k: v for k, v in stats.channel_message_counts.items() if v} != \
                {k: v for k, v in counts.items() if v}:
            wrong.append("channel_message_counts")
        if stats.chunk_count != len(scan.chunks):
            wrong.append(f"chunk_count {stats.chunk_count} (the file has {len(scan.chunks)})")
        times = [(c.start_ns, c.end_ns) for c in scan.chunks if c.counts]
        if times and (stats.start_ns, stats.end_ns) != (min(t[0] or 0 for t in times),
                                                        max(t[1] or 0 for t in times)):
            wrong.append("message start/end times")
        if stats.schema_count != len(scan.schemas) or stats.channel_count != len(
                scan.channels):
            wrong.append("schema/channel counts")
        if wrong:
            scan.problem("summary", "the statistics record disagrees with the chunks: "
                         + "; ".join(wrong))
