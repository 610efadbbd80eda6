"""MCAP records, read defensively: every length is checked, every failure is a `RecordError`.

Only what the bag tools need of the MCAP spec (https://mcap.dev/spec): the record framing
(opcode u8, length u64, body), the bodies of the records our bags hold, and the chunk
codecs. Nothing here trusts a length field: a damaged file gives a `RecordError` naming the
field, never a `struct.error` or a huge allocation.
"""

from __future__ import annotations

import mmap
import struct
import sys
import zlib
from dataclasses import dataclass
from enum import IntEnum
from typing import TypeAlias

import lz4.frame  # type: ignore[import-untyped]

if sys.version_info >= (3, 14):
    from compression import zstd
else:
    from backports import zstd

__all__ = ["CODECS", "FOOTER_SIZE", "MAGIC", "Buffer", "ChunkHeader", "ChunkIndex", "Cursor",
           "Op", "RecordError", "Statistics", "crc32", "decompress", "guess_codec", "op_name",
           "parse_channel", "parse_chunk", "parse_chunk_index", "parse_message",
           "parse_message_index", "parse_schema", "parse_statistics"]

MAGIC = b"\x89MCAP0\r\n"
FOOTER_SIZE = 9 + 20 + 8  # the footer record and the closing magic
CODECS = ("zstd", "lz4", "")
_ZSTD_MAGIC, _LZ4_MAGIC = b"\x28\xb5\x2f\xfd", b"\x04\x22\x4d\x18"


class Op(IntEnum):
    HEADER = 0x01
    FOOTER = 0x02
    SCHEMA = 0x03
    CHANNEL = 0x04
    MESSAGE = 0x05
    CHUNK = 0x06
    MESSAGE_INDEX = 0x07
    CHUNK_INDEX = 0x08
    ATTACHMENT = 0x09
    ATTACHMENT_INDEX = 0x0A
    STATISTICS = 0x0B
    METADATA = 0x0C
    METADATA_INDEX = 0x0D
    SUMMARY_OFFSET = 0x0E
    DATA_END = 0x0F


OP_NAMES = {Op.HEADER: "header", Op.FOOTER: "footer", Op.SCHEMA: "schema",
            Op.CHANNEL: "channel", Op.MESSAGE: "message", Op.CHUNK: "chunk",
            Op.MESSAGE_INDEX: "message index", Op.CHUNK_INDEX: "chunk index",
            Op.ATTACHMENT: "attachment", Op.ATTACHMENT_INDEX: "attachment index",
            Op.STATISTICS: "statistics", Op.METADATA: "metadata",
            Op.METADATA_INDEX: "metadata index", Op.SUMMARY_OFFSET: "summary offset",
            Op.DATA_END: "data end"}


def op_name(op: int) -> str:
    return OP_NAMES.get(op, f"unknown record 0x{op:02x}")  # type: ignore[call-overload]


Buffer: TypeAlias = "bytes | mmap.mmap"


class RecordError(Exception):
    """A record does not parse: what was wrong, at which byte."""


_U16, _U32, _U64 = struct.Struct("<H"), struct.Struct("<I"), struct.Struct("<Q")


class Cursor:
    """Reads little-endian fields from `buf[pos:end]`, never past `end`."""

    def __init__(self, buf: Buffer, pos: int = 0, end: int | None = None) -> None:
        self.buf, self.pos = buf, pos
        self.end = len(buf) if end is None else min(end, len(buf))

    def _take(self, n: int, what: str) -> int:
        if n < 0 or self.pos + n > self.end:
            raise RecordError(f"{what} at byte {self.pos} runs past the record's end "
                              f"({self.end})")
        at = self.pos
        self.pos += n
        return at

    def u8(self, what: str = "u8") -> int:
        return self.buf[self._take(1, what)]

    def u16(self, what: str = "u16") -> int:
        return int(_U16.unpack_from(self.buf, self._take(2, what))[0])

    def u32(self, what: str = "u32") -> int:
        return int(_U32.unpack_from(self.buf, self._take(4, what))[0])

    def u64(self, what: str = "u64") -> int:
        return int(_U64.unpack_from(self.buf, self._take(8, what))[0])

    def raw(self, n: int, what: str = "bytes") -> bytes:
        at = self._take(n, what)
        return bytes(self.buf[at:at + n])

    def string(self, what: str = "string") -> str:
        n = self.u32(f"{what} length")
        data = self.raw(n, what)
        try:
            return data.decode()
        except UnicodeDecodeError as exc:
            raise RecordError(f"{what} is not UTF-8 ({exc.reason})") from None

    def string_map(self, what: str = "map") -> dict[str, str]:
        n = self.u32(f"{what} length")
        at = self._take(n, what)
        inner, out = Cursor(self.buf, at, at + n), {}
        while inner.pos < inner.end:
            key = inner.string(f"{what} key")
            out[key] = inner.string(f"{what} value")
        return out

    def left(self) -> int:
        return self.end - self.pos


@dataclass(frozen=True)
class ChunkHeader:
    """A chunk record's fields; `data` is where its (compressed) records lie in the file."""

    start_ns: int
    end_ns: int
    uncompressed_size: int
    crc: int
    compression: str
    data_start: int
    data_size: int

    @property
    def end(self) -> int:
        """File offset after the chunk's records (where the record ends if it is intact)."""
        return self.data_start + self.data_size


