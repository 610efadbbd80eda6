"""How `./swarm run` ends when it is told to: every process gone, a closed bag, result.json.

SIGINT, SIGTERM and SIGHUP stop every process of the run (the recorder closes its bag) and
leave result.json marked "interrupted"; a SIGKILLed runner takes its children with it (the
kernel's parent-death signal). The runner is `python -m swarmlab run`, which `./swarm run`
execs into (same pid).
"""

from __future__ import annotations

import ctypes
import json
import os
import re
import signal
import subprocess
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest
from swarm_msgs.msg import Evaluation

from robot_agent.core.learner import learner
from swarmlab import procs, toolchain
from swarmlab.monitor import Monitor
from swarmlab.run import RunSpec, check
from tests.ros.runs import alive as _alive
from tests.ros.runs import wait_for as _wait_for

pytestmark = pytest.mark.ros

# Long enough never to finish by itself within a test (the run is always stopped).
# Runs of minutes at full lockstep speed (~120,000 steps): a signal always finds them under
# way, however late a loaded machine lets the test send it.
PSO = ["--robots", "2", "--particles", "4", "--iterations", "500",
       "--agent-set", "evaluation_steps=30"]
QLEARN = ["--algorithm", "qlearn-table", "--robots", "2", "--episodes", "4000",
          "--agent-set", "evaluation_steps=30"]
START_TIMEOUT = 90.0  # start-up of 3-4 Python processes on a busy 2-core machine
STOP_TIMEOUT = 30.0  # ProcessGroup.stop: at most 5 + 2 + 2 s, plus writing result.json

_PR_SET_CHILD_SUBREAPER = 36


def _pids(out: Path) -> dict[str, int]:
    path = out / "processes.json"
    return json.loads(path.read_text()) if path.exists() else {}


def _stepping(out: Path) -> Callable[[], bool]:
    """The world is stepping with every agent (and the recorder, if any)."""

    def ready() -> bool:
        log = out / "logs" / "world.log"
        return ((out / "processes.json").exists() and log.exists()
                and "stepping in lockstep" in log.read_text(errors="replace"))

    return ready


def _monitored(out: Path) -> int:
    """Evaluations the run's monitor had received at its last line in logs/run.log."""
    log = out / "logs" / "run.log"
    counts = re.findall(r"evaluations (\d+)/", log.read_text()) if log.exists() else []
    return int(counts[-1]) if counts else 0


@contextmanager
def _run(out: Path, args: list[str]) -> Iterator[subprocess.Popen[bytes]]:
    """`python -m swarmlab run ARGS --out OUT`; on the way out, it and every process in its
    processes.json are killed by pid if still there, whatever the test did."""
    cmd = [sys.executable, "-m", "swarmlab", "run", *args, "--seed", "3", "--out", str(out)]
    # Under nohup (SIGHUP ignored, which a child inherits and the runner rightly keeps) the
    # runner would never hear the SIGHUP this test sends: a handled signal is reset to the
    # default in the child on exec, so handle it here while the runner starts.
    previous = signal.signal(signal.SIGHUP, lambda *_: None)
    try:
        runner = subprocess.Popen(cmd, env=toolchain.environment(), stdout=subprocess.PIPE,
                                  stderr=subprocess.PIPE, start_new_session=True)
    finally:
        signal.signal(signal.SIGHUP, previous)
    try:
        yield runner
    finally:
        if runner.poll() is None:
            os.kill(runner.pid, signal.SIGKILL)
            runner.wait()
        for pipe in (runner.stdout, runner.stderr):
            if pipe is not None:
                pipe.close()
        for pid in _pids(out).values():
            if _alive(pid):
                os.kill(pid, signal.SIGKILL)
            try:
                os.waitpid(pid, 0)  # ours only under _subreaper: reap it
            except ChildProcessError:
                pass


def _bag_info(out: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "swarmlab", "bag", "info", str(out / "bag")],
                          env=toolchain.environment(), capture_output=True, text=True,
                          timeout=60)


