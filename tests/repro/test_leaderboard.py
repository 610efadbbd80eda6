"""The leaderboard: each learner through its declared batched form (the paper's: their table4
rows) or the generic driver, with its own kind of curve."""

from __future__ import annotations

import csv
import dataclasses
import math
import subprocess
import sys

import numpy as np
import pytest

from robot_agent.core.learner import learner
from sim_server.world.config import WorldConfig
from swarm_batch import forms
from swarm_batch.generic import BatchedRuns, BatchJob, run_learner
from swarm_batch.rows import ROW_BY_KEY, Settings
from swarm_batch.tasks import run_row
from swarmlab import toolchain
from swarmlab.repro import leaderboard
from swarmlab.repro.leaderboard import Entry, run_entry, write_report

TINY = {"iterations": 1, "particles": 2, "final_evaluations": 1}


@pytest.mark.parametrize(("name", "key"), [("qlearn-table", "qtable-1"), ("pso", "pso-cc-1")])
def test_the_papers_learners_are_their_table4_rows(name: str, key: str) -> None:
    entry = run_entry(name, 1, runs=2, seed=3, scale=0.02, overrides={}, evaluation_steps=40)
    row = run_row(ROW_BY_KEY[key], Settings(seed=3, runs=2, scale=0.02, evaluation_steps=40))
    np.testing.assert_array_equal(entry.final, row.arrays["final"])
    assert entry.how == f"batched (table4 row {key})"
    assert len(entry.curve_t) == len(entry.curve_y) > 0 and np.all(np.diff(entry.curve_t) > 0)


def test_other_settings_go_through_the_generic_driver() -> None:
    entry = run_entry("pso", 2, runs=3, seed=1, scale=1.0, overrides=TINY, evaluation_steps=20)
    assert entry.how == "generic driver" and entry.final.shape == (3,)
    assert np.all((entry.final >= 0) & (entry.final <= 1))
    # 1 iteration of 2 particles on 2 robots: 1 candidate + 1 re-evaluation, then 1 final test.
    assert entry.budget_s == pytest.approx(3 * 20 * 20 / 625)
    again = run_entry("pso", 2, runs=3, seed=1, scale=1.0, overrides=TINY, evaluation_steps=20)
    np.testing.assert_array_equal(entry.final, again.final)


def test_a_declared_batched_form_is_used_and_declining_falls_back(monkeypatch) -> None:
    jobs: list[BatchJob] = []

    def form(job: BatchJob) -> BatchedRuns | None:
        jobs.append(job)
        if job.robots != 1:
            return None  # not covered: the generic driver runs it
        return BatchedRuns(np.array([0.5, 0.7]), np.array([1.0, 2.0]), np.array([0.2, 0.6]),
                           99.0, "batched (test)")

    spec = dataclasses.replace(learner("qlearn-table"), batched=form)
    monkeypatch.setattr(leaderboard, "learner", lambda name: spec)
    entry = run_entry("qlearn-table", 1, runs=2, seed=1, scale=1.0, overrides={},
                      evaluation_steps=20)
    assert (entry.how, entry.budget_s, entry.final.tolist()) == ("batched (test)", 99.0,
                                                                 [0.5, 0.7])
    assert entry.time_to_90 == 2.0  # 0.6 >= 0.9 x 0.6
    job = jobs[0]
    assert (job.defaults, job.robots, job.runs, job.seed, job.evaluation_steps) == \
        (True, 1, 2, 1, 20)
    assert job.settings == spec.settings()
    entry = run_entry("qlearn-table", 2, runs=2, seed=1, scale=1.0,
                      overrides={"episodes": 2}, evaluation_steps=20)
    assert entry.how == "generic driver" and entry.final.shape == (2,)
    assert jobs[1].settings.episodes == 2 and not jobs[1].defaults


def test_the_papers_forms_cover_their_rows_at_default_settings_only() -> None:
    spec = learner("qlearn-table")
    assert forms.table4_qtable(BatchJob(spec, spec.settings(), True, 2, 2, 1)) is None
    assert forms.table4_qtable(BatchJob(spec, spec.settings(episodes=3), False, 1, 2,
                                              1)) is None
    pso = learner("pso")
    assert forms.table4_pso(BatchJob(pso, pso.settings(), True, 3, 2, 1)) is None


