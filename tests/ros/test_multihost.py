"""A distributed PSO run across three "hosts" (network namespaces, see tests/ros/netns.py).

The world and a recorder run on host a, agents 0 and 1 on host b, agents 2 and 3 on host c,
started with the README's by-hand commands and found by Fast DDS's SUBNET discovery
(multicast over the bridge; UDPv4 only, see netns.py). The reference is the same run on one
machine the usual way: every process in this machine's own namespace, LOCALHOST discovery,
shared memory allowed. The recorder (`--record learning`) writes every `/robot_<i>/evaluation`
into a bag, read back with rosbags.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, TypeVar

import pytest

from swarmlab.procs import DomainLease, ProcessGroup, ros_environment
from tests.ros.netns import (
    Network,
    Process,
    delete_namespace,
    host_environment,
    leftover_namespaces,
    namespaces,
    network_or_skip,
)

pytestmark = pytest.mark.ros

ROBOTS, PARTICLES, ITERATIONS, FINALS, SEED = 4, 8, 2, 2, 5
# Per robot: ceil(8/4) rounds of (candidate + re-evaluation) per iteration, then the finals.
PER_ROBOT = ITERATIONS * -(-PARTICLES // ROBOTS) * 2 + FINALS
WORLD = ["sim_server", "--robots", str(ROBOTS), "--seed", str(SEED), "--clock", "lockstep",
         "--set", "extra_subscribers=0"]  # `--record learning` reads no scans
DEADLINE = 180.0  # wall seconds per test; a run takes ~6-15 s on a 2-core machine
CUT_SECONDS = 5.0
CUT_AT = 5.0  # simulated s: mid-run (the run is 10 evaluations of 31 steps of 32 ms, 9.9 s)
# Prints one line when the world's /clock reaches argv[1] simulated seconds, then exits.
# Best effort and volatile: it asks nothing of the world's reliable writer.
CLOCK_TRIGGER = """\
import sys, rclpy
from rclpy.qos import qos_profile_sensor_data
from rosgraph_msgs.msg import Clock
target, seen = float(sys.argv[1]), []
rclpy.init()
node = rclpy.create_node("clock_trigger")
node.create_subscription(Clock, "/clock", lambda m: seen.append(m.clock.sec + m.clock.nanosec
                         * 1e-9), qos_profile_sensor_data)
print("listening", flush=True)
while rclpy.ok() and not (seen and seen[-1] >= target):
    rclpy.spin_once(node, timeout_sec=0.1)
