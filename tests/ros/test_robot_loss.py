"""Robots whose agent is gone, and agents that come back: real processes, killed for real.

The world notices a killed agent through the liveliness of its /robot_<i>/alive writer (lease
0.5 s), applies `on_robot_lost` (park, remove, stop) and takes the robot back on its first
command; agents restarted from a checkpoint finish their share; a swarm that is done ends
on its own. Every wait is bounded and waits for something observable (a message, a log
line, an exit code); the few rates and delays asserted have wide margins (2 shared cores).
"""

from __future__ import annotations

import math
import os
import signal
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseArray
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from std_msgs.msg import Empty
from swarm_msgs.msg import Evaluation, ParticleBest, ProximityScan, WheelSpeeds

from swarm_ros.topics import (
    DIAGNOSTICS,
    POSES,
    QOS,
    QOS_ALIVE,
    QOS_LIVE,
    STATUS,
    alive_topic,
    evaluation_topic,
    particle_topic,
    proximity_topic,
    wheels_topic,
)
from swarmlab.procs import ProcessGroup, Spawned
from tests.ros.probe import Probe

pytestmark = pytest.mark.ros

QUIET = ["--set", "sensor_noise=false", "--set", "wheel_slip=0.0"]
SPIN = ["--left", "-0.4", "--right", "0.4"]  # turning on the spot: never pushes anyone


# --- what the world reports --------------------------------------------------------------------
def _values(msg: DiagnosticStatus) -> dict[str, str]:
    return {kv.key: kv.value for kv in msg.values}


def _last(status: list[DiagnosticStatus]) -> dict[str, str]:
    return _values(status[-1]) if status else {}


def _misses_until(status: list[DiagnosticStatus], robot: int, step: int) -> int:
    """Robot `robot`'s misses as reported by the statuses of steps up to `step`."""
    counts = [int(v[f"misses_robot_{robot}"]) for v in map(_values, status)
              if int(v["step"]) <= step]
    return max(counts, default=0)


def _seconds(stamp) -> float:
    return stamp.sec + stamp.nanosec * 1e-9


def _heading(pose) -> float:
    return 2.0 * math.atan2(pose.orientation.z, pose.orientation.w)


def _xy(msg: PoseArray, robot: int) -> tuple[float, float]:
    p = msg.poses[robot].position
    return p.x, p.y


def _robot_level(array: DiagnosticArray, robot: int) -> bytes | None:
    for s in array.status:
        if s.name.endswith(f": robot_{robot}"):
            return s.level
    return None


def _log(member: Spawned) -> str:
    assert member.log_path is not None
    return member.log_path.read_text(errors="replace")


def _kill(member: Spawned) -> float:
    """SIGKILL `member` (by pid); the monotonic time of the kill."""
    os.kill(member.pid, signal.SIGKILL)
    t = time.monotonic()
    assert member.popen.wait(timeout=10) == -signal.SIGKILL
    return t


def _wait_exit(probe: Probe, member: Spawned, timeout: float) -> int:
    """Spin the probe (its subscriptions keep collecting) until `member` exits."""
    probe.spin_until(lambda: member.popen.poll() is not None, timeout,
                     f"{member.name} to exit")
    return member.popen.returncode


def _wait_world(probe: Probe, world: Spawned, agents: list[Spawned], timeout: float) -> int:
    """Wait for the world to exit; fail at once, with its log, if an agent fails first."""
    def over() -> bool:
        return world.popen.poll() is not None or any(a.popen.poll() for a in agents)

    probe.spin_until(over, timeout, "the world to exit")
    for a in agents:
        assert not a.popen.poll(), f"{a.name} failed (code {a.popen.poll()}): {_log(a)}"
    return _wait_exit(probe, world, 5)


def _drain(probe: Probe) -> None:
    for _ in range(20):  # take what is already in the probe's readers (no waiting)
        probe.executor.spin_once(timeout_sec=0.0)


