"""`./swarm bag repair`: a valid bag from an MCAP file cut off without its summary and footer.

A recorder killed with SIGKILL leaves `bag.mcap` as far as its last flush (header, complete
chunks holding the schemas, channels and messages, each followed by its message indexes,
maybe half a record at the end) and no metadata.yaml; rosbags refuses such a file. Repair
reads every complete record from the start, stops at the first cut-off one, and writes the
recovered messages, unchanged and at their log times, into a new MCAP file with a summary,
footer and metadata.yaml. The cut-off original is kept beside it as `<name>.mcap.truncated`.
"""

from __future__ import annotations

import shutil
import struct
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path
from typing import BinaryIO

from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.rosbag2.metadata import parse_qos
from rosbags.rosbag2.storage_mcap import decompress
from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore

from swarmlab.bag.definitions import lab_typestore
from swarmlab.bag.errors import BagError
from swarmlab.bag.writer import BagWriter

__all__ = ["RepairReport", "repair_bag", "scan_mcap"]

MAGIC = b"\x89MCAP0\r\n"
_SCHEMA, _CHANNEL, _MESSAGE, _CHUNK, _DATA_END, _FOOTER = 0x03, 0x04, 0x05, 0x06, 0x0F, 0x02


@dataclass
class RepairReport:
    path: Path
    repaired: bool  # False: the bag was fine, nothing was rewritten
    messages: dict[str, int] = field(default_factory=dict)  # topic -> messages recovered
    chunks: int = 0
    dropped_bytes: int = 0  # the cut-off tail that held no complete record
    backup: Path | None = None


@dataclass
class _Scan:
    schemas: dict[int, tuple[str, str, str]] = field(default_factory=dict)  # name, enc, data
    channels: dict[int, tuple[int, str, dict[str, str]]] = field(default_factory=dict)
    chunks: int = 0
    end: int = 0  # file offset after the last complete record


def _string(b: BinaryIO) -> str:
    (n,) = struct.unpack("<I", b.read(4))
    return b.read(n).decode()


def _records(data: BinaryIO, size: int) -> Iterator[tuple[int, bytes, int]]:
    """(opcode, body, offset after it) of every complete record up to `size`."""
    while True:
        head = data.read(9)
        if len(head) < 9:
            return
        op, length = head[0], struct.unpack("<Q", head[1:])[0]
        if data.tell() + length > size:
            return
        body = data.read(length)
        if len(body) < length:
            return
        yield op, body, data.tell()


def _parse(op: int, body: bytes, scan: _Scan) -> tuple[int, int, bytes] | None:
    """Schemas and channels into `scan`; a message as (channel, log time, data)."""
    b = BytesIO(body)
    if op == _SCHEMA:
        (sid,) = struct.unpack("<H", b.read(2))
        name, encoding = _string(b), _string(b)
        scan.schemas[sid] = (name, encoding, _string(b))
    elif op == _CHANNEL:
        cid, sid = struct.unpack("<HH", b.read(4))
        topic, _encoding = _string(b), _string(b)
        (meta_len,) = struct.unpack("<I", b.read(4))
        end, meta = b.tell() + meta_len, {}
        while b.tell() < end:
            key = _string(b)
            meta[key] = _string(b)
        scan.channels[cid] = (sid, topic, meta)
    elif op == _MESSAGE:
        cid, _seq, log_time, _pub = struct.unpack("<HIQQ", b.read(22))
        return cid, log_time, b.read()
    return None


