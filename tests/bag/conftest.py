"""One real, short recorded run shared by the module's tests, plus the ROS fixtures.

The run: a world and two PSO agents (4 particles, 2 iterations, 40-step evaluations, one
final test, CD controller) on an isolated domain, with three recorders: "full" (--record
all), "learning" (--record learning) and "killed" (--record all, SIGKILLed mid-run). The
world stops itself after exactly the steps of the agents' schedule (max_steps).
"""

from __future__ import annotations

import os
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from swarmlab.procs import DomainLease, ProcessGroup, ros_environment
from tests.ros.conftest import processes, ros_env

__all__ = ["RecordedRun", "processes", "recorded_run", "ros_env"]

ROBOTS, PARTICLES, ITERATIONS, EVALUATION_STEPS, FINALS = 2, 4, 2, 40, 1
ROUNDS = PARTICLES // ROBOTS
EVALUATIONS = ITERATIONS * ROUNDS * 2 + FINALS  # candidate + re-evaluation per round
STEPS = EVALUATIONS * (EVALUATION_STEPS + 1)  # each evaluation has one settling step


@dataclass(frozen=True)
class RecordedRun:
    out: Path
    bag: Path  # --record all, stopped with SIGINT
    learning_bag: Path  # --record learning
    killed_bag: Path  # --record all, SIGKILLed mid-run
    codes: dict[str, int]
    logs: dict[str, str]
    robots: int = ROBOTS
    particles: int = PARTICLES
    iterations: int = ITERATIONS
    steps: int = STEPS
    evaluations: int = EVALUATIONS  # per robot


def _recorder(out: Path, name: str, record: str, flush: float) -> list[str]:
    return ["swarmlab.recorder", "--bag", str(out / name), "--robots", str(ROBOTS),
            "--particles", str(PARTICLES), "--record", record, "--info",
            str(out / "run_info.yaml"), "--flush-every", str(flush)]


@pytest.fixture(scope="module")
def recorded_run(tmp_path_factory: pytest.TempPathFactory) -> Iterator[RecordedRun]:
    out = tmp_path_factory.mktemp("run")
    (out / "run_info.yaml").write_text(
        "run_id: test-run\nseed: 1\nalgorithm: pso\nrobots: 2\n"
        "config_yaml: |\n  world: {control_period: 0.032, arena_size: 1.0}\n"
        "  agent: {control: cd, evaluation_steps: 40}\n"
        "git_commit: test\nversions_yaml: 'python: test'\n")
    with DomainLease() as lease:
        group = ProcessGroup(env=ros_environment(lease.domain), log_dir=out / "logs")
        try:
            group.spawn("full", _recorder(out, "bag", "all", 1.0))
            group.spawn("learning", _recorder(out, "learning_bag", "learning", 1.0))
            killed = group.spawn("killed", _recorder(out, "killed_bag", "all", 0.2))
            world = group.spawn("world", ["sim_server", "--robots", str(ROBOTS), "--seed", "1",
                                          "--set", "extra_subscribers=2",
                                          "--set", f"max_steps={STEPS}"])
            for i in range(ROBOTS):
                group.spawn(f"agent_{i}", [
                    "robot_agent", "--robot", str(i), "--robots", str(ROBOTS), "--seed", "1",
                    "--control", "cd", "--particles", str(PARTICLES), "--iterations",
                    str(ITERATIONS), "--set", f"evaluation_steps={EVALUATION_STEPS}",
                    "--set", f"final_evaluations={FINALS}"])
            mcap = out / "killed_bag" / "killed_bag.mcap"
            deadline = time.monotonic() + 120
            # Kill once messages flow and a few flushes are on disk, long before the end.
            while time.monotonic() < deadline and world.popen.poll() is None:
                if mcap.exists() and mcap.stat().st_size > 12_000:
                    os.kill(killed.pid, 9)
                    break
                time.sleep(0.02)
            assert world.popen.poll() is None, "the run ended before the recorder was killed"
            world.popen.wait(timeout=max(1.0, deadline - time.monotonic()))
        finally:
            codes = group.stop()
        for m in group.members:
            assert m.popen.poll() is not None, f"{m.name} (pid {m.pid}) left behind"
        logs = {m.name: m.log_path.read_text(errors="replace") if m.log_path else ""
                for m in group.members}
    yield RecordedRun(out, out / "bag", out / "learning_bag", out / "killed_bag", codes, logs)