# --- a world of scripted robots ---------------------------------------------------------------
class ScriptedWorld:
    """A world of `robots` robots, each driven by a scripted agent that turns on the spot,
    and a probe that watches its status, diagnostics and poses."""

    def __init__(self, processes: ProcessGroup, probe: Probe, robots: int,
                 settings: list[str], agent_args: dict[int, list[str]] | None = None) -> None:
        self.processes, self.probe, self.robots = processes, probe, robots
        self.status = probe.collect(DiagnosticStatus, STATUS)
        self.diagnostics = probe.collect(DiagnosticArray, DIAGNOSTICS)
        self.poses = probe.collect(PoseArray, POSES, QOS)
        self.world = processes.spawn("world", ["sim_server", "--robots", str(robots),
                                               "--seed", "1", *QUIET, *settings])
        extra = agent_args or {}
        self.agents = [self.spawn_agent(i, extra=extra.get(i, [])) for i in range(robots)]

    def spawn_agent(self, robot: int, name: str | None = None,
                    extra: list[str] | None = None) -> Spawned:
        return self.processes.spawn(name or f"agent_{robot}", [
            "robot_agent.scripted", "--robot", str(robot), *SPIN, *(extra or [])])

    def value(self, key: str) -> str | None:
        return _last(self.status).get(key)

    def step(self) -> int:
        return int(self.value("step") or -1)

    def wait_stepping(self, steps: int = 60) -> None:
        self.probe.spin_until(lambda: self.step() >= steps and len(self.poses) > steps, 90,
                              f"the world to step {steps} times")

    def wait_lost(self, robot: int, timeout: float) -> DiagnosticStatus:
        """The first status that reports `robot` lost."""
        self.probe.spin_until(lambda: self.value("lost") == str(robot), timeout,
                              f"robot {robot} reported lost")
        return self.status[-1]

    def poses_since(self, t: float) -> list[PoseArray]:
        return [m for m in self.poses if _seconds(m.header.stamp) >= t]


def _headings(poses: list[PoseArray], robot: int) -> np.ndarray:
    return np.unwrap([_heading(m.poses[robot]) for m in poses])


# --- 1-3: park, remove, stop -------------------------------------------------------------------
@pytest.mark.parametrize("clock", ["lockstep", "realtime"])
def test_a_killed_agent_parks_its_robot_and_the_world_steps_on(processes, probe,
                                                              clock: str) -> None:
    w = ScriptedWorld(processes, probe, 3, ["--clock", clock])
    w.wait_stepping()
    assert np.ptp(_headings(w.poses[-30:], 1)) > 0.05  # robot 1 was turning
    killed = _kill(w.agents[1])
    lost = w.wait_lost(1, 10)
    noticed = time.monotonic() - killed
    assert noticed < 3.0, f"robot 1 reported lost {noticed:.2f} s after the kill"
    values = _values(lost)
    assert values["lost_robot_1"] == "1" and values["returned_robot_1"] == "0"
    # It keeps stepping at its clock's rate (not one step per command_timeout).
    step0, t0 = w.step(), time.monotonic()
    w.probe.spin_until(lambda: w.step() >= step0 + 100, 30, "100 more steps")
    rate = (w.step() - step0) / (time.monotonic() - t0)
    assert rate > (50 if clock == "lockstep" else 15), f"{rate:.1f} steps/s after the loss"
    # Robot 1 stands still from the report on; the two healthy ones still turn.
    after = w.poses_since(float(values["time"]))
    assert len(after) >= 50
    xy = np.array([_xy(m, 1) for m in after])
    assert np.ptp(xy, axis=0).max() < 1e-4, "the lost robot moved"
    assert np.ptp(_headings(after, 1)) < 1e-4, "the lost robot turned"
    for i in (0, 2):
        assert np.ptp(_headings(after, i)) > 0.05
    final = _last(w.status)
    assert [final[f"misses_robot_{i}"] for i in (0, 2)] == ["0", "0"], final
    assert final["lost"] == "1"
    # /diagnostics: WARN for robot 1 (and the world), OK for the others.
    w.probe.spin_until(lambda: bool(w.diagnostics) and _robot_level(
        w.diagnostics[-1], 1) == DiagnosticStatus.WARN, 5, "a WARN for robot 1 on /diagnostics")
    last = w.diagnostics[-1]
    assert last.status[0].level == DiagnosticStatus.WARN and "lost" in last.status[0].message
    assert _robot_level(last, 0) == _robot_level(last, 2) == DiagnosticStatus.OK
    assert w.world.popen.poll() is None


