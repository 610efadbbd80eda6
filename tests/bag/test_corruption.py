"""Every bag tool on every kind of damaged bag: a verdict, a salvage, one line, no traceback.

One small real bag (synthetic: the learner cores, no ROS; 13 chunks) is cut at many offsets
and has bytes flipped in every kind of record, and its metadata.yaml is removed or garbled.
Each mutated copy gets its own test (the ids say what was done), which runs every command
in-process and checks it against the expectation computed here, independently of the code
under test (the test reads the original file with its own few lines of MCAP parsing):

- verify: exit 1 naming the damaged chunk or record (2, one line, if not an MCAP file);
- repair --out: exactly the messages of every chunk the damage did not touch (read back
  with the `mcap` package), into a bag that verifies intact;
- info: exit 1 with an "integrity: damaged" line (or 2 and one line);
- rescore, export, curves, trajectories: the original's exact result (text, CSV files, what
  the plots drew), or exit 2 with one line naming the bag.

verify and repair run on every case; info and the other tools on one case of each kind of
damage by default, on every case with `-m slow`.
"""

from __future__ import annotations

import atexit
import functools
import shutil
import struct
import tempfile
import zlib
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import pytest
import zstandard
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader

from swarmlab.bag.cli import main as bag
from tests.bag.synthetic import write_bag

Message = tuple[str, int, bytes]  # topic, log time, payload

CHUNK, MESSAGE_INDEX, DATA_END, FOOTER = 0x06, 0x07, 0x0F, 0x02
SUMMARY_KINDS = {0x03: "schema", 0x04: "channel", 0x08: "chunk index", 0x0B: "statistics",
                 0x0D: "metadata index", 0x0E: "summary offset"}
DATA_KINDS = {0x01: "header", CHUNK: "chunk", MESSAGE_INDEX: "message index",
              0x0C: "metadata", DATA_END: "data end"}


@dataclass(frozen=True)
class Record:
    offset: int
    op: int
    length: int
    chunk: int | None  # the chunk it is, or (message index) belongs to

    @property
    def end(self) -> int:
        return self.offset + 9 + self.length


@dataclass
class Original:
    dir: Path
    data: bytes
    records: list[Record]
    chunk_messages: list[list[Message]]  # per chunk, in file order
    outputs: dict[str, tuple[int, str, dict[str, bytes]]] = field(default_factory=dict)

    @property
    def chunks(self) -> list[Record]:
        return [r for r in self.records if r.op == CHUNK]

    @property
    def summary_start(self) -> int:
        return next(r.end for r in self.records if r.op == DATA_END)

    def kind(self, r: Record) -> str:
        if r.offset >= self.summary_start:
            return "footer" if r.op == FOOTER else SUMMARY_KINDS[r.op]
        return DATA_KINDS[r.op]


def _read_original(bag_dir: Path) -> Original:
    """The records and every chunk's messages, parsed here (the file is known to be valid)."""
    data = (bag_dir / "bag.mcap").read_bytes()
    records, pos, chunk = [], 8, -1
    topics: dict[int, str] = {}
    per_chunk: list[list[tuple[int, int, bytes]]] = []
    while pos < len(data) - 8:
        op, length = data[pos], struct.unpack_from("<Q", data, pos + 1)[0]
        if op == CHUNK:
            chunk += 1
            body = pos + 9
            _, _, size, crc, n = struct.unpack_from("<QQQII", data, body)
            assert data[body + 32:body + 32 + n] == b"zstd"
            (size_c,) = struct.unpack_from("<Q", data, body + 32 + n)
            raw = zstandard.ZstdDecompressor().decompress(
                data[body + 40 + n:body + 40 + n + size_c], max_output_size=size)
            assert zlib.crc32(raw) == crc != 0  # the writer stores every chunk's CRC
            messages, i = [], 0
            while i < len(raw):
                iop, ilen = raw[i], struct.unpack_from("<Q", raw, i + 1)[0]
                if iop == 0x04:  # channel: id, schema id, topic
                    cid, _ = struct.unpack_from("<HH", raw, i + 9)
                    (tlen,) = struct.unpack_from("<I", raw, i + 13)
                    topics[cid] = raw[i + 17:i + 17 + tlen].decode()
                elif iop == 0x05:
                    cid, _, t, _ = struct.unpack_from("<HIQQ", raw, i + 9)
                    messages.append((cid, t, raw[i + 31:i + 9 + ilen]))
                i += 9 + ilen
            per_chunk.append(messages)
        records.append(Record(pos, op, length, chunk if op in (CHUNK, MESSAGE_INDEX)
                              else None))
        pos += 9 + length
    assert pos == len(data) - 8 and data[-8:] == data[:8]
    chunk_messages = [[(topics[c], t, m) for c, t, m in msgs] for msgs in per_chunk]
    return Original(bag_dir, data, records, chunk_messages)


