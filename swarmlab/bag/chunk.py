"""One chunk record, read whatever its header says: the CRC of its records is the arbiter.

`read_chunk` tries every way its header can be read (the stated compression-name length,
the standard ones, the record's outer length, the chunk index entry; the stated codec,
the one its data's magic names, none) and takes the first whose records match the chunk's
CRC (in a file without CRCs: that decodes to the stated size). So damage to the header's
fields costs nothing but a line in the report; damage to the records costs the chunk.
"""

from __future__ import annotations

import struct
from pathlib import Path
from typing import NamedTuple

from swarmlab.bag.findings import ChunkCheck, Definition
from swarmlab.bag.records import (
    CODECS,
    Buffer,
    ChunkIndex,
    Cursor,
    Op,
    RecordError,
    crc32,
    decompress,
    guess_codec,
    op_name,
    parse_channel,
    parse_chunk,
    parse_message,
    parse_schema,
)
from swarmlab.bag.summary import u64

__all__ = ["Found", "Records", "chunk_messages", "header_damage", "parse_records",
           "read_chunk"]

_LIMIT = 256 << 20  # the most a chunk may expand to, whatever its header says
_RECORD_HEAD = struct.Struct("<BQ")
_MESSAGE_HEAD = struct.Struct("<H4xQ")  # channel id, (sequence), log time


class Found(NamedTuple):
    data_start: int
    data_size: int
    codec: str
    raw: bytes  # the uncompressed records


def read_chunk(buf: Buffer, pos: int, limit: int, entry: ChunkIndex | None
               ) -> tuple[Found | None, str]:
    """(the first way of reading the chunk at `pos` that its CRC accepts, "") or (None,
    why none does). `entry`: its chunk index entry, if the summary has one."""
    body, stored = pos + 9, u64(buf, pos + 1)
    crc = int.from_bytes(buf[pos + 33:pos + 37], "little")
    stated_size = u64(buf, pos + 25)
    ways: list[tuple[int, int, str]] = []  # (data start, size, codec named)
    for clen in (None, 4, 3, 0):
        try:
            h = parse_chunk(buf, body, limit, clen)
            ways.append((h.data_start, h.data_size, h.compression))
        except RecordError:
            pass
        n = clen if clen is not None else int.from_bytes(buf[body + 28:body + 32], "little")
        start = body + 40 + n
        if n <= 16 and body + stored <= limit and start <= body + stored:
            ways.append((start, body + stored - start, ""))
    if entry is not None:
        start = body + 40 + len(entry.compression.encode())
        ways.append((start, entry.compressed_size, entry.compression))
    first_why = ""
    seen: set[tuple[int, int, str]] = set()
    cap = min(_LIMIT, max(stated_size, entry.uncompressed_size if entry else 0, 2 << 20))
    for start, size, named in ways:
        if size < 0 or start + size > limit:
            continue
        data = bytes(buf[start:start + size])
        for codec in dict.fromkeys([named, guess_codec(data), ""]):
            if codec not in CODECS or (start, size, codec) in seen:
                continue
            seen.add((start, size, codec))
            try:
                raw = decompress(data, codec, cap)
            except RecordError as exc:
                first_why = first_why or str(exc)
                continue
            if crc:
                computed = crc32(raw)
                if computed == crc:
                    return Found(start, size, codec, raw), ""
                first_why = first_why or (f"its records fail their CRC (stored 0x{crc:08x}, "
                                          f"computed 0x{computed:08x})")
            elif len(raw) == stated_size:
                return Found(start, size, codec, raw), ""
            else:
                first_why = first_why or (f"its records are {len(raw)} bytes, its header "
                                          f"says {stated_size}")
    return None, first_why or "its header does not parse"


