"""A real recorder under faults: foreign bytes on a best topic are kept out of the bag and
counted; a recorder stopped past the world's recorder_timeout notes the steps it lost, and
`bag info` / `bag verify` report them."""

from __future__ import annotations

import json
import os
import signal
from pathlib import Path

import pytest
from rclpy.duration import Duration
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from rosbags.highlevel import AnyReader
from rosgraph_msgs.msg import Clock
from std_msgs.msg import String
from swarm_msgs.msg import ParticleBest, ProximityScan

from swarm_ros.topics import QOS, QOS_LIVE, particle_topic
from swarmlab.bag.reader import open_bag
from swarmlab.bag.record import check_record, recording_report
from swarmlab.cli import main as swarm
from tests.ros.conftest import probe, processes, ros_env

pytestmark = pytest.mark.ros

__all__ = ["probe", "processes", "ros_env"]

INFO = ("run_id: foreign\nseed: 1\nalgorithm: pso\nrobots: 1\n"
        "config_yaml: |\n  world: {control_period: 0.032}\n  agent: {control: cc}\n")


def _best(iteration: int) -> ParticleBest:
    return ParticleBest(particle=0, iteration=iteration, position=[0.25] * 20,
                        fitness=0.1 * iteration, evaluations=2)


def test_foreign_bytes_on_a_best_topic_stay_out_of_the_bag(processes, probe, tmp_path: Path,
                                                           capsys) -> None:
    bag = tmp_path / "bag"
    (tmp_path / "run_info.yaml").write_text(INFO)
    recorder = processes.spawn("recorder", [
        "swarmlab.recorder", "--bag", str(bag), "--robots", "1", "--particles", "1",
        "--record", "learning", "--info", str(tmp_path / "run_info.yaml")])
    pub = probe.publisher(ParticleBest, particle_topic(0), QOS)
    probe.spin_until(lambda: pub.get_subscription_count() > 0, 60, "the recorder's reader")
    foreign = [b"\x00\x01\x00\x00garbage",  # not the type at all
               serialize_message(String(data="hello")),  # another type's bytes
               serialize_message(ProximityScan()),  # rclpy takes it as a best; rosbags not
               serialize_message(_best(9)) + bytes(8)]  # a best with bytes after its end
    pub.publish(_best(1))
    for data in foreign * 3:
        pub.publish(data)  # raw: the bytes as they are
    pub.publish(_best(2))
    assert pub.wait_for_all_acked(Duration(seconds=10))
    recorder.popen.send_signal(signal.SIGINT)
    assert recorder.popen.wait(timeout=30) == 0
    with AnyReader([bag]) as reader:  # every message in the bag decodes as its type
        bests = [reader.deserialize(d, c.msgtype) for c, _, d in reader.messages()
                 if c.topic == particle_topic(0)]
    assert [b.iteration for b in bests] == [1, 2]
    with open_bag(bag) as b:
        assert check_record(b).undecodable == {}
    report = recording_report(bag)
    assert report["undecodable"] == {particle_topic(0): 12} and report["closed"]
    kept = [json.loads(line) for line in (bag / "undecodable.jsonl").read_text().splitlines()]
    assert len(kept) == 10  # the first ten, as they came (DDS pads them to 4 bytes)
    assert bytes.fromhex(kept[0]["hex"]).startswith(foreign[0])
    assert all(k["topic"] == particle_topic(0) for k in kept)
    assert "not recorded: 12 messages that do not decode" in recorder.log_path.read_text()
    capsys.readouterr()
    assert swarm(["bag", "info", str(bag)]) == 0
    out = capsys.readouterr().out
    assert f"kept apart:  the recorder did not write 12 messages that do not decode as " \
           f"their topic's type ({particle_topic(0)} 12)" in out, out
    assert swarm(["bag", "curves", str(bag), "-o", str(tmp_path / "c.png")]) == 0
    assert swarm(["bag", "export", str(bag), "--csv", str(tmp_path / "csv")]) == 0
    assert (tmp_path / "csv" / "particle_bests.csv").read_text().count("\n") == 3
    assert "skipped" not in capsys.readouterr().err


WATCHER = QoSProfile(depth=10000, reliability=ReliabilityPolicy.BEST_EFFORT,
                     durability=DurabilityPolicy.VOLATILE)


def test_a_frozen_recorder_notes_the_steps_it_lost(processes, probe, tmp_path: Path,
                                                   capsys) -> None:
    bag, steps = tmp_path / "bag", 1500
    # The world steps once this probe reads the scans too, as the recorder does: the run is
    # 3 s, which a loaded machine's discovery of the probe once outlasted.
    probe.node.create_subscription(ProximityScan, "/robot_0/proximity", lambda _m: None,
                                   QOS_LIVE)
    recorder = processes.spawn("recorder", ["swarmlab.recorder", "--bag", str(bag),
                                            "--robots", "1", "--record", "all"])
    world = processes.spawn("world", ["sim_server", "--robots", "1", "--seed", "1",
                                      "--set", f"max_steps={steps}",
                                      "--set", "extra_subscribers=2",
                                      "--set", "recorder_timeout=1"])
    processes.spawn("agent", ["robot_agent", "--robots", "1", "--robot", "0",
                              "--algorithm", "qlearn-table", "--episodes", "100",
                              "--set", "evaluation_steps=50"])
    clocks = probe.collect(Clock, "/clock", WATCHER)

    def step() -> int:
        c = clocks[-1].clock
        return round((c.sec + c.nanosec * 1e-9) / 0.032)

    try:
        probe.spin_until(lambda: bool(clocks) and step() >= 20, 120, "the run stepping")
        os.kill(recorder.pid, signal.SIGSTOP)
        stopped = step()
        # Held for recorder_timeout (1 s), then on without it, past the publishers' history.
        probe.spin_until(lambda: step() > stopped + 500, 60, "the world stepping on alone")
    finally:
        os.kill(recorder.pid, signal.SIGCONT)
    assert world.popen.wait(timeout=120) == 0
    recorder.popen.send_signal(signal.SIGINT)
    assert recorder.popen.wait(timeout=60) == 0
    report = recording_report(bag)
    assert report["closed"] and report["complete"] is False, report
    assert report["missing_steps"] > 100, report
    assert {g["topic"] for g in report["gaps"]} >= {"/robot_0/proximity"}
    gap = next(g for g in report["gaps"] if g["topic"] == "/robot_0/proximity")
    assert stopped < gap["first_step"] <= gap["last_step"] < steps
    assert gap["after_s"] < gap["first_step"] * 0.032 < gap["before_s"]
    with open_bag(bag) as b:  # the bag's own view agrees with the recorder's
        found = check_record(b)
    assert sorted((g.topic, g.first, g.last) for g in found.gaps) == sorted(
        (g["topic"], g["first_step"], g["last_step"]) for g in report["gaps"])
    capsys.readouterr()
    assert swarm(["bag", "info", str(bag)]) == 0
    out = capsys.readouterr().out
    assert "but the record is incomplete" in out, out
    assert f"the record is incomplete: {report['missing_steps']} steps missing" in out, out
    assert swarm(["bag", "verify", str(bag)]) == 0
    assert "warning: the record is incomplete" in capsys.readouterr().out
