"""Every record of an MCAP file, checked: which chunks are intact, which are not, and why.

`scan_mcap(file)` never raises for what is in the file (only for an unreadable path). It
reads the footer and the summary first (for the chunk index), then walks the data section
record by record. A chunk counts as intact when its records decompress and match their CRC
(`uncompressed_crc`); the CRC is the arbiter, so a chunk whose header fields (opcode,
length, times, sizes, codec name) are damaged is still read, the other ways its header can
be read tried in turn, and each damaged field reported. Where the record framing is lost
the walk goes on at the next chunk the chunk index lists, or the next bytes that parse as a
chunk. Every other structure is cross-checked: message indexes against their chunk's
records, the chunk index and statistics against the chunks, the summary against its CRC,
the data section against `DataEnd.data_section_crc`.
"""

from __future__ import annotations

import bisect
import mmap
import re
from pathlib import Path

from swarmlab.bag.chunk import chunk_messages, header_damage, parse_records, read_chunk
from swarmlab.bag.findings import (
    CUT,
    DAMAGED,
    OK,
    UNVERIFIED,
    ChunkCheck,
    Definition,
    FileScan,
    Problem,
    index_counts,
)
from swarmlab.bag.records import (
    CODECS,
    FOOTER_SIZE,
    MAGIC,
    Buffer,
    Cursor,
    Op,
    RecordError,
    crc32,
    op_name,
    parse_channel,
    parse_chunk,
    parse_message,
    parse_message_index,
    parse_schema,
)
from swarmlab.bag.summary import Summary, u64

__all__ = ["ChunkCheck", "Definition", "FileScan", "Problem", "chunk_messages", "scan_mcap",
           "summary_problem"]

_DATA_OPS = {Op.CHUNK, Op.MESSAGE_INDEX, Op.DATA_END, Op.METADATA, Op.ATTACHMENT,
             Op.SCHEMA, Op.CHANNEL, Op.MESSAGE}


