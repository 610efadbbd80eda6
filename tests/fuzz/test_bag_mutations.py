"""The bag tools on bags that Hypothesis damages: a correct result, or one line; no chunk lost.

One small bag is written once (tests/bag/synthetic.py: one robot's PSO, 9 chunks) and read
with tests/bag/test_corruption.py's own MCAP parsing (`_read_original`; the messages of a
repaired bag are read back with the `mcap` package, `_recovered`). Each example damages a
copy of it with one to three edits at any offsets (often at or next to a record's
boundary): cut the file, flip bits, overwrite a range, insert or delete bytes, append
garbage; or garbles metadata.yaml (removed, cut, a value replaced, any text or bytes). Then,
on the damaged copy, through the tools' own functions (`./swarm bag ...` runs the same):

- verify (`verify_bag`) never raises; any change to the MCAP file makes it damaged or
  unreadable, and an unreadable verdict says why in one line;
- info (`open_bag` + `summarise`) and rescore (`rescore`) give exactly the intact bag's
  result, or a BagError: one line that names the bag;
- repair (`repair_bag --out`) writes a bag that verifies intact and holds every message of
  every chunk the damage left as it was (a chunk's record, byte for byte, anywhere in the
  file) whose channel and schema are still defined by an intact record (in such a chunk, or
  in the summary where the footer puts it), and no message that was not in the original;
  or, when there is no such message, a BagError in one line. A bag that needs no repair
  must read back as it is. (A file whose start and end are both damaged is no MCAP file:
  nothing to salvage.)

Examples in the ci profile: 80 (mutated MCAP files), 25 (garbled metadata.yaml).
"""

from __future__ import annotations

import dataclasses
import itertools
import shutil
import struct
from collections import Counter
from pathlib import Path
from typing import Any

import pytest
import yaml
import zstandard
from hypothesis import event, given, settings
from hypothesis import strategies as st
from hypothesis.errors import InvalidArgument

from swarmlab.bag.errors import BagError
from swarmlab.bag.info import summarise
from swarmlab.bag.reader import open_bag
from swarmlab.bag.repair import repair_bag
from swarmlab.bag.rescore import format_report, rescore
from swarmlab.bag.verify import DAMAGED, INTACT, UNREADABLE, UNVERIFIABLE, verify_bag
from tests.bag.synthetic import write_bag
from tests.bag.test_corruption import Message, Original, _read_original, _recovered
from tests.fuzz.profiles import examples


class Reference:
    """The intact bag, what is in it, and the tools' results on it."""

    def __init__(self, original: Original, folder: Path) -> None:
        self.original, self.folder = original, folder  # folder: where the copies go
        self.metadata = (original.dir / "metadata.yaml").read_text()
        self.summary = _summary(original.dir)
        self.rescored = _rescored(original.dir)
        self.everything = Counter(m for msgs in original.chunk_messages for m in msgs)
        self.counter = itertools.count()
        self.chunk_defines, self.summary_defines, self.channel_of, self.schema_of = \
            _definitions(original)

    def __repr__(self) -> str:  # what a failing example prints of the fixture
        return f"Reference({self.original.dir}, {len(self.original.chunks)} chunks)"

    def chunk_bytes(self) -> list[bytes]:
        o = self.original
        return [o.data[r.offset:r.end] for r in o.chunks]

    def salvageable(self, mcap: bytes) -> Counter[Message]:
        """The messages repair must keep from `mcap`: those of every chunk whose record is in
        it byte for byte, whose channel and schema are defined by a record in it intact: in
        such a chunk, or in the summary where the footer says it is (bytes inserted or
        deleted before it move it away: then only the chunks define). A damaged start and a
        cut end together make it no MCAP file at all: then nothing."""
        o = self.original.data
        if mcap[:17] != o[:17] and (len(mcap) < 16 or mcap[-8:] != o[-8:]):
            return Counter()
        intact = [c in mcap for c in self.chunk_bytes()]
        defined = {d for k, ok in enumerate(intact) if ok for d in self.chunk_defines[k]}
        defined |= {d for d, (at, record) in self.summary_defines.items()
                    if mcap[at:at + len(record)] == record}
        return Counter(m for k, msgs in enumerate(self.original.chunk_messages) if intact[k]
                       for m in msgs if {("channel", self.channel_of[m[0]]), (
                           "schema", self.schema_of[self.channel_of[m[0]]])} <= defined)


