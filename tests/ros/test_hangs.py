"""Runs that would hang: each ends within a bounded time, naming the cause.

Real processes, frozen (SIGSTOP) or misbehaving for real: an agent alive but silent is
killed by the run once its robot has been lost for `lost_timeout` (then restarted, or the
run fails naming it); an agent alive but sending only invalid commands is lost after
`lost_after_misses` steps; a world whose every robot is lost for good exits. Every wait is
bounded and waits for something observable (processes.json, a checkpoint, an exit code).
"""

from __future__ import annotations

import json
import math
import os
import signal
import sys
from pathlib import Path

import pytest
from diagnostic_msgs.msg import DiagnosticStatus
from std_msgs.msg import Empty
from swarm_msgs.msg import ProximityScan, WheelSpeeds

from swarm_ros.topics import (
    QOS,
    QOS_ALIVE,
    QOS_LIVE,
    STATUS,
    alive_topic,
    proximity_topic,
    wheels_topic,
)
from swarmlab.output import stuck_cause
from swarmlab.procs import DomainLease
from tests.ros.runs import alive, pids, wait_for
from tests.ros.test_restarts import RUN_TIMEOUT, SHORT, START_TIMEOUT, _label, swarm_run, text
from tests.ros.test_robot_loss import ScriptedWorld, _values

pytestmark = pytest.mark.ros

PSO = ["--algorithm", "pso", "--robots", "2", "--evaluation-steps", "30", *SHORT["pso"][0],
       "--seed", "3", "--no-record", "--world-set", "lost_timeout=4",
       "--agent-set", "watchdog_timeout=15"]


def _freeze_past_first_iteration(out: Path, robot: int, runner) -> int:
    checkpoint = out / "checkpoints" / f"robot_{robot}.npz"
    wait_for(lambda: _label(checkpoint).get("iteration", 0) >= 1 and f"agent_{robot}" in pids(out),
             START_TIMEOUT, f"checkpoint of robot {robot} at iteration >= 1", runner)
    pid = pids(out)[f"agent_{robot}"]
    os.kill(pid, signal.SIGSTOP)
    return pid


def test_a_frozen_agent_ends_the_run_naming_it(tmp_path: Path) -> None:
    out = tmp_path / "run"
    with swarm_run(out, PSO) as runner:
        frozen = _freeze_past_first_iteration(out, 1, runner)
        try:
            _, stderr = runner.communicate(timeout=RUN_TIMEOUT)
        finally:
            if alive(frozen):
                os.kill(frozen, signal.SIGCONT)
    said = stderr.decode(errors="replace")
    assert runner.returncode == 1, said
    result = json.loads((out / "result.json").read_text())
    assert result["status"] == "failed"
    assert "agent_1" in result["report"] and "frozen or hung" in result["report"], result
    assert "lost_timeout" in said
    assert not alive(frozen)


def test_a_frozen_agent_is_killed_and_restarted_and_the_run_completes(tmp_path: Path) -> None:
    out = tmp_path / "run"
    seen: set[int] = set()
    with swarm_run(out, [*PSO, "--max-restarts", "1"], seen) as runner:
        frozen = _freeze_past_first_iteration(out, 1, runner)
        seen.add(frozen)
        try:
            _, stderr = runner.communicate(timeout=RUN_TIMEOUT)
        finally:
            if alive(frozen):
                os.kill(frozen, signal.SIGCONT)
    said = stderr.decode(errors="replace")
    assert runner.returncode == 0, said
    result = json.loads((out / "result.json").read_text())
    assert result["status"] == "completed"
    assert result["evaluations_received"] == result["evaluations_expected"]
    [restart] = result["restarts"]
    assert restart["robot"] == 1 and restart["pid"] == frozen
    assert "frozen or hung" in restart["cause"] and restart["resumed_from"], restart


def test_an_agent_sending_only_invalid_commands_is_lost(processes, probe) -> None:
    # Robot 1's agent (the probe) is alive, its liveliness holds, but from step 30 on every
    # command it sends is NaN: after lost_after_misses steps without a valid one the robot
    # is lost, and the world stops waiting command_timeout for it every step.
    world = processes.spawn("world", ["sim_server", "--robots", "2", "--seed", "1",
                                      "--set", "command_timeout=0.3",
                                      "--set", "lost_after_misses=3"])
    processes.spawn("agent_0", ["robot_agent.scripted", "--robot", "0", "--left", "-0.4",
                                "--right", "0.4"])
    liveliness = probe.publisher(Empty, alive_topic(1), QOS_ALIVE)  # noqa: F841 (it holds)
    wheels = probe.publisher(WheelSpeeds, wheels_topic(1), QOS)

    def answer(scan: ProximityScan) -> None:
        left = 0.3 if scan.step < 30 else math.nan
        wheels.publish(WheelSpeeds(robot=1, step=scan.step, left=left, right=0.3,
                                   evaluation=1))

    probe.node.create_subscription(ProximityScan, proximity_topic(1), answer, QOS_LIVE)
    status = probe.collect(DiagnosticStatus, STATUS)
    probe.spin_until(lambda: bool(status) and _values(status[-1]).get("lost") == "1", 90,
                     "robot 1 reported lost")
    values = _values(status[-1])
    assert values["rejected_not_finite"] != "0" and int(values["misses_robot_1"]) <= 4
    step = int(values["step"])
    probe.spin_until(lambda: int(_values(status[-1])["step"]) >= step + 200, 30,
                     "200 more steps after the loss")
    log = world.log_path.read_text(errors="replace")
    assert "no valid command for 3 steps" in log and "not_finite" in log, log[-2000:]


