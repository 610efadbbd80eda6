"""`./swarm run --max-restarts N`: a dead agent comes back from its checkpoint, the run completes.

Agents are SIGKILLed for real once their checkpoint shows a safe point past the first
iteration / episode; the restarted agent resumes from that checkpoint (`--resume`), runs the
evaluations after it again (the monitor keeps the latest of each), and the run completes with
every expected evaluation; result.json records the restart. Beyond the budget, a death stops
the run as without restarts, saying so. Every wait is bounded and waits for something
observable (a checkpoint's label, processes.json, a log line).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest
from swarm_msgs.msg import Evaluation

from robot_agent.core.checkpoint import CheckpointError, load_checkpoint
from swarmlab import toolchain
from swarmlab.monitor import Monitor
from tests.ros.runs import alive, pids, wait_for

pytestmark = pytest.mark.ros

START_TIMEOUT = 90.0  # start-up of 3-4 Python processes on a busy 2-core machine
RUN_TIMEOUT = 180.0  # a short run, a restart (1.5 s + an agent's start-up), the stop
SHORT = {
    # 2 robots x 2 rounds x (candidate + re-evaluation) x 4 iterations + 2 finals, 31 steps each
    "pso": (["--particles", "4", "--iterations", "4", "--final-evaluations", "2"], "iteration"),
    "qlearn-table": (["--episodes", "12"], "episode"),
    "qlearn-nn": (["--episodes", "12"], "episode"),
}


# --- helpers (tests/ros/test_parts.py uses them too) -------------------------------------------
@contextmanager
def swarm_run(out: Path, args: list[str],
              seen: set[int] | None = None) -> Iterator[subprocess.Popen[bytes]]:
    """`python -m swarmlab run ARGS --out OUT`; on the way out it, every pid its
    processes.json listed and every pid in `seen` are killed by pid if still there."""
    cmd = [sys.executable, "-m", "swarmlab", "run", *args, "--quiet", "--out", str(out)]
    runner = subprocess.Popen(cmd, env=toolchain.environment(), stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, start_new_session=True)
    try:
        yield runner
    finally:
        if runner.poll() is None:
            os.kill(runner.pid, signal.SIGKILL)
            runner.wait()
        for pipe in (runner.stdout, runner.stderr):
            if pipe is not None:
                pipe.close()
        for pid in {*pids(out).values(), *(seen or ())}:
            if alive(pid):
                os.kill(pid, signal.SIGKILL)


def text(path: Path) -> str:
    """The file's text so far ("" while there is none)."""
    try:
        return path.read_text(errors="replace")
    except FileNotFoundError:
        return ""


def _label(path: Path) -> dict[str, int]:
    """The safe point of the checkpoint in `path` ({} while there is none)."""
    try:
        return load_checkpoint(path).label
    except (OSError, CheckpointError):
        return {}


def kill_past_first_safe_point(out: Path, robot: int, key: str,
                                runner: subprocess.Popen[bytes]) -> int:
    """SIGKILL robot's agent once its checkpoint is at iteration / episode >= 1; its pid."""
    checkpoint = out / "checkpoints" / f"robot_{robot}.npz"
    wait_for(lambda: _label(checkpoint).get(key, 0) >= 1 and f"agent_{robot}" in pids(out),
             START_TIMEOUT, f"checkpoint of robot {robot} at {key} >= 1", runner)
    pid = pids(out)[f"agent_{robot}"]
    os.kill(pid, signal.SIGKILL)
    return pid


def restarted_pid(out: Path, robot: int, killed: int, runner: subprocess.Popen[bytes]) -> int:
    """The pid of robot's agent once processes.json names another one than `killed`."""
    wait_for(lambda: pids(out).get(f"agent_{robot}", killed) != killed, 30.0,
             f"restart of agent_{robot}", runner)
    return pids(out)[f"agent_{robot}"]