def _summary(bag_dir: Path) -> dict[str, Any]:
    """`./swarm bag info`'s summary, without what names the copy (its path and size)."""
    with open_bag(bag_dir) as bag:
        summary = dataclasses.asdict(summarise(bag))
    for key in ("path", "size_bytes"):
        summary.pop(key)
    return summary


def _rescored(bag_dir: Path) -> str:
    with open_bag(bag_dir) as bag:
        return format_report(rescore(bag), 1e-9).replace(str(bag_dir), "BAG")


Definitions = set[tuple[str, int]]  # ("schema" or "channel", its id)


def _definitions(o: Original) -> tuple[list[Definitions],
                                        dict[tuple[str, int], tuple[int, bytes]],
                                        dict[str, int], dict[int, int]]:
    """Where each schema and channel is defined: per chunk, the ones its records define; the
    summary's records of them (offset, bytes); each topic's channel, each channel's schema."""
    per_chunk: list[Definitions] = []
    channel_of: dict[str, int] = {}
    schema_of: dict[int, int] = {}
    for r in o.chunks:
        body = r.offset + 9
        size, = struct.unpack_from("<Q", o.data, body + 16)
        n, = struct.unpack_from("<I", o.data, body + 28)
        size_c, = struct.unpack_from("<Q", o.data, body + 32 + n)
        raw = zstandard.ZstdDecompressor().decompress(
            o.data[body + 40 + n:body + 40 + n + size_c], max_output_size=size)
        defines: Definitions = set()
        i = 0
        while i < len(raw):
            op, length = raw[i], struct.unpack_from("<Q", raw, i + 1)[0]
            if op in (SCHEMA, CHANNEL):
                defines.add(("schema" if op == SCHEMA else "channel",
                             struct.unpack_from("<H", raw, i + 9)[0]))
            i += 9 + length
        per_chunk.append(defines)
    summary = {}
    for r in o.records:
        if r.offset >= o.summary_start and r.op in (SCHEMA, CHANNEL):
            ident, schema = struct.unpack_from("<HH", o.data, r.offset + 9)  # (channel's)
            summary[("schema" if r.op == SCHEMA else "channel", ident)] = (
                r.offset, o.data[r.offset:r.end])
            if r.op == CHANNEL:
                (tlen,) = struct.unpack_from("<I", o.data, r.offset + 13)
                channel_of[o.data[r.offset + 17:r.offset + 17 + tlen].decode()] = ident
                schema_of[ident] = schema
    return per_chunk, summary, channel_of, schema_of


SCHEMA, CHANNEL = 0x03, 0x04


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> Reference:
    folder = tmp_path_factory.mktemp("fuzz-bag")
    write_bag(folder / "bag", "pso", robots=1, flush_every=30, poses=True)
    ref = Reference(_read_original(folder / "bag"), folder)
    assert len(ref.original.chunks) >= 5
    assert verify_bag(ref.original.dir).verdict == INTACT
    assert _recovered(ref.original.dir) == ref.everything
    return ref


# --- the damage --------------------------------------------------------------------------------
EDITS = ("cut", "flip", "overwrite", "insert", "delete", "append")


@st.composite
def offsets(draw: st.DrawFn, o: Original, size: int) -> int:
    """Any offset in a file of `size` bytes, or (more often) one at or next to a record's
    start or end, or the fields of a chunk's header."""
    if size == 0:
        return 0
    where = draw(st.sampled_from(["any", "record", "record", "end"]))
    if where == "any":
        return draw(st.integers(0, size - 1))
    r = draw(st.sampled_from(o.records))
    at = r.offset + draw(st.integers(-2, 60)) if where == "record" else \
        r.end - draw(st.integers(0, 8))
    return min(max(at, 0), size - 1)


@st.composite
def damaged_mcap(draw: st.DrawFn, o: Original) -> tuple[bytes, list[str]]:
    """The MCAP file's bytes after 1-3 edits, and what they were."""
    data = bytearray(o.data)
    done = []
    for _ in range(draw(st.integers(1, 3))):
        edit = draw(st.sampled_from(EDITS if data else ("insert", "append")))
        at = draw(offsets(o, len(data)))
        if edit == "cut":
            del data[at:]
        elif edit == "flip":
            data[at] ^= draw(st.integers(1, 255))
        elif edit == "overwrite":
            patch = draw(st.binary(min_size=1, max_size=64))
            data[at:at + len(patch)] = patch
        elif edit == "insert":
            data[at:at] = draw(st.binary(min_size=1, max_size=64))
        elif edit == "delete":
            del data[at:at + draw(st.integers(1, 64))]
        else:
            data += draw(st.binary(min_size=1, max_size=64))
        done.append(f"{edit}@{at}")
    return bytes(data), done


