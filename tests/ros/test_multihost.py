"""One run across three "hosts" (network namespaces, see tests/ros/netns.py), with the lab's
own commands.

Every host runs the same `python -m swarmlab run` (`./swarm run`) command on one ROS domain,
found by Fast DDS's SUBNET discovery (multicast over the bridge; UDPv4 only, see netns.py):
`--part world` (world, recorder, monitor: the run's result.json) on host a, `--part agents
--robot-ids 0,1` on host b, `--robot-ids 2,3` on host c. The reference is the same command
with `--part all`, every process in this machine's own namespace (LOCALHOST discovery, shared
memory allowed): with the lockstep clock the world part gives its numbers, and records its
Evaluations, to the bit; so does a run whose agents on b and c find each other only after
the world found them all (late discovery between hosts). Then two faults: host c's link cut
for 5 s mid-run, and an agent on host b SIGKILLed past its first checkpoint and restarted by
its part (`--max-restarts 1` on every host); either way the run completes. Last, the
harness itself: a cut link carries nothing, and no process or namespace outlives a test,
however it ends.
"""

from __future__ import annotations

import json
import os
import re
import select
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import pytest

from robot_agent.core.checkpoint import CheckpointError, load_checkpoint
from swarmlab import toolchain
from swarmlab.procs import DomainLease, ros_environment
from tests.ros.netns import (
    Network,
    Process,
    delete_namespace,
    host_environment,
    leftover_namespaces,
    namespaces,
    network_or_skip,
)
from tests.ros.runs import alive as _alive

pytestmark = [pytest.mark.ros,
              # Hosts find each other over the subnet more slowly than processes of one host:
              # the nodes start with the default discovery window (tests/conftest.py), as a
              # user's do. With 1 s, a restarted agent on host b once finished its last
              # evaluations before the monitor on host a had discovered its publisher.
              pytest.mark.usefixtures("rival_window")]

ROBOTS = 4
# Every host's command but for --part, --robot-ids, --out (and --domain, --discovery):
# per robot 2 iterations x ceil(8/4) rounds x (candidate + re-evaluation) + 2 finals.
COMMON = ["--robots", str(ROBOTS), "--particles", "8", "--iterations", "2",
          "--evaluation-steps", "30", "--final-evaluations", "2", "--seed", "5",
          "--record", "learning", "--quiet"]
PARTS = {"world": ("a", ["--part", "world"]),
         "agents01": ("b", ["--part", "agents", "--robot-ids", "0,1"]),
         "agents23": ("c", ["--part", "agents", "--robot-ids", "2,3"])}
DEADLINE = 150.0  # wall s per run test; a run in parts takes ~20-35 s on 2 cores, mostly
# the start-up of the three runners and of their nodes
CUT_SECONDS = 5.0
# For the kill: the restarted agent takes ~5-8 s to start on 2 busy cores, by when the others
# may be done (without it the world steps fast); it must not wait for agents it never saw.
KILL = ["--max-restarts", "1"]


class Deadline:
    def __init__(self, seconds: float) -> None:
        self.seconds = seconds
        self.end = time.monotonic() + seconds

    def left(self) -> float:
        return max(0.0, self.end - time.monotonic())

    def check(self, what: str) -> None:
        if self.left() <= 0:
            raise AssertionError(f"the test's {self.seconds:.0f} s deadline passed {what}")


def _wait_for(condition: Callable[[], bool], deadline: Deadline, what: str) -> None:
    while not condition():
        deadline.check(f"waiting for {what}")
        time.sleep(0.02)


def pids(out: Path) -> dict[str, int]:
    """A part's processes.json ({} while there is none, or while it is being written)."""
    try:
        return dict(json.loads((out / "processes.json").read_text()))
    except (FileNotFoundError, json.JSONDecodeError):
        return {}


def iteration_of(checkpoint: Path) -> int:
    """The PSO iteration that starts next at the agent's last checkpoint (-1: none yet)."""
    try:
        return int(load_checkpoint(checkpoint).label["iteration"])
    except (OSError, CheckpointError, KeyError):
        return -1


def swarm_run(out: Path, args: Sequence[str]) -> list[str]:
    return [sys.executable, "-m", "swarmlab", "run", *COMMON, *args, "--out", str(out)]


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


def numbers(result: dict[str, Any]) -> dict[str, Any]:
    """What a run learnt: every iteration's best, the final tests, the swarm's best."""
    return {k: result[k] for k in ("iterations", "final", "best_position",
                                   "evaluations_received", "evaluations_expected")}


@pytest.fixture(scope="module")
def lease() -> Iterator[DomainLease]:
    """This module's domain, shared so that the parts of its runs (`--domain`) may join."""
    with DomainLease() as held:
        held.share()
        yield held


