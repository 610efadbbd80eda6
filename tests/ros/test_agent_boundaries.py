"""The agent's boundaries with real processes: a learner's bad output or exception, a
malformed best on a best topic, an evaluation spanning a freeze.

A learner that fails on purpose (tests/boundary_learners.py) is registered as the plug-in
"bad-learner" by an entry point in a folder of the test's own on PYTHONPATH. Every wait is
bounded and waits for something observable (a message, a log line, an exit code).
"""

from __future__ import annotations

import os
import signal
from pathlib import Path

import pytest
from diagnostic_msgs.msg import DiagnosticStatus
from swarm_msgs.msg import Evaluation, ParticleBest

from swarm_ros.topics import QOS, STATUS, evaluation_topic, particle_topic
from swarmlab import toolchain
from swarmlab.procs import ProcessGroup, Spawned
from tests.ros.probe import Probe

pytestmark = pytest.mark.ros


def _log(member: Spawned) -> str:
    assert member.log_path is not None
    return member.log_path.read_text(errors="replace")


def _wait_exit(probe: Probe, member: Spawned, timeout: float) -> int:
    probe.spin_until(lambda: member.popen.poll() is not None, timeout, f"{member.name} to exit")
    return member.popen.returncode


def _register_bad_learner(ros_env: dict[str, str], folder: Path) -> None:
    """Make "bad-learner" (tests.boundary_learners:SPEC) an installed learner for the
    processes of this test (`processes` spawns with `ros_env`)."""
    info = folder / "bad_learner-0.0.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: bad-learner\nVersion: 0.0\n")
    (info / "entry_points.txt").write_text(
        "[swarmlab.learners]\nbad-learner = tests.boundary_learners:SPEC\n")
    paths = [str(folder), str(toolchain.ROOT), ros_env.get("PYTHONPATH", "")]
    ros_env["PYTHONPATH"] = os.pathsep.join(p for p in paths if p)


# --- 1: the learner's output is checked before it is sent -------------------------------------
@pytest.mark.parametrize(("mode", "line"), [
    ("nan", "returned left = nan (expected a finite number in [-1, 1]) at step 3; stopping"),
    ("str", "returned right = 'fast' (expected a finite number in [-1, 1]) at step 3;"),
    ("tuple", "returned a tuple (0.1, 0.1, 1) (expected a StepOutput) at step 3;"),
    ("raise", "raised ValueError: told to fail at scan 4 at step 3; stopping"),
])
def test_a_failing_learner_stops_its_agent_with_one_line_and_exit_4(
        processes: ProcessGroup, probe: Probe, ros_env, tmp_path, mode: str, line: str) -> None:
    _register_bad_learner(ros_env, tmp_path / "site")
    processes.spawn("world", ["sim_server", "--robots", "1", "--seed", "1"])
    agent = processes.spawn("agent", ["robot_agent", "--robot", "0", "--robots", "1",
                                      "--algorithm", "bad-learner", "--set", f"mode={mode}"])
    code = _wait_exit(probe, agent, 60)
    log = _log(agent)
    assert code == 4, log
    ours = [x for x in log.splitlines() if x.startswith("robot_agent:")]
    assert ours == [f"robot_agent: robot 0: learner 'bad-learner' {line}"] or (
        len(ours) == 1 and ours[0].startswith(f"robot_agent: robot 0: learner 'bad-learner' "
                                              f"{line}")), log
    assert "Traceback" not in log and "Assertion" not in log, log


