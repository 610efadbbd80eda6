"""Bags that prove they are intact: CRCs written, read by every reader, checked by verify;
older bags without CRCs; repair's output place and a full disk."""

from __future__ import annotations

import errno
import struct
import zlib
from collections import Counter
from pathlib import Path

import pytest
import zstandard
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader

from swarmlab.bag.cli import main as bag
from swarmlab.bag.errors import DiskFullError
from swarmlab.bag.repair import repair_bag
from swarmlab.bag.verify import INTACT, UNVERIFIABLE, verify_bag
from tests.bag.synthetic import write_bag


@pytest.fixture(scope="module")
def bags(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("integrity")
    made = {}
    for name, kwargs in {"new": {}, "legacy": {"legacy": True},
                         "raw": {"compress": False}}.items():
        made[name] = root / name
        write_bag(made[name], "pso", flush_every=20, poses=True, **kwargs)  # type: ignore[arg-type]
    return made


def _messages(path: Path) -> Counter[tuple[str, int, bytes]]:
    with AnyReader([path]) as reader:
        return Counter((c.topic, t, bytes(raw)) for c, t, raw in reader.messages())


def test_every_chunk_and_the_file_carry_crcs(bags: dict[str, Path]) -> None:
    """The chunks' CRCs, the data section's and the summary's, checked here by hand."""
    data = (bags["new"] / "new.mcap").read_bytes()
    pos, chunks = 8, 0
    while data[pos] != 0x0F:  # up to the data end
        op, length = data[pos], struct.unpack_from("<Q", data, pos + 1)[0]
        if op == 0x06:
            _, _, size, crc, n = struct.unpack_from("<QQQII", data, pos + 9)
            (packed,) = struct.unpack_from("<Q", data, pos + 41 + n)
            raw = zstandard.ZstdDecompressor().decompress(
                data[pos + 49 + n:pos + 49 + n + packed], max_output_size=size)
            assert crc != 0 and zlib.crc32(raw) == crc
            chunks += 1
        pos += 9 + length
    (data_crc,) = struct.unpack_from("<I", data, pos + 9)
    assert data_crc != 0 and zlib.crc32(data[:pos]) == data_crc
    footer = len(data) - 37
    start, _, summary_crc = struct.unpack_from("<QQI", data, footer + 9)
    assert summary_crc != 0 and zlib.crc32(data[start:footer + 25]) == summary_crc
    assert chunks > 10


def test_every_reader_opens_it(bags: dict[str, Path]) -> None:
    for name in ("new", "raw"):
        with (bags[name] / f"{name}.mcap").open("rb") as f:
            reader = make_reader(f, validate_crcs=True)
            assert reader.get_header().profile == "ros2"
            summary = reader.get_summary()
            assert summary is not None and summary.statistics is not None
            schemas = {s.name: s.encoding for s in summary.schemas.values()}
            assert schemas["swarm_msgs/msg/ProximityScan"] == "ros2msg"
            topics = Counter(channel.topic for _, channel, _ in reader.iter_messages())
        rosbags = _messages(bags[name])
        assert sum(topics.values()) == summary.statistics.message_count == sum(
            rosbags.values())
        assert topics == Counter(topic for topic, _, _ in rosbags.elements())
    assert _messages(bags["new"]) == _messages(bags["legacy"]) == _messages(bags["raw"])


def test_verify_intact(bags: dict[str, Path], capsys: pytest.CaptureFixture[str]) -> None:
    assert verify_bag(bags["new"]).verdict == INTACT
    assert bag(["verify", str(bags["raw"])]) == 0
    assert "intact: 13 chunks verified (CRCs ok)" in capsys.readouterr().out
    assert bag(["info", str(bags["new"])]) == 0
    out = capsys.readouterr().out
    assert "integrity:   verified (13 chunks, CRCs ok)" in out and "final:" in out
    assert bag(["repair", str(bags["new"])]) == 0
    assert "nothing to repair" in capsys.readouterr().out


def test_older_bags_without_crcs(bags: dict[str, Path], tmp_path: Path,
                                 capsys: pytest.CaptureFixture[str]) -> None:
    legacy = bags["legacy"]
    assert verify_bag(legacy).verdict == UNVERIFIABLE
    assert bag(["verify", str(legacy)]) == 0
    assert "not verifiable: written without CRCs (older lab version)" in capsys.readouterr().out
    assert bag(["info", str(legacy)]) == 0
    out = capsys.readouterr().out
    assert "integrity:   not verifiable: written without CRCs (older lab version)" in out
    assert "algorithm pso" in out
    assert bag(["rescore", str(legacy)]) == 0
    assert "OK" in capsys.readouterr().out
    assert bag(["repair", str(legacy)]) == 0
    assert "--force rewrites it with them" in capsys.readouterr().out
    assert bag(["repair", str(legacy), "--force", "--out", str(tmp_path / "crc")]) == 0
    capsys.readouterr()
    assert verify_bag(tmp_path / "crc").verdict == INTACT
    assert _messages(tmp_path / "crc") == _messages(legacy)
    # cut off, as a killed recorder of an older version left it: still recovered
    cut = tmp_path / "cut"
    cut.mkdir()
    data = (legacy / "legacy.mcap").read_bytes()
    (cut / "cut.mcap").write_bytes(data[: len(data) // 2])
    assert bag(["verify", str(cut)]) == 1
    assert "cut off" in capsys.readouterr().out
    report = repair_bag(cut)
    assert report.repaired and 0 < sum(report.messages.values()) < sum(
        _messages(legacy).values())
    assert set(_messages(cut)) <= set(_messages(legacy))


def test_a_damaged_uncompressed_first_chunk(bags: dict[str, Path], tmp_path: Path) -> None:
    """A flip in a schema record inside chunk 0 (uncompressed): chunk 0 is lost, its schemas
    and channels come from the summary, every other chunk is kept."""
    raw = bags["raw"]
    data = bytearray((raw / "raw.mcap").read_bytes())
    at = data.index(b"swarm_msgs/msg/ProximityScan")
    first = 17 + struct.unpack_from("<Q", data, 9)[0]  # the first chunk follows the header
    assert data[first] == 0x06 and at < first + 9 + struct.unpack_from("<Q", data, first + 1)[0]
    data[at + 3] ^= 0x20
    damaged = tmp_path / "damaged"
    damaged.mkdir()
    (damaged / "raw.mcap").write_bytes(bytes(data))
    (damaged / "metadata.yaml").write_bytes((raw / "metadata.yaml").read_bytes())
    integrity = verify_bag(damaged)
    assert [c.index for c in integrity.damaged_chunks] == [0]
    report = repair_bag(damaged)
    assert [d.index for d in report.dropped] == [0]
    original = _messages(raw)
    assert _messages(damaged) == original - Counter(
        m for m in original if m[0] == "/run/info")


def test_repair_on_a_full_disk(bags: dict[str, Path], tmp_path: Path,
                               monkeypatch: pytest.MonkeyPatch,
                               capsys: pytest.CaptureFixture[str]) -> None:
    """ENOSPC while writing: one line saying where to write instead; nothing left behind."""
    cut = tmp_path / "bags" / "cut"
    cut.mkdir(parents=True)
    data = (bags["new"] / "new.mcap").read_bytes()
    (cut / "cut.mcap").write_bytes(data[: len(data) * 2 // 3])
    from swarmlab.bag import writer

    def full(self: object, *args: object) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(writer.McapStorage, "write", full)
    for extra in ([], ["--out", str(tmp_path / "elsewhere")]):
        assert bag(["repair", str(cut), *extra]) == 2
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1
        assert "disk full: write the recovered bag elsewhere with --out DIR" in err
        assert sorted(p.name for p in (tmp_path / "bags").iterdir()) == ["cut"]
        assert sorted(p.name for p in cut.iterdir()) == ["cut.mcap"]
        assert not (tmp_path / "elsewhere").exists()
    with pytest.raises(DiskFullError):
        repair_bag(cut)
    monkeypatch.undo()
    assert bag(["repair", str(cut), "--out", str(tmp_path / "elsewhere")]) == 0
    assert "the original" in capsys.readouterr().out and (cut / "cut.mcap").read_bytes() == \
        data[: len(data) * 2 // 3]
    assert verify_bag(tmp_path / "elsewhere").verdict == INTACT


def test_repair_out_must_be_new(bags: dict[str, Path], tmp_path: Path,
                                capsys: pytest.CaptureFixture[str]) -> None:
    assert bag(["repair", str(bags["new"]), "--force", "--out", str(bags["legacy"])]) == 2
    assert "exists already" in capsys.readouterr().err


def test_unreadable(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / "empty.mcap").write_bytes(b"")
    (tmp_path / "text").mkdir()
    (tmp_path / "text" / "text.mcap").write_text("not a bag\n" * 20)
    for path in (tmp_path / "empty", tmp_path / "text", tmp_path / "nothing"):
        for command in ("verify", "info", "repair", "rescore"):
            assert bag([command, str(path)]) == 2
            out = capsys.readouterr()
            assert out.out == "" and len(out.err.strip().splitlines()) == 1
            assert str(path) in out.err