class _Scanner:
    """The walk through the data section, with the summary `sm` read before it."""

    def __init__(self, buf: Buffer, scan: FileScan, sm: Summary) -> None:
        self.buf, self.scan, self.size, self.sm = buf, scan, scan.size, sm
        self.index_offsets = sorted(sm.index)
        self.data_end: int | None = None  # offset of the data end record
        self.last_chunk: ChunkCheck | None = None

    def walk(self, limit: int) -> None:
        buf, scan = self.buf, self.scan
        pos = self.header(limit)
        while pos is not None and pos < limit:
            if limit - pos < 9:
                pos = self.lost(pos, limit, f"{limit - pos} bytes of a record header")
                continue
            op, length = buf[pos], u64(buf, pos + 1)
            end = pos + 9 + length
            if pos in self.sm.index or (op == Op.CHUNK and self.chunk_record(pos, limit)):
                pos = self.chunk(pos, limit, opcode_ok=op == Op.CHUNK)
                continue
            if op == Op.CHUNK:  # e.g. a message index whose opcode was hit
                scan.problem(self.here(), "a record with a chunk's opcode that is no chunk "
                             "(its header does not parse, and no CRC proves it one; a damaged "
                             "opcode?)", pos)
                if end <= limit and self.plausible(end, limit):
                    scan.skipped += end - pos
                    pos = end
                else:
                    pos = self.lost(pos + 1, limit, "a damaged record", start=pos)
                continue
            if op == Op.DATA_END and length == 4 and end <= limit:
                self.end_chunk()
                self.data_end = pos
                stored = int.from_bytes(buf[pos + 9:pos + 13], "little")
                if stored:
                    computed = crc32(buf[0:pos])
                    scan.data_crc = "ok" if computed == stored else "mismatch"
                    if computed != stored:
                        scan.problem("data section", f"fails its CRC (stored 0x{stored:08x}, "
                                     f"computed 0x{computed:08x})")
                if end != limit and self.sm.start:
                    scan.problem("data end", f"the record ends at byte {end}, the summary "
                                 f"starts at {limit}", pos)
                return
            if op not in _DATA_OPS and self.plausible(pos, limit) and \
                    not self.looks_like_chunk(pos, limit) and \
                    not self.chunk_within(pos + 1, end, limit):
                scan.problem(self.here(), f"a {op_name(op)} record (opcode 0x{op:02x}) where "
                             f"none belongs: a damaged opcode?", pos)
                scan.skipped += end - pos
                pos = end
                continue
            if op in _DATA_OPS and end <= limit and not self.swallows_chunk(pos, end) and \
                    self.plausible(end, limit) and not (
                    op == Op.MESSAGE and self.looks_like_chunk(pos, limit)):
                try:
                    self.record(op, pos, end)
                    pos = end
                    continue
                except RecordError as exc:
                    if self.looks_like_chunk(pos, limit):
                        pos = self.chunk(pos, limit, opcode_ok=False)
                        continue
                    scan.problem(self.here(op_name(op)), f"does not parse: {exc}", pos)
                    pos = end
                    continue
            if self.looks_like_chunk(pos, limit):
                pos = self.chunk(pos, limit, opcode_ok=False)
                continue
            pos = self.lost(pos + 1, limit, f"a {op_name(op)} record with a length of "
                            f"{length} bytes", start=pos)
        self.end_chunk()
        if self.data_end is None and self.sm.closed and pos is not None:
            scan.problem("data end", "no data end record before the summary", limit)

    def header(self, limit: int) -> int | None:
        buf, scan = self.buf, self.scan
        if limit < 17:
            self.lost(8, limit, "the header")
            return None
        op, length = buf[8], u64(buf, 9)
        end = 17 + length
        if op == Op.HEADER and end <= limit:
            try:
                c = Cursor(buf, 17, end)
                scan.profile = c.string("profile")
                scan.library = c.string("library")
                if scan.profile != "ros2":
                    profile = f"profile {scan.profile!r}" if scan.profile else "no profile"
                    scan.problem("header", f"{profile}, expected 'ros2' "
                                 f"(rosbags reads only ros2 files)", 8)
                if self.plausible(end, limit):
                    return end
            except RecordError as exc:
                scan.problem("header", f"does not parse: {exc}", 8)
                if self.plausible(end, limit):
                    return end
        scan.problem("header", "the header record is damaged", 8)
        return self.lost(9, limit, "the header", start=8)

    def chunk_record(self, pos: int, limit: int) -> bool:
        """Whether the record at `pos` (opcode 0x06) is a chunk: one the chunk index does not
        list is only if its CRC proves it; without an index, also if its header is
        well-formed (a chunk whose data is damaged)."""
        if self.looks_like_chunk(pos, limit):
            return True
        if self.sm.index and self.sm.ok:
            return False
        buf, body = self.buf, pos + 9
        if body + 40 > self.size:
            return not self.sm.closed  # a chunk cut off inside its header
        n = int.from_bytes(buf[body + 28:body + 32], "little")
        if n > 16 or bytes(buf[body + 32:body + 32 + n]).decode(errors="replace") not in CODECS:
            return False
        end = body + 40 + n + u64(buf, body + 32 + n)  # where its records say it ends
        return end == body + u64(buf, pos + 1) and (end <= self.size or not self.sm.closed)

    def swallows_chunk(self, pos: int, end: int) -> bool:
        """Whether [pos, end) would hold the start of a chunk the chunk index lists."""
        i = bisect.bisect_right(self.index_offsets, pos)
        return i < len(self.index_offsets) and self.index_offsets[i] < end

    def chunk_within(self, pos: int, end: int, limit: int) -> bool:
        """Whether a chunk starts in [pos, end): one the chunk index lists, or (the index
        lost, e.g. in a cut-off file) bytes whose CRC proves them one, so that skipping a
        stray record by its damaged length cannot swallow intact chunks."""
        if self.swallows_chunk(pos, end):
            return True
        at = pos
        while (at := self.buf.find(b"\x06", at, min(end, limit))) >= 0:
            if self.looks_like_chunk(at, limit):
                return True
            at += 1
        return False

    def plausible(self, pos: int, limit: int, depth: int = 0) -> bool:
        """Whether a record can start at `pos` (or the data section end there)."""
        if pos == limit or pos in self.sm.index:
            return True
        if pos + 9 > limit:
            return not self.sm.closed  # the cut-off start of a record
        op, end = self.buf[pos], pos + 9 + u64(self.buf, pos + 1)
        if end <= limit and not self.swallows_chunk(pos, end):
            if op in _DATA_OPS:
                return True
            # an opcode MCAP readers would skip: only if a known record follows it
            return op != 0 and depth == 0 and self.plausible(end, limit, 1)
        if op == Op.DATA_END and pos + 13 == limit and self.sm.start:
            return True  # the data end, where the footer says it is (its length damaged)
        if op in _DATA_OPS and not self.sm.closed:  # the record cut off at the end
            return True
        return self.looks_like_chunk(pos, limit)  # a chunk with a damaged opcode or length

    def record(self, op: int, pos: int, end: int) -> None:
        """A data-section record other than a chunk or the data end."""
        c = Cursor(self.buf, pos + 9, end)
        if op == Op.MESSAGE_INDEX:
            cid, entries = parse_message_index(c)
            if self.last_chunk is None:
                raise RecordError("a message index before any chunk")
            self.last_chunk.message_index[cid] = entries
        elif op == Op.SCHEMA:
            sid, name, encoding, text = parse_schema(c)
            self.define(self.scan.schemas, Definition(sid, name, encoding, text), pos)
        elif op == Op.CHANNEL:
            cid, sid, topic, encoding, meta = parse_channel(c)
            self.define(self.scan.channels, Definition(cid, topic, encoding, "", sid,
                                                       tuple(sorted(meta.items()))), pos)
        elif op == Op.MESSAGE:
            parse_message(c)
            self.scan.loose_messages += 1
        elif op == Op.METADATA:
            c.string("metadata name")
            c.string_map("metadata")
        elif op == Op.DATA_END:
            raise RecordError(f"a data end record of {end - pos - 9} bytes (it has 4)")
        # attachments: nothing to check but their framing

    def here(self, what: str = "data section") -> str:
        """Where a problem of the data section is: after which chunk."""
        last = self.last_chunk
        return f"{what} after chunk at byte {last.offset}" if last is not None else what

    def define(self, into: dict[int, Definition], d: Definition, pos: int) -> None:
        old = into.get(d.id)
        if old is not None and old != d:
            kind = "schema" if into is self.scan.schemas else "channel"
            self.scan.problem(kind, f"{kind} {d.id} is defined twice, differently", pos)
        into.setdefault(d.id, d)

    def lost(self, pos: int, limit: int, what: str, start: int | None = None) -> int | None:
        """Framing is lost at `start` (or `pos`): go on at the next chunk after `pos`."""
        start = pos if start is None else start
        nxt = self.next_chunk(pos, limit)
        scan = self.scan
        if nxt is None:
            gap = limit - start
            if self.sm.closed:
                scan.skipped += gap
                where = "data end" if gap == 13 and self.sm.start else self.here()
                scan.problem(where, f"{gap} bytes do not parse ({what})", start)
            else:
                scan.tail += gap
                scan.problem("end of file", f"cut off at byte {self.size}: {gap} bytes of an "
                             f"incomplete record ({what}) follow the last complete one", start)
            return None
        scan.skipped += nxt - start
        scan.problem(self.here(), f"bytes {start} - {nxt} do not parse ({what}); the walk "
                     f"goes on at chunk at byte {nxt}", start)
        return nxt

    def next_chunk(self, pos: int, limit: int) -> int | None:
        listed = [o for o in self.sm.index if pos <= o < limit]
        first = min(listed) if listed else limit
        at = pos
        while True:
            at = self.buf.find(b"\x06", at, first)
            if at < 0:
                break
            if self.looks_like_chunk(at, limit):
                return at
            at += 1
        return first if listed else None

    def looks_like_chunk(self, pos: int, limit: int) -> bool:
        """A chunk record at `pos` whose records match a (nonzero) CRC."""
        if pos + 9 + 40 > limit:
            return False
        crc = int.from_bytes(self.buf[pos + 33:pos + 37], "little")
        if not crc:
            try:  # no CRC to prove it: only a well-formed chunk record counts
                h = parse_chunk(self.buf, pos + 9, limit)
            except RecordError:
                return False
            return (self.buf[pos] == Op.CHUNK and h.compression in CODECS
                    and h.end == pos + 9 + u64(self.buf, pos + 1))
        return read_chunk(self.buf, pos, limit, self.sm.index.get(pos))[0] is not None

    def chunk(self, pos: int, limit: int, opcode_ok: bool) -> int | None:
        buf, scan = self.buf, self.scan
        self.end_chunk()
        check = ChunkCheck(pos, DAMAGED)
        self.last_chunk = check
        scan.chunks.append(check)
        check.crc = int.from_bytes(buf[pos + 33:pos + 37], "little") if pos + 37 <= limit \
            else 0
        entry = self.sm.index.get(pos)
        if pos + 9 + 40 > limit or pos + 9 + u64(buf, pos + 1) > self.size:
            if not self.sm.closed and entry is None:
                check.status = CUT
        if pos + 25 <= limit:
            check.start_ns, check.end_ns = u64(buf, pos + 9), u64(buf, pos + 17)
        if entry is not None and self.sm.ok:
            check.start_ns, check.end_ns = entry.start_ns, entry.end_ns
        found, why = read_chunk(buf, pos, limit, entry)
        stored_end = pos + 9 + u64(buf, pos + 1)
        if found is None:
            check.why = why if check.status != CUT else (
                f"the file ends at byte {self.size}, inside it")
            nxt = self.next_chunk(pos + 1, limit) if check.status == CUT else None
            if nxt is not None:  # a damaged length, not the end of the file
                check.status, check.why = DAMAGED, why
            if check.status == CUT:
                scan.tail += limit - pos
                check.end = limit
                scan.problem(f"chunk at byte {pos}", check.why, pos, pos)
                return None
            scan.problem(f"chunk at byte {pos}", why, pos, pos)
            if entry is not None and (counts := index_counts(entry)):
                check.counts, check.counts_from = counts, "chunk index"
            for nxt in (stored_end, entry.offset + entry.length if entry else None):
                if nxt is not None and pos < nxt <= limit and self.plausible(nxt, limit):
                    check.end = nxt
                    return nxt
            return self.lost(pos + 1, limit, "the chunk's framing", start=pos)
        start, size, codec, raw = found
        check.status = OK if check.crc else UNVERIFIED
        check.data_start, check.data_size, check.codec, check.size = start, size, codec, len(raw)
        check.end = start + size
        damage = header_damage(buf, pos, found, opcode_ok)
        if damage:
            scan.problem(f"chunk at byte {pos}", "header damaged (its records are intact): "
                         + "; ".join(damage), pos, pos)
        self.chunk_records(check, raw)
        return check.end

    def chunk_records(self, check: ChunkCheck, raw: bytes) -> None:
        scan, where = self.scan, f"chunk at byte {check.offset}"
        try:
            records = parse_records(raw)
        except RecordError as exc:
            check.status, check.why = DAMAGED, f"its records do not parse: {exc}"
            scan.problem(where, check.why, check.offset, check.offset)
            return
        for kind, d in records.definitions:
            self.define(scan.schemas if kind == "schema" else scan.channels, d, check.offset)
        check.counts, check.counts_from = records.counts, "records"
        check.messages = records.messages
        header = (u64(self.buf, check.offset + 9), u64(self.buf, check.offset + 17))
        if records.counts and header != (records.start_ns, records.end_ns):
            scan.problem(where, f"header damaged (its records are intact): message times "
                         f"{header[0]} - {header[1]} ns, its records span {records.start_ns} "
                         f"- {records.end_ns}", check.offset, check.offset)
        if records.counts:
            check.start_ns, check.end_ns = records.start_ns, records.end_ns

    def end_chunk(self) -> None:
        """The chunk before is complete with its message indexes: check them, then let go
        of its message list (a long bag holds millions)."""
        check, self.last_chunk = self.last_chunk, None
        if check is None:
            return
        if check.readable and (check.message_index or self.expects_message_index(check)):
            self.check_message_index(check)
        check.messages = []

    def expects_message_index(self, check: ChunkCheck) -> bool:
        """Whether message indexes should follow the chunk: the chunk index says so, or
        (without one) the chunks before it had them."""
        entry = self.sm.index.get(check.offset)
        if entry is not None:
            return bool(entry.message_index_offsets)
        return bool(check.counts) and any(c.message_index for c in self.scan.chunks)

    def finish(self) -> None:
        scan = self.scan
        for d in self.sm.schemas.values():
            self.compare(scan.schemas, d, "schema")
        for d in self.sm.channels.values():
            self.compare(scan.channels, d, "channel")
        for check in scan.chunks:
            if not check.readable and check.message_index and (
                    check.counts is None or check.counts_from == "chunk index"):
                check.counts = {cid: len(e) for cid, e in check.message_index.items()}
                check.counts_from = "message index"
        listed = {c.offset for c in scan.chunks}
        for offset, entry in sorted(self.sm.index.items()):
            if offset not in listed:
                check = ChunkCheck(offset, DAMAGED, "the chunk index lists a chunk here, but "
                                   "no chunk record was found", end=offset + entry.length,
                                   start_ns=entry.start_ns, end_ns=entry.end_ns)
                check.counts = index_counts(entry)
                check.counts_from = "chunk index" if check.counts else ""
                scan.chunks.append(check)
                scan.problem(f"chunk at byte {offset}", check.why, offset, offset)
        scan.chunks.sort(key=lambda c: c.offset)
        for i, check in enumerate(scan.chunks):
            check.index = i
        if self.sm.footer_at is not None and self.sm.start:
            self.sm.check_index()
            self.sm.check_statistics()
        numbers = {c.offset: c.index for c in scan.chunks}
        def number(m: re.Match[str]) -> str:
            return f"chunk {numbers[int(m[1])]}" if int(m[1]) in numbers else m[0]

        for p in scan.problems:
            p.where = re.sub(r"chunk at byte (\d+)", number, p.where)
            p.what = re.sub(r"chunk at byte (\d+)", number, p.what)
        for check in scan.chunks:
            counts = check.counts or {}
            for cid in sorted(c for c in counts if check.readable and c not in scan.channels):
                scan.problem(f"chunk {check.index}", f"{counts[cid]} messages on channel "
                             f"{cid}, which no intact record defines", check.offset)

    def compare(self, into: dict[int, Definition], d: Definition, kind: str) -> None:
        old = into.get(d.id)
        if old is None:
            into[d.id] = d  # e.g. the chunk that defined it is damaged
        elif old != d:
            self.scan.problem("summary", f"the {kind} record {d.id} ({old.name}) differs from "
                              f"the one in the data section")

    def check_message_index(self, check: ChunkCheck) -> None:
        mine: dict[int, list[tuple[int, int]]] = {}
        for cid, t, offset in check.messages:
            mine.setdefault(cid, []).append((t, offset))
        bad = [cid for cid in sorted(set(mine) | set(check.message_index))
               if sorted(mine.get(cid, [])) != sorted(check.message_index.get(cid, []))]
        if bad:
            names = [d.name if (d := self.scan.channels.get(cid)) else f"channel {cid}"
                     for cid in bad]
            self.scan.problem(f"chunk at byte {check.offset}", f"its message index disagrees "
                              f"with its records (the records are intact) for "
                              f"{', '.join(names)}", check.offset, check.offset)


