"""The bag tools on bags written without ROS, from the real learner cores (fast, no processes)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from swarmlab.bag.definitions import lab_typestore, message_definition, swarm_msg_texts
from swarmlab.bag.errors import BagNotClosedError
from swarmlab.bag.reader import open_bag, resolve_bag
from swarmlab.bag.rescore import rescore
from tests.bag.synthetic import write_bag

ROOT = Path(__file__).resolve().parents[2]


def test_definitions_hash_as_rosidl() -> None:
    """Our embedded definitions hash (RIHS01) as rosidl hashed the built messages."""
    share = ROOT / "ros2_ws" / "install" / "share" / "swarm_msgs" / "msg"
    if not any(share.glob("*.json")):
        pytest.skip("swarm_msgs not built (./swarm setup)")
    for name in swarm_msg_texts():
        described = json.loads((share / f"{name.rsplit('/', 1)[1]}.json").read_text())
        expected = next(h["hash_string"] for h in described["type_hashes"]
                        if h["type_name"] == name)
        text, rihs01 = message_definition(name)
        assert rihs01 == expected
        assert text.startswith("# ")  # the .msg text with its comments


@pytest.mark.parametrize("algorithm", ["pso", "qlearn-table"])
def test_bag_round_trip_with_the_bags_own_definitions(tmp_path: Path, algorithm: str) -> None:
    made = write_bag(tmp_path / "bag", algorithm)
    with AnyReader([tmp_path / "bag"]) as reader:  # no typestore of ours: the bag's own
        counts = {c.topic: c.msgcount for c in reader.connections}
        first = next(reader.messages())
        assert first[0].topic == "/run/info" and first[1] == 0
        scans = [reader.deserialize(raw, c.msgtype) for c, _, raw in
                 reader.messages([c for c in reader.connections
                                  if c.topic == "/robot_1/proximity"])]
    assert counts["/robot_0/proximity"] == counts["/robot_1/wheels"] == made["steps"]
    assert [counts[f"/robot_{i}/evaluation"] for i in range(2)] == made["evaluations"]
    assert [s.step for s in scans] == list(range(made["steps"]))
    assert scans[0].proximity.dtype == np.float32


@pytest.mark.parametrize("algorithm", ["qlearn-table", "pso-cd"])
def test_rescore_agrees_exactly(tmp_path: Path, algorithm: str) -> None:
    made = write_bag(tmp_path / "bag", algorithm)
    with open_bag(tmp_path / "bag") as bag:
        report = rescore(bag)
    assert len(report.rescored) == sum(made["evaluations"]) and not report.unscorable
    assert report.max_difference == 0.0


@pytest.mark.xfail(strict=True, reason="the PSO agent scores its float64 CC command but sends "
                   "(and the world applies) the float32 one; once it scores what it sends, "
                   "remove this mark")
def test_rescore_agrees_exactly_with_continuous_speeds(tmp_path: Path) -> None:
    write_bag(tmp_path / "bag", "pso")
    with open_bag(tmp_path / "bag") as bag:
        report = rescore(bag)
    assert report.max_difference == 0.0


def test_rescore_within_float32_command_rounding(tmp_path: Path) -> None:
    write_bag(tmp_path / "bag", "pso")
    with open_bag(tmp_path / "bag") as bag:
        report = rescore(bag)
    assert not report.unscorable and report.max_difference < 1e-7


def test_rescore_finds_a_wrong_fitness(tmp_path: Path) -> None:
    write_bag(tmp_path / "bag", "qlearn-table", tamper=1e-6)
    with open_bag(tmp_path / "bag") as bag:
        report = rescore(bag)
    assert not report.ok(1e-9)
    assert report.max_difference == pytest.approx(1e-6, rel=1e-3)


@pytest.mark.parametrize("cut", [0.35, 0.6, 0.999])
def test_repair_recovers_what_was_flushed(tmp_path: Path, cut: float) -> None:
    """A copy of the file after a flush is what SIGKILL leaves; cut it anywhere after that."""
    snapshots: list[tuple[int, bytes]] = []

    def keep(bag, step: int) -> None:
        if step == 100:
            snapshots.append((bag.message_count, bag.file.read_bytes()))

    write_bag(tmp_path / "full", "qlearn-table", flush_every=50, on_flush=keep)
    flushed, data = snapshots[0]
    killed = tmp_path / "killed"
    killed.mkdir()
    (killed / "killed.mcap").write_bytes(data + b"\x06" + b"\xff" * 40)  # half a chunk after
    with pytest.raises(BagNotClosedError, match="bag repair"):
        resolve_bag(killed)
    from swarmlab.bag.repair import repair_bag

    report = repair_bag(killed)
    assert report.repaired and sum(report.messages.values()) == flushed
    assert report.dropped_bytes == 41
    with AnyReader([killed]) as reader:
        recovered = [(c.topic, t, bytes(raw)) for c, t, raw in reader.messages()]
    with AnyReader([tmp_path / "full"]) as reader:
        full = [(c.topic, t, bytes(raw)) for c, t, raw in reader.messages()]
    assert set(recovered) <= set(full) and len(recovered) == flushed < len(full)
    # A cut inside the flushed part: repair keeps the complete chunks before the cut.
    cut_dir = tmp_path / "cut"
    cut_dir.mkdir()
    (cut_dir / "cut.mcap").write_bytes(data[: int(len(data) * cut)])
    report = repair_bag(cut_dir)
    with AnyReader([cut_dir]) as reader:
        again = {(c.topic, t, bytes(raw)) for c, t, raw in reader.messages()}
    assert again <= set(full) and len(again) == sum(report.messages.values())
    assert ("/run/info", 0) in {(topic, t) for topic, t, _ in again}
    assert repair_bag(cut_dir).repaired is False  # now complete: nothing to do


def test_bag_tools_need_no_ros() -> None:
    code = ("import sys; import swarmlab.bag.cli, swarmlab.bag.curves, swarmlab.bag.export, "
            "swarmlab.bag.info, swarmlab.bag.repair, swarmlab.bag.rescore, "
            "swarmlab.bag.trajectories; "
            "bad = [m for m in sys.modules if m.split('.')[0] in ('rclpy', 'swarm_msgs')]; "
            "assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT)


def test_typestore_has_our_types() -> None:
    assert "swarm_msgs/msg/Evaluation" in lab_typestore().types