def parse_chunk(buf: Buffer, body: int, end: int, compression_length: int | None
                = None) -> ChunkHeader:
    """The chunk whose body starts at `body` (bounded by `end`). `compression_length`
    overrides the stored length of the compression string (to read past a damaged one)."""
    c = Cursor(buf, body, end)
    start, stop, size, crc = c.u64("start time"), c.u64("end time"), c.u64("size"), c.u32()
    n = c.u32("compression length")
    if compression_length is not None:
        n = compression_length
    if n > 16:
        raise RecordError(f"chunk compression name of {n} bytes")
    try:
        compression = c.raw(n, "compression").decode()
    except UnicodeDecodeError:
        compression = "?"
    data_size = c.u64("records length")
    if data_size > c.left():
        raise RecordError(f"chunk records of {data_size} bytes at byte {c.pos} run past "
                          f"the end ({c.end})")
    return ChunkHeader(start, stop, size, crc, compression, c.pos, data_size)


def guess_codec(data: bytes) -> str:
    """The codec whose frame magic `data` starts with ('' if none)."""
    if data[:4] == _ZSTD_MAGIC:
        return "zstd"
    if data[:4] == _LZ4_MAGIC:
        return "lz4"
    return ""


def decompress(data: bytes, compression: str, limit: int) -> bytes:
    """The records of a chunk, at most `limit` bytes; RecordError if they do not decode."""
    if compression == "":
        return data
    try:
        if compression == "zstd":
            out, rest = [], data
            total = 0
            while rest:
                d = zstd.ZstdDecompressor()
                part = d.decompress(rest, max_length=limit - total + 1)
                total += len(part)
                out.append(part)
                if total > limit:
                    raise RecordError(f"zstd data expands past {limit} bytes")
                if not d.eof:
                    raise RecordError("zstd data ends inside a frame")
                rest = d.unused_data
            return b"".join(out)
        if compression == "lz4":
            d4 = lz4.frame.LZ4FrameDecompressor()
            part = d4.decompress(data, max_length=limit + 1)
            if len(part) > limit:
                raise RecordError(f"lz4 data expands past {limit} bytes")
            if not d4.eof:
                raise RecordError("lz4 data ends inside a frame")
            return bytes(part)
    except RecordError:
        raise
    except Exception as exc:  # the codecs' own errors (ZstdError, RuntimeError, ...)
        raise RecordError(f"{compression} data does not decode: {exc}") from None
    raise RecordError(f"unknown chunk compression {compression!r}")


def crc32(data: bytes | memoryview) -> int:
    """CRC32 as MCAP stores it (zlib's, unsigned)."""
    return zlib.crc32(data) & 0xFFFFFFFF


def parse_schema(c: Cursor) -> tuple[int, str, str, str]:
    """(id, name, encoding, definition text)."""
    sid = c.u16("schema id")
    name, encoding = c.string("schema name"), c.string("schema encoding")
    return sid, name, encoding, c.string("schema data")


def parse_channel(c: Cursor) -> tuple[int, int, str, str, dict[str, str]]:
    """(id, schema id, topic, message encoding, metadata)."""
    cid, sid = c.u16("channel id"), c.u16("schema id")
    topic, encoding = c.string("topic"), c.string("message encoding")
    return cid, sid, topic, encoding, c.string_map("channel metadata")


def parse_message(c: Cursor) -> tuple[int, int, int, int]:
    """(channel id, sequence, log time, publish time); the payload is `c.buf[c.pos:c.end]`."""
    return c.u16("channel id"), c.u32("sequence"), c.u64("log time"), c.u64("publish time")


def parse_message_index(c: Cursor) -> tuple[int, list[tuple[int, int]]]:
    """(channel id, [(log time, offset in the chunk's records)])."""
    cid = c.u16("channel id")
    n = c.u32("message index length")
    if n % 16 or n > c.left():
        raise RecordError(f"message index entries of {n} bytes")
    entries = [(c.u64(), c.u64()) for _ in range(n // 16)]
    return cid, entries


@dataclass(frozen=True)
class ChunkIndex:
    start_ns: int
    end_ns: int
    offset: int
    length: int
    message_index_offsets: dict[int, int]
    message_index_length: int
    compression: str
    compressed_size: int
    uncompressed_size: int


def parse_chunk_index(c: Cursor) -> ChunkIndex:
    start, end, offset, length = c.u64(), c.u64(), c.u64("chunk offset"), c.u64("length")
    n = c.u32("message index offsets length")
    if n % 10 or n > c.left():
        raise RecordError(f"message index offsets of {n} bytes")
    offsets = {}
    for _ in range(n // 10):
        cid = c.u16()
        offsets[cid] = c.u64()
    mi_length = c.u64("message index length")
    compression = c.string("compression")
    return ChunkIndex(start, end, offset, length, offsets, mi_length, compression, c.u64(),
                      c.u64())


@dataclass(frozen=True)
class Statistics:
    message_count: int
    schema_count: int
    channel_count: int
    attachment_count: int
    metadata_count: int
    chunk_count: int
    start_ns: int
    end_ns: int
    channel_message_counts: dict[int, int]


def parse_statistics(c: Cursor) -> Statistics:
    fields = (c.u64("message count"), c.u16("schema count"), c.u32("channel count"),
              c.u32("attachment count"), c.u32("metadata count"), c.u32("chunk count"),
              c.u64("start time"), c.u64("end time"))
    n = c.u32("channel message counts length")
    if n % 10 or n > c.left():
        raise RecordError(f"channel message counts of {n} bytes")
    counts = {}
    for _ in range(n // 10):
        cid = c.u16()
        counts[cid] = c.u64()
    return Statistics(*fields, counts)