@st.composite
def garbled_metadata(draw: st.DrawFn, text: str) -> bytes | None:
    """metadata.yaml's new bytes (None: removed)."""
    how = draw(st.sampled_from(["removed", "cut", "value", "text", "bytes", "yaml"]))
    event(f"metadata {how}")
    if how == "removed":
        return None
    if how == "cut":
        return text[:draw(st.integers(0, len(text) - 1))].encode()
    if how == "value":  # one value of a `key: value` line replaced
        lines = text.splitlines()
        i = draw(st.sampled_from([i for i, line in enumerate(lines) if ": " in line]))
        key = lines[i].partition(": ")[0]
        value = draw(st.integers(-1, 10**6).map(str) | st.text(max_size=12) | st.sampled_from(
            ["!!int", "!!timestamp x", ".inf", "-.inf", ".nan", "1" * 5000, "~", "[]", "{}",
             "&a x", "*a", "[" * 5000, "[" * 120 + "]" * 120, "{a: 1, a: 2}"]))
        lines[i] = f"{key}: {value}"
        return "\n".join(lines).encode()
    if how == "text":
        return draw(st.text(max_size=200)).encode()
    if how == "bytes":
        return draw(st.binary(max_size=200))
    doc = draw(st.recursive(st.none() | st.integers() | st.text(max_size=8), lambda c: st.lists(
        c, max_size=3) | st.dictionaries(st.sampled_from(["rosbag2_bagfile_information",
                                                          "version", "relative_file_paths",
                                                          "files", "message_count"]), c,
                                         max_size=3), max_leaves=8))
    return yaml.safe_dump(doc).encode()


def _copy(ref: Reference, mcap: bytes, metadata: bytes | str | None = "") -> Path:
    """A copy of the bag with these bytes (metadata "": as it was)."""
    bag = ref.folder / f"damaged-{next(ref.counter)}"
    bag.mkdir()
    (bag / "bag.mcap").write_bytes(mcap)
    if metadata == "":
        (bag / "metadata.yaml").write_text(ref.metadata)
    elif isinstance(metadata, bytes):
        (bag / "metadata.yaml").write_bytes(metadata)
    return bag


# --- the properties ------------------------------------------------------------------------
def _event(text: str) -> None:
    """A Hypothesis event (statistics), also callable from the plain cases below."""
    try:
        event(text)
    except InvalidArgument:  # not inside a Hypothesis test
        pass


def _one_line(exc: BagError, *names: Path) -> None:
    text = str(exc)
    assert len(text.splitlines()) == 1, repr(text)
    assert any(str(n) in text for n in names), (names, text)


def _check_tools(ref: Reference, bag: Path, mcap: bytes) -> None:
    """verify, info, rescore and repair on the damaged copy `bag` (its MCAP file `mcap`)."""
    integrity = verify_bag(bag)  # never raises
    assert integrity.verdict in (INTACT, UNVERIFIABLE, DAMAGED, UNREADABLE)
    _event(f"verify: {integrity.verdict}")
    if mcap != ref.original.data:
        assert integrity.verdict in (DAMAGED, UNREADABLE), "a changed file verifies"
    if integrity.verdict == UNREADABLE:  # why, in one line (the command line adds the path)
        assert len(integrity.why.splitlines()) == 1, integrity.why
    for name, tool, expected in (("info", _summary, ref.summary),
                                 ("rescore", _rescored, ref.rescored)):
        try:
            result = tool(bag)
        except BagError as exc:
            _one_line(exc, bag)
            _event(f"{name}: BagError")
        else:  # read in full: it must be what the intact bag gives
            assert result == expected, f"{name} of a damaged bag differs"
            _event(f"{name}: as the intact bag")
    kept = ref.salvageable(mcap)
    out = bag.with_name(bag.name + "-repaired")
    try:
        report = repair_bag(bag, out=out)
    except BagError as exc:
        _one_line(exc, bag, out)
        assert not kept, f"repair gave up on {sum(kept.values())} salvageable messages: {exc}"
        _event("repair: BagError")
        return
    recovered = _recovered(out if report.repaired else bag)
    assert not recovered - ref.everything, "repair made up messages"
    assert not kept - recovered, (f"repair lost {sum((kept - recovered).values())} messages "
                                  f"of intact chunks")
    if report.repaired:
        assert verify_bag(out).verdict == INTACT
    _event(f"repair: kept {sum(kept.values())} of {sum(ref.everything.values())} messages"
          if kept != ref.everything else "repair: kept every message")


