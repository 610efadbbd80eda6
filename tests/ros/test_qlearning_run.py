"""Q-learning runs of real processes: both learners, 1 and 4 robots, deterministic."""

from __future__ import annotations

import pytest

from swarmlab.run import RunSpec, execute

pytestmark = pytest.mark.ros

EPISODES = 4
SHORT = ["--episodes", str(EPISODES), "--set", "evaluation_steps=40"]


@pytest.mark.parametrize("algorithm", ["qlearn-table", "qlearn-nn"])
@pytest.mark.parametrize("robots", [1, 4])
def test_short_run_reports_every_episode(tmp_path, algorithm: str, robots: int) -> None:
    spec = RunSpec(algorithm, robots=robots, seed=11, agent_args=SHORT, record=None)
    r = execute(spec, tmp_path / "run", progress=False)
    assert r["evaluations_received"] == [EPISODES] * robots
    assert len(r["episodes"]) == EPISODES
    assert all(len(e["per_robot"]) == robots for e in r["episodes"])
    assert all(0.0 <= v <= 1.0 for e in r["episodes"] for v in e["per_robot"])
    assert r["missed_commands"] == 0


def test_fixed_seed_is_deterministic(tmp_path) -> None:
    runs = [execute(RunSpec("qlearn-table", robots=4, seed=s, agent_args=SHORT, record=None),
                    tmp_path / f"run{k}", progress=False) for k, s in enumerate((3, 3, 4))]
    assert runs[0]["episodes"] == runs[1]["episodes"]
    assert runs[0]["episodes"] != runs[2]["episodes"]