print(f"reached t = {seen[-1]:.3f} s", flush=True)
"""
THREE_HOSTS = {"world": "a", "recorder": "a", "agent_0": "b", "agent_1": "b",
               "agent_2": "c", "agent_3": "c"}


def agent_argv(robot: int) -> list[str]:
    return ["robot_agent", "--robot", str(robot), "--robots", str(ROBOTS), "--algorithm", "pso",
            "--seed", str(SEED), "--particles", str(PARTICLES), "--iterations", str(ITERATIONS),
            "--set", "evaluation_steps=30", "--set", f"final_evaluations={FINALS}",
            "--exit-when-done"]


def recorder_argv(bag: Path) -> list[str]:
    return ["swarmlab.recorder", "--bag", str(bag), "--robots", str(ROBOTS),
            "--particles", str(PARTICLES), "--record", "learning"]


class Started(Protocol):
    """A started process: tests.ros.netns.Process or swarmlab.procs.Spawned."""

    @property
    def name(self) -> str: ...

    @property
    def log_path(self) -> Path | None: ...

    @property
    def pid(self) -> int: ...

    @property
    def popen(self) -> subprocess.Popen[bytes]: ...


P = TypeVar("P", bound=Started)


@dataclass
class Run:
    evaluations: dict[int, list[tuple]]  # robot -> its Evaluations, in order, every field
    logs: dict[str, str]
    exit_codes: dict[str, int | None]
    wall: float


class Deadline:
    def __init__(self, seconds: float) -> None:
        self.seconds = seconds
        self.end = time.monotonic() + seconds

    def left(self) -> float:
        return self.end - time.monotonic()

    def check(self, what: str) -> None:
        if self.left() <= 0:
            raise AssertionError(f"the test's {self.seconds:.0f} s deadline passed {what}")


def _log(p: Started) -> str:
    return p.log_path.read_text(errors="replace") if p.log_path and p.log_path.exists() else ""


def _wait_for(condition: Callable[[], bool], deadline: Deadline, what: str) -> None:
    while not condition():
        deadline.check(f"waiting for {what}")
        time.sleep(0.02)


def read_evaluations(bag: Path) -> dict[int, list[tuple]]:
    """Every Evaluation in the bag by robot, in bag order, as tuples of all its fields."""
    from rosbags.highlevel import AnyReader

    out: dict[int, list[tuple]] = {i: [] for i in range(ROBOTS)}
    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.msgtype == "swarm_msgs/msg/Evaluation"]
        for conn, _, raw in reader.messages(connections=conns):
            e: Any = reader.deserialize(raw, conn.msgtype)
            out[int(e.robot)].append((
                int(e.robot), e.kind, int(e.iteration), int(e.particle), int(e.evaluation),
                float(e.fitness), float(e.f_v), float(e.f_i), int(e.steps),
                (e.start.sec, e.start.nanosec), (e.end.sec, e.end.nanosec),
                (e.header.stamp.sec, e.header.stamp.nanosec),
                tuple(float(x) for x in e.position)))
    return out


def run_pso(launch: Callable[[str, list[str]], P], stop: Callable[[P], object], out: Path,
            deadline: Deadline, during: Callable[[dict[str, P]], None] | None = None) -> Run:
    """The short PSO run: recorder, world, four agents; until every agent has exited.

    `during(processes)` is called once all are started (e.g. to cut a link). The world is
    stopped by pid once the agents are done, then the recorder (SIGINT: it closes the bag).
    """
    start = time.monotonic()
    bag = out / "bag"
    procs: dict[str, P] = {"recorder": launch("recorder", recorder_argv(bag))}
    procs["world"] = launch("world", WORLD)
    for i in range(ROBOTS):
        procs[f"agent_{i}"] = launch(f"agent_{i}", agent_argv(i))
    agents = [procs[f"agent_{i}"] for i in range(ROBOTS)]
    if during is not None:
        during(procs)

    def agents_exited() -> bool:
        dead = [n for n, p in procs.items() if p.popen.poll() is not None
                and not n.startswith("agent_")]
        assert not dead, f"{dead} exited before the agents were done:\n" + "\n".join(
            f"--- {n}\n{_log(procs[n])[-3000:]}" for n in dead)
        return all(a.popen.poll() is not None for a in agents)

    try:
        _wait_for(agents_exited, deadline, "every agent to finish")
    finally:
        stop(procs["world"])
        stop(procs["recorder"])
        for p in procs.values():
            stop(p)
    logs = {n: _log(p) for n, p in procs.items()}
    codes = {n: p.popen.returncode for n, p in procs.items()}
    return Run(read_evaluations(bag), logs, codes, time.monotonic() - start)


def assert_complete(run: Run) -> None:
    """Every agent finished cleanly and every expected evaluation arrived."""
    for i in range(ROBOTS):
        name = f"agent_{i}"
        assert run.exit_codes[name] == 0, f"{name} exited {run.exit_codes[name]}:\n" \
            + run.logs[name][-3000:]
        assert "done after" in run.logs[name], run.logs[name][-3000:]
    assert run.exit_codes["recorder"] == 0, run.logs["recorder"][-3000:]
    counts = {i: len(evs) for i, evs in run.evaluations.items()}
    assert counts == dict.fromkeys(range(ROBOTS), PER_ROBOT), f"evaluations per robot: {counts}"


def differences(a: Run, b: Run) -> int:
    """How many evaluations (position by position per robot, missing ones included) differ."""
    n = 0
    for i in range(ROBOTS):
        x, y = a.evaluations[i], b.evaluations[i]
        n += sum(1 for p, q in zip(x, y, strict=False) if p != q) + abs(len(x) - len(y))
    return n


@pytest.fixture(scope="module")
def lease() -> Iterator[DomainLease]:
    with DomainLease() as held:
        yield held


@pytest.fixture(scope="module")
def one_host(lease: DomainLease, tmp_path_factory: pytest.TempPathFactory) -> Run:
    """The reference: the same run with every process on this machine, LOCALHOST discovery."""
    out = tmp_path_factory.mktemp("one_host")
    group = ProcessGroup(env=ros_environment(lease.domain), log_dir=out / "logs")
    try:
        run = run_pso(group.spawn, lambda p: group.stop(), out, Deadline(DEADLINE))
    finally:
        group.stop()
    assert_complete(run)
    return run


def assert_cleaned_up(net: Network) -> None:
    """None of `net`'s processes runs and none of its namespaces is left."""
    for p in net.processes:
        assert p.popen.poll() is not None, f"{p.name} (pid {p.pid}) left behind"
        with pytest.raises(ProcessLookupError):
            os.kill(p.pid, 0)
    made = {h.namespace for h in net.hosts.values()} | {net.bridge_namespace}
    left = made & set(namespaces())
    assert not left, f"namespaces left behind: {sorted(left)}"


