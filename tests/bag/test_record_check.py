"""What a record misses, told by the bag tools: undecodable messages skipped and counted,
steps missing reported by `bag info` / `bag verify`, and the recorder's recording.json read
for result.json. Bags written without ROS (tests/bag/synthetic.py)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from swarmlab.bag.reader import open_bag
from swarmlab.bag.record import check_record, record_warning, recording_report
from swarmlab.cli import main as swarm
from tests.bag.synthetic import write_bag

GARBAGE = b"\x00\x01\x00\x00not a ParticleBest at all"
SHORT = b"\x00\x01"


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open() as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def foreign_bag(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, int]]:
    bag = tmp_path_factory.mktemp("foreign") / "bag"
    clean = tmp_path_factory.mktemp("clean") / "bag"
    write_bag(clean, "pso")
    write_bag(bag, "pso", foreign={"best0": GARBAGE, "best1": SHORT, "scan0": GARBAGE})
    with open_bag(clean) as b:
        counts = {t.name: t.count for t in b.topics()}
    return bag, counts


def test_readers_skip_what_does_not_decode(foreign_bag: tuple[Path, dict[str, int]],
                                           tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    bag, clean = foreign_bag
    assert swarm(["bag", "curves", str(bag), "-o", str(tmp_path / "c.png")]) == 0
    err = capsys.readouterr().err
    assert "skipped 2 messages that do not decode" in err, err
    assert "/pso/particle_0/best 1" in err and "/pso/particle_1/best 1" in err
    assert len(err.strip().splitlines()) == 1  # one line, no traceback
    assert swarm(["bag", "export", str(bag), "--csv", str(tmp_path / "csv")]) == 0
    err = capsys.readouterr().err
    assert "skipped 3 messages" in err and "/robot_0/proximity 1" in err, err
    bests = _rows(tmp_path / "csv" / "particle_bests.csv")
    assert len(bests) == sum(n for t, n in clean.items() if t.startswith("/pso/"))
    scans = _rows(tmp_path / "csv" / "proximity.csv")
    assert len(scans) == clean["/robot_0/proximity"] + clean["/robot_1/proximity"]
    assert swarm(["bag", "rescore", str(bag)]) == 0  # the real scans are all there
    assert "skipped 1 message that does not decode" in capsys.readouterr().err


def test_info_and_verify_count_what_does_not_decode(
        foreign_bag: tuple[Path, dict[str, int]], capsys: pytest.CaptureFixture[str]) -> None:
    bag, _ = foreign_bag
    assert swarm(["bag", "verify", str(bag)]) == 0  # the file is intact
    out = capsys.readouterr().out
    assert "warning: the bag holds 3 messages that do not decode" in out, out
    assert "/pso/particle_0/best 1" in out
    assert swarm(["bag", "info", str(bag)]) == 0
    out = capsys.readouterr().out
    assert "record:      the bag holds 3 messages that do not decode" in out, out
    assert "final:" in out  # the rest of the bag is read as before


def test_missing_steps_are_reported(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bag = tmp_path / "bag"
    write_bag(bag, "pso", drop=range(30, 40))
    with open_bag(bag) as b:
        found = check_record(b)
    assert [(g.topic, g.first, g.last) for g in found.gaps] == [
        ("/robot_0/proximity", 30, 39), ("/robot_1/proximity", 30, 39)]
    assert found.gaps[0].after_ns == 29 * 32_000_000
    assert found.gaps[0].before_ns == 40 * 32_000_000
    assert swarm(["bag", "info", str(bag)]) == 0
    out = capsys.readouterr().out
    assert "but the record is incomplete" in out, out
    assert "record:      the record is incomplete: 10 steps missing in 1 gap (steps 30-39 " \
           "after 0.928 s, before 1.280 s)" in out, out
    assert swarm(["bag", "verify", str(bag)]) == 0
    out = capsys.readouterr().out
    assert "warning: the record is incomplete: 10 steps missing" in out, out


def test_a_complete_bag_says_so(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bag = tmp_path / "bag"
    write_bag(bag, "pso")
    assert swarm(["bag", "verify", str(bag)]) == 0
    assert "warning" not in capsys.readouterr().out
    assert swarm(["bag", "info", str(bag)]) == 0
    out = capsys.readouterr().out
    assert "record:      no step missing on /robot_0/proximity, /robot_1/proximity" in out
    assert "incomplete" not in out


def test_recording_report(tmp_path: Path) -> None:
    assert recording_report(tmp_path)["complete"] is None  # no recording.json
    gap = {"topic": "/robot_0/proximity", "first_step": 3, "last_step": 4, "steps": 2,
           "after_s": 0.064, "before_s": 0.16}
    (tmp_path / "recording.json").write_text(json.dumps(
        {"closed": True, "missing_steps": 2, "gaps": [gap],
         "undecodable": {"/pso/particle_0/best": 7}, "undecodable_kept": "undecodable.jsonl"}))
    report = recording_report(tmp_path)
    assert report["complete"] is False and report["missing_steps"] == 2
    assert report["gaps"] == [gap] and report["undecodable"] == {"/pso/particle_0/best": 7}
    (tmp_path / "recording.json").write_text("{")
    assert "cannot read" in recording_report(tmp_path)["why"]


def test_a_bag_with_fewer_evaluations_than_the_run_received_is_incomplete(
        tmp_path: Path) -> None:
    # The recorder's counts per topic against what the run's monitor received.
    written = {"/run/info": 1, "/robot_0/evaluation": 10, "/robot_1/evaluation": 0}
    (tmp_path / "recording.json").write_text(json.dumps(
        {"closed": True, "missing_steps": 0, "gaps": [], "topics": written}))
    received = {"/robot_0/evaluation": 10, "/robot_1/evaluation": 10}
    report = recording_report(tmp_path, received)
    assert report["complete"] is False
    assert report["missing_messages"] == {"/robot_1/evaluation": 10}
    assert record_warning(report) == ("warning: the bag is incomplete: the bag has fewer "
                                      "messages than the run received on /robot_1/evaluation "
                                      "(10 fewer)")
    # More in the bag than received (a restarted agent's evaluations run again) is no loss.
    written["/robot_1/evaluation"] = 12
    (tmp_path / "recording.json").write_text(json.dumps(
        {"closed": True, "missing_steps": 0, "gaps": [], "topics": written}))
    report = recording_report(tmp_path, received)
    assert report["complete"] is True and report["missing_messages"] == {}
    assert record_warning(report) == ""
    # A recording.json of an older recorder has no counts: nothing to compare.
    (tmp_path / "recording.json").write_text(json.dumps({"closed": True, "gaps": []}))
    assert recording_report(tmp_path, received)["complete"] is True
