"""A real run's bags: standard readers, counts, time axis, re-scoring, SIGKILL, every command."""

from __future__ import annotations

import csv
import json
import struct
from collections import Counter, defaultdict
from pathlib import Path

import pytest
import yaml
from rosbags.highlevel import AnyReader

from swarmlab.bag.errors import BagNotClosedError
from swarmlab.bag.reader import open_bag, resolve_bag
from swarmlab.bag.record import check_record, recording_report
from swarmlab.bag.repair import repair_bag
from swarmlab.bag.rescore import rescore
from swarmlab.bag.verify import DAMAGED, INTACT, verify_bag
from swarmlab.cli import main as swarm
from tests.bag.conftest import RecordedRun

pytestmark = pytest.mark.ros

LEARNING = {"/run/info", "/world/status", "/world/incidents", "/robot_0/evaluation",
            "/robot_1/evaluation", *(f"/pso/particle_{j}/best" for j in range(4))}
ALL = LEARNING | {"/clock", "/world/poses", "/world/applied", *(f"/robot_{i}/{t}" for i in range(2)
                                              for t in ("proximity", "wheels"))}


_READ: dict[Path, tuple[dict[str, int], list[tuple[str, int, object]],
                        dict[str, list[bytes]]]] = {}


def _read(bag: Path, cache: bool = True) -> tuple[dict[str, int], list[tuple[str, int, object]],
                                                  dict[str, list[bytes]]]:
    """Counts, decoded messages and raw payloads per topic, with rosbags' reader alone."""
    if cache and bag in _READ:
        return _READ[bag]
    with AnyReader([bag]) as reader:  # definitions from the bag, no typestore of ours
        counts = {c.topic: c.msgcount for c in reader.connections}
        decoded, raw = [], defaultdict(list)
        for conn, t, data in reader.messages():
            decoded.append((conn.topic, t, reader.deserialize(data, conn.msgtype)))
            raw[conn.topic].append(bytes(data))
    if cache:
        _READ[bag] = counts, decoded, dict(raw)
    return counts, decoded, dict(raw)


def test_processes_stop_cleanly(recorded_run: RecordedRun) -> None:
    codes = recorded_run.codes
    assert codes["full"] == 0 and codes["learning"] == 0, recorded_run.logs["full"]
    assert codes["killed"] == -9
    assert codes["world"] == 0 and codes["agent_0"] == 0 and codes["agent_1"] == 0
    assert "[recorder] recorded" in recorded_run.logs["full"]


def test_bag_opens_with_rosbags_alone(recorded_run: RecordedRun) -> None:
    counts, decoded, _ = _read(recorded_run.bag)
    assert set(counts) == ALL
    topic, t, info = decoded[0]
    assert topic == "/run/info" and t == 0
    assert (info.run_id, info.seed, info.algorithm, info.robots) == ("test-run", 1, "pso", 2)
    assert "control: cd" in info.config_yaml
    for bag in (recorded_run.bag, recorded_run.learning_bag):  # every CRC written and right
        integrity = verify_bag(bag)
        assert integrity.verdict == INTACT, integrity.report()
        assert all(c.crc for c in integrity.chunks) and integrity.scan is not None
        assert integrity.scan.data_crc == integrity.scan.summary_crc == "ok"
    meta = yaml.safe_load((recorded_run.bag / "metadata.yaml").read_text())
    info_meta = meta["rosbag2_bagfile_information"]
    assert info_meta["version"] == 9 and info_meta["storage_identifier"] == "mcap"
    with AnyReader([recorded_run.bag]) as reader:
        scan = next(c for c in reader.connections if c.msgtype.endswith("ProximityScan"))
        assert "float32[9] proximity" in scan.msgdef.data
        assert "MSG: std_msgs/Header" in scan.msgdef.data  # dependencies embedded too