def test_time_to_90_uses_each_learners_own_curve() -> None:
    # PSO through the generic driver: its curve is the swarm's best after each iteration
    # (what was shared), not the mean of its evaluations.
    settings = {"iterations": 3, "particles": 4, "final_evaluations": 1}
    entry = run_entry("pso", 2, runs=2, seed=1, scale=1.0, overrides=settings,
                      evaluation_steps=20)
    assert entry.curve == "shared-best" and len(entry.curve_y) == 3
    spec = learner("pso")
    job = BatchJob(spec, spec.settings(**settings), False, 2, 2, 1, evaluation_steps=20)
    res = run_learner(spec, job.settings, WorldConfig(robots=2), 2, 1, job.world_seed,
                      evaluation_steps=20)
    best = []
    for shared in res.shared:
        latest: dict[int, float] = {}
        per_run = []
        for it in range(3):
            latest.update({b.particle: b.fitness for b in shared if b.iteration == it})
            per_run.append(max(latest.values()))
        best.append(per_run)
    np.testing.assert_allclose(entry.curve_y, np.mean(best, axis=0), rtol=0, atol=1e-12)
    t_e = 20 * WorldConfig().control_period
    # 4 particles on 2 robots: 2 candidates + 2 re-evaluations per robot and iteration.
    np.testing.assert_allclose(entry.curve_t, [4 * t_e, 8 * t_e, 12 * t_e])
    hit = np.nonzero(entry.curve_y >= 0.9 * entry.final.mean())[0]
    expected = entry.curve_t[hit[0]] if len(hit) else math.nan
    assert entry.time_to_90 == expected or (math.isnan(expected)
                                            and math.isnan(entry.time_to_90))
    # A mean-curve learner: the moving mean of its learning evaluations' fitness.
    q = run_entry("qlearn-table", 1, runs=2, seed=1, scale=1.0, overrides={"episodes": 4},
                  evaluation_steps=20)
    assert q.curve == "mean" and len(q.curve_y) == 4
    np.testing.assert_allclose(q.curve_t, np.arange(1, 5) * t_e)


def test_the_report_names_each_curve_kind(tmp_path) -> None:
    e = Entry("x", 1, np.array([0.5, 0.6]), np.array([1.0]), np.array([0.6]), 1.0, "test",
              "shared-best")
    write_report([e], {}, tmp_path, "test", figures=False)
    with open(tmp_path / "leaderboard.csv") as f:
        row = next(csv.DictReader(f))
    assert row["curve"] == "shared-best" and float(row["time_to_90_s"]) == 1.0
    assert "| shared-best |" in (tmp_path / "leaderboard.md").read_text()


def test_report_ranks_per_robot_count_and_tests_against_the_reference(tmp_path) -> None:
    a = run_entry("pso", 1, runs=4, seed=1, scale=1.0, overrides=TINY, evaluation_steps=20)
    b = run_entry("qlearn-table", 1, runs=4, seed=1, scale=0.01, overrides={},
                  evaluation_steps=20)
    write_report([a, b], {1: a}, tmp_path, "test", figures=True)
    with open(tmp_path / "leaderboard.csv") as f:
        rows = list(csv.DictReader(f))
    means = [float(r["final_mean"]) for r in rows]
    assert means == sorted(means, reverse=True) and {r["learner"] for r in rows} == \
        {"pso", "qlearn-table"}
    p = {r["learner"]: r["p_vs_paper_best"] for r in rows}
    assert p["pso"] == "nan" and 0.0 <= float(p["qlearn-table"]) <= 1.0
    md = (tmp_path / "leaderboard.md").read_text()
    assert "| 1 | " in md and "| 2 | " in md and (tmp_path / "leaderboard.png").stat().st_size


@pytest.mark.parametrize("args, says", [
    (["--learners", "nope"], "nope"),
    (["--robots", "0"], "--robots"),
    (["--set", "pso:inertia"], "KEY=VALUE"),
    (["--set", "pso:inertia=99"], "inertia"),
    (["--set", "cma:x=1", "--learners", "pso"], "NAME:KEY=VALUE"),
    (["--runs", "0"], "--runs"),
])
def test_bad_arguments_one_line_before_anything_runs(args: list[str], says: str,
                                                     tmp_path) -> None:
    out = subprocess.run([sys.executable, "-m", "swarmlab", "repro", "leaderboard", *args,
                          "--out", str(tmp_path / "lb")], cwd=toolchain.ROOT,
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2, out.stderr
    assert says in out.stderr and len(out.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "lb").exists()