# --- restarts ------------------------------------------------------------------------------------
@pytest.mark.parametrize("algorithm", list(SHORT))
def test_a_killed_agent_resumes_from_its_checkpoint_and_the_run_completes(
        tmp_path: Path, algorithm: str) -> None:
    out = tmp_path / "run"
    flags, key = SHORT[algorithm]
    args = ["--algorithm", algorithm, "--robots", "2", "--evaluation-steps", "30", *flags,
            "--seed", "3", "--no-record", "--max-restarts", "1"]
    seen: set[int] = set()
    with swarm_run(out, args, seen) as runner:
        killed = kill_past_first_safe_point(out, 1, key, runner)
        seen.update(pids(out).values())
        restarted = restarted_pid(out, 1, killed, runner)
        seen.add(restarted)
        stdout, stderr = runner.communicate(timeout=RUN_TIMEOUT)
    said = stderr.decode(errors="replace")
    assert runner.returncode == 0, said
    result = json.loads((out / "result.json").read_text())
    assert result["status"] == "completed"
    assert result["evaluations_received"] == result["evaluations_expected"], (  # each once
        result["evaluations_interrupted"], result["evaluations_redone"], result["restarts"])
    assert result["final"]["n"] == result["final"]["expected_n"]
    [restart] = result["restarts"]
    checkpoint = out / "checkpoints" / "robot_1.npz"
    assert restart["robot"] == 1 and restart["process"] == "agent_1"
    assert restart["exit_code"] == -signal.SIGKILL and "SIGKILL" in restart["cause"]
    assert restart["pid"] == killed and restart["restarted_pid"] == restarted
    assert restart["resumed_from"][key] >= 1 and restart["checkpoint"] == str(checkpoint)
    assert restart["wall_time_s"] > 0 and restart["sim_time_s"] > 0
    # What the dead agent had reported after its checkpoint came again, counted once.
    assert restart["evaluations_redone"] == result["evaluations_redone"] >= 0
    assert result["robots_lost"][1] >= 1 and result["robots_returned"][1] >= 1
    logs = out / "logs"
    resumed = f"at {key} {restart['resumed_from'][key]}"
    assert resumed in (logs / "agent_1.restart1.log").read_text()
    assert (logs / "agent_1.log").exists()  # the dead agent's log is kept
    run_log = (logs / "run.log").read_text()
    assert "restart 1 of 1" in run_log and "SIGKILL" in run_log
    assert "restarted agent_1" in run_log and "restarted agent_1" in said
    assert f"agent restarts, {result['evaluations_redone']} evaluations" in stdout.decode()
    assert pids(out) == {"world": pids(out)["world"], "agent_0": pids(out)["agent_0"],
                         "agent_1": restarted}
    for pid in seen:
        assert not alive(pid), f"pid {pid} left behind"


def test_a_death_beyond_the_budget_stops_the_run_saying_so(tmp_path: Path) -> None:
    out = tmp_path / "run"
    args = ["--robots", "2", "--particles", "4", "--iterations", "50", "--evaluation-steps",
            "30", "--seed", "3", "--no-record", "--max-restarts", "1"]
    seen: set[int] = set()
    with swarm_run(out, args, seen) as runner:
        killed = kill_past_first_safe_point(out, 1, "iteration", runner)
        seen.update(pids(out).values())
        restarted = restarted_pid(out, 1, killed, runner)
        seen.add(restarted)
        wait_for(lambda: "resumed from" in text(out / "logs" / "agent_1.restart1.log"),
                 START_TIMEOUT, "the restarted agent's start", runner)
        os.kill(pids(out)["agent_0"], signal.SIGKILL)  # the budget is over all agents
        _, stderr = runner.communicate(timeout=RUN_TIMEOUT)
    said = stderr.decode(errors="replace")
    assert runner.returncode == 1, said
    assert "restart budget is spent (--max-restarts 1" in said and "agent_0" in said
    result = json.loads((out / "result.json").read_text())
    assert result["status"] == "failed"
    assert "restart budget is spent" in result["report"]
    assert "agent_0" in result["report"] and "exited with code -9" in result["report"]
    assert [r["process"] for r in result["restarts"]] == ["agent_1"]
    assert result["exit_codes"]["agent_0"] == -signal.SIGKILL
    for pid in seen:
        assert not alive(pid), f"pid {pid} left behind"