@pytest.fixture
def network(tmp_path: Path) -> Iterator[Network]:
    """Hosts a, b, c; afterwards none of their processes or namespaces may be left."""
    net = network_or_skip(["a", "b", "c"], tmp_path / "logs")
    try:
        yield net
    finally:
        net.close()
        assert_cleaned_up(net)


def launcher(net: Network, env: dict[str, str]) -> Callable[[str, list[str]], Process]:
    def launch(name: str, argv: list[str]) -> Process:
        return net.spawn(THREE_HOSTS[name], name, [sys.executable, "-m", *argv], env)
    return launch


def test_three_hosts_give_the_same_evaluations_as_one(network: Network, lease: DomainLease,
                                                      one_host: Run, tmp_path: Path) -> None:
    env = host_environment(ros_environment(lease.domain, localhost_only=False), lease.domain)
    run = run_pso(launcher(network, env), network.stop, tmp_path, Deadline(DEADLINE))
    assert_complete(run)
    print(f"three hosts: {run.wall:.1f} s wall; one host: {one_host.wall:.1f} s")
    for i in range(ROBOTS):
        assert run.evaluations[i] == one_host.evaluations[i], f"robot {i}"


def test_a_host_cut_off_for_5_s_still_completes(network: Network, lease: DomainLease,
                                                one_host: Run, tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    """Host c (agents 2, 3) loses its link for 5 s mid-run: the run still ends with every
    evaluation in. How many differ from the uncut run is printed, not asserted: a cut costs
    robots 2 and 3 commands, and so changes fitness values and what the swarm learns."""
    env = host_environment(ros_environment(lease.domain, localhost_only=False), lease.domain)
    deadline = Deadline(DEADLINE)
    script = tmp_path / "clock_trigger.py"
    script.write_text(CLOCK_TRIGGER)
    trigger = network.spawn("a", "clock_trigger", [sys.executable, str(script), str(CUT_AT)],
                            env)
    cut_at: list[str] = []

    def cut_host_c(procs: dict[str, Process]) -> None:
        def reached() -> bool:
            done = [n for n, p in procs.items() if p.popen.poll() is not None]
            assert not done, f"{done} exited before the world reached t = {CUT_AT} s"
            return "reached" in trigger.log()
        _wait_for(reached, deadline, f"the world to reach t = {CUT_AT} s")
        network.cut("c")
        cut_at.append(trigger.log().splitlines()[-1].removeprefix("reached "))
        time.sleep(CUT_SECONDS)
        network.restore("c")

    run = run_pso(launcher(network, env), network.stop, tmp_path, deadline, during=cut_host_c)
    changed = differences(run, one_host)
    # The swarm's best that each robot's final tests evaluated (the last field: the position).
    bests = {e[-1] for evs in run.evaluations.values() for e in evs if e[1] == "final"}
    with capsys.disabled():  # a report for whoever runs the test, not a pass condition
        print(f"\n[multihost] host c cut for {CUT_SECONDS:.0f} s at {cut_at[0]}: run took "
              f"{run.wall:.1f} s wall; {changed} of {ROBOTS * PER_ROBOT} evaluations differ "
              f"from the uncut run; the final tests evaluated {len(bests)} distinct "
              f"position(s)")
    assert_complete(run)


# A talker (wall time as Float64, 20 Hz) or a listener (prints each one), best effort: what
# is sent while a link is down is lost for good instead of being repeated after it.
TALKER = """\
import sys, time, rclpy
from rclpy.qos import qos_profile_sensor_data
from std_msgs.msg import Float64
rclpy.init()
node = rclpy.create_node("netns_" + sys.argv[1])
try:
    if sys.argv[1] == "talk":
        pub = node.create_publisher(Float64, "/netns_check", qos_profile_sensor_data)
        while rclpy.ok():
            pub.publish(Float64(data=time.time()))
            rclpy.spin_once(node, timeout_sec=0.05)
    else:
        node.create_subscription(Float64, "/netns_check",
                                 lambda m: print(f"{m.data:.6f}", flush=True),
                                 qos_profile_sensor_data)
        rclpy.spin(node)
except KeyboardInterrupt:
    pass
"""


def test_a_cut_link_carries_nothing(lease: DomainLease, tmp_path: Path) -> None:
    """Between hosts, DDS talks over the veths only (multicast discovery works; no shared
    memory, which would bypass a cut), so nothing sent while a link is down arrives."""
    deadline = Deadline(60.0)
    net = network_or_skip(["a", "b"], tmp_path / "logs")
    try:
        env = host_environment(ros_environment(lease.domain, localhost_only=False),
                               lease.domain)
        script = tmp_path / "talker.py"
        script.write_text(TALKER)
        talker = net.spawn("a", "talker", [sys.executable, str(script), "talk"], env)
        listener = net.spawn("b", "listener", [sys.executable, str(script), "listen"], env)

        def heard() -> list[float]:
            return [float(x) for x in re.findall(r"^\d+\.\d{6}$", listener.log(), re.M)]
        _wait_for(lambda: len(heard()) >= 10, deadline, "the listener to hear the talker")
        shm = [line.split()[-1] for line in Path(f"/proc/{talker.pid}/maps").read_text()
               .splitlines() if "/dev/shm/fastrtps_" in line]
        assert not shm, f"Fast DDS mapped shared memory despite UDPv4 only: {shm}"
        cut = time.time()
        net.cut("b")
        time.sleep(3.0)
        restored = time.time()
        net.restore("b")
        _wait_for(lambda: heard()[-1] > restored, deadline, "the listener after the cut")
        during = [t for t in heard() if cut + 0.1 < t < restored - 0.1]
        assert not during, f"{len(during)} messages crossed a cut link"
    finally:
        net.close()
    assert_cleaned_up(net)


def test_cleanup_after_an_exception(tmp_path: Path) -> None:
    """An exception inside the network still stops its processes and deletes its namespaces."""
    network_or_skip(["a", "b"], tmp_path / "logs").close()
    with pytest.raises(RuntimeError, match="boom"), \
            Network(["a", "b"], log_dir=tmp_path / "logs") as net:
        made = {h.namespace for h in net.hosts.values()} | {net.bridge_namespace}
        assert made <= set(namespaces())
        p = net.spawn("b", "sleeper", ["sleep", "600"], dict(os.environ))
        # `ip netns exec` execs: the pid is the program's, and it is inside host b.
        cmdline = Path(f"/proc/{p.pid}/cmdline")
        _wait_for(lambda: cmdline.read_bytes().startswith(b"sleep\0"), Deadline(10.0),
                  "`sleep` to start")
        assert os.stat(f"/proc/{p.pid}/ns/net").st_ino \
            == os.stat(f"/run/netns/{net.hosts['b'].namespace}").st_ino
        raise RuntimeError("boom")
    assert_cleaned_up(net)


# Builds a network, starts `sleep` in it, reports, and waits to be killed.
CRASHING_RUN = """\
import os, sys, time
from pathlib import Path
from tests.ros.netns import Network
net = Network(["a"], log_dir=Path(sys.argv[1])).__enter__()
p = net.spawn("a", "sleeper", ["sleep", "600"], dict(os.environ))
print(p.pid, net.hosts["a"].namespace, net.bridge_namespace, flush=True)
time.sleep(600)
"""


def test_a_killed_run_leaves_nothing_behind_the_next(tmp_path: Path) -> None:
    """A run SIGKILLed mid-test: its processes get SIGTERM (parent-death signal), and its
    namespaces, and any process still inside one, go when the next network is built."""
    network_or_skip(["a"], tmp_path / "logs").close()
    crashed = subprocess.Popen([sys.executable, "-c", CRASHING_RUN, str(tmp_path / "crashed")],
                               stdout=subprocess.PIPE, text=True, start_new_session=True,
                               cwd=Path(__file__).resolve().parents[2])
    stale = f"swl{crashed.pid}z"  # a namespace of the same dead run, with a process inside
    subprocess.run(["ip", "netns", "add", stale], check=True)
    orphan = subprocess.Popen(["ip", "netns", "exec", stale, "sleep", "600"],
                              start_new_session=True)
    try:
        assert crashed.stdout is not None
        sleeper, *left = crashed.stdout.readline().split()
        assert set(left) <= set(namespaces()), left
        cmdline = Path(f"/proc/{sleeper}/cmdline")  # past setpriv's prctl, so it is armed
        _wait_for(lambda: cmdline.read_bytes().startswith(b"sleep\0"), Deadline(10.0),
                  "`sleep` to start")
        os.kill(crashed.pid, signal.SIGKILL)
        crashed.wait(timeout=10)
        _wait_for(lambda: not Path(f"/proc/{sleeper}").exists(), Deadline(10.0),
                  f"the crashed run's sleep (pid {sleeper}) to get its parent-death signal")
        assert set(left) | {stale} <= set(namespaces())  # until the next network is built
        with Network(["a"], log_dir=tmp_path / "logs") as net:
            assert not (set(left) | {stale}) & set(namespaces())
            assert orphan.wait(timeout=10) == -signal.SIGKILL
        assert_cleaned_up(net)
    finally:
        for child in (crashed, orphan):
            if child.poll() is None:
                os.kill(child.pid, signal.SIGKILL)
                child.wait()
        for name in leftover_namespaces():  # of this test's crashed run, should it fail
            if name.startswith(f"swl{crashed.pid}"):
                delete_namespace(name)