def test_a_hung_agent_is_lost_and_back_when_it_resumes(processes, probe) -> None:
    w = ScriptedWorld(processes, probe, 3, [])
    w.wait_stepping()
    hung = w.agents[1]
    os.kill(hung.pid, signal.SIGSTOP)  # alive, but neither answering nor asserting liveliness
    try:
        stopped = time.monotonic()
        w.wait_lost(1, 10)
        assert time.monotonic() - stopped < 3.0
        step = w.step()
        w.probe.spin_until(lambda: w.step() > step + 100, 30, "the world stepping on")
    finally:
        os.kill(hung.pid, signal.SIGCONT)
    w.probe.spin_until(lambda: w.value("returned_robot_1") == "1" and w.value("lost") == "none",
                       30, "robot 1 back once its agent resumed")
    back = float(_last(w.status)["time"])
    w.probe.spin_until(lambda: len(w.poses_since(back)) > 20, 30, "poses after the return")
    assert np.ptp(_headings(w.poses_since(back), 1)) > 0.05  # driven again
    assert "robot 1 lost" in _log(w.world) and "liveliness lapsed" in _log(w.world)
    assert [_last(w.status)[f"misses_robot_{i}"] for i in (0, 2)] == ["0", "0"]
    assert hung.popen.poll() is None


def test_a_killed_agent_is_lost_though_its_successor_is_already_there(processes, probe) -> None:
    # An agent restarted at once is up before its killed predecessor's lease ran out: the
    # topic never drops to no live writer, yet the robot is lost (not missed) until the new
    # agent's first command. The probe plays the successor. A long command timeout: the loss
    # must come from liveliness (within a few seconds, however loaded the machine), not from
    # the world giving up on the command (which would count a miss).
    w = ScriptedWorld(processes, probe, 3, ["--set", "command_timeout=20"])
    alive = probe.publisher(Empty, alive_topic(1), QOS_ALIVE)
    successor = probe.publisher(WheelSpeeds, wheels_topic(1), QOS)
    scans = probe.collect(ProximityScan, proximity_topic(1), QOS_LIVE)
    w.wait_stepping()
    probe.spin_until(lambda: successor.get_subscription_count() >= 1
                     and alive.get_subscription_count() >= 1, 10, "the world's readers")
    killed = _kill(w.agents[1])
    w.wait_lost(1, 15)
    assert time.monotonic() - killed < 15.0  # liveliness, well before the command timeout
    step = w.step()
    w.probe.spin_until(lambda: w.step() > step + 100, 30, "the world stepping on")
    assert _last(w.status)["misses_robot_1"] == "0"
    answered: set[int] = set()

    def answer() -> bool:  # the successor answers the newest scan, like an agent
        if scans and scans[-1].step not in answered:
            answered.add(scans[-1].step)
            successor.publish(WheelSpeeds(robot=1, step=scans[-1].step, left=-0.4, right=0.4,
                                          evaluation=1))
        return w.value("returned_robot_1") == "1" and w.value("lost") == "none"

    w.probe.spin_until(answer, 30, "robot 1 back with its successor")
    assert "robot 1 lost" in _log(w.world) and "liveliness lapsed" in _log(w.world)


