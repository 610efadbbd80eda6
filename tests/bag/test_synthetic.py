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


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory: pytest.TempPathFactory):
    """synthetic(algorithm, seed=3, tamper=0.0) -> (bag path, what went in); written once."""
    made: dict[tuple[str, int, float], tuple[Path, dict]] = {}

    def get(algorithm: str, seed: int = 3, tamper: float = 0.0) -> tuple[Path, dict]:
        key = (algorithm, seed, tamper)
        if key not in made:
            path = tmp_path_factory.mktemp("synthetic") / "bag"
            made[key] = path, write_bag(path, algorithm, seed=seed, tamper=tamper)
        return made[key]

    return get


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
def test_bag_round_trip_with_the_bags_own_definitions(synthetic, algorithm: str) -> None:
    path, made = synthetic(algorithm)
    with AnyReader([path]) as reader:  # no typestore of ours: the bag's own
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
def test_rescore_agrees_exactly(synthetic, algorithm: str) -> None:
    path, made = synthetic(algorithm)
    with open_bag(path) as bag:
        report = rescore(bag)
    assert len(report.rescored) == sum(made["evaluations"]) and not report.unscorable
    assert report.max_difference == 0.0


def test_rescore_agrees_exactly_with_continuous_speeds(synthetic) -> None:
    with open_bag(synthetic("pso")[0]) as bag:
        report = rescore(bag)
    assert report.max_difference == 0.0


def test_rescore_within_float32_command_rounding(synthetic) -> None:
    with open_bag(synthetic("pso")[0]) as bag:
        report = rescore(bag)
    assert not report.unscorable and report.max_difference < 1e-7


def test_rescore_finds_a_wrong_fitness(synthetic) -> None:
    with open_bag(synthetic("qlearn-table", tamper=1e-6)[0]) as bag:
        report = rescore(bag)
    assert not report.ok(1e-9)
    assert report.max_difference == pytest.approx(1e-6, rel=1e-3)


@pytest.fixture(scope="module")
def killed_snapshot(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, int, bytes]:
    """(the complete bag, messages flushed at step 100, the file as it was right then)."""
    snapshots: list[tuple[int, bytes]] = []

    def keep(bag, step: int) -> None:
        if step == 100:
            snapshots.append((bag.message_count, bag.file.read_bytes()))

    full = tmp_path_factory.mktemp("killed") / "full"
    write_bag(full, "qlearn-table", flush_every=50, on_flush=keep)
    return full, *snapshots[0]


@pytest.mark.parametrize("cut", [0.35, 0.6, 0.999])
def test_repair_recovers_what_was_flushed(killed_snapshot, tmp_path: Path, cut: float) -> None:
    """A copy of the file after a flush is what SIGKILL leaves; cut it anywhere after that."""
    full_bag, flushed, data = killed_snapshot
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
    with AnyReader([full_bag]) as reader:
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


def test_q_learning_curves_info_and_export(synthetic, tmp_path: Path) -> None:
    from swarmlab.bag.curves import learning_curve, plot_curves
    from swarmlab.bag.export import export_csv
    from swarmlab.bag.info import format_summary, summarise

    q1, q2, p = (synthetic("qlearn-table", seed=1)[0], synthetic("qlearn-table", seed=2)[0],
                 synthetic("pso-cd")[0])
    with open_bag(q1) as bag:
        curve = learning_curve(bag)
        text = format_summary(summarise(bag))
        written = export_csv(bag, tmp_path / "csv")
    assert len(curve.x) == 4 and curve.x[0] == pytest.approx(25 * 0.032)  # per-robot time
    assert np.all(np.diff(curve.x) > 0) and np.all(curve.spread >= 0)
    assert "qlearn-table, 2 robots, seed 1" in text and "episodes 3-3" in text
    assert written[tmp_path / "csv" / "evaluations.csv"] == 8
    png = tmp_path / "curves.png"
    curves = plot_curves([q1, q2, p], png, smooth=2)
    assert len(curves) == 3 and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_info_names_the_evaluations_interrupted_and_run_again(synthetic) -> None:
    """An agent reports its evaluations as 1, 2, ...: one it interrupted (a freeze, a park)
    is skipped and run again under a later id, and `bag info` names the ids missing."""
    from swarmlab.bag.info import BagSummary, format_summary, summarise
    from swarmlab.bag.series import skipped_ids

    assert skipped_ids([1, 2, 4, 5, 7]) == [3, 6] and skipped_ids([]) == []
    assert skipped_ids([2, 1, 3]) == []
    with open_bag(synthetic("pso-cd")[0]) as bag:
        whole = summarise(bag)
    assert whole.interrupted == {} and "interrupted:" not in format_summary(whole)
    text = format_summary(BagSummary("b", 1, 1.0, 0.0, 1.0, 1, [], interrupted={1: [3]}))
    assert "interrupted: evaluation ids never reported (robot 1: 3)" in text, text