def _run(args: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    code = bag(args)
    out = capsys.readouterr()
    return code, out.out, out.err


def _files(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())} if folder.exists() else {}


TOOLS: dict[str, Callable[[Path, Path], list[str]]] = {
    "rescore": lambda b, out: ["rescore", str(b)],
    "export": lambda b, out: ["export", str(b), "--csv", str(out / "csv")],
    "curves": lambda b, out: ["curves", str(b), "-o", str(out / "curves.png")],
    "trajectories": lambda b, out: ["trajectories", str(b), "-o", str(out / "traj.png")],
}


def _tool(name: str, bag_dir: Path, out: Path, capsys: pytest.CaptureFixture[str]
          ) -> tuple[int, str, dict[str, bytes]]:
    out.mkdir(parents=True, exist_ok=True)
    code, stdout, err = _run(TOOLS[name](bag_dir, out), capsys)
    assert "Traceback" not in err
    if code == 2:
        return code, err, {}
    text = stdout.replace(str(bag_dir), "BAG").replace(str(out), "OUT")
    return code, text, _files(out / "csv") | {p.name: p.read_bytes() for p in out.glob("*.png")}


@pytest.fixture(scope="module")
def original() -> Original:
    return _layout()


@pytest.fixture(autouse=True)
def _plots_as_data(monkeypatch: pytest.MonkeyPatch) -> None:
    """The PNG tools write what they drew (every line's and patch's data) instead of
    rendering it: the same comparison with the intact bag's result, ten times faster."""
    from matplotlib.figure import Figure

    def save(fig: Figure, out: Path, **_: object) -> None:
        parts = []
        for ax in fig.axes:
            parts += [repr(line.get_xydata().tolist()) for line in ax.get_lines()]
            parts += [repr(p.get_path().vertices.tolist()) for p in ax.patches]
            parts.append(ax.get_title())
        Path(out).write_text("\n".join(parts))

    monkeypatch.setattr(Figure, "savefig", save)


_REFERENCE: dict[str, tuple[int, str, dict[str, bytes]]] = {}


def _reference(name: str, original: Original, tmp: Path, capsys: pytest.CaptureFixture[str]
               ) -> tuple[int, str, dict[str, bytes]]:
    """A tool's result on the intact bag (once)."""
    if name not in _REFERENCE:
        _REFERENCE[name] = _tool(name, original.dir, tmp / f"reference-{name}", capsys)
        assert _REFERENCE[name][0] == 0, _REFERENCE[name][1]
    return _REFERENCE[name]


# -- the mutations -------------------------------------------------------------------------

@dataclass(frozen=True)
class Case:
    id: str
    flips: tuple[tuple[int, int], ...] = ()  # (offset, xor mask)
    cut: int | None = None  # keep this many bytes
    metadata: str | None = None  # "missing", or the new text
    lost: frozenset[int] = frozenset()  # chunks whose messages repair cannot keep
    names: tuple[str, ...] = ()  # verify's report mentions one of these
    unreadable: bool = False  # verify says unreadable (exit 2)


@functools.cache
def _layout() -> Original:
    """The original bag (written once, at collection: the cases are built from its layout;
    the synthetic bag is the same bytes every time, so the test ids are stable)."""
    root = Path(tempfile.mkdtemp(prefix="bag-corruption-"))
    atexit.register(shutil.rmtree, root, True)
    write_bag(root / "bag", "pso", flush_every=20, poses=True)
    return _read_original(root / "bag")