# --- the monitor's bookkeeping -------------------------------------------------------------------
def _offline_monitor(robots: int, expected: int) -> Monitor:
    """A monitor fed by hand (no ROS): what `Monitor.__init__` sets for the bookkeeping."""
    m = Monitor.__new__(Monitor)
    m.algorithm, m.robots, m.robot_ids = "qlearn-table", robots, list(range(robots))
    m.expected = [expected] * robots
    m.evaluations = [[] for _ in range(robots)]
    m.restart_floor = {}
    m.redone = [0] * robots
    m.taken = 0
    return m


def _episode(robot: int, evaluation: int, fitness: float) -> Any:
    return Evaluation(robot=robot, kind="episode", evaluation=evaluation, fitness=fitness)


def test_a_restart_whose_evaluation_was_interrupted_supersedes_what_came_after_it() -> None:
    # Robot 0 reported 1-5 and died after its checkpoint at 2; restarted, it found 3
    # interrupted (not reported) and ran it again as 4: the dead one's 3-5 are superseded.
    m = _offline_monitor(robots=1, expected=5)
    for k in range(1, 6):
        m._on_evaluation(0, _episode(0, k, 0.1))
    assert m.restarting(0, 2) == 3  # what the supervisor says when it restarts the agent
    m._on_evaluation(0, _episode(0, 6, 0.1))  # the dead one's last, taken late: still counted
    for k in (4, 5, 6):
        m._on_evaluation(0, _episode(0, k, 0.3))
    assert [e.evaluation for e in m.evaluations[0]] == [1, 2, 4, 5, 6]
    assert [e.fitness for e in m.evaluations[0]] == pytest.approx([0.1, 0.1, 0.3, 0.3, 0.3])
    assert m.redone == [4] and m.received() == 5 and m.robot_complete(0)


def test_a_restart_that_skips_past_the_last_reported_id_supersedes_it() -> None:
    # Robot 0 reported 1-3 and died after its checkpoint at 2; restarted, it found 3
    # interrupted at once and ran it again as 4: the dead one's 3 is not counted beside it
    # (seen on CI: 19 evaluations received of 18).
    m = _offline_monitor(robots=1, expected=4)
    for k in range(1, 4):
        m._on_evaluation(0, _episode(0, k, 0.1))
    assert m.restarting(0, 2) == 1
    for k in (4, 5):
        m._on_evaluation(0, _episode(0, k, 0.3))
    assert [e.evaluation for e in m.evaluations[0]] == [1, 2, 4, 5]
    assert m.redone == [1] and m.received() == 4 and m.robot_complete(0)
    m._on_evaluation(0, _episode(0, 6, 0.3))  # later ones append, no restart pending
    assert [e.evaluation for e in m.evaluations[0]] == [1, 2, 4, 5, 6]


def test_evaluations_run_again_are_kept_once_the_latest() -> None:
    m = _offline_monitor(robots=2, expected=4)
    for k in range(1, 4):  # robot 1 reported episodes 1-3, died after its checkpoint at 1
        m._on_evaluation(1, _episode(1, k, 0.1 * k))
    m._on_evaluation(0, _episode(0, 1, 0.5))
    assert m.reported_after(1, 1) == 2  # what the restarted agent runs again
    for k in range(2, 5):  # ... and it did, then went on
        m._on_evaluation(1, _episode(1, k, 0.2 * k))
    assert [e.evaluation for e in m.evaluations[1]] == [1, 2, 3, 4]
    assert [e.fitness for e in m.evaluations[1]] == pytest.approx([0.1, 0.4, 0.6, 0.8])
    assert m.redone == [0, 2] and m.received() == 5
    assert m.robot_complete(1) and not m.complete()
    m.robot_ids = [1]  # an agents part that follows robot 1 only
    assert m.complete()