@pytest.fixture(scope="module")
def whole(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The reference: the same command with `--part all` in this machine's own namespace
    (a leased domain of its own, LOCALHOST discovery); its run folder."""
    out = tmp_path_factory.mktemp("whole") / "run"
    deadline = Deadline(DEADLINE)
    with open(out.parent / "runner.log", "wb") as log:
        runner = subprocess.Popen(swarm_run(out, []), env=toolchain.environment(),
                                  stdout=log, stderr=subprocess.STDOUT,
                                  stdin=subprocess.DEVNULL, start_new_session=True)
    try:
        runner.wait(timeout=deadline.left())
    except subprocess.TimeoutExpired:
        pass
    finally:
        if runner.poll() is None:  # its children first: while it lives, the pids are theirs
            for pid in [*pids(out).values(), runner.pid]:
                if _alive(pid):
                    os.kill(pid, signal.SIGKILL)
        runner.wait()
    said = (out.parent / "runner.log").read_text(errors="replace")
    assert runner.returncode == 0, f"--part all exited {runner.returncode}:\n{said[-3000:]}"
    assert json.loads((out / "result.json").read_text())["status"] == "completed"
    return out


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


def running(parts: dict[str, Process], names: Sequence[str] = tuple(PARTS)) -> bool:
    """True while the parts `names` run and none failed; else a failure naming the parts
    that ended, with their logs."""
    ended = [n for n, p in parts.items() if p.popen.poll() not in (None, 0)
             or (n in names and p.popen.poll() is not None)]
    assert not ended, "\n".join(f"{n} ended early (code {parts[n].popen.returncode}):\n"
                                f"{parts[n].log()[-3000:]}" for n in ended)
    return True


def run_in_parts(net: Network, domain: int, out: Path, deadline: Deadline,
                 extra: Sequence[str] = (),
                 during: Callable[[dict[str, Process]], None] | None = None
                 ) -> dict[str, dict[str, Any]]:
    """Every part of the run on its host (`PARTS`), each exactly the README's command;
    `during(parts)` once all are started (e.g. to cut a link). Until every part has ended
    by itself, exit code 0; their result.json contents. No process of any part is left."""
    env = host_environment(toolchain.environment(), domain)
    where = ["--domain", str(domain), "--discovery", "subnet", *extra]
    parts = {name: net.spawn(host, name, swarm_run(out / name, [*args, *where]), env)
             for name, (host, args) in PARTS.items()}
    if during is not None:
        during(parts)

    def ended() -> bool:
        bad = [n for n, p in parts.items() if p.popen.poll() not in (None, 0)]
        assert not bad, "\n".join(f"{n} exited {parts[n].popen.returncode}:\n"
                                  f"{parts[n].log()[-3000:]}" for n in bad)
        return all(p.popen.poll() is not None for p in parts.values())

    _wait_for(ended, deadline, "every part of the run to end")
    results = {n: json.loads((out / n / "result.json").read_text()) for n in PARTS}
    for n, result in results.items():
        assert result["status"] == "completed", f"{n}: {result.get('report')}"
        assert result["domain"] == domain and result["discovery"] == "subnet"
        assert result["evaluations_received"] == result["evaluations_expected"], n
        started = [pid for p in result["restarts"] for pid in (p["pid"], p["restarted_pid"])]
        left = [pid for pid in [*pids(out / n).values(), *started] if _alive(pid)]
        assert not left, f"{n}: pids {left} left behind"
    assert results["world"]["final"]["n"] == results["world"]["final"]["expected_n"]
    for n, robots in (("agents01", [0, 1]), ("agents23", [2, 3])):
        assert results[n]["robot_ids"] == robots
        assert results[n]["exit_codes"] == {f"agent_{i}": 0 for i in robots}, n
    return results


def test_three_hosts_give_the_numbers_of_one(network: Network, lease: DomainLease,
                                             whole: Path, tmp_path: Path) -> None:
    results = run_in_parts(network, lease.domain, tmp_path, Deadline(DEADLINE))
    world, reference = results["world"], json.loads((whole / "result.json").read_text())
    assert world["part"] == "world" and reference["part"] == "all"
    assert reference["domain"] != lease.domain and reference["discovery"] == "localhost"
    assert numbers(world) == numbers(reference)  # bit-identical: floats compared exactly
    assert read_evaluations(tmp_path / "world" / "bag") == read_evaluations(whole / "bag")
    for result in (world, reference):  # each run checked its bag against what it received
        assert result["record"]["complete"] is True, result["record"]
        assert result["record"]["missing_messages"] == {}
    assert world["missed_commands"] == 0
    assert set(pids(tmp_path / "world")) == {"world", "recorder"}
    assert set(pids(tmp_path / "agents23")) == {"agent_2", "agent_3"}


def test_agents_that_find_each_other_late_give_the_numbers_of_one(
        network: Network, lease: DomainLease, whole: Path, tmp_path: Path) -> None:
    """Hosts b and c (agents 0, 1 and 2, 3) reach each other only once the world has found
    every agent (unicast between them blackholed until then), as on a slow network: the
    ring neighbours across hosts are not discovered yet when the first iteration ends.
    An agent there from step 0 waits for them (it took them to be gone, silently, once)."""
    def route(op: str) -> None:
        for host, other in (("b", "c"), ("c", "b")):
            subprocess.run(["ip", "-n", network.hosts[host].namespace, "route", op,
                            "blackhole", f"{network.hosts[other].address}/32"], check=True)

    world_log = tmp_path / "world" / "logs" / "world.log"
    deadline = Deadline(DEADLINE)

    def connected() -> bool:
        return "agents connected" in (world_log.read_text(errors="replace")
                                      if world_log.exists() else "")

    def until_the_world_stepped(parts: dict[str, Process]) -> None:
        try:
            _wait_for(lambda: running(parts) and connected(), deadline,
                      "the world to find every agent")
        finally:
            route("del")

    route("add")
    results = run_in_parts(network, lease.domain, tmp_path, deadline,
                           during=until_the_world_stepped)
    world, reference = results["world"], json.loads((whole / "result.json").read_text())
    assert numbers(world) == numbers(reference)
    assert world["missed_commands"] == 0


def test_a_host_cut_off_for_5_s_still_completes(network: Network, lease: DomainLease,
                                                whole: Path, tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    """Host c (agents 2, 3) loses its link for 5 s once robot 2's agent has checkpointed
    iteration 1 (of 2): its robots are lost and come back, the run completes with every
    evaluation. How far the numbers move from the uncut run is printed, not asserted."""
    deadline = Deadline(DEADLINE)
    checkpoint = tmp_path / "agents23" / "checkpoints" / "robot_2.npz"
    cut_at: list[float] = []

    def cut_host_c(parts: dict[str, Process]) -> None:
        _wait_for(lambda: running(parts) and iteration_of(checkpoint) >= 1, deadline,
                  "robot 2's checkpoint at iteration 1")
        network.cut("c")
        cut_at.append(time.monotonic())
        try:  # the fault's length, not a synchronisation: the parts must go on meanwhile
            _wait_for(lambda: running(parts, ["world", "agents23"])  # b's may finish
                      and time.monotonic() > cut_at[0] + CUT_SECONDS, deadline, "the cut's end")
        finally:
            network.restore("c")

    results = run_in_parts(network, lease.domain, tmp_path, deadline, during=cut_host_c)
    world = results["world"]
    assert min(world["robots_lost"][2:] + world["robots_returned"][2:]) >= 1, \
        f"lost {world['robots_lost']}, returned {world['robots_returned']}"
    reference = json.loads((whole / "result.json").read_text())
    same = [k for k, v in numbers(world).items() if v == numbers(reference)[k]]
    with capsys.disabled():  # a report for whoever runs the test, not a pass condition
        print(f"\n[multihost] host c cut for {CUT_SECONDS:.0f} s: the world part took "
              f"{world['wall_time_s']:.1f} s wall, missed commands {world['misses_per_robot']}"
              f", lost {world['robots_lost']}, returned {world['robots_returned']}; final "
              f"{world['final']['mean']:.3f} (uncut {reference['final']['mean']:.3f}); "
              f"unchanged: {same or 'nothing'}")


def test_an_agent_killed_on_host_b_is_restarted_and_the_run_completes(
        network: Network, lease: DomainLease, tmp_path: Path) -> None:
    deadline = Deadline(DEADLINE)
    b = tmp_path / "agents01"
    killed: list[int] = []

    def kill_agent_1(parts: dict[str, Process]) -> None:
        _wait_for(lambda: running(parts) and iteration_of(b / "checkpoints" / "robot_1.npz")
                  >= 1 and "agent_1" in pids(b), deadline, "robot 1's checkpoint at iteration 1")
        killed.append(pids(b)["agent_1"])
        os.kill(killed[0], signal.SIGKILL)

    results = run_in_parts(network, lease.domain, tmp_path, deadline,
                           extra=KILL, during=kill_agent_1)
    [restart] = results["agents01"]["restarts"]
    assert restart["process"] == "agent_1" and restart["pid"] == killed[0]
    assert restart["exit_code"] == -signal.SIGKILL and "SIGKILL" in restart["cause"]
    assert restart["resumed_from"]["iteration"] >= 1, restart
    assert restart["restarted_pid"] == pids(b)["agent_1"] != killed[0]
    assert "resumed from" in Path(restart["log"]).read_text(errors="replace")
    assert results["agents23"]["restarts"] == []
    world = results["world"]
    assert world["restarts"] == [] and world["max_restarts"] == 1
    assert world["robots_lost"][1] >= 1 and world["robots_returned"][1] >= 1, \
        f"lost {world['robots_lost']}, returned {world['robots_returned']}"
    # What the dead agent had reported after its checkpoint came again, counted once; the
    # world's host counts at most what host b dropped (an Evaluation published just before
    # the SIGKILL may reach b's monitor and not the world's: tests/ros/test_parts.py).
    assert world["evaluations_redone"] <= restart["evaluations_redone"]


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
        ready, _, _ = select.select([crashed.stdout], [], [], 30.0)
        assert ready, "the crashed run did not report within 30 s"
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
