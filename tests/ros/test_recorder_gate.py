"""The recorder and the world: the recorder reads the world's scans only once it sees every
agent's publishers, and the world paces a lockstep run to the recorder.

The world starts stepping when its scan topics have all their readers, the recorder's
included; so this ordering is what guarantees that a recorded bag holds every command from
step 0 (a short run can be over before a late discovery would catch up). Then the world
waits while the recorder's progress is more than 50 steps behind, so a recorder that falls
behind (a loaded machine; here: stopped with SIGSTOP) loses nothing, up to the world's
recorder_timeout.
"""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import pytest
from rclpy.parameter import parameter_value_to_python
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from swarm_msgs.msg import Evaluation, WheelSpeeds

from swarm_ros.topics import (
    PACE_WINDOW,
    QOS,
    RECORDER_PROGRESS,
    evaluation_topic,
    proximity_topic,
    wheels_topic,
)
from swarmlab.bag.reader import open_bag
from swarmlab.bag.record import recording_report

pytestmark = pytest.mark.ros


def test_scan_subscription_waits_for_the_agents(processes, probe, tmp_path: Path) -> None:
    processes.spawn("recorder", ["swarmlab.recorder", "--bag", str(tmp_path / "bag"),
                                 "--robots", "1", "--record", "all"])
    node = probe.node
    # /clock is the last topic subscribed to before the gate: once it shows, the recorder is up.
    probe.spin_until(lambda: node.count_subscribers("/clock") > 0, 60, "the recorder")
    probe.spin_until(lambda: node.count_subscribers(wheels_topic(0)) > 0, 10, "its readers")
    assert node.count_subscribers(proximity_topic(0)) == 0  # no agent yet: the gate is shut
    keep = [probe.publisher(WheelSpeeds, wheels_topic(0), QOS),
            probe.publisher(Evaluation, evaluation_topic(0), QOS)]
    probe.spin_until(lambda: node.count_subscribers(proximity_topic(0)) > 0, 30,
                     "the scan subscription once the agent's publishers exist")
    assert len(keep) == 2


PERIOD = 0.032  # s: the world's control period
# A watcher that does not take part in the pacing: best effort, so it acknowledges nothing.
WATCHER = QoSProfile(depth=10000, reliability=ReliabilityPolicy.BEST_EFFORT,
                     durability=DurabilityPolicy.VOLATILE)


def test_the_world_waits_for_a_stopped_recorder(processes, probe, tmp_path: Path) -> None:
    bag, steps, timeout = tmp_path / "bag", 3000, 6.0
    recorder = processes.spawn("recorder", ["swarmlab.recorder", "--bag", str(bag),
                                            "--robots", "1", "--record", "all"])
    world = processes.spawn("world", ["sim_server", "--robots", "1", "--seed", "1",
                                      "--set", f"max_steps={steps}",
                                      "--set", "extra_subscribers=1",
                                      "--set", f"recorder_timeout={timeout}"])
    processes.spawn("agent", ["robot_agent", "--robots", "1", "--robot", "0",
                              "--algorithm", "qlearn-table", "--episodes", "100",
                              "--set", "evaluation_steps=50"])
    clocks = probe.collect(Clock, "/clock", WATCHER)
    progress = probe.collect(Clock, RECORDER_PROGRESS, WATCHER)
    seen = {"n": 0, "at": time.monotonic()}

    def step() -> int:
        c = clocks[-1].clock
        return round((c.sec + c.nanosec * 1e-9) / PERIOD)

    def quiet(seconds: float) -> bool:  # no clock for `seconds`: the world holds
        if len(clocks) != seen["n"]:
            seen["n"], seen["at"] = len(clocks), time.monotonic()
        return bool(clocks) and time.monotonic() - seen["at"] > seconds

    def stop_recorder() -> int:
        os.kill(recorder.pid, signal.SIGSTOP)
        # Holding: quiet at a pace point (a loaded machine also stalls a world for a second
        # now and then, at any step).
        probe.spin_until(lambda: quiet(1.0) and step() % PACE_WINDOW == 0, 60,
                         "the world holding for the stopped recorder")
        return step()

    assert world.log_path is not None
    try:
        probe.spin_until(lambda: bool(clocks) and step() >= 20, 120, "the run stepping")
        client = probe.parameter_client("/world_server")
        held = stop_recorder()
        # It held at the first pace point past what the recorder had (the stop may land
        # while the recorder is up to one pace behind). What it had is its last progress
        # (the probe's own view of the clock lags under load: it takes a message a turn).
        last = progress[-1].clock
        had = round((last.sec + last.nanosec * 1e-9) / PERIOD)
        assert had <= held <= had + 2 * PACE_WINDOW and held < steps, (had, held)
        assert world.popen.poll() is None
        # A held world still answers the ROS tools: its parameters, mid-hold.
        answer = probe.ask(lambda: client.get_parameters(["recorder_timeout"]), 3,
                           "the held world answering get_parameters")
        assert parameter_value_to_python(answer.values[0]) == timeout
        assert step() == held and quiet(1.0), "the answer came from a world still holding"
        os.kill(recorder.pid, signal.SIGCONT)
        probe.spin_until(lambda: step() > held + 3 * PACE_WINDOW, 60, "the run going on")
        # Stopped for longer than recorder_timeout: the world steps on without it, once.
        # At its last pace point the world had the recorder within PACE_WINDOW steps.
        kept = step() // PACE_WINDOW * PACE_WINDOW - PACE_WINDOW
        second = stop_recorder()
        probe.spin_until(lambda: step() > second + 3 * PACE_WINDOW, 60,
                         "the run stepping on after recorder_timeout")
        assert recorder.popen.poll() is None  # still stopped: the world went on alone
    finally:
        os.kill(recorder.pid, signal.SIGCONT)
    assert world.popen.wait(timeout=120) == 0
    log = world.log_path.read_text()
    assert log.count(f"no progress for recorder_timeout = {timeout} s") == 1, log
    assert "waited for the recorder" in log  # the summary counts the holds
    recorder.popen.send_signal(signal.SIGINT)
    assert recorder.popen.wait(timeout=60) == 0
    with open_bag(bag) as b:
        recorded = {m.step for _, _, m in b.messages(topics=[proximity_topic(0)])}
    # Every scan up to the pace point before the second stop is in the bag: the first stop
    # lost nothing.
    assert held < kept and set(range(kept)) <= recorded, sorted(set(range(kept)) - recorded)
    assert len(recorded) < steps  # the second stop outlasted recorder_timeout: it lost some