@pytest.mark.parametrize("randomise", [True, False], ids=["random-pose", "same-pose"])
def test_a_removed_robot_leaves_the_arena_and_comes_back(processes, probe,
                                                        randomise: bool) -> None:
    w = ScriptedWorld(processes, probe, 3, ["--set", "on_robot_lost=remove",
                                            "--set", f"randomise_poses={str(randomise).lower()}"])
    w.wait_stepping()
    left_from = _xy(w.poses[-1], 2)
    _kill(w.agents[2])
    lost = w.wait_lost(2, 10)
    t_lost = float(_values(lost)["time"])
    w.probe.spin_until(lambda: len(w.poses_since(t_lost)) > 20, 30, "poses after the loss")
    x, y = _xy(w.poses_since(t_lost)[-1], 2)
    assert abs(x) > 0.5 or abs(y) > 0.5, f"robot 2 at ({x:.3f}, {y:.3f}): still in the arena"
    assert (x, y) == pytest.approx((7.0, 5.0))
    for i in (0, 1):  # the others stay inside
        assert max(map(abs, _xy(w.poses[-1], i))) < 0.5
    # A new agent for robot 2: the robot is taken back, into the arena.
    w.spawn_agent(2, "agent_2_again")
    w.probe.spin_until(lambda: w.value("returned_robot_2") == "1" and w.value("lost") == "none",
                       60, "robot 2 back")
    back = float(_last(w.status)["time"])
    w.probe.spin_until(lambda: len(w.poses_since(back)) > 20, 30, "poses after the return")
    x, y = _xy(w.poses_since(back)[-1], 2)
    assert max(abs(x), abs(y)) < 0.5, f"robot 2 at ({x:.3f}, {y:.3f}) after its return"
    if not randomise:  # put back where it left from (it turns on the spot: same x, y)
        assert (x, y) == pytest.approx(left_from, abs=1e-3)
    assert np.ptp(_headings(w.poses_since(back), 2)) > 0.05  # and driven again
    final = _last(w.status)
    assert final["lost_robot_2"] == "1"
    assert [final[f"misses_robot_{i}"] for i in (0, 1)] == ["0", "0"]
    w.probe.spin_until(lambda: _robot_level(w.diagnostics[-1], 2) == DiagnosticStatus.OK,
                       5, "robot 2 OK on /diagnostics")


def test_on_robot_lost_stop_ends_the_world_with_code_4(processes, probe) -> None:
    w = ScriptedWorld(processes, probe, 3, ["--set", "on_robot_lost=stop"])
    w.wait_stepping()
    _kill(w.agents[0])
    assert _wait_exit(probe, w.world, 15) == 4
    errors = [line for line in _log(w.world).splitlines() if "ERROR" in line]
    assert len(errors) == 1, errors
    assert "robot 0 lost" in errors[0] and "on_robot_lost = stop" in errors[0]


def test_on_robot_lost_stop_lets_an_agent_leave_cleanly(processes, probe) -> None:
    # `stop` is for failures: an agent that ends (here after 100 steps) only parks its robot.
    w = ScriptedWorld(processes, probe, 3, ["--set", "on_robot_lost=stop"],
                      {2: ["--steps", "100"]})
    assert w.agents[2].popen.wait(timeout=120) == 0
    w.probe.spin_until(lambda: w.value("lost") == "2" or w.world.popen.poll() is not None, 10,
                       "robot 2 lost after it left")
    assert w.world.popen.poll() is None, f"the world ended: {_log(w.world)}"
    step = w.step()
    w.probe.spin_until(lambda: w.step() > step + 50, 30, "the world stepping on")
    assert w.world.popen.poll() is None
    assert "robot 2 lost" in _log(w.world) and "its agent left" in _log(w.world)


# --- real learners -----------------------------------------------------------------------------
SHORT = ["--set", "evaluation_steps=30"]