def _open_check(buf: Buffer, scan: FileScan) -> bool:
    """Whether `buf` is an MCAP file (one damaged byte of the magic is still one if its
    header record follows; so is a file whose start is damaged but whose end is an MCAP
    file's); else `scan.unreadable` says why."""
    size = scan.size
    if buf[:8] != MAGIC:
        if (size < 17 or sum(a != b for a, b in zip(buf[:8], MAGIC, strict=True)) > 2
                or buf[8] != Op.HEADER) and (size < 16 or buf[size - 8:size] != MAGIC):
            scan.unreadable = "not an MCAP file (it does not start with the MCAP magic)"
            return False
        scan.problem("file", "the opening magic is damaged", 0)
    return True


def scan_mcap(file: Path) -> FileScan:
    """Check every record of the MCAP file `file` (see the module docstring)."""
    size = file.stat().st_size
    scan = FileScan(file, size)
    if size == 0:
        scan.unreadable = "the file is empty"
        return scan
    with file.open("rb") as f, mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as buf:
        if not _open_check(buf, scan):
            return scan
        sm = Summary(buf, scan)
        limit = sm.locate()
        s = _Scanner(buf, scan, sm)
        s.walk(limit)
        if s.data_end is not None and not sm.start and s.data_end + 13 < limit:
            # the footer does not say where the summary is: it follows the data end
            sm.read(s.data_end + 13, sm.summary_end if sm.summary_end is not None else size)
        if sm.footer_at is None and sm.summary_end is not None:
            pass  # the footer record is damaged: said so
        elif sm.footer_at is None and s.data_end is not None:
            scan.problem("footer", "missing or damaged: the file ends without a valid footer",
                         max(0, size - FOOTER_SIZE))
        elif sm.footer_at is None:
            scan.problem("end of file", f"the file ends at byte {size} without its summary "
                         f"and footer: it was cut off (recorder killed?)")
        sm.check_groups()
        s.finish()
    return scan


def summary_problem(file: Path) -> tuple[str | None, FileScan]:
    """(what is wrong with the file's footer or summary, or None; a scan of just those,
    whose schemas and channels are the summary's): a cheap check before a reader trusts
    the chunk index and statistics."""
    size = file.stat().st_size
    scan = FileScan(file, size)
    if size == 0:
        return "the file is empty", scan
    with file.open("rb") as f, mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as buf:
        if not _open_check(buf, scan):
            return scan.unreadable, scan
        sm = Summary(buf, scan)
        sm.locate()
        if sm.footer_at is None:
            scan.problem("end of file", f"the file ends at byte {size} without a valid "
                         f"footer: it was cut off (recorder killed?) or its end is damaged")
        sm.check_groups()
        scan.schemas, scan.channels = sm.schemas, sm.channels
    return (scan.problems[0].text() if scan.problems else None), scan
