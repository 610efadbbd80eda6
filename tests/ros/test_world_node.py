"""The world server as a real process: lockstep driving, real-time Twist, bad input."""

from __future__ import annotations

import math
import signal

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PoseArray, Twist
from rclpy.serialization import serialize_message
from swarm_msgs.msg import ProximityScan, WheelSpeeds

from swarm_ros.topics import QOS, QOS_LIVE

pytestmark = pytest.mark.ros

QUIET = ["--set", "sensor_noise=false", "--set", "wheel_slip=0.0",
         "--set", "randomise_poses=false"]


def _heading(pose) -> float:
    return 2.0 * math.atan2(pose.orientation.z, pose.orientation.w)


def _status(msgs: list[DiagnosticStatus]) -> dict[str, str]:
    return {kv.key: kv.value for kv in msgs[-1].values} if msgs else {}


def test_scripted_agent_drives_into_the_wall_and_stops(processes, probe) -> None:
    # Robot 0 at the centre facing +x; the wall's inner face is at x = 0.5.
    processes.spawn("world", ["sim_server", "--robots", "1", "--seed", "1", *QUIET,
                              "--set", "initial_poses=[0.0, 0.0, 0.0]", "--set",
                              "max_steps=200", "--set", "extra_subscribers=1"])
    scans = probe.collect(ProximityScan, "/robot_0/proximity", QOS)
    poses = probe.collect(PoseArray, "/world/poses", QOS)
    agent = processes.spawn("agent", ["robot_agent.scripted", "--robot", "0", "--left", "0.5",
                                      "--right", "0.5", "--steps", "199"])
    probe.spin_until(lambda: len(scans) >= 199 and len(poses) >= 199, 120, "200 steps")
    assert agent.popen.wait(timeout=30) == 0
    front = np.array([max(s.proximity[3], s.proximity[4]) for s in scans])
    assert front[0] == 0.0  # 0.436 m from the wall
    assert front[-1] > 0.95  # touching
    assert np.all(np.diff(front) >= -1e-6)  # rises monotonically on the way
    x = np.array([p.poses[0].position.x for p in poses])
    assert x[-1] == pytest.approx(0.5 - 0.064, abs=1e-3)  # at the wall, not through it
    assert np.ptp(x[-20:]) < 1e-3  # and stopped there


def test_step_rate_paces_a_lockstep_run_and_is_set_live(processes, probe) -> None:
    # 20 steps a wall second: 40 steps take 2 s at least, whatever the load. Set to 0 while
    # the world runs (as `ros2 param set` does), it steps as fast as the agent answers: the
    # next 200 steps in well under the 10 s they would take at 20.
    import time

    from rclpy.parameter import Parameter

    stamps: list[float] = []
    probe.node.create_subscription(ProximityScan, "/robot_0/proximity",
                                   lambda _m: stamps.append(time.monotonic()), QOS_LIVE)
    processes.spawn("world", ["sim_server", "--robots", "1", "--seed", "1", *QUIET,
                              "--set", "step_rate=20.0", "--set", "extra_subscribers=1"])
    processes.spawn("agent", ["robot_agent.scripted", "--robot", "0", "--left", "0.2",
                              "--right", "-0.2"])
    client = probe.parameter_client("/world_server", 60)
    probe.spin_until(lambda: len(stamps) >= 45, 60, "45 steps")
    # Published 1.95 s apart; received later by each message's delay (0.5 s allowed).
    assert stamps[44] - stamps[5] >= 39 / 20.0 - 0.5, np.diff(stamps[5:45])
    answer = probe.ask(lambda: client.set_parameters([Parameter("step_rate", value=0.0)]), 30,
                       "step_rate = 0 set")
    assert answer.results[0].successful
    start = len(stamps)
    probe.spin_until(lambda: len(stamps) >= start + 200, 8, "200 unpaced steps")