def _agent_argv(robot: int, robots: int, algorithm: str, learner: list[str],
                extra: list[str]) -> list[str]:
    return ["robot_agent", "--robot", str(robot), "--robots", str(robots), "--algorithm",
            algorithm, "--seed", "4", *SHORT, *learner, "--exit-when-done", *extra]


def _collect_evaluations(probe: Probe, robots: int) -> list[list[Evaluation]]:
    return [probe.collect(Evaluation, evaluation_topic(i), QOS) for i in range(robots)]


def _spawn_swarm(processes: ProcessGroup, probe: Probe, world_argv: list[str],
                 agent_argvs: list[list[str]]) -> tuple[Spawned, list[Spawned]]:
    """The agents first, then (once the probe is matched with every agent's Evaluation
    publisher) the world, which waits for the probe's scan readers too: a short run is over
    in well under a second, sooner than a loaded machine's discovery, and a process that is
    done takes its history with it."""
    for i in range(len(agent_argvs)):
        probe.node.create_subscription(ProximityScan, proximity_topic(i), lambda _m: None,
                                       QOS_LIVE)
    agents = [processes.spawn(f"agent_{i}", argv) for i, argv in enumerate(agent_argvs)]
    topics = [evaluation_topic(i) for i in range(len(agent_argvs))]
    probe.spin_until(lambda: all(probe.matched(t) for t in topics)
                     or any(a.popen.poll() is not None for a in agents), 60,
                     "the probe to match every agent's Evaluation publisher")
    for a in agents:
        assert a.popen.poll() is None, f"{a.name} ended before the world started: {_log(a)}"
    world = processes.spawn("world", [*world_argv, "--set", "extra_subscribers=1"])
    return world, agents


def _end_step(evaluation: Evaluation) -> int:
    """The world step that followed the evaluation's last one."""
    return int(evaluation.last_step) + 1


# --- 5: a swarm that is done ends on its own ---------------------------------------------------
def test_a_world_that_exits_when_done_waits_for_a_lapsed_agent(processes, probe) -> None:
    # Once, under load, a healthy agent's liveliness lapsed for a moment just as the other
    # robot's agent had been killed for a restart, and the world exited under both.
    sw = ScriptedWorld(processes, probe, 2, ["--set", "exit_when_done=true"])
    sw.wait_stepping()
    os.kill(sw.agents[0].pid, signal.SIGSTOP)
    try:
        _kill(sw.agents[1])
        probe.spin_until(lambda: all(f"robot {i} lost" in _log(sw.world) for i in (0, 1))
                         or sw.world.popen.poll() is not None, 30, "both robots lost")
    finally:
        os.kill(sw.agents[0].pid, signal.SIGCONT)
    probe.spin_until(lambda: "robot 0 is back" in _log(sw.world)
                     or sw.world.popen.poll() is not None, 30, "robot 0 back")
    assert sw.world.popen.poll() is None, _log(sw.world)
    assert "exiting" not in _log(sw.world), _log(sw.world)
    os.kill(sw.world.pid, signal.SIGINT)
    assert _wait_exit(probe, sw.world, 30) == 0, _log(sw.world)


def test_the_world_exits_once_every_agent_is_done_and_every_evaluation_arrived(
        processes, probe) -> None:
    robots, particles, iterations, finals = 3, 7, 2, 2
    evaluations = _collect_evaluations(probe, robots)
    status = probe.collect(DiagnosticStatus, STATUS)
    learner = ["--particles", str(particles), "--iterations", str(iterations),
               "--set", f"final_evaluations={finals}"]
    world, agents = _spawn_swarm(
        processes, probe,
        ["sim_server", "--robots", str(robots), "--seed", "4", "--set", "exit_when_done=true"],
        [_agent_argv(i, robots, "pso", learner, []) for i in range(robots)])
    assert _wait_world(probe, world, agents, 180) == 0, _log(world)
    for a in agents:
        assert _wait_exit(probe, a, 30) == 0, _log(a)
        assert "done after" in _log(a)
    assert "every robot's agent is done or gone: exiting" in _log(world)
    _drain(probe)
    blocks = [3, 3, 1]  # ceil(7 / 3) particles each, the last robot the rest
    for i, got in enumerate(evaluations):
        expected = blocks[i] * iterations * 2 + finals  # candidate + 1 re-evaluation, finals
        assert len(got) == expected, f"robot {i}: {len(got)} Evaluations, expected {expected}"
        assert sorted(e.evaluation for e in got) == list(range(1, expected + 1))
        kinds = Counter(e.kind for e in got)
        assert kinds == {"candidate": blocks[i] * iterations,
                         "reevaluation": blocks[i] * iterations, "final": finals}
        # No robot missed a command while it learnt.
        assert _misses_until(status, i, _end_step(got[-1])) == 0