def test_a_world_whose_robots_are_all_lost_for_good_exits(processes, probe) -> None:
    w = ScriptedWorld(processes, probe, 2, ["--set", "lost_timeout=2"])
    w.wait_stepping()
    frozen = [a.pid for a in w.agents]
    for pid in frozen:
        os.kill(pid, signal.SIGSTOP)
    try:
        probe.spin_until(lambda: w.world.popen.poll() is not None, 60, "the world to exit")
    finally:
        for pid in frozen:
            os.kill(pid, signal.SIGCONT)
    assert w.world.popen.returncode == 4
    log = w.world.log_path.read_text(errors="replace")
    assert "lost for over lost_timeout = 2.0 s" in log, log[-2000:]
    assert isinstance(w.status[-1], DiagnosticStatus)


# --- parts of a run that cannot meet ------------------------------------------------------------
PART = ["--algorithm", "pso", "--particles", "4", "--iterations", "2", "--evaluation-steps", "30",
        "--final-evaluations", "2", "--seed", "5", "--no-record"]


def _ended(runner, timeout: float = RUN_TIMEOUT) -> tuple[int, str]:
    _, err = runner.communicate(timeout=timeout)
    return runner.returncode, err.decode(errors="replace")


def test_an_agents_part_without_a_world_part_gives_up(tmp_path: Path) -> None:
    with DomainLease() as lease:
        lease.share()
        args = [*PART, "--robots", "2", "--part", "agents", "--domain", str(lease.domain),
                "--discovery", "localhost", "--world-set", "startup_timeout=10"]
        with swarm_run(tmp_path / "agents", args) as runner:
            code, said = _ended(runner, 60)
    assert code == 1, said
    assert "no world part on ROS domain" in said and "startup_timeout = 10 s" in said
    result = json.loads((tmp_path / "agents" / "result.json").read_text())
    assert result["status"] == "failed" and "no world part" in result["report"]
    assert pids(tmp_path / "agents") == {}  # no agent was started


def test_an_agents_part_with_other_settings_is_refused(tmp_path: Path) -> None:
    with DomainLease() as lease:
        lease.share()
        where = ["--domain", str(lease.domain), "--discovery", "localhost"]
        with swarm_run(tmp_path / "world", [*PART, "--robots", "2", "--part", "world", *where]), \
                swarm_run(tmp_path / "agents", [*PART, "--robots", "3", "--part", "agents",
                                                "--robot-ids", "0,1", *where]) as agents:
            code, said = _ended(agents, 90)
    assert code == 2, said
    line = next(s for s in said.splitlines() if s.startswith("./swarm run:"))
    assert "settings differ from the world part's" in line and "robots" in line, said
    assert "world part 2, this part 3" in line
    result = json.loads((tmp_path / "agents" / "result.json").read_text())
    assert result["status"] == "refused"
    assert pids(tmp_path / "agents") == {}


def test_overlapping_robot_ids_are_refused_and_every_part_ends(rival_window: None,
                                                              tmp_path: Path) -> None:
    with DomainLease() as lease:
        lease.share()
        where = ["--domain", str(lease.domain), "--discovery", "localhost"]
        common = [*PART, "--robots", "3", *where, "--world-set", "startup_timeout=30"]
        with swarm_run(tmp_path / "world", [*common, "--part", "world"]) as world, \
                swarm_run(tmp_path / "a", [*common, "--part", "agents",
                                           "--robot-ids", "0,1"]) as a:
            logs = [tmp_path / "a" / "logs" / f"agent_{i}.log" for i in (0, 1)]
            wait_for(lambda: all("evaluations to run" in text(log) for log in logs),
                     START_TIMEOUT, "part a's agents up", a)
            with swarm_run(tmp_path / "b", [*common, "--part", "agents",
                                            "--robot-ids", "1,2"]) as b:
                code_b, said_b = _ended(b, 90)
            code_w, said_w = _ended(world)
            code_a, said_a = _ended(a)
    assert code_b == 2, said_b
    assert "robot 1 by /robot_1/agent" in said_b and "other --robot-ids" in said_b, said_b
    assert pids(tmp_path / "b") == {}
    # Robot 2 never had an agent: the world part ends naming it; part a then has no world.
    assert code_w == 1 and "robots [2]" in said_w, said_w
    # While it waited, the world part said for what and why, naming the deadline.
    assert ("still waiting for the world to start stepping because robots [2] have no "
            "command publisher yet") in said_w and "startup_timeout = 30 s" in said_w, said_w
    assert code_a == 1 and "world went away" in said_a, said_a


# --- the start-up watchdog ------------------------------------------------------------------------
# A world whose start-up stalls where one was seen stalling (the probe for a rival world,
# there spinning inside Fast DDS): a busy loop in its place, holding the interpreter.
STALLED_WORLD = """
import sys
import swarm_ros.liveliness as liveliness
def _stall(*args, **kwargs):
    while True:
        pass
liveliness.others_alive = _stall
import sim_server.main
sys.exit(sim_server.main.main(sys.argv[1:]))
"""


def test_a_world_stuck_in_start_up_is_ended_by_its_watchdog(processes) -> None:
    world = processes.spawn("world", [sys.executable, "-c", STALLED_WORLD, "--robots", "1",
                                      "--set", "watchdog_timeout=3"], python_module=False)
    assert world.popen.wait(timeout=60) == 1
    cause = stuck_cause(world.log_path)
    assert cause.startswith("stuck in startup for 0:00:03 inside _stall"), cause
    assert "serving" not in world.log_path.read_text(errors="replace")
