"""Writing a bag: a rosbag2 directory (format 9) with one MCAP file, message by message.

The bytes given to `write` go into the file as they are (CDR, no round trip). MCAP chunks
are zstd-compressed; `flush` ends the chunk under way and hands it to the operating system,
so a recorder killed later loses only what came after its last flush, and
`swarmlab.bag.repair` can rebuild a valid bag from the flushed chunks.

Integrity: the MCAP file is written by the `mcap` package (foxglove's reference Python
writer), which stores a CRC32 of every chunk's uncompressed records (`uncompressed_crc`),
of the whole data section (`DataEnd.data_section_crc`) and of the summary (`Footer.
summary_crc`); `swarmlab.bag.verify` checks all three. rosbags' own MCAP writer leaves every
CRC at 0. The `mcap` writer does what the recorder needs: `flush()` ends the chunk under way
mid-chunk (a public call), messages go in as given bytes at the log time given, schemas as
`ros2msg` text. The rosbag2 side (connections, QoS, metadata.yaml) stays rosbags' `Writer`,
with the `mcap` writer plugged in as its storage, so the directory and metadata.yaml are
exactly what rosbags and `ros2 bag` expect. So no CRC is computed here: the library that
defines the format computes them, and the recorder's properties (raw bytes, periodic flush,
log time = simulated stamp, embedded definitions) need nothing it lacks. Its zstd codec is
the `zstandard` package (pinned beside it). Cost: about 1.3 us more CPU per message than
rosbags' writer (`./swarm bench recorder`), some 2 % of the recorder's 70-85 us.
"""

from __future__ import annotations

import errno
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, BinaryIO, ClassVar