def test_an_agent_that_is_done_is_never_counted_a_miss(processes, probe) -> None:
    status = probe.collect(DiagnosticStatus, STATUS)
    evaluations = _collect_evaluations(probe, 2)
    learner = ["--episodes", "3"]
    world, agents = _spawn_swarm(
        processes, probe,
        ["sim_server", "--robots", "2", "--seed", "4", "--set", "exit_when_done=true",
         "--set", "command_timeout=1.0"],
        [_agent_argv(i, 2, "qlearn-table", learner, []) for i in range(2)])
    assert _wait_world(probe, world, agents, 120) == 0
    _drain(probe)
    assert [len(e) for e in evaluations] == [3, 3]
    final = _last(status)
    assert [final["misses_robot_0"], final["misses_robot_1"]] == ["0", "0"], _log(world)


def test_a_done_agent_waits_for_its_exit_readers_before_it_exits(processes, probe) -> None:
    # As an agents part's restarted agent: a reader of its Evaluations that the part saw
    # (the world part's monitor) discovers it only after it is done. It answers scans
    # meanwhile, and exits once that reader is matched and has every Evaluation.
    evaluations = _collect_evaluations(probe, 1)
    scans = probe.collect(ProximityScan, proximity_topic(0), QOS_LIVE)
    world, agents = _spawn_swarm(
        processes, probe, ["sim_server", "--robots", "1", "--seed", "4",
                           "--set", "exit_when_done=true"],
        [_agent_argv(0, 1, "qlearn-table", ["--episodes", "3"],
                     ["--set", "exit_readers=[/late_reader]"])])
    agent = agents[0]
    probe.spin_until(lambda: len(evaluations[0]) == 3 or agent.popen.poll() is not None, 120,
                     "the agent's 3 Evaluations")
    done_at = len(scans)
    probe.spin_until(lambda: len(scans) > done_at + 100 or agent.popen.poll() is not None, 60,
                     "100 scans answered after the agent was done")
    assert agent.popen.poll() is None, f"the agent exited before its reader came: {_log(agent)}"
    late_node = rclpy.create_node("late_reader", context=probe.context)
    probe.executor.add_node(late_node)
    late: list[Evaluation] = []
    late_node.create_subscription(Evaluation, evaluation_topic(0), late.append, QOS)
    assert _wait_exit(probe, agent, 30) == 0, _log(agent)
    probe.spin_until(lambda: len(late) == 3, 10, "the late reader's 3 Evaluations")
    assert [e.evaluation for e in late] == [e.evaluation for e in evaluations[0]]
    assert "exiting without" not in _log(agent)
    assert _wait_exit(probe, world, 30) == 0, _log(world)


# --- 4: a killed agent rejoins from its checkpoint ---------------------------------------------
# Long enough for the healthy robot to outlast the restart of the other: a restart takes
# 3-4 s on a quiet machine and was measured at 13 s under load (the rival probe waits three
# times as long as finding its own node took). Alone in lockstep a robot ran 1,100 steps (36
# evaluations) a second, so while the other restarts the world is slowed to `RESTART_RATE`
# steps a second (`step_rate`, set live): 60 s of the healthy robot's evaluations alone.
RESTART_RATE = 100.0
REJOIN = {
    "pso": ["--particles", "4", "--iterations", "50", "--set", "final_evaluations=2"],
    "qlearn-table": ["--episodes", "200"],
    "qlearn-nn": ["--episodes", "200"],
}