def scan_mcap(path: Path, scan: _Scan | None = None) -> Iterator[tuple[int, int, bytes]]:
    """Every complete message of an MCAP file, (channel, log time, data), in file order;
    `scan` collects the schemas and channels seen so far and where the readable part ends."""
    scan = scan if scan is not None else _Scan()
    size = path.stat().st_size
    with path.open("rb") as f:
        if f.read(8) != MAGIC:
            raise BagError(f"{path} is not an MCAP file (bad magic): nothing to repair")
        scan.end = 8
        for op, body, after in _records(f, size):
            if op in (_DATA_END, _FOOTER):
                break
            if op == _CHUNK:
                try:
                    start = struct.unpack("<QQQI", body[:28])
                    b = BytesIO(body[28:])
                    compression = _string(b)
                    (n,) = struct.unpack("<Q", b.read(8))
                    records = decompress(b.read(n), compression, start[2], start[3])
                except Exception:  # a damaged chunk: what came before it is all we have
                    break
                scan.chunks += 1
                inner = BytesIO(records)
                for iop, ibody, _ in _records(inner, len(records)):
                    msg = _parse(iop, ibody, scan)
                    if msg is not None:
                        yield msg
            else:
                msg = _parse(op, body, scan)
                if msg is not None:
                    yield msg
            scan.end = after


def _rihs01(name: str, encoding: str, text: str) -> str:
    """The type hash from the embedded definition (as rosbags' AnyReader checks it)."""
    store = get_typestore(Stores.EMPTY)
    try:
        if encoding == "ros2idl":
            sep = "=" * 80 + "\n"
            types = {}
            for part in text.split(sep)[1:] if text.startswith(sep) else [text]:
                types.update(get_types_from_idl(part.split("\n", 1)[1] if part.startswith(
                    "IDL: ") else part))
        else:
            types = get_types_from_msg(text, name)
        store.register(types)
        return store.hash_rihs01(name)
    except Exception:
        return lab_typestore().hash_rihs01(name)  # our own and the standard types


def _is_readable(bag_dir: Path) -> bool:
    if not (bag_dir / "metadata.yaml").exists():
        return False
    try:
        with AnyReader([bag_dir]):
            return True
    except (AnyReaderError, OSError, KeyError, ValueError):
        return False


def repair_bag(path: Path | str, force: bool = False) -> RepairReport:
    """Make the bag at `path` readable again (see the module docstring)."""
    bag_dir = Path(path)
    if bag_dir.is_file():
        bag_dir = bag_dir.parent
    if (bag_dir / "bag").is_dir() and not any(bag_dir.glob("*.mcap")):
        bag_dir = bag_dir / "bag"
    files = sorted(bag_dir.glob("*.mcap"))
    if len(files) != 1:
        raise BagError(f"{bag_dir}: expected one .mcap file to repair, found "
                       f"{[f.name for f in files]}")
    mcap = files[0]
    if not force and _is_readable(bag_dir):
        return RepairReport(bag_dir, repaired=False)
    scan = _Scan()
    report = RepairReport(bag_dir, repaired=True)
    tmp_root = Path(tempfile.mkdtemp(prefix=f".{bag_dir.name}.repair-", dir=bag_dir.parent))
    try:
        out = BagWriter(tmp_root / mcap.stem)
        connections = {}
        for cid, log_time, data in scan_mcap(mcap, scan):
            if cid not in connections:
                if cid not in scan.channels or scan.channels[cid][0] not in scan.schemas:
                    continue  # a message without its definition cannot be decoded
                sid, topic, meta = scan.channels[cid]
                name, encoding, text = scan.schemas[sid]
                qos = parse_qos(meta.get("offered_qos_profiles", ""))
                connections[cid] = out.add_topic(topic, name, qos, msgdef=text,
                                                 rihs01=_rihs01(name, encoding, text))
            out.write(connections[cid], log_time, data)
            topic = connections[cid].topic
            report.messages[topic] = report.messages.get(topic, 0) + 1
        out.close()
        report.chunks = scan.chunks
        report.dropped_bytes = mcap.stat().st_size - scan.end
        backup = mcap.with_name(mcap.name + ".truncated")
        mcap.replace(backup)
        report.backup = backup
        (tmp_root / mcap.stem / mcap.name).replace(mcap)
        (tmp_root / mcap.stem / "metadata.yaml").replace(bag_dir / "metadata.yaml")
    finally:
        shutil.rmtree(tmp_root, ignore_errors=True)
    return report