# --- 2: a malformed best is dropped where it arrives -------------------------------------------
def test_a_malformed_best_is_dropped_and_the_run_goes_on(processes: ProcessGroup, probe: Probe,
                                                         tmp_path) -> None:
    # 2 robots, 4 particles: robot 0 owns 0, 1; robot 1 hears particle 0 (its ring neighbour).
    evaluations = [probe.collect(Evaluation, evaluation_topic(i), QOS) for i in range(2)]
    garbage = probe.publisher(ParticleBest, particle_topic(0), QOS)
    checkpoints = tmp_path / "checkpoints"
    agents = [processes.spawn(f"agent_{i}", [
        "robot_agent", "--robot", str(i), "--robots", "2", "--seed", "4", "--particles", "4",
        "--iterations", "3", "--set", "final_evaluations=1", "--set", "evaluation_steps=20",
        "--checkpoint-dir", str(checkpoints), "--exit-when-done"]) for i in range(2)]
    probe.spin_until(lambda: garbage.get_subscription_count() >= 1
                     or any(a.popen.poll() is not None for a in agents), 60,
                     "robot 1's reader of particle 0's bests")
    processes.spawn("world", ["sim_server", "--robots", "2", "--seed", "4"])
    bad = ParticleBest(particle=0, iteration=0, position=[1.0, 2.0, 3.0], fitness=0.9,
                       evaluations=1)

    def flooded() -> bool:
        garbage.publish(bad)
        return "dropped a malformed best" in _log(agents[1]) or any(
            a.popen.poll() is not None for a in agents)

    probe.spin_until(flooded, 60, "robot 1 to drop a malformed best")
    for _ in range(50):  # more of them while it learns, through its checkpoints
        garbage.publish(bad)
        probe.executor.spin_once(timeout_sec=0.02)
    for a in agents:
        assert _wait_exit(probe, a, 120) == 0, _log(a)
    log = _log(agents[1])
    warning = next(x for x in log.splitlines() if "dropped a malformed best" in x)
    assert "on /pso/particle_0/best from " in warning and "test_probe" in warning, warning
    assert "position of 3 values (expected 20)" in warning, warning
    assert (checkpoints / "robot_1.npz").is_file()
    probe.spin_until(lambda: len(evaluations[1]) >= 2 * 3 * 2 + 1, 10, "robot 1's Evaluations")


# --- 3: an evaluation spanning a freeze is run again -------------------------------------------
def test_an_evaluation_spanning_a_freeze_is_run_again(processes: ProcessGroup,
                                                      probe: Probe) -> None:
    # Long evaluations: the freeze falls inside one. The status that says the second has
    # begun comes about a second late, and a quick machine steps ~450 times a second.
    steps = 1000
    evaluations = [probe.collect(Evaluation, evaluation_topic(i), QOS) for i in range(2)]
    status = probe.collect(DiagnosticStatus, STATUS)

    def value(key: str) -> str | None:
        return {kv.key: kv.value for kv in status[-1].values}.get(key) if status else None

    agents = [processes.spawn(f"agent_{i}", [
        "robot_agent", "--robot", str(i), "--robots", "2", "--seed", "4", "--particles", "2",
        "--iterations", "2", "--set", "final_evaluations=1", "--set",
        f"evaluation_steps={steps}", "--set", "neighbour_timeout=2",  # robot 0 goes on soon
        "--exit-when-done"]) for i in range(2)]
    topics = [evaluation_topic(i) for i in range(2)]
    probe.spin_until(lambda: all(probe.matched(t) for t in topics), 60, "the agents' readers")
    processes.spawn("world", ["sim_server", "--robots", "2", "--seed", "4"])
    frozen = agents[1]
    probe.spin_until(lambda: bool(evaluations[1]), 60, "robot 1's first Evaluation")
    second = evaluations[1][0].last_step + 2  # the first scored step of its second one
    probe.spin_until(lambda: int(value("step") or 0) > second + 20, 30, "robot 1's second")
    os.kill(frozen.pid, signal.SIGSTOP)  # some steps into an evaluation (its second or later)
    try:
        probe.spin_until(lambda: value("lost") == "1", 15, "robot 1 reported lost")
        step = int(value("step") or 0)
        # Long enough that robot 1 misses many scans (a few would be tolerated): robot 0
        # may be waiting for robot 1's best meanwhile, and the world for robot 0 then.
        probe.spin_until(lambda: int(value("step") or 0) > step + 60, 120,
                         "the world stepping on without robot 1")
    finally:
        os.kill(frozen.pid, signal.SIGCONT)
    for a in agents:
        assert _wait_exit(probe, a, 120) == 0, _log(a)
    probe.spin_until(lambda: len(evaluations[1]) >= 5, 10, "robot 1's Evaluations")
    got = evaluations[1]
    # Candidate and re-evaluation of its particle in each of 2 iterations, then one final:
    # every one fully scored, none spanning a gap; the interrupted one run again under a new
    # id (again if the robot missed a step while the world took it back in).
    assert [(e.kind, e.iteration) for e in got] == [
        ("candidate", 0), ("reevaluation", 0), ("candidate", 1), ("reevaluation", 1),
        ("final", 2)]
    ids = [e.evaluation for e in got]  # ids only increase; the interrupted one(s) are skipped
    assert ids[0] == 1 and ids == sorted(set(ids)) and ids[-1] > len(ids), _log(frozen)[-3000:]
    assert all(e.steps == steps and e.last_step - e.first_step + 1 == steps for e in got), [
        (e.evaluation, e.steps, e.first_step, e.last_step) for e in got]
    assert "steps missed" in _log(frozen)