def _set_step_rate(probe: Probe, client: AsyncParameterClient, rate: float) -> None:
    """The world's live `step_rate`, set as `ros2 param set` would."""
    answer = probe.ask(lambda: client.set_parameters([Parameter("step_rate", value=rate)]), 30,
                       f"step_rate = {rate} set")
    (result,) = answer.results
    assert result.successful, result.reason


def _checkpoint(path: Path) -> tuple[dict[str, int], int]:
    """(label, evaluations reported before it) of the checkpoint at `path`; ({}, 0) if none."""
    from robot_agent.core.checkpoint import CheckpointError, load_checkpoint

    try:
        checkpoint = load_checkpoint(path)
    except (CheckpointError, OSError):
        return {}, 0
    scalars = checkpoint.state.scalars
    if checkpoint.algorithm == "pso":  # at an iteration boundary: every one begun is done
        return checkpoint.label, int(scalars["evaluation"])
    return checkpoint.label, int(scalars["episode"]) - 1  # the episode under way is not


@pytest.mark.parametrize("algorithm", ["pso", "qlearn-table", "qlearn-nn"])
def test_a_killed_agent_rejoins_from_its_checkpoint(processes, probe, tmp_path,
                                                    algorithm: str) -> None:
    robots, victim = 2, 1
    checkpoints = tmp_path / "checkpoints"
    evaluations = _collect_evaluations(probe, robots)
    status = probe.collect(DiagnosticStatus, STATUS)
    world = processes.spawn("world", ["sim_server", "--robots", str(robots), "--seed", "4",
                                      "--set", "exit_when_done=true"])
    keep = ["--checkpoint-dir", str(checkpoints)]
    argv = [_agent_argv(i, robots, algorithm, REJOIN[algorithm], keep) for i in range(robots)]
    agents = [processes.spawn(f"agent_{i}", argv[i]) for i in range(robots)]
    # Kill it once its checkpoint is past the first safe point and it reported more since.
    path = checkpoints / f"robot_{victim}.npz"
    mine = evaluations[victim]

    def past_a_checkpoint() -> bool:
        label, reported = _checkpoint(path)
        return max(label.values(), default=0) >= 1 and len(mine) > reported

    ready: list[bool] = []  # kept: the next safe point may replace the file at any time

    def ready_or_failed() -> bool:
        if past_a_checkpoint():
            ready.append(True)
        return bool(ready) or any(a.popen.poll() is not None for a in agents)

    world_parameters = probe.parameter_client("/world_server")  # ready before the kill
    probe.spin_until(ready_or_failed, 120, "an Evaluation after a checkpoint past the first")
    assert ready, [_log(a) for a in agents]
    _kill(agents[victim])
    _set_step_rate(probe, world_parameters, RESTART_RATE)
    label, reported = _checkpoint(path)
    (what, k), = label.items()
    again = processes.spawn(f"agent_{victim}_again", [*argv[victim], "--resume", str(checkpoints)])
    probe.spin_until(lambda: _last(status).get(f"returned_robot_{victim}") == "1", 60,
                     f"robot {victim} back")
    _set_step_rate(probe, world_parameters, 0.0)
    assert agents[0].popen.poll() is None, "robot 0 finished before robot 1 was back: " \
        "make the run longer"
    healthy = agents[0]

    def ended_or_stuck() -> bool:  # fail at once if the healthy robot waits for the late one
        return (world.popen.poll() is not None or "going on with the last" in _log(healthy)
                or any(a.popen.poll() for a in (healthy, again)))

    probe.spin_until(ended_or_stuck, 180, "the world to exit")
    assert "going on with the last" not in _log(healthy), _log(healthy)
    assert _wait_exit(probe, world, 30) == 0, _log(world)
    for a in (healthy, again):
        assert _wait_exit(probe, a, 30) == 0, _log(a)
        assert "done after" in _log(a), _log(a)
    assert f"resumed from {path} at {what} {k}" in _log(again)
    _drain(probe)
    # pso: each robot's 2 particles, a candidate and a re-evaluation per iteration, then
    # the final evaluations
    total = (2 * int(REJOIN["pso"][3]) * 2 + 2) if algorithm == "pso" else int(
        REJOIN[algorithm][1])
    # The healthy robot: every evaluation once, and never a miss while it learnt.
    ids = sorted(e.evaluation for e in evaluations[0])
    assert ids == list(range(1, total + 1))
    assert _misses_until(status, 0, _end_step(evaluations[0][-1])) == 0
    # The restarted one: every id it had to run; those after the checkpoint maybe twice. An
    # evaluation it found interrupted (it missed scans on a loaded machine: "steps missed")
    # is not reported and is run again under the next id, so each interruption may add an id
    # at the end (measured on CI: one in the restarted process, ids 1-243 for 242), but no
    # id below the last is missing unless an interruption skipped it.
    counts = Counter(e.evaluation for e in mine)
    interrupted = sum(_log(a).count("steps missed") for a in (agents[victim], again))
    last = max(counts)
    missing = set(range(1, last + 1)) - set(counts)
    assert total <= last <= total + interrupted, (last, total, interrupted)
    assert len(missing) <= interrupted and last - len(missing) >= total, (missing, interrupted)
    assert all(counts[i] == 1 for i in range(1, reported + 1))
    assert max(counts.values()) <= 2