@settings(max_examples=examples(80))
@given(st.data())
def test_tools_on_mutated_mcap(reference: Reference, data: st.DataObject) -> None:
    mcap, edits = data.draw(damaged_mcap(reference.original), label="edits")
    event(f"edits: {' '.join(sorted({e.split('@')[0] for e in edits}))}")
    bag = _copy(reference, mcap)
    try:
        _check_tools(reference, bag, mcap)
    finally:
        shutil.rmtree(bag, ignore_errors=True)
        shutil.rmtree(bag.with_name(bag.name + "-repaired"), ignore_errors=True)


@settings(max_examples=examples(25))
@given(st.data())
def test_tools_on_garbled_metadata(reference: Reference, data: st.DataObject) -> None:
    metadata = data.draw(garbled_metadata(reference.metadata))
    bag = _copy(reference, reference.original.data, metadata)
    try:
        _check_tools(reference, bag, reference.original.data)
        if metadata is None:
            assert verify_bag(bag).verdict == DAMAGED
    finally:
        shutil.rmtree(bag, ignore_errors=True)
        shutil.rmtree(bag.with_name(bag.name + "-repaired"), ignore_errors=True)


# --- what the fuzzing found, kept as plain cases -----------------------------------------------
def _edited_metadata(ref: Reference, old: str, new: str) -> bytes:
    assert old in ref.metadata
    return ref.metadata.replace(old, new, 1).encode()


def test_found_by_fuzzing(reference: Reference) -> None:
    o = reference.original.data
    (c0, c1), cn = reference.original.chunks[:2], reference.original.chunks[-1]
    mi = next(r for r in reference.original.records if r.op == 0x07 and r.offset > c1.offset)
    cases: dict[str, tuple[bytes, bytes | str]] = {  # name: (the MCAP file, metadata.yaml)
        # a topic named by a number: verify raised TypeError (sorting names of mixed types)
        "topic named 5": (o, _edited_metadata(reference, "name: /run/info", "name: 5")),
        # a count of .inf: verify raised OverflowError
        "count .inf": (o, _edited_metadata(reference, "message_count: 1\n",
                                           "message_count: .inf\n")),
        # another offered QoS: rosbags read nothing of /run/info, info said no run, verify intact
        "QoS changed": (o, _edited_metadata(reference, "depth: 1", "depth: 2")),
        # a byte before the magic: "not an MCAP file", every chunk intact and lost to repair
        "byte inserted first": (b"\0" + o, ""),
        # chunk 0 damaged and the file cut after chunk 1 (its channels defined in chunk 0 and
        # the lost summary only): repair wrote an empty bag that verify called damaged
        "definitions lost": (o[:c0.offset + 53] + bytes([o[c0.offset + 53] ^ 1])
                             + o[c0.offset + 54:c1.end], ""),
        # chunk 0's CRC hit and a byte inserted into the last chunk: the summary, moved by
        # it, is not found, and with chunk 0 every definition is gone (repair keeps nothing:
        # a limit of the scan, which looks for the summary only where the footer puts it)
        "summary moved": (o[:c0.offset + 33] + bytes([o[c0.offset + 33] ^ 1])
                          + o[c0.offset + 34:cn.offset + 1] + b"\0" + o[cn.offset + 1:], ""),
        # a message index turned into a header record whose length spans the chunks after
        # it up to the last, in a file whose footer is gone (no chunk index): the walk
        # skipped it by that length, and repair lost every chunk it spanned
        "stray record": (o[:mi.offset] + b"\x01" + struct.pack("<Q", cn.offset - mi.offset - 9)
                         + o[mi.offset + 9:] + b"\x99", ""),
    }
    for name, (mcap, metadata) in cases.items():
        bag = _copy(reference, mcap, metadata)
        try:
            _check_tools(reference, bag, mcap)
            if name in ("QoS changed", "topic named 5", "count .inf"):
                assert verify_bag(bag).verdict == DAMAGED, name
        finally:
            shutil.rmtree(bag, ignore_errors=True)
            shutil.rmtree(bag.with_name(bag.name + "-repaired"), ignore_errors=True)