def test_twist_turns_a_robot_in_realtime(processes, probe) -> None:
    processes.spawn("world", ["sim_server", "--robots", "1", "--clock", "realtime", *QUIET,
                              "--set", "initial_poses=[0.0, 0.0, 0.0]"])
    poses = probe.collect(PoseArray, "/world/poses", QOS_LIVE)
    cmd = probe.publisher(Twist, "/robot_0/cmd_vel")
    probe.spin_until(lambda: cmd.get_subscription_count() > 0 and len(poses) > 0, 60,
                     "the world")
    twist = Twist()
    twist.angular.z = 2.0
    headings: list[float] = []

    def turned() -> bool:  # keep commanding at ~20 Hz until the robot has turned 1.5 rad
        cmd.publish(twist)
        probe.executor.spin_once(timeout_sec=0.05)
        headings.append(_heading(poses[-1].poses[0]))
        return np.unwrap(headings)[-1] - headings[0] > 1.5

    probe.spin_until(turned, 30, "the robot to turn")
    t = np.array([m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 for m in poses])
    theta = np.unwrap([_heading(m.poses[0]) for m in poses])
    rates = np.diff(theta) / np.diff(t)
    assert np.median(rates[rates > 0.1]) == pytest.approx(2.0, rel=1e-3)  # the Twist's rate
    p = poses[-1].poses[0].position
    assert math.hypot(p.x, p.y) < 1e-3  # in place
    # Silence: after command_expiry (0.5 s) the robot stops.
    start = len(poses)
    probe.spin_until(lambda: len(poses) > start + 40, 10, "1.3 s of poses")
    late = [_heading(m.poses[0]) for m in poses[start + 25:]]
    assert np.ptp(np.unwrap(late)) < 1e-6


def test_malformed_commands_are_counted_and_the_world_keeps_stepping(processes, probe) -> None:
    processes.spawn("world", ["sim_server", "--robots", "1", "--seed", "2", "--set",
                              "extra_subscribers=1"])
    scans = probe.collect(ProximityScan, "/robot_0/proximity", QOS)
    status = probe.collect(DiagnosticStatus, "/world/status")
    processes.spawn("agent", ["robot_agent.scripted", "--robot", "0", "--left", "0.2",
                              "--right", "0.2"])
    bad = probe.publisher(WheelSpeeds, "/robot_0/wheels", QOS_LIVE)
    probe.spin_until(lambda: len(scans) > 5, 60, "stepping")
    good = serialize_message(WheelSpeeds(robot=0, step=0, left=0.1, right=0.1))
    rejects = {
        "not_finite": WheelSpeeds(robot=0, left=math.nan, right=0.0),
        "out_of_range": WheelSpeeds(robot=0, left=1.5, right=0.0),
        "unknown_robot": WheelSpeeds(robot=7, left=0.0, right=0.0),
        "future_step": WheelSpeeds(robot=0, step=10**9, left=0.0, right=0.0),
        "stale_step": WheelSpeeds(robot=0, step=0, left=0.0, right=0.0),
    }
    probe.spin_until(lambda: bad.get_subscription_count() > 0, 30, "the world to hear us")
    reasons = [*rejects, "malformed"]

    def all_counted() -> bool:  # send every kind of bad command until each one is counted
        step = scans[-1].step
        for reason, msg in rejects.items():
            if reason in ("not_finite", "out_of_range", "unknown_robot"):
                msg.step = step + 1
            bad.publish(msg)
        bad.publish(good[:-6])  # truncated
        bad.publish(good + b"\0" * 8)  # too long
        probe.spin_until(lambda: scans[-1].step > step + 5, 30, "more steps")
        return all(f"rejected_{r}" in _status(status) for r in reasons)

    probe.spin_until(all_counted, 60, "every rejection to be counted")
    counters = _status(status)
    for reason in [*rejects, "malformed"]:
        assert int(counters[f"rejected_{reason}"]) >= 1, reason
    assert int(counters["misses"]) == 0
    before = scans[-1].step
    probe.spin_until(lambda: scans[-1].step > before + 50, 30, "stepping on")


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_world_stops_cleanly_on_signals(processes, probe, sig) -> None:
    world = processes.spawn("world", ["sim_server", "--robots", "1", "--clock", "realtime"])
    poses = probe.collect(PoseArray, "/world/poses", QOS)
    probe.spin_until(lambda: len(poses) > 3, 60, "the world")
    world.popen.send_signal(sig)
    assert world.popen.wait(timeout=20) == 0


def test_bad_settings_are_refused_before_anything_starts(processes) -> None:
    world = processes.spawn("world", ["sim_server", "--set", "wheel_slip=2"], capture=True)
    _, err = world.popen.communicate(timeout=60)
    assert world.popen.returncode == 2
    # One line naming what the user typed and what was expected.
    assert err.strip().splitlines() == [b"sim_server: --set wheel_slip=2: expected a value in "
                                        b"[0.0, 1.0)"], err