# --- 6: a gone ring neighbour never makes a healthy robot miss ---------------------------------
def test_a_gone_ring_neighbour_does_not_make_healthy_robots_miss(processes, probe) -> None:
    # 8 particles on 4 robots: robot 0 owns 0, 1; its ring neighbours are 7 (robot 3) and 2.
    robots, iterations = 4, 3
    evaluations = _collect_evaluations(probe, robots)
    bests_7 = probe.collect(ParticleBest, particle_topic(7), QOS)
    status = probe.collect(DiagnosticStatus, STATUS)
    processes.spawn("world", ["sim_server", "--robots", str(robots), "--seed", "4"])
    learner = ["--particles", "8", "--iterations", str(iterations),
               "--set", "final_evaluations=2", "--set", "evaluation_steps=60"]
    agents = [processes.spawn(f"agent_{i}", [
        "robot_agent", "--robot", str(i), "--robots", str(robots), "--seed", "4", *learner])
        for i in range(robots)]
    # Robot 3's last evaluation of iteration 1 (particle 7's re-evaluation) is under way:
    # the best of 7 that robots 0 and 2 need for iteration 2 is not out yet.
    t = 1
    probe.spin_until(lambda: any(e.kind == "candidate" and e.particle == 7 and e.iteration == t
                                 for e in evaluations[3]), 120, "particle 7's candidate")
    _kill(agents[3])
    probe.spin_until(lambda: _last(status).get("lost") == "3", 10, "robot 3 lost")
    # Robot 0 goes through the boundary: it finishes its first evaluation of iteration 2.
    probe.spin_until(lambda: any(e.iteration == t + 1 for e in evaluations[0]), 60,
                     "robot 0 in the next iteration")
    assert not [b for b in bests_7 if b.iteration == t], "robot 3 was killed too late"
    after = _end_step(next(e for e in evaluations[0] if e.iteration == t + 1))
    probe.spin_until(lambda: int(_last(status)["step"]) > after, 10, "a status after it")
    final = _last(status)
    assert [final[f"misses_robot_{i}"] for i in range(3)] == ["0", "0", "0"], final
    for i in range(3):
        assert "going on with the last" not in _log(agents[i])
