"""`./swarm bag repair`: a valid bag from every intact chunk of a damaged or cut-off one.

A recorder killed with SIGKILL leaves `bag.mcap` as far as its last flush (no summary, no
footer, maybe half a record at the end) and no metadata.yaml; a disk fault or a bad copy
leaves damaged bytes anywhere. Repair checks the file (`swarmlab.bag.verify`) and copies
the messages of every chunk that is intact (its records match their CRC; in files written
without CRCs, that decode), before and after any damaged one, unchanged and at their log
times, into a new MCAP file with a summary, footer, CRCs and metadata.yaml. The definitions
come from the chunks, else from the summary. It reports exactly what it dropped: each
damaged chunk with its topics, counts (where its message index or the chunk index tells)
and time range, bytes that do not parse, and a cut-off tail. What it cannot recover: the
messages of a damaged chunk (one chunk is up to a second or 1 MiB of a run), messages after
the last flush of a killed recorder, and messages of a channel whose definition is lost.

In place (the default) the original stays beside the new file as `<name>.mcap.truncated`
(cut off) or `<name>.mcap.damaged`; `--out DIR` writes a new bag to DIR and leaves the
original untouched. On a full disk it removes what it wrote and says so.
"""

from __future__ import annotations

import errno
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

from rosbags.rosbag2.metadata import parse_qos
from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore

from swarmlab.bag.chunk import chunk_messages
from swarmlab.bag.definitions import lab_typestore
from swarmlab.bag.errors import BagError, DiskFullError
from swarmlab.bag.findings import ChunkCheck
from swarmlab.bag.formats import MCAP, STORAGE_NAMES
from swarmlab.bag.records import RecordError
from swarmlab.bag.verify import DAMAGED, UNREADABLE, Integrity, verify_bag
from swarmlab.bag.writer import BagWriter

__all__ = ["DroppedChunk", "RepairReport", "repair_bag"]


@dataclass(frozen=True)
class DroppedChunk:
    index: int
    offset: int
    why: str
    start_ns: int | None
    end_ns: int | None
    counts: dict[str, int] | None  # topic -> messages, None if unknown
    counts_from: str


@dataclass
class RepairReport:
    path: Path  # the bag written (or checked)
    repaired: bool  # False: the bag was fine, nothing was rewritten
    messages: dict[str, int] = field(default_factory=dict)  # topic -> messages recovered
    chunks: int = 0  # chunks recovered
    chunks_total: int = 0
    dropped: list[DroppedChunk] = field(default_factory=list)
    dropped_bytes: int = 0  # bytes in no chunk: a cut-off tail, or ones that do not parse
    undefined: dict[int, int] = field(default_factory=dict)  # channel -> messages, no def
    fixed: list[str] = field(default_factory=list)  # the other problems the rewrite removes
    backup: Path | None = None
    source: Path | None = None
    verdict: str = ""

    def format(self) -> str:
        """The text of `./swarm bag repair`."""
        if not self.repaired:
            if self.verdict == DAMAGED:
                return f"{self.path}: nothing written"
            note = (" (written without CRCs: --force rewrites it with them)"
                    if self.verdict == "not verifiable" else " (--force rewrites it anyway)")
            return f"{self.path}: the bag is complete and readable; nothing to repair{note}"
        total = sum(self.messages.values())
        where = (f"the original is kept as {self.backup}" if self.backup
                 else f"the original {self.source} is untouched")
        lines = [f"{self.path}: recovered {total} messages on {len(self.messages)} topics from "
                 f"{self.chunks} of {self.chunks_total} chunks; {where}"]
        for d in self.dropped:
            span = "t = ?" if d.start_ns is None or d.end_ns is None else \
                f"t = {d.start_ns * 1e-9:.3f} - {d.end_ns * 1e-9:.3f} s"
            held = ("messages unknown" if d.counts is None else ", ".join(
                f"{t} {n}" for t, n in sorted(d.counts.items())) + f" (from its "
                f"{d.counts_from})")
            lines.append(f"  dropped chunk {d.index} at byte {d.offset} ({span}): {d.why}; "
                         f"it held {held}")
        for cid, n in sorted(self.undefined.items()):
            lines.append(f"  dropped {n} messages of channel {cid}: its definition is lost")
        if self.dropped_bytes:
            lines.append(f"  dropped {self.dropped_bytes} bytes that belong to no complete "
                         f"chunk (a cut-off tail, or bytes that do not parse)")
        if self.fixed:
            lines.append(f"  rebuilt: {'; '.join(self.fixed)}")
        return "\n".join(lines)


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
    except Exception:  # a definition rosbags cannot parse: ours, if it is one of ours
        try:
            return lab_typestore().hash_rihs01(name)
        except Exception:
            return ""


def _backup_name(file: Path, suffix: str) -> Path:
    candidate, n = file.with_name(f"{file.name}.{suffix}"), 1
    while candidate.exists():
        candidate, n = file.with_name(f"{file.name}.{suffix}.{n}"), n + 1
    return candidate


def _disk_full(file: Path, exc: Exception) -> DiskFullError:
    what = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
    return DiskFullError(f"{file}: disk full: write the recovered bag elsewhere with --out DIR "
                         f"({what}; the bag is unchanged, what was written is removed)")