def _pick(records: list[Record]) -> list[Record]:
    """First, middle and last of a kind."""
    return [records[i] for i in sorted({0, len(records) // 2, len(records) - 1})]


def _cases() -> list[Case]:
    o = _layout()
    size, cases = len(o.data), []
    # Truncations: 40 evenly spread, at every record boundary, one byte into every chunk.
    cuts = {size * k // 40 for k in range(40)} | {r.offset for r in o.records} | {
        r.offset + 1 for r in o.chunks} | {size - 8, size - 1}
    for cut in sorted(cuts):
        kept = {r.chunk for r in o.chunks if r.end <= cut}
        cases.append(Case(f"cut-{cut}", cut=cut, unreadable=cut < 8,
                          lost=frozenset(range(len(o.chunks))) - kept,
                          names=("cut off", "footer")))
    # Bit flips in every kind of record: opcode, length (low, high byte), body bytes.
    by_kind: dict[str, list[Record]] = {}
    for r in o.records:
        by_kind.setdefault(o.kind(r), []).append(r)
    for kind, records in by_kind.items():
        for r in _pick(records):
            spots = {"opcode": (r.offset, 0x01), "length": (r.offset + 1, 0x01),
                     "length-high": (r.offset + 8, 0x80), "first": (r.offset + 9, 0x01),
                     "middle": (r.offset + 9 + r.length // 2, 0xFF),
                     "last": (r.end - 1, 0x01)}
            for spot, flip in spots.items():
                cases.append(_flip_case(o, f"{kind.replace(' ', '_')}-{r.offset}-{spot}",
                                        (flip,)))
    # Every field of a chunk's header, and its compressed data, in a middle chunk.
    c = o.chunks[len(o.chunks) // 2]
    body = c.offset + 9
    for name, at in {"start_time": body, "end_time": body + 8, "uncompressed_size": body + 16,
                     "crc": body + 24, "compression_length": body + 28,
                     "compression": body + 33, "records_length": body + 40,
                     "zstd_magic": body + 48, "zstd_frame_header": body + 53,
                     "data-quarter": body + c.length // 4}.items():
        cases.append(_flip_case(o, f"chunk_{c.chunk}-{name}", ((at, 0x01),)))
    # The cases: 16 bytes in chunk 3's data, 32 in the statistics, 64 in chunk 0's.
    stats = next(r for r in o.records if r.op == 0x0B and r.offset >= o.summary_start)
    for label, start, n in (("16-bytes-chunk_3", o.chunks[3].offset + 100, 16),
                            ("32-bytes-statistics", stats.offset + 5, 32),
                            ("64-bytes-chunk_0", o.chunks[0].offset + 9 + 48, 64)):
        cases.append(_flip_case(o, label, tuple((start + k, 0xFF) for k in range(n))))
    # The magic at both ends.
    cases.append(_flip_case(o, "opening-magic", ((3, 0x01),)))
    cases.append(_flip_case(o, "closing-magic", ((size - 3, 0x01),)))
    # metadata.yaml: missing, garbage, cut in half, valid YAML with wrong contents.
    text = (o.dir / "metadata.yaml").read_text()
    for label, new in (("missing", "missing"), ("garbage", "\x00\xff{[: \n\t- :"),
                       ("empty", ""), ("half", text[: len(text) // 2]),
                       ("wrong-count", text.replace("message_count: 234", "message_count: 233",
                                                    1)),
                       ("wrong-file", text.replace("bag.mcap", "other.mcap")),
                       ("not-a-mapping", "- just\n- a list\n")):
        cases.append(Case(f"metadata-{label}", metadata=new, names=("metadata.yaml",)))
    return cases


def _flip_case(o: Original, label: str, flips: tuple[tuple[int, int], ...]) -> Case:
    """What a flip at these offsets must cost: the chunks whose CRC field or data it hits."""
    lost, names = set(), set()
    for at, _ in flips:
        r = next((r for r in o.records if r.offset <= at < r.end), None)
        if r is None:  # the magic at either end
            names.add("magic")
            continue
        kind = o.kind(r)
        if r.op == CHUNK:
            names.add(f"chunk {r.chunk}")
            body = r.offset + 9
            n = struct.unpack_from("<I", o.data, body + 28)[0]
            if body + 24 <= at < body + 28 or at >= body + 40 + n:  # its CRC, or its data
                lost.add(r.chunk)
        elif r.op == MESSAGE_INDEX:
            names.add(f"chunk {r.chunk}")
        elif kind == "footer":
            names |= {"footer", "summary"}
        elif r.offset >= o.summary_start:
            names.add("summary")
        else:
            names |= {kind, "data section"}
    return Case(label, flips=flips, lost=frozenset(lost), names=tuple(sorted(names)))


CASES = _cases()


def test_cases_cover_every_record_kind() -> None:
    kinds = {c.id.split("-")[0] for c in CASES}
    expected = {"cut", "header", "chunk", "message_index", "metadata", "data_end", "schema",
                "channel", "chunk_index", "statistics", "metadata_index", "summary_offset",
                "footer", "opening", "closing"}
    assert expected <= kinds, expected - kinds
    print(f"{len(CASES)} mutated bags: {Counter(c.id.split('-')[0] for c in CASES)}")
    assert len(CASES) >= 300


def _make(case: Case, original: Original, tmp: Path) -> Path:
    damaged = tmp / "damaged"
    shutil.copytree(original.dir, damaged)
    data = bytearray(original.data)
    for at, mask in case.flips:
        data[at] ^= mask
    if case.cut is not None:
        data = data[: case.cut]
    (damaged / "bag.mcap").write_bytes(bytes(data))
    if case.metadata == "missing":
        (damaged / "metadata.yaml").unlink()
    elif case.metadata is not None:
        (damaged / "metadata.yaml").write_text(case.metadata)
    return damaged


def _recovered(bag_dir: Path) -> Counter[Message]:
    """The messages of a bag, read with the `mcap` package (CRCs checked), not our code."""
    (file,) = bag_dir.glob("*.mcap")
    with file.open("rb") as f:
        reader = make_reader(f, validate_crcs=True)
        return Counter((channel.topic, m.log_time, bytes(m.data))
                       for _, channel, m in reader.iter_messages())


def _expected(case: Case, original: Original) -> Counter[Message]:
    return Counter(m for k, msgs in enumerate(original.chunk_messages) if k not in case.lost
                   for m in msgs)


def _check_repair(case: Case, original: Original, damaged: Path, out: Path,
                  capsys: pytest.CaptureFixture[str]) -> None:
    expected = _expected(case, original)
    code, _, err = _run(["repair", str(damaged), "--out", str(out)], capsys)
    if not expected:
        assert code == 2 and len(err.strip().splitlines()) == 1, err
        return
    assert code == 0, err
    got = _recovered(out)
    everything = Counter(m for msgs in original.chunk_messages for m in msgs)
    # a chunk hit in a way that leaves its records as they were may be kept, whole
    assert got == expected or (got == everything and case.lost), (
        f"recovered {sum(got.values())}, expected {sum(expected.values())}")
    assert bag(["verify", str(out)]) == 0
    capsys.readouterr()


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_verify_and_repair(case: Case, original: Original, tmp_path: Path,
                           capsys: pytest.CaptureFixture[str]) -> None:
    damaged = _make(case, original, tmp_path)
    # verify: the verdict, naming what is damaged
    code, out, err = _run(["verify", str(damaged)], capsys)
    if case.unreadable:
        assert code == 2 and out == "" and len(err.strip().splitlines()) == 1, err
        assert str(damaged) in err
    else:
        assert code == 1, out + err
        assert any(n in out for n in case.names), (case.names, out)
    # repair --out: every message of every chunk the damage left intact
    _check_repair(case, original, damaged, tmp_path / "repaired", capsys)


def _tool_cases() -> list[object]:
    """Every case; by default the tools (about 0.3 s a case) run on one of each kind of
    damage (the first record of each kind: its opcode, length and body; every chunk header
    field; the issue's cases; metadata.yaml; some cuts), and on all with -m slow."""
    seen: set[str] = set()
    params: list[object] = []
    for i, case in enumerate(CASES):
        kind = case.id.rsplit("-", 1)[-1] if not case.id.startswith("cut") else "cut"
        family = case.id.split("-")[0]
        quick = (family, kind) not in seen and (family != "cut" or i % 25 == 0) and kind in (
            "cut", "opcode", "length", "middle", "magic")
        seen.add((family, kind)) if family != "cut" else None
        if case.id.startswith(("chunk_", "metadata-", "16-", "32-", "64-")):
            quick = True
        params.append(pytest.param(case, id=case.id,
                                   marks=() if quick else pytest.mark.slow))
    return params


@pytest.mark.parametrize("case", _tool_cases())
def test_tools_on_damaged_bag(case: Case, original: Original, tmp_path: Path,
                              capsys: pytest.CaptureFixture[str]) -> None:
    """info: damaged, or one line; rescore, export, curves, trajectories: the intact bag's
    result, or one line naming the bag."""
    damaged = _make(case, original, tmp_path)
    code, out, err = _run(["info", str(damaged)], capsys)
    if code == 2:
        assert len(err.strip().splitlines()) == 1 and out == "", err
    else:
        assert code == 1 and "integrity:   damaged" in out, out + err
    for name in TOOLS:
        ref = _reference(name, original, tmp_path, capsys)
        code, text, files = _tool(name, damaged, tmp_path / name, capsys)
        if code == 2:
            assert len(text.strip().splitlines()) == 1, text
            assert str(damaged) in text, text
        else:
            assert (code, text, files) == ref, f"{name}: exit {code}\n{text}"
def test_repair_in_place_keeps_the_original(original: Original, tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    case = next(c for c in CASES if c.id == "16-bytes-chunk_3")
    damaged = _make(case, original, tmp_path)
    code, out, _ = _run(["repair", str(damaged)], capsys)
    assert code == 0 and "dropped chunk 3" in out and "/robot_0/proximity" in out
    assert (damaged / "bag.mcap.damaged").read_bytes() != original.data
    assert bag(["verify", str(damaged)]) == 0
    with AnyReader([damaged]) as reader:  # rosbags reads the repaired bag
        got = Counter((c.topic, t, bytes(raw)) for c, t, raw in reader.messages())
    assert got == _expected(case, original)