def test_counts_match_the_run(recorded_run: RecordedRun) -> None:
    counts, decoded, _ = _read(recorded_run.bag)
    steps, robots = recorded_run.steps, recorded_run.robots
    by_topic: dict[str, list[object]] = defaultdict(list)
    for topic, _, msg in decoded:
        by_topic[topic].append(msg)
    for i in range(robots):
        scan_steps = [m.step for m in by_topic[f"/robot_{i}/proximity"]]
        assert sorted(set(scan_steps)) == list(range(steps))  # step 0 may come twice
        assert all(s == 0 for s, n in Counter(scan_steps).items() if n > 1)  # repeats: step 0
        wheel_steps = [m.step for m in by_topic[f"/robot_{i}/wheels"]]
        assert sorted(set(wheel_steps)) == list(range(steps))
        evaluations = by_topic[f"/robot_{i}/evaluation"]
        assert len(evaluations) == recorded_run.evaluations
        assert len({e.evaluation for e in evaluations}) == recorded_run.evaluations
    total_scans = sum(len(set(m.step for m in by_topic[f"/robot_{i}/proximity"]))
                      for i in range(robots))
    assert total_scans == steps * robots
    # The world publishes step 0 again (scans, and poses with them) until every agent has
    # answered it: once per repeat at most.
    repeats = max(Counter(m.step for m in by_topic[f"/robot_{i}/proximity"])[0]
                  for i in range(robots))
    assert steps <= counts["/world/poses"] <= steps + repeats
    # /clock is volatile with depth 10: a reader that matches late misses the first steps,
    # one that falls 10 behind loses some (every other message carries its own sim stamp).
    # It goes out with every scan, so with the repeats of step 0 too (a recorder subscribes
    # to it before the scans, so it may hold more of those than the scans show): every
    # later step at most once.
    stamps = [m.clock.sec * 10**9 + m.clock.nanosec for m in by_topic["/clock"]]
    later = [t for t in stamps if t > 0]
    assert steps // 2 <= len(stamps) == counts["/clock"]
    assert len(later) == len(set(later)) <= steps
    assert counts["/pso/particle_0/best"] == recorded_run.iterations


def test_a_healthy_run_misses_nothing(recorded_run: RecordedRun) -> None:
    report = recording_report(recorded_run.bag)  # the recorder's own account, at its close
    assert report["complete"] is True and report["missing_steps"] == 0, report
    assert report["gaps"] == [] and report["undecodable"] == {}
    paced = json.loads((recorded_run.bag / "recording.json").read_text())["paced"]
    assert paced["/robot_0/proximity"]["last_step"] == recorded_run.steps - 1
    with open_bag(recorded_run.bag) as bag:  # and the bag's
        found = check_record(bag)
    assert found.complete and found.paced == ["/clock", "/robot_0/proximity",
                                              "/robot_1/proximity"]
    assert not (recorded_run.bag / "undecodable.jsonl").exists()


def test_time_axis_is_simulated_time(recorded_run: RecordedRun) -> None:
    _, decoded, _ = _read(recorded_run.bag)
    for topic, t, msg in decoded:
        if topic.endswith(("/proximity", "/wheels")):
            assert abs(t - msg.step * 32_000_000) <= 1000  # the world's float time, in ns
    with open_bag(recorded_run.bag) as bag:
        assert bag.duration_s == pytest.approx((recorded_run.steps - 1) * 0.032, abs=0.04)


def test_learning_topic_set(recorded_run: RecordedRun) -> None:
    counts, decoded, _ = _read(recorded_run.learning_bag)
    assert set(counts) == LEARNING
    assert decoded[0][0] == "/run/info"
    full, _, _ = _read(recorded_run.bag)
    assert {k: counts[k] for k in LEARNING if k != "/world/status"} == \
        {k: full[k] for k in LEARNING if k != "/world/status"}


def test_rescore_agrees_with_the_recorded_fitness(recorded_run: RecordedRun) -> None:
    with open_bag(recorded_run.bag) as bag:
        report = rescore(bag)
    assert not report.unscorable
    assert len(report.rescored) == recorded_run.robots * recorded_run.evaluations
    assert report.max_difference <= 1e-12  # CD speeds are exact in float32: no rounding