@pytest.mark.parametrize(("sig", "args", "record", "hangup"), [
    (signal.SIGTERM, PSO, False, False),
    (signal.SIGHUP, QLEARN, False, True),
    (signal.SIGINT, PSO, True, False),
], ids=["SIGTERM-pso", "SIGHUP-qlearn-output-gone", "SIGINT-pso-recorded"])
def test_a_signal_stops_every_process_and_leaves_an_interrupted_result(
        tmp_path: Path, sig: signal.Signals, args: list[str], record: bool,
        hangup: bool) -> None:
    out = tmp_path / "run"
    quiet = [] if hangup else ["--quiet"]  # with a progress line to write into the void
    with _run(out, [*args, *quiet, *([] if record else ["--no-record"])]) as runner:
        _wait_for(lambda: _stepping(out)() and _monitored(out) >= 4, START_TIMEOUT,
                  "stepping world and evaluations in logs/run.log", runner)
        seen = _monitored(out)
        pids = _pids(out)
        if hangup:  # as when the terminal is closed: its output goes nowhere
            assert runner.stdout is not None and runner.stderr is not None
            runner.stdout.close()
            runner.stderr.close()
            os.kill(runner.pid, sig)
            runner.wait(timeout=STOP_TIMEOUT)
            text = ""
        else:
            os.kill(runner.pid, sig)
            text = runner.communicate(timeout=STOP_TIMEOUT)[1].decode(errors="replace")
    assert runner.returncode == 128 + sig, text
    if not hangup:
        lines = [line for line in text.splitlines() if "interrupted" in line]
        assert len(lines) == 1 and sig.name in lines[0]
        assert str(out / "result.json") in lines[0]
    for name, pid in pids.items():
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)
        assert name in ("recorder", "world") or name.startswith("agent_")
    assert ("recorder" in pids) == record
    result = json.loads((out / "result.json").read_text())
    assert result["status"] == "interrupted" and result["signal"] == sig.name
    assert set(result["exit_codes"]) == set(pids)
    assert len(result["evaluations_received"]) == 2
    assert sum(result["evaluations_received"]) >= seen  # what was done so far
    assert result["final"]["n"] < result["final"]["expected_n"]
    assert f"interrupted by {sig.name}" in (out / "logs" / "run.log").read_text()
    if "qlearn-table" in args:
        assert all(len(e["per_robot"]) == 2 for e in result["episodes"])
    else:
        assert result["iterations_completed"] < 50
    if record:
        info = _bag_info(out)
        assert info.returncode == 0, info.stdout + info.stderr
        assert "/robot_0/evaluation" in info.stdout


def test_a_dead_process_stops_the_run_and_leaves_a_failed_result(tmp_path: Path) -> None:
    out = tmp_path / "run"
    with _run(out, [*PSO, "--quiet", "--no-record"]) as runner:
        _wait_for(lambda: _stepping(out)() and _monitored(out) >= 4, START_TIMEOUT,
                  "stepping world and evaluations in logs/run.log", runner)
        pids = _pids(out)
        os.kill(pids["agent_1"], signal.SIGKILL)
        text = runner.communicate(timeout=STOP_TIMEOUT)[1].decode(errors="replace")
    assert runner.returncode == 1, text
    assert "agent_1" in text and str(out / "result.json") in text
    for pid in pids.values():
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)
    result = json.loads((out / "result.json").read_text())
    assert result["status"] == "failed" and "signal" not in result
    assert "agent_1" in result["report"] and "exited with code -9" in result["report"]
    assert result["exit_codes"]["agent_1"] == -9
    assert sum(result["evaluations_received"]) >= 4


@contextmanager
def _subreaper() -> Iterator[None]:
    """Orphans of our children become ours (and get reaped by us), for this block only;
    without it they would be re-parented to pid 1, which need not reap them (zombies
    answer `os.kill(pid, 0)`)."""
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.prctl(_PR_SET_CHILD_SUBREAPER, 1, 0, 0, 0) != 0:
        pytest.skip(f"prctl(PR_SET_CHILD_SUBREAPER): {os.strerror(ctypes.get_errno())}")
    try:
        yield
    finally:
        libc.prctl(_PR_SET_CHILD_SUBREAPER, 0, 0, 0, 0)


def _gone(pid: int, codes: dict[int, int]) -> bool:
    """Whether `pid` no longer exists; reaps it (and notes its exit code) if it is ours."""
    try:
        done, status = os.waitpid(pid, os.WNOHANG)
        if done:
            codes[pid] = os.waitstatus_to_exitcode(status)
    except ChildProcessError:
        pass
    return not _alive(pid)


def test_sigkill_of_the_runner_takes_every_child_with_it(tmp_path: Path) -> None:
    out = tmp_path / "run"
    codes: dict[int, int] = {}
    with _subreaper(), _run(out, [*PSO, "--quiet"]) as runner:
        _wait_for(_stepping(out), START_TIMEOUT, "stepping world", runner)
        pids = _pids(out)
        os.kill(runner.pid, signal.SIGKILL)
        runner.communicate(timeout=10)
        _wait_for(lambda: all(_gone(pid, codes) for pid in pids.values()), STOP_TIMEOUT,
                  "end of every child after the runner's SIGKILL")
    for pid in pids.values():
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)
    # SIGTERM from the kernel: the recorder closed the bag like after a normal stop.
    assert codes.get(pids["recorder"]) == 0, codes
    info = _bag_info(out)
    assert info.returncode == 0, info.stdout + info.stderr