def test_a_learning_run_waits_for_its_recorder_and_its_bag_has_every_evaluation(
        processes, probe, tmp_path: Path) -> None:
    # A world told to await a recorder does not step without one, and says why.
    alone = processes.spawn("world_alone", ["sim_server", "--robots", "1", "--seed", "1",
                                            "--set", "await_recorder=true",
                                            "--set", "startup_timeout=3"])
    assert alone.popen.wait(timeout=60) == 3  # its start-up timed out
    assert alone.log_path is not None
    said = alone.log_path.read_text(errors="replace")
    assert "no recorder has said it records yet (await_recorder = true" in said, said
    # A learning run whose recorder comes only once the agent and the world see each other
    # (a recorder whose discovery lags; without the wait the run is over in a second).
    evaluations = probe.collect(Evaluation, evaluation_topic(0), QOS)
    world = processes.spawn("world", ["sim_server", "--robots", "1", "--seed", "1",
                                      "--set", "await_recorder=true",
                                      "--set", "exit_when_done=true"])
    agent = processes.spawn("agent", ["robot_agent", "--robots", "1", "--robot", "0",
                                      "--algorithm", "qlearn-table", "--episodes", "3",
                                      "--set", "evaluation_steps=50", "--exit-when-done"])
    node = probe.node
    probe.spin_until(lambda: node.count_subscribers(proximity_topic(0)) > 0
                     and node.count_publishers(proximity_topic(0)) > 0
                     and node.count_publishers(evaluation_topic(0)) > 0, 60,
                     "the agent and the world up, each seeing the other's topics")
    bag = tmp_path / "bag"
    recorder_at = time.time()  # (the clock of the ROS log lines)
    recorder = processes.spawn("recorder", ["swarmlab.recorder", "--bag", str(bag),
                                            "--robots", "1", "--record", "learning"])
    # (The probe spins meanwhile: a done agent waits for its Evaluations' readers.)
    probe.spin_until(lambda: agent.popen.poll() is not None, 120, "the agent done and gone")
    assert agent.popen.returncode == 0
    assert world.popen.wait(timeout=60) == 0
    recorder.popen.send_signal(signal.SIGINT)
    assert recorder.popen.wait(timeout=60) == 0
    assert len(evaluations) >= 3
    # The world stepped only once the recorder was there (without the wait: at once).
    assert world.log_path is not None
    line = next(line for line in world.log_path.read_text().splitlines()
                if "agents connected; stepping" in line)
    stepping_at = float(line.split("]")[1].strip(" ["))
    assert stepping_at > recorder_at, (line, recorder_at)
    with open_bag(bag) as b:
        recorded = [(m.kind, m.evaluation, m.fitness)
                    for _, _, m in b.messages(topics=[evaluation_topic(0)])]
    assert recorded == [(e.kind, e.evaluation, e.fitness) for e in evaluations]
    report = recording_report(bag, {evaluation_topic(0): len(evaluations)})
    assert report["complete"] is True, report
