"""A non-default control period end to end: the run, its bag, rescore and result.json.

The world's `control_period` is the one source of the time base: the agents stamp their
Evaluations with the scans' own stamps and name the steps they scored, the bag tools take
the period from the run's recorded configuration, and the monitor from the run's config.
The schedule of steps does not depend on the period, so at 64 ms every simulated time of
the run is twice what the default 32 ms gives.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from swarmlab.bag.reader import open_bag
from swarmlab.bag.rescore import rescore
from swarmlab.bag.series import EvaluationRecord, load_evaluations, load_scans
from swarmlab.run import RunSpec, execute

pytestmark = pytest.mark.ros

PERIOD = 0.064
STEPS = 30
PSO = ["--particles", "2", "--iterations", "1", "--set", f"evaluation_steps={STEPS}",
       "--set", "final_evaluations=1"]
Q = ["--episodes", "3", "--set", f"evaluation_steps={STEPS}"]


def _run(tmp_path: Path, algorithm: str, period: float | None) -> tuple[dict[str, Any], Path]:
    world = ["--set", f"control_period={period}"] if period else []
    spec = RunSpec(algorithm, robots=2, seed=5, world_args=world,
                   agent_args=PSO if algorithm == "pso" else Q, record="all")
    out = tmp_path / f"{algorithm}-{period}"
    result = execute(spec, out, progress=False)
    assert result["status"] == "completed", result
    return result, out


@pytest.fixture(scope="module", params=["pso", "qlearn-table"])
def runs(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
         ) -> dict[str, Any]:
    tmp = tmp_path_factory.mktemp(request.param)
    slow, slow_dir = _run(tmp, request.param, PERIOD)
    default, default_dir = _run(tmp, request.param, None)
    return {"algorithm": request.param, "slow": slow, "dir": slow_dir, "default": default,
            "default_dir": default_dir}


def test_evaluations_name_their_steps_and_carry_the_worlds_stamps(runs) -> None:
    with open_bag(runs["dir"]) as bag:
        assert bag.control_period == pytest.approx(PERIOD)
        evaluations = load_evaluations(bag)
        scans = load_scans(bag)
    assert evaluations
    for e in evaluations:
        assert e.last_step - e.first_step + 1 == e.steps == STEPS
        assert e.duration_s == pytest.approx(STEPS * PERIOD)
        stamps = dict(zip(scans[e.robot].steps.tolist(), scans[e.robot].stamps.tolist(),
                          strict=True))
        # The stamps are the world's own, of the scans the evaluation names.
        assert e.start_ns == stamps[e.first_step]
        assert e.end_ns == stamps[e.last_step]
        assert e.start_ns == pytest.approx(e.first_step * PERIOD * 1e9, abs=2)


def test_rescore_agrees_at_the_runs_period(runs) -> None:
    with open_bag(runs["dir"]) as bag:
        report = rescore(bag)
    assert not report.unscorable, report.unscorable
    assert report.rescored and report.ok(1e-9)


def test_result_json_uses_the_runs_period(runs) -> None:
    slow, default = runs["slow"], runs["default"]
    assert slow["config"]["world"]["control_period"] == pytest.approx(PERIOD)
    # The same schedule of steps at either period: twice the simulated time at 64 ms.
    assert slow["evaluations_received"] == default["evaluations_received"]
    with open_bag(runs["dir"]) as a, open_bag(runs["default_dir"]) as b:
        def key(e: EvaluationRecord) -> tuple[int, str, int]:
            return e.robot, e.kind, e.evaluation
        pairs = list(zip(sorted(load_evaluations(a), key=key),
                         sorted(load_evaluations(b), key=key), strict=True))
    for x, y in pairs:
        assert (x.robot, x.kind, x.first_step, x.last_step) == \
            (y.robot, y.kind, y.first_step, y.last_step)
        assert x.end_ns == pytest.approx(2 * y.end_ns, abs=4)
        assert x.duration_s == pytest.approx(2 * y.duration_s)
    if runs["algorithm"] == "pso":
        for a, b in zip(slow["iterations"], default["iterations"], strict=True):
            assert a["evaluation_time_s"] == pytest.approx(2 * b["evaluation_time_s"])


def test_the_world_stamps_scans_at_its_period(runs) -> None:
    with open_bag(runs["dir"]) as bag:
        info = bag.run_info
        scans = load_scans(bag)
    assert info is not None
    for series in scans.values():
        for step, stamp in zip(series.steps.tolist()[:50], series.stamps.tolist()[:50],
                               strict=True):
            assert stamp == pytest.approx(step * PERIOD * 1e9, abs=2)
