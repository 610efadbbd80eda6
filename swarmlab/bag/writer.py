"""Writing a bag: a rosbag2 directory (format 9) with one MCAP file, message by message.

The bytes given to `write` go into the file as they are (CDR, no round trip). MCAP chunks
are zstd-compressed; `flush` ends the chunk under way and hands it to the operating system,
so a recorder killed later loses only what came after its last flush, and
`swarmlab.bag.repair` can rebuild a valid bag from the flushed chunks.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from rosbags.interfaces import (
    Connection,
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2 import Writer, WriterError
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode, StoragePlugin
from rosbags.rosbag2.storage_mcap import McapWriter

from swarmlab.bag.definitions import message_definition
from swarmlab.bag.errors import BagError

if TYPE_CHECKING:
    from rosbags.typesys.store import Typestore

__all__ = ["BagWriter", "offered_qos"]

_DEFAULT_TIME = QosTime(0, 0)


def offered_qos(depth: int, transient_local: bool, reliable: bool = True) -> Qos:
    """The QoS a topic's publisher offers, as rosbag2 records it (for `ros2 bag play`)."""
    return Qos(QosHistory.KEEP_LAST, depth,
               QosReliability.RELIABLE if reliable else QosReliability.BEST_EFFORT,
               QosDurability.TRANSIENT_LOCAL if transient_local else QosDurability.VOLATILE,
               _DEFAULT_TIME, _DEFAULT_TIME, QosLiveliness.AUTOMATIC, _DEFAULT_TIME, False)


class BagWriter:
    """A new bag at `path` (a directory that must not exist yet)."""

    def __init__(self, path: Path | str, *, compress: bool = True,
                 store: Typestore | None = None) -> None:
        self.path = Path(path)
        self.store = store
        self._writer = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        if compress:
            self._writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        try:
            self._writer.open()
        except WriterError as exc:
            raise BagError(f"cannot create the bag: {exc} Choose a new path or remove the old "
                           f"bag.") from None
        storage = self._writer.storage
        if not isinstance(storage, McapWriter):  # flush() relies on rosbags' MCAP writer
            raise BagError(f"unexpected rosbags storage writer {type(storage).__name__}")
        self._storage = storage
        self.closed = False

    @property
    def file(self) -> Path:
        """The MCAP file inside the bag directory."""
        return self._storage.path

    def add_topic(self, topic: str, msgtype: str, qos: Sequence[Qos] = (), *,
                  msgdef: str | None = None, rihs01: str | None = None) -> Connection:
        """A connection for `topic`; its definition is embedded (ours unless given)."""
        if msgdef is None or rihs01 is None:
            msgdef, rihs01 = message_definition(msgtype, self.store)
        return self._writer.add_connection(topic, msgtype, msgdef=msgdef, rihs01=rihs01,
                                           offered_qos_profiles=list(qos))

    def write(self, connection: Connection, timestamp: int, data: bytes | memoryview) -> None:
        """One serialised (CDR) message, logged at `timestamp` (ns)."""
        self._writer.write(connection, timestamp, data)

    @property
    def message_count(self) -> int:
        return sum(self._writer.counts.values())

    def flush(self) -> None:
        """End the chunk under way (if it holds messages) and pass the file to the OS."""
        storage = self._storage
        if storage.chunk.msgs:
            storage.close_chunk()
        storage.bio.flush()

    def close(self) -> None:
        """Write the MCAP summary and footer and metadata.yaml: the bag is complete."""
        if not self.closed:
            self.closed = True
            self._writer.close()

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