from mcap.writer import CompressionType
from mcap.writer import Writer as McapFileWriter
from rosbags.interfaces import (
    Connection,
    ConnectionExtRosbag2,
    MessageDefinitionFormat,
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2 import Writer, WriterError
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode, StoragePlugin

from swarmlab.bag.definitions import message_definition
from swarmlab.bag.errors import BagError, DiskFullError

if TYPE_CHECKING:
    from collections.abc import Mapping

    from rosbags.typesys.store import Typestore

__all__ = ["CHUNK_SIZE", "BagWriter", "McapStorage", "offered_qos"]

CHUNK_SIZE = 1 << 20  # uncompressed bytes per chunk, as rosbags and rosbag2 write them
_DEFAULT_TIME = QosTime(0, 0)


def offered_qos(depth: int, transient_local: bool, reliable: bool = True) -> Qos:
    """The QoS a topic's publisher offers, as rosbag2 records it (for `ros2 bag play`)."""
    return Qos(QosHistory.KEEP_LAST, depth,
               QosReliability.RELIABLE if reliable else QosReliability.BEST_EFFORT,
               QosDurability.TRANSIENT_LOCAL if transient_local else QosDurability.VOLATILE,
               _DEFAULT_TIME, _DEFAULT_TIME, QosLiveliness.AUTOMATIC, _DEFAULT_TIME, False)


class McapStorage:
    """rosbags' storage-writer interface over the `mcap` package's writer, with every CRC."""

    def __init__(self, path: Path, compression: CompressionMode) -> None:
        self.path = path / f"{path.name}.mcap"
        self.bio: BinaryIO = self.path.open("xb")
        codec = CompressionType.ZSTD if compression == CompressionMode.STORAGE else \
            CompressionType.NONE
        self.mcap = McapFileWriter(self.bio, chunk_size=CHUNK_SIZE, compression=codec,
                                   enable_crcs=True, enable_data_crcs=True)
        self.mcap.start(profile="ros2", library="swarmlab (mcap-python, rosbags)")
        self._schemas: dict[str, int] = {}
        self._channels: dict[int, int] = {}  # rosbags connection id -> MCAP channel id

    def add_msgtype(self, connection: Connection) -> None:
        encoding = ("ros2msg" if connection.msgdef.format == MessageDefinitionFormat.MSG
                    else "ros2idl")
        self._schemas[connection.msgtype] = self.mcap.register_schema(
            connection.msgtype, encoding, connection.msgdef.data.encode())

    def add_connection(self, connection: Connection, offered_qos_profiles: str) -> None:
        ext = connection.ext
        encoding = ext.serialization_format if isinstance(ext, ConnectionExtRosbag2) else "cdr"
        # As rosbag2's MCAP plugin writes them (Jazzy): the QoS and the type hash.
        metadata = {"offered_qos_profiles": offered_qos_profiles,
                    "topic_type_hash": connection.digest}
        self._channels[connection.id] = self.mcap.register_channel(
            connection.topic, encoding, self._schemas[connection.msgtype], metadata)

    def write(self, connection: Connection, timestamp: int, data: bytes | memoryview) -> None:
        payload = data if isinstance(data, bytes) else bytes(data)
        self.mcap.add_message(self._channels[connection.id], timestamp, payload, timestamp)

    def flush(self) -> None:
        self.mcap.flush()

    def close(self, version: int, metadata: str) -> None:
        del version
        self.mcap.flush()
        # rosbag2 keeps its metadata.yaml inside the file too (ros2 bag reindex reads it).
        self.mcap.add_metadata("rosbag2", {"serialized_metadata": metadata})
        self.mcap.finish()
        self.bio.close()

    def abort(self) -> None:
        self.bio.close()


class _Rosbag2Writer(Writer):
    STORAGE_PLUGINS: ClassVar[Mapping[StoragePlugin, type[McapStorage]]] = {  # type: ignore[misc]
        StoragePlugin.MCAP: McapStorage}


def _write_error(file: Path, exc: OSError) -> BagError:
    if exc.errno == errno.ENOSPC:
        return DiskFullError(f"disk full writing {file} ({exc.strerror})")
    return BagError(f"cannot write {file}: {exc}")


class BagWriter:
    """A new bag at `path` (a directory that must not exist yet).

    A failed write (e.g. a full disk) raises `BagError` and leaves the file as it was at the
    failure; every later call raises the same error, and `close` only closes the file.
    """

    def __init__(self, path: Path | str, *, compress: bool = True,
                 store: Typestore | None = None) -> None:
        self.path = Path(path)
        self.store = store
        self._writer = _Rosbag2Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        if compress:
            self._writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        try:
            self._writer.open()
        except WriterError as exc:
            raise BagError(f"cannot create the bag: {exc} Choose a new path or remove the old "
                           f"bag.") from None
        except OSError as exc:
            raise _write_error(self.path, exc) from None
        storage = self._writer.storage
        assert isinstance(storage, McapStorage)
        self._storage = storage
        self.closed = False
        self.failed: BagError | None = None

    @property
    def file(self) -> Path:
        """The MCAP file inside the bag directory."""
        return self._storage.path

    def _check(self) -> None:
        if self.failed is not None:
            raise self.failed

    def _fail(self, exc: OSError) -> BagError:
        self.failed = _write_error(self.file, exc)
        return self.failed

    def add_topic(self, topic: str, msgtype: str, qos: Sequence[Qos] = (), *,
                  msgdef: str | None = None, rihs01: str | None = None) -> Connection:
        """A connection for `topic`; its definition is embedded (ours unless given)."""
        self._check()
        if msgdef is None or rihs01 is None:
            msgdef, rihs01 = message_definition(msgtype, self.store)
        try:
            return self._writer.add_connection(topic, msgtype, msgdef=msgdef, rihs01=rihs01,
                                               offered_qos_profiles=list(qos))
        except OSError as exc:
            raise self._fail(exc) from None

    def write(self, connection: Connection, timestamp: int, data: bytes | memoryview) -> None:
        """One serialised (CDR) message, logged at `timestamp` (ns)."""
        if self.failed is not None:
            raise self.failed
        try:
            self._writer.write(connection, timestamp, data)
        except OSError as exc:
            raise self._fail(exc) from None

    @property
    def message_count(self) -> int:
        return sum(self._writer.counts.values())

    def flush(self) -> None:
        """End the chunk under way (if it holds messages) and pass the file to the OS."""
        self._check()
        try:
            self._storage.flush()
        except OSError as exc:
            raise self._fail(exc) from None

    def close(self) -> None:
        """Write the MCAP summary and footer and metadata.yaml: the bag is complete."""
        if self.closed:
            return
        self.closed = True
        if self.failed is not None:
            try:
                self._storage.abort()
            except OSError:
                pass  # the buffered tail cannot be written either: the file ends where it is
            return
        try:
            self._writer.close()
        except OSError as exc:
            error = self._fail(exc)
            try:
                self._storage.abort()
            except OSError:
                pass
            raise error from None

    def abort(self) -> None:
        """Close the file as it is, without summary or metadata.yaml (after a failure)."""
        if not self.closed:
            self.closed = True
            try:
                self._storage.abort()
            except OSError:
                pass

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