def test_parent_death_signal_survives_the_ros_wheels_reexec(tmp_path: Path) -> None:
    """The bootstrapper re-execs the interpreter in place (os.execve, same pid) when its
    guard variable is unset; the parent-death signal set before it is still there."""
    env = toolchain.environment()
    del env["_ROS_WHEELS_BOOTSTRAP_COMPLETE"]
    env["LD_LIBRARY_PATH"] = ""
    code = ("import ctypes, json, os\n"
            "sig = ctypes.c_int()\n"
            "ctypes.CDLL(None).prctl(2, ctypes.byref(sig), 0, 0, 0)\n"  # PR_GET_PDEATHSIG
            "print(json.dumps([os.getpid(), sig.value, "
            "os.environ.get('_ROS_WHEELS_BOOTSTRAP_COMPLETE'), os.environ['LD_LIBRARY_PATH']]))")
    group = procs.ProcessGroup(env=env)
    try:
        child = group.spawn("probe", [sys.executable, "-c", code], python_module=False,
                            capture=True)
        stdout, stderr = child.popen.communicate(timeout=30)
    finally:
        group.stop()
    assert child.popen.returncode == 0, stderr.decode()
    pid, death_signal, guard, ld_path = json.loads(stdout)
    assert guard == "1" and ld_path  # the bootstrapper did re-exec ...
    assert pid == child.pid  # ... in place ...
    assert death_signal == signal.SIGTERM  # ... and the signal was kept


def test_a_parent_gone_before_prctl_is_noticed() -> None:
    """The race fork -> parent dies -> prctl: the wrapper sees a foreign parent and ends."""
    wrong_parent = "1"  # what getppid() says once the real parent is gone (or a subreaper)
    done = subprocess.run([sys.executable, "-I", "-S", "-c", procs._PARENT_DEATH_EXEC,
                           str(int(signal.SIGTERM)), wrong_parent, "echo", "started"],
                          capture_output=True, timeout=30)
    assert done.returncode == -signal.SIGTERM and done.stdout == b""


# --- result.json of a partial run ---------------------------------------------------------

class _OfflineMonitor(Monitor):
    """A monitor that was fed by hand (no ROS), for Monitor.result."""

    def __init__(self, algorithm: str, robots: int, config: dict[str, Any]) -> None:
        self.algorithm, self.robots, self.config = algorithm, robots, config
        self.spec = learner(algorithm)
        self.settings = self.spec.settings_from(config["learner"])
        self.expected = config["expected_evaluations"]
        self.evaluations = [[] for _ in range(robots)]
        self.bests = {}
        self.status = {}
        self.rejected_bests = 0


def _evaluation(robot: int, kind: str, fitness: float, t: int) -> Evaluation:
    e = Evaluation(robot=robot, kind=kind, fitness=fitness)
    e.end.sec = t
    return e


def test_result_of_a_qlearning_run_stopped_part_way() -> None:
    spec = RunSpec("qlearn-table", robots=3, agent_args=["--episodes", "10"], record=None)
    m = _OfflineMonitor("qlearn-table", 3, check(spec))
    for robot, episodes in enumerate((9, 7, 0)):  # robots at different episodes, one at none
        m.evaluations[robot] = [_evaluation(robot, "episode", 0.1 * k, k) for k in range(episodes)]
    r = m.result(m.config, wall=2.0)
    assert r["evaluations_received"] == [9, 7, 0] and r["evaluations_expected"] == [10] * 3
    assert r["episodes_completed"] == 0 and len(r["episodes"]) == 9
    assert r["episodes"][8]["per_robot"] == [pytest.approx(0.8), None, None]
    assert r["episodes"][6]["mean_reward"] == pytest.approx(0.6)
    final = r["final"]  # the planned window: episodes 8-9 of 10
    assert (final["n"], final["expected_n"]) == (1, 6)
    assert final["mean"] == pytest.approx(0.8) and final["per_robot"][1:] == [None, None]
    assert "partial: 1 of 6" in final["what"]
    assert r["sim_time_s"] == 8 and r["real_time_factor"] == 4


def test_result_of_a_pso_run_without_finals_or_anything() -> None:
    spec = RunSpec("pso", robots=2, agent_args=["--particles", "4"], record=None)
    m = _OfflineMonitor("pso", 2, check(spec))
    r = m.result(m.config, wall=0.0)  # stopped before a single evaluation
    assert r["iterations"] == [] and r["iterations_completed"] == 0
    assert r["final"]["mean"] is None and r["final"]["n"] == 0
    assert r["best_position"] == [] and r["real_time_factor"] is None
    m.bests = {0: {j: 0.1 * j for j in range(4)}, 1: {0: 0.5}}
    m.evaluations[0] = [_evaluation(0, "candidate", 0.2, 5)]
    r = m.result(m.config, wall=1.0)
    assert [it["particles_reported"] for it in r["iterations"]] == [4, 1]
    assert r["iterations_completed"] == 1
    assert r["final"]["per_robot"] == [None, None] and r["final"]["std"] is None
    json.dumps(r, allow_nan=False)  # strict JSON: no NaN anywhere
