"""A run in parts (`./swarm run --part world|agents --domain N`), here all on one host.

The world part (world and monitor) and two agents parts (robots 0, 1 and 2, 3) are three
`python -m swarmlab run` processes on one leased domain with localhost discovery, as three
hosts would be with `--discovery subnet`; with the lockstep clock they give the numbers of the
same run started whole (`--part all`), to the bit. Bad combinations are refused before
anything starts, with exit code 2 and one line.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from swarmlab import toolchain
from swarmlab.procs import DomainBusy, DomainLease
from tests.ros.test_restarts import (
    alive,
    kill_past_first_safe_point,
    pids,
    restarted_pid,
    swarm_run,
)

pytestmark = pytest.mark.ros

RUN_TIMEOUT = 240.0  # a 4-robot run of ~10 evaluations each, three parts on 2 busy cores
# Every host's command, but for --part, --robot-ids and --out.
COMMON = ["--robots", "4", "--particles", "8", "--iterations", "2", "--evaluation-steps", "30",
          "--final-evaluations", "2", "--seed", "5", "--no-record"]


def _numbers(result: dict[str, Any]) -> dict[str, Any]:
    return {"iterations": result["iterations"], "final": result["final"],
            "best": result["best_position"]}


def test_a_run_in_three_parts_gives_the_numbers_of_the_whole_run(tmp_path: Path) -> None:
    with swarm_run(tmp_path / "whole", COMMON) as runner:
        _, err = runner.communicate(timeout=RUN_TIMEOUT)
        assert runner.returncode == 0, err.decode(errors="replace")
    whole = json.loads((tmp_path / "whole" / "result.json").read_text())
    parts = {"world": ["--part", "world"],
             "agents01": ["--part", "agents", "--robot-ids", "0,1"],
             "agents23": ["--part", "agents", "--robot-ids", "2,3"]}
    seen: set[int] = set()
    with DomainLease() as lease:
        lease.share()  # this test's domain, handed to the parts
        where = ["--domain", str(lease.domain), "--discovery", "localhost"]
        with swarm_run(tmp_path / "world", [*COMMON, *parts["world"], *where]) as world, \
                swarm_run(tmp_path / "agents01", [*COMMON, *parts["agents01"], *where]) as a, \
                swarm_run(tmp_path / "agents23", [*COMMON, *parts["agents23"], *where]) as b:
            for name, runner in (("world", world), ("agents01", a), ("agents23", b)):
                _, err = runner.communicate(timeout=RUN_TIMEOUT)
                seen.update(pids(tmp_path / name).values())
                assert runner.returncode == 0, f"{name}: {err.decode(errors='replace')}"
    results = {name: json.loads((tmp_path / name / "result.json").read_text()) for name in parts}
    assert all(r["status"] == "completed" for r in results.values())
    # The parts ran on the domain handed to them (the whole run's own lease was released
    # when it ended, so the test's lease may be that same free domain again).
    assert results["world"]["domain"] == lease.domain
    # Bit-identical: every iteration's best, the final tests, the swarm's best position.
    assert _numbers(results["world"]) == _numbers(whole)
    assert results["world"]["evaluations_received"] == whole["evaluations_received"]
    assert results["world"]["missed_commands"] == 0
    # Each part started only its own processes, the agents ran with checkpoints.
    assert set(pids(tmp_path / "world")) == {"world"}
    for name, robots in (("agents01", [0, 1]), ("agents23", [2, 3])):
        r = results[name]
        assert r["robot_ids"] == robots and r["evaluations_received"] == r["evaluations_expected"]
        assert r["exit_codes"] == {f"agent_{i}": 0 for i in robots}
        assert set(pids(tmp_path / name)) == {f"agent_{i}" for i in robots}
        assert all((tmp_path / name / "checkpoints" / f"robot_{i}.npz").is_file() for i in robots)
    for pid in seen:
        assert not alive(pid), f"pid {pid} left behind"


def test_an_agents_part_restarts_its_agent_and_the_world_part_completes(tmp_path: Path) -> None:
    # Two robots, both agents in one part; every host's command has --max-restarts 1.
    common = ["--robots", "2", "--particles", "4", "--iterations", "4", "--evaluation-steps",
              "30", "--final-evaluations", "2", "--seed", "3", "--no-record",
              "--max-restarts", "1"]
    seen: set[int] = set()
    with DomainLease() as lease:
        lease.share()
        where = ["--domain", str(lease.domain), "--discovery", "localhost"]
        agents_out, world_out = tmp_path / "agents", tmp_path / "world"
        with swarm_run(world_out, [*common, "--part", "world", *where]) as world, \
                swarm_run(agents_out, [*common, "--part", "agents", *where], seen) as agents:
            killed = kill_past_first_safe_point(agents_out, 1, "iteration", agents)
            seen.update(pids(agents_out).values())
            restarted = restarted_pid(agents_out, 1, killed, agents)
            seen.add(restarted)
            for name, runner in (("agents", agents), ("world", world)):
                _, err = runner.communicate(timeout=RUN_TIMEOUT)
                seen.update(pids(tmp_path / name).values())
                assert runner.returncode == 0, f"{name}: {err.decode(errors='replace')}"
    part = json.loads((agents_out / "result.json").read_text())
    assert part["status"] == "completed" and part["exit_codes"] == {"agent_0": 0, "agent_1": 0}
    [restart] = part["restarts"]
    assert restart["process"] == "agent_1" and restart["restarted_pid"] == restarted
    assert restart["resumed_from"]["iteration"] >= 1
    assert part["evaluations_received"] == part["evaluations_expected"]
    result = json.loads((world_out / "result.json").read_text())
    assert result["status"] == "completed" and result["restarts"] == []
    assert result["evaluations_received"] == result["evaluations_expected"]  # each once
    # The world part, told of no restart, knows a re-run by its id. It can count at most what
    # the agents part dropped: an Evaluation the killed agent published just before SIGKILL
    # may reach one part's monitor and not the other's (seen on CI: 1 dropped, 0 re-run).
    assert result["evaluations_redone"] <= restart["evaluations_redone"]
    assert result["robots_lost"][1] >= 1 and result["robots_returned"][1] >= 1
    for pid in seen:
        assert not alive(pid), f"pid {pid} left behind"


def _refused(args: list[str], tmp_path: Path) -> str:
    """Run `./swarm run ARGS`; assert it refused (code 2, one line, nothing written)."""
    out = tmp_path / "refused"
    done = subprocess.run([sys.executable, "-m", "swarmlab", "run", *COMMON, *args, "--out",
                           str(out)], env=toolchain.environment(), capture_output=True,
                          text=True, timeout=120)
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 2 and len(lines) == 1, done.stderr
    assert not out.exists()
    return lines[0]


@pytest.mark.parametrize(("args", "says"), [
    (["--part", "agents"], "--part agents needs --domain"),
    (["--part", "world", "--discovery", "subnet"], "--part world needs --domain"),
    (["--part", "agents", "--domain", "7", "--robot-ids", "2,4"], "robot 4 does not exist"),
    (["--part", "agents", "--domain", "7", "--robot-ids", "1,x"], "expected robot indices"),
    (["--part", "world", "--domain", "7", "--robot-ids", "0,1"], "for --part agents only"),
    (["--robot-ids", "0"], "for --part agents only"),
    (["--domain", "300"], "expected a ROS domain id in 0-232"),
], ids=["agents-without-domain", "world-without-domain", "robot-out-of-range",
        "robot-ids-not-numbers", "robot-ids-with-world", "robot-ids-with-all", "domain-range"])
def test_bad_combinations_are_refused_with_one_line(tmp_path: Path, args: list[str],
                                                    says: str) -> None:
    assert says in _refused(args, tmp_path)


def test_a_domain_held_by_another_local_run_is_refused(tmp_path: Path) -> None:
    with DomainLease() as lease:  # as a ./swarm run without --domain holds it
        line = _refused(["--part", "world", "--domain", str(lease.domain)], tmp_path)
    assert f"ROS domain {lease.domain} is leased by another run on this host" in line


def test_parts_of_one_run_share_a_domain_and_other_runs_keep_away() -> None:
    with DomainLease() as probe:  # a domain free on this host
        domain = probe.domain
    first = DomainLease.join(domain, "abc pso, 4 robots, seed 5")
    try:
        second = DomainLease.join(domain, "abc pso, 4 robots, seed 5")  # another part: joins
        with pytest.raises(DomainBusy, match=r"by another run \(pso, 4 robots, seed 5; its"):
            DomainLease.join(domain, "def pso, 4 robots, seed 6")
        with DomainLease(preferred=domain) as leased:  # a lease skips a joined domain
            assert leased.domain != domain
        second.release()
    finally:
        first.release()
    again = DomainLease.join(domain, "def pso, 4 robots, seed 6")  # free again: any run may
    again.release()
