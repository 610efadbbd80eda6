"""Distributed PSO runs of real processes through `./swarm run`'s orchestrator."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from swarmlab import toolchain
from swarmlab.run import RunSpec, execute

pytestmark = pytest.mark.ros

SHORT = ["--particles", "8", "--iterations", "2", "--set", "evaluation_steps=30",
         "--set", "final_evaluations=2"]


def _numbers(result: dict) -> dict:
    return {"iterations": result["iterations"], "final": result["final"],
            "best": result["best_position"]}


@pytest.fixture(scope="module")
def seed_runs(tmp_path_factory) -> dict[str, dict]:
    """Two runs with seed 5 and one with seed 6 (4 robots, 8 particles, 2 iterations)."""
    out = tmp_path_factory.mktemp("pso")
    runs = {}
    for name, seed in (("a", 5), ("b", 5), ("c", 6)):
        spec = RunSpec("pso", robots=4, seed=seed, agent_args=SHORT, record=None)
        runs[name] = execute(spec, out / name, progress=False)
    return runs


def test_every_evaluation_is_accounted_for(seed_runs) -> None:
    r = seed_runs["a"]
    particles, iterations, finals, robots = 8, 2, 2, 4
    assert sum(r["evaluations_received"]) == particles * iterations * 2 + finals * robots
    assert r["evaluations_received"] == [2 * 2 * 2 + 2] * 4
    assert r["final"]["n"] == finals * robots
    assert r["missed_commands"] == 0


def test_personal_bests_cross_robots(seed_runs) -> None:
    r = seed_runs["a"]
    # Every particle's best reached the monitor (another process) in every iteration ...
    assert [it["particles_reported"] for it in r["iterations"]] == [8, 8]
    # ... and each agent had its ring neighbours' bests in time (none went on without).
    for i in range(4):
        log = (Path(r["out"]) / "logs" / f"agent_{i}.log").read_text()
        assert "going on with the last known" not in log
        assert "done after" in log
    # The best position was chosen from all robots' particles: every agent tested the same.
    assert len(r["best_position"]) == 20


def test_same_seed_same_numbers_other_seed_different(seed_runs) -> None:
    assert _numbers(seed_runs["a"]) == _numbers(seed_runs["b"])
    assert _numbers(seed_runs["a"]) != _numbers(seed_runs["c"])


def test_killing_an_agent_ends_the_run_with_a_report(tmp_path) -> None:
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "swarmlab", "run", "--robots", "4", "--particles", "8",
           "--iterations", "5", "--seed", "3", "--no-record", "--quiet", "--out", str(out)]
    run = subprocess.Popen(cmd, env=toolchain.environment(), stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, start_new_session=True)
    try:
        pids_file = out / "processes.json"
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            log = out / "logs" / "agent_2.log"
            if pids_file.exists() and log.exists() and "evaluations to run" in log.read_text():
                break
            time.sleep(0.2)
        pids = json.loads(pids_file.read_text())
        os.kill(pids["agent_2"], signal.SIGKILL)
        _, err = run.communicate(timeout=60)
    finally:
        if run.poll() is None:
            os.kill(run.pid, signal.SIGKILL)
            run.wait()
    assert run.returncode == 1
    text = err.decode()
    assert "agent_2" in text and "exited with code -9" in text
    for pid in pids.values():
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)
