"""The leaderboard: the paper's rows as table4 makes them, plug-ins through the generic driver."""

from __future__ import annotations

import csv
import subprocess
import sys

import numpy as np
import pytest

from swarmlab import toolchain
from swarmlab.repro.leaderboard import run_entry, write_report
from swarmlab.repro.table4 import ROW_BY_KEY, Settings, run_row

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