def _write(integrity: Integrity, target: Path, report: RepairReport) -> None:
    """Every readable chunk's messages into a new bag at `target` (must not exist)."""
    scan, file = integrity.scan, integrity.file
    assert scan is not None and file is not None
    out = BagWriter(target)
    try:
        connections = {}
        for check in scan.chunks:
            if not check.readable:
                continue
            try:
                messages = chunk_messages(file, check)
            except (RecordError, OSError) as exc:
                raise BagError(f"cannot read {file} again: {exc}") from None
            for cid, log_time, data in messages:
                if cid not in connections:
                    channel = scan.channels.get(cid)
                    schema = scan.schemas.get(channel.schema) if channel else None
                    if channel is None or schema is None:
                        report.undefined[cid] = report.undefined.get(cid, 0) + 1
                        continue
                    meta = dict(channel.metadata)
                    try:
                        qos = parse_qos(meta.get("offered_qos_profiles", ""))
                    except Exception:  # a garbled QoS text (no CRC in older bags): drop it
                        qos = []
                    rihs01 = meta.get("topic_type_hash") or _rihs01(
                        schema.name, schema.encoding, schema.text)
                    connections[cid] = out.add_topic(channel.name, schema.name, qos,
                                                     msgdef=schema.text, rihs01=rihs01)
                out.write(connections[cid], log_time, data)
                topic = connections[cid].topic
                report.messages[topic] = report.messages.get(topic, 0) + 1
            report.chunks += 1
        out.close()
    finally:
        out.abort()  # after a failure: the caller removes what was written


def _write_or_clean(integrity: Integrity, target: Path, report: RepairReport,
                    clean: Path) -> None:
    """`_write`; if it fails, remove `clean` (what it wrote) and say why in one BagError."""
    file = integrity.file
    assert file is not None
    try:
        _write(integrity, target, report)
    except BaseException as exc:
        shutil.rmtree(clean, ignore_errors=True)
        if isinstance(exc, DiskFullError) or (isinstance(exc, OSError)
                                              and exc.errno == errno.ENOSPC):
            raise _disk_full(file, exc) from None
        if isinstance(exc, OSError):
            raise BagError(f"{file}: cannot write the recovered bag to {target}: {exc}"
                           ) from None
        raise


def _dropped(integrity: Integrity, check: ChunkCheck) -> DroppedChunk:
    counts = None if check.counts is None else {
        integrity.topic(cid): n for cid, n in check.counts.items()}
    return DroppedChunk(check.index, check.offset, check.why, check.start_ns, check.end_ns,
                        counts, check.counts_from)


def repair_bag(path: Path | str, force: bool = False, out: Path | str | None = None
               ) -> RepairReport:
    """Rebuild the bag at `path` from its intact chunks (see the module docstring): in place,
    or into the new bag directory `out`. BagError (DiskFullError on a full disk) if it
    cannot; the bag at `path` is then as it was."""
    integrity = verify_bag(path)
    if integrity.verdict == UNREADABLE:
        why = integrity.why  # one line, naming the file (the scan's reasons do not)
        if integrity.file is not None and str(integrity.file) not in why:
            why = f"{integrity.file}: {why}"
        raise BagError(f"{why}: nothing to repair")
    if integrity.storage != MCAP:  # a sqlite3 or ROS 1 bag: no chunks with CRCs to salvage
        raise BagError(f"{integrity.bag_dir}: a {STORAGE_NAMES[integrity.storage]} bag: "
                       f"./swarm bag repair rebuilds MCAP bags only (./swarm bag verify "
                       f"{integrity.bag_dir} checks it)")
    bag_dir, file, scan = integrity.bag_dir, integrity.file, integrity.scan
    assert bag_dir is not None and file is not None and scan is not None
    report = RepairReport(Path(out) if out is not None else bag_dir, repaired=False,
                          source=file, verdict=integrity.verdict)
    if integrity.verdict != DAMAGED and not force:
        report.path = bag_dir
        return report
    report.chunks_total = len(scan.chunks)
    report.dropped = [_dropped(integrity, c) for c in integrity.damaged_chunks]
    report.dropped_bytes = scan.tail + scan.skipped
    report.fixed = sorted({p.where.split(" after ")[0] for p in integrity.problems
                           if p.chunk is None and not p.where.startswith(("chunk", "end"))})
    if not any(c.readable for c in scan.chunks):
        problem = integrity.lines()[0] if integrity.lines() else "no chunk in it"
        raise BagError(f"{file}: no intact chunk to recover ({problem})")
    if out is not None:
        target = Path(out)
        if target.exists():
            raise BagError(f"--out {target} exists already: choose a new directory")
        try:
            target.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise BagError(f"--out {target}: cannot create its folder: {exc}") from None
        _write_or_clean(integrity, target, report, target)
        report.repaired = True
        return report
    try:
        tmp_root = Path(tempfile.mkdtemp(prefix=f".{bag_dir.name}.repair-", dir=bag_dir.parent))
    except OSError as exc:
        if exc.errno == errno.ENOSPC:
            raise _disk_full(file, exc) from None
        raise BagError(f"cannot write beside {bag_dir}: {exc}") from None
    try:
        _write_or_clean(integrity, tmp_root / file.stem, report, tmp_root)
        only_cut = all(p.where.startswith(("end of file", "metadata.yaml", "footer"))
                       or (p.chunk is not None and any(c.offset == p.chunk and c.status ==
                                                       "cut off" for c in scan.chunks))
                       for p in integrity.problems)
        backup = _backup_name(file, "truncated" if only_cut else "damaged")
        file.replace(backup)
        report.backup = backup
        (tmp_root / file.stem / file.name).replace(file)
        meta = bag_dir / "metadata.yaml"
        if meta.exists() and any(p.where == "metadata.yaml" for p in integrity.problems):
            meta.replace(_backup_name(meta, "damaged"))
        (tmp_root / file.stem / "metadata.yaml").replace(meta)
    finally:
        shutil.rmtree(tmp_root, ignore_errors=True)
    report.repaired = True
    return report