def header_damage(buf: Buffer, pos: int, found: Found, opcode_ok: bool) -> list[str]:
    """The header fields of the chunk at `pos` that disagree with how it was read."""
    fields = []
    end = found.data_start + found.data_size
    stored_end = pos + 9 + u64(buf, pos + 1)
    if not opcode_ok:
        fields.append(f"opcode 0x{buf[pos]:02x} (a chunk is 0x06)")
    if stored_end != end:
        fields.append(f"record length {stored_end - pos - 9} (its records end at byte {end})")
    n = int.from_bytes(buf[pos + 37:pos + 41], "little")
    named = bytes(buf[pos + 41:pos + 41 + min(n, 16)])
    if n != len(found.codec) or named != found.codec.encode():
        fields.append(f"compression {named[:16]!r} (the data is {found.codec or 'raw'})")
    elif u64(buf, pos + 41 + n) != found.data_size:
        fields.append(f"records length {u64(buf, pos + 41 + n)} (they are "
                      f"{found.data_size} bytes)")
    if u64(buf, pos + 25) != len(found.raw):
        fields.append(f"uncompressed size {u64(buf, pos + 25)} (it is {len(found.raw)})")
    return fields


class Records(NamedTuple):
    counts: dict[int, int]  # channel id -> messages
    messages: list[tuple[int, int, int]]  # channel id, log time, offset in the records
    start_ns: int | None
    end_ns: int | None
    definitions: list[tuple[str, Definition]]  # ("schema" | "channel", definition)


def parse_records(raw: bytes) -> Records:
    """The records of a chunk (schemas, channels, messages); RecordError if one does not
    parse."""
    counts: dict[int, int] = {}
    times: list[int] = []
    messages: list[tuple[int, int, int]] = []
    definitions: list[tuple[str, Definition]] = []
    pos, size = 0, len(raw)
    head, message = _RECORD_HEAD.unpack_from, _MESSAGE_HEAD.unpack_from
    while pos < size:  # the hot loop of a long bag: millions of messages
        if size - pos < 9:
            raise RecordError(f"{size - pos} stray bytes at the end")
        op, length = head(raw, pos)
        end = pos + 9 + length
        if end > size:
            raise RecordError(f"a {op_name(op)} record at {pos} runs past the end")
        if op == Op.MESSAGE:
            if length < 22:
                raise RecordError(f"a message record of {length} bytes at {pos}")
            cid, log_time = message(raw, pos + 9)
            counts[cid] = counts.get(cid, 0) + 1
            messages.append((cid, log_time, pos))
            times.append(log_time)
            pos = end
            continue
        c = Cursor(raw, pos + 9, end)
        if op == Op.SCHEMA:
            sid, name, encoding, text = parse_schema(c)
            definitions.append(("schema", Definition(sid, name, encoding, text)))
        elif op == Op.CHANNEL:
            cid, sid, topic, encoding, meta = parse_channel(c)
            definitions.append(("channel", Definition(cid, topic, encoding, "", sid,
                                                      tuple(sorted(meta.items())))))
        else:
            raise RecordError(f"a {op_name(op)} record inside a chunk")
        pos = end
    first, last = (min(times), max(times)) if times else (None, None)
    return Records(counts, messages, first, last, definitions)


def chunk_messages(file: Path, check: ChunkCheck) -> list[tuple[int, int, bytes]]:
    """(channel id, log time, payload) of every message of a readable chunk, in file order.
    RecordError if the chunk no longer reads as the scan found it (the file changed)."""
    with file.open("rb") as f:
        f.seek(check.data_start)
        raw = decompress(f.read(check.data_size), check.codec, max(check.size, 1))
    if check.crc and crc32(raw) != check.crc:
        raise RecordError(f"chunk {check.index} of {file} changed since it was checked")
    out, pos = [], 0
    while pos < len(raw):
        op, end = raw[pos], pos + 9 + u64(raw, pos + 1)
        if op == Op.MESSAGE:
            c = Cursor(raw, pos + 9, end)
            cid, _seq, log_time, _pub = parse_message(c)
            out.append((cid, log_time, raw[c.pos:c.end]))
        pos = end
    return out