def test_sigkill_leaves_a_recoverable_bag(recorded_run: RecordedRun) -> None:
    killed = recorded_run.killed_bag
    if not (killed / "metadata.yaml").exists():  # not repaired yet by an earlier test
        with pytest.raises(BagNotClosedError):
            resolve_bag(killed)
        cut = verify_bag(killed)
        assert cut.verdict == DAMAGED and "cut off" in cut.report()
        assert repair_bag(killed).repaired
    assert verify_bag(killed).verdict == INTACT
    counts, decoded, raw = _read(killed, cache=False)
    _, _, full = _read(recorded_run.bag)
    assert decoded[0][0] == "/run/info"
    assert 0 < counts["/robot_0/proximity"] < len(full["/robot_0/proximity"])
    for topic, payloads in raw.items():  # what was recovered is the run's beginning
        if topic in ("/clock", "/world/status"):  # volatile: each recorder matched it when
            assert set(payloads) <= set(full[topic]), topic  # discovery got round to it
        else:
            assert payloads == full[topic][: len(payloads)], topic


def _png_size(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and data[12:16] == b"IHDR", f"{path} is no PNG"
    width, height = struct.unpack(">II", data[16:24])
    assert path.stat().st_size > 10_000
    return width, height


def test_bag_info(recorded_run: RecordedRun, capsys: pytest.CaptureFixture[str]) -> None:
    assert swarm(["bag", "info", str(recorded_run.out / "bag")]) == 0
    out = capsys.readouterr().out
    assert "algorithm pso (cd), 2 robots, seed 1" in out
    assert "/robot_1/proximity" in out and "swarm_msgs/msg/ProximityScan" in out
    assert "final:" in out and "duration:" in out


def test_bag_curves(recorded_run: RecordedRun, tmp_path: Path) -> None:
    png = tmp_path / "curves.png"
    bag = str(recorded_run.bag)
    assert swarm(["bag", "curves", bag, bag, "-o", str(png)]) == 0  # two runs: mean, band
    width, height = _png_size(png)
    assert 600 <= width <= 3000 and 400 <= height <= 3000


def test_bag_trajectories(recorded_run: RecordedRun, tmp_path: Path) -> None:
    png = tmp_path / "traj.png"
    assert swarm(["bag", "trajectories", str(recorded_run.bag), "-o", str(png),
                  "--start", "1", "--end", "8"]) == 0
    width, height = _png_size(png)
    assert 600 <= width <= 3000 and 600 <= height <= 3000


def test_bag_export(recorded_run: RecordedRun, tmp_path: Path) -> None:
    assert swarm(["bag", "export", str(recorded_run.bag), "--csv", str(tmp_path)]) == 0
    counts, _, _ = _read(recorded_run.bag)
    with (tmp_path / "proximity.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == counts["/robot_0/proximity"] + counts["/robot_1/proximity"]
    assert set(rows[0]) >= {"time_s", "robot", "step", "ds0", "ds8"}
    with (tmp_path / "evaluations.csv").open() as f:
        evaluations = list(csv.DictReader(f))
    assert len(evaluations) == recorded_run.robots * recorded_run.evaluations
    for name in ("wheels", "poses", "particle_bests", "status", "run_info"):
        assert (tmp_path / f"{name}.csv").stat().st_size > 0


def test_bag_rescore_and_repair_commands(recorded_run: RecordedRun,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    assert swarm(["bag", "rescore", str(recorded_run.bag)]) == 0
    assert "OK" in capsys.readouterr().out
    assert swarm(["bag", "repair", str(recorded_run.bag)]) == 0
    assert "nothing to repair" in capsys.readouterr().out
    assert swarm(["bag", "rescore", str(recorded_run.learning_bag)]) == 2  # no scans in it
    assert "--record all" in capsys.readouterr().err
