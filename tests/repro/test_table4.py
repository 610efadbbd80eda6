"""`./swarm repro table4` end to end on a tiny budget, and the statistics helper."""

from __future__ import annotations

import argparse
import csv
import itertools
from pathlib import Path

import numpy as np
import pytest

from swarm_batch.rows import ROW_BY_KEY, ROWS, Settings, Task, blocks_of, load_row, tasks_of
from swarmlab.repro import add_repro_arguments, repro_main
from swarmlab.repro.plan import makespan, plan_tasks, task_cost
from swarmlab.repro.stats import COMPARISONS, compare, finding, mann_whitney, summarise

TINY = ["--runs", "2", "qtable-1=3", "--scale", "0.005", "--evaluation-steps", "8",
        "--final-evaluations", "2", "--seed", "3", "--no-figures"]


def _run(argv: list[str]) -> int:
    parser = argparse.ArgumentParser()
    add_repro_arguments(parser)
    return repro_main(parser.parse_args(["table4", *argv]))


def _csv(path: Path) -> dict[str, dict[str, str]]:
    with path.open() as f:
        return {r["key"]: r for r in csv.DictReader(f)}


def test_stats_helper() -> None:
    rng = np.random.default_rng(0)
    low, high = rng.uniform(0.60, 0.70, 100), rng.uniform(0.75, 0.85, 100)
    # Complete separation of 100 vs 100 samples: the order of the paper's CC vs DD p-values.
    p = mann_whitney(high, low)
    assert 1e-35 < p < 1e-33
    assert mann_whitney(rng.normal(size=200), rng.normal(size=200)) > 1e-3
    assert np.isnan(mann_whitney(np.array([]), low))
    s = summarise(np.array([1.0, 2.0, 3.0, np.nan]))
    assert (s.mean, s.n, s.median) == (2.0, 3, 2.0)
    assert s.std == pytest.approx(np.std([1.0, 2.0, 3.0]))
    got = compare({"pso-cc-1": high, "pso-dd-1": low, "pso-cd-1": high})
    assert [c.b for c, _ in got] == ["pso-cd-1", "pso-dd-1"]
    assert all(c.a in {r.key for r in ROWS} and c.b in {r.key for r in ROWS}
               for c in COMPARISONS)


def test_a_verdict_says_what_this_run_found_not_what_the_paper_said() -> None:
    q = next(c for c in COMPARISONS if c.a == "qtable-4")
    assert q.paper_says == "network significantly higher"
    assert finding(q, 1e-9, 0.80, 0.70) == "significant, qtable-4 higher"  # table-Q's is
    assert finding(q, 1e-9, 0.70, 0.80) == "significant, qnet-4 higher"
    assert finding(q, 0.2, 0.70, 0.80) == "not significant"
    assert finding(q, float("nan"), 0.7, 0.8) == "not computed"


def test_settings_scale_and_runs() -> None:
    s = Settings(runs=5, row_runs=(("qnet-4", 7),), scale=0.1)
    rows = {r.key: r for r in ROWS}
    assert s.runs_of(rows["qnet-4"]) == 7 and s.runs_of(rows["pso-cc-1"]) == 5
    assert Settings().runs_of(rows["qtable-1"]) == 20 and Settings().runs_of(rows["qnet-1"]) == 100
    assert s.pso_params().iterations == 3 and s.episodes(rows["qnet-1"]) == 150
    assert s.qnet_params().learning_episodes == 100
    assert [r.index for r in ROWS] == list(range(len(ROWS)))
    torque = Settings(wheel_acceleration=7.6)
    assert torque.world(rows["qnet-4"]).wheel_acceleration == 7.6
    assert torque.row_meta(rows["qnet-4"]) != Settings().row_meta(rows["qnet-4"])
    per_state = Settings(qtable_schedule="state")
    assert per_state.qtable_params().schedule == "state"
    assert per_state.row_meta(rows["qtable-4"]) != Settings().row_meta(rows["qtable-4"])
    assert per_state.row_meta(rows["pso-cc-4"]) == Settings().row_meta(rows["pso-cc-4"])


def test_table4_end_to_end(tmp_path: Path) -> None:
    out = tmp_path / "t4"
    rows = ["pso-cc-1", "pso-dd-1", "qtable-1", "qnet-4"]
    assert _run([*TINY, "--rows", *rows, "--out", str(out)]) == 0
    table = _csv(out / "table4.csv")
    assert list(table) == ["pso-dd-1", "pso-cc-1", "qtable-1", "qnet-4"]  # the paper's order
    assert table["qtable-1"]["runs"] == "3" and table["pso-cc-1"]["n"] == "2"
    for key, r in table.items():
        assert 0.0 <= float(r["mean"]) <= 1.0
        assert float(r["diff"]) == pytest.approx(float(r["mean"]) - float(r["paper_mean"]),
                                                 abs=1e-5), key
    assert float(table["pso-cc-1"]["paper_mean"]) == 0.82
    md = (out / "table4.md").read_text()
    assert "| pso-cc-1 |" in md and "CC vs DD, 1 robot" in md and "2.7e-34" in md
    assert "CC vs CD, 1 robot" in md.split("Not computed")[1]  # pso-cd-1 was not run
    res = load_row(out / "rows" / "qnet-4.npz")
    assert res is not None
    assert res.arrays["reward"].shape == (2, 4, 8)  # runs, robots, episodes (1500 x 0.005)
    assert list(res.arrays["window"]) == [5, 8]  # the last third, as final_window
    np.testing.assert_allclose(res.arrays["final"],
                               res.arrays["reward"][:, :, 5:].mean(axis=(1, 2)))

    # Same seed, same table (a second folder); --resume reuses the rows it finds.
    again = tmp_path / "again"
    assert _run([*TINY, "--rows", "pso-cc-1", "qtable-1", "--out", str(again)]) == 0
    for key in ("pso-cc-1", "qtable-1"):
        assert _csv(again / "table4.csv")[key]["mean"] == table[key]["mean"]
    stamp = (out / "rows" / "pso-cc-1.npz").stat().st_mtime_ns
    assert _run([*TINY, "--rows", *rows, "--out", str(out), "--resume"]) == 0
    assert (out / "rows" / "pso-cc-1.npz").stat().st_mtime_ns == stamp


def test_figures_are_valid_pngs(tmp_path: Path) -> None:
    out = tmp_path / "fig"
    rows = ["pso-cc-1", "pso-cc-4", "pso-cc-1+3", "qtable-4"]
    argv = [a for a in TINY if a != "--no-figures"]
    assert _run([*argv, "--rows", *rows, "--out", str(out)]) == 0
    import matplotlib.image

    names = sorted(p.name for p in out.glob("*.png"))
    assert names == ["fig3_pso_final.png", "fig4_pso_1robot.png", "fig5_pso_4robots.png",
                     "fig6_pso_cc_learning_robots.png", "fig8_qtable_4robots.png"]
    for name in names:
        data = (out / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n"
        image = matplotlib.image.imread(out / name)
        assert image.ndim == 3 and image.shape[0] > 100 and image.shape[1] > 100
    md = (out / "table4.md").read_text()
    assert "fig6_pso_cc_learning_robots.png" in md and "1 learning + 3 avoiding" in md
    # --report-only rewrites the report from the rows on disk.
    (out / "table4.md").unlink()
    assert _run([*argv, "--out", str(out), "--report-only"]) == 0
    assert (out / "table4.md").exists()


def test_no_ros_needed() -> None:
    # The reproduction is pure numpy: it imports and runs with the ROS packages unimportable.
    import subprocess
    import sys

    code = ("import sys\n"
            "for name in ('rclpy', 'swarm_msgs', 'swarm_ros', 'std_msgs'):\n"
            "    sys.modules[name] = None\n"
            "import swarmlab.repro.table4, swarmlab.repro.figures, benchmarks.repro_rows\n"
            "from swarm_batch.q_batch import run_q_batch\n"
            "from sim_server.world.config import WorldConfig\n"
            "from swarm_common.rng import generator\n"
            "run_q_batch('qlearn-nn', WorldConfig(robots=1), 1, 1, generator(0, 't'), 0,"
            " episode_steps=3)\n"
            "print('ok')\n")
    root = Path(__file__).resolve().parents[2]
    out = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0 and "ok" in out.stdout, out.stderr


def test_bad_wheel_acceleration_is_refused_before_any_row(tmp_path: Path) -> None:
    out = tmp_path / "bad"
    with pytest.raises(SystemExit, match="wheel_acceleration"):
        _run([*TINY, "--rows", "qtable-1", "--wheel-acceleration", "-2", "--out", str(out)])
    assert not out.exists()


def _arrays(folder: Path) -> dict[str, dict[str, np.ndarray]]:
    out = {}
    for path in sorted((folder / "rows").glob("*.npz")):
        res = load_row(path)
        assert res is not None
        out[res.row.key] = res.arrays
    return out


def test_the_same_numbers_whatever_the_jobs(tmp_path: Path) -> None:
    # qnet-4's 25 runs are 3 blocks of (10, 10, 5) runs with their own streams; on 2 workers
    # the plan splits the row into tasks, and the table is the same number for number.
    argv = [*TINY, "--runs", "2", "qnet-4=25", "--rows", "pso-cc-1", "qtable-1", "qnet-4"]
    settings = Settings(seed=3, runs=2, row_runs=(("qnet-4", 25),), scale=0.005,
                        evaluation_steps=8, final_evaluations=2)
    rows = [ROW_BY_KEY[k] for k in ("pso-cc-1", "qtable-1", "qnet-4")]
    split = [t for t in plan_tasks(rows, settings, 2) if t.key == "qnet-4"]
    assert len(split) > 1 and blocks_of(ROW_BY_KEY["qnet-4"], settings) == [10, 10, 5]
    assert sorted((t.first, t.end) for t in split)[0][0] == 0
    tables = {}
    for jobs in (1, 2):
        out = tmp_path / f"jobs{jobs}"
        assert _run([*argv, "--jobs", str(jobs), "--out", str(out)]) == 0
        tables[jobs] = _arrays(out)
    assert set(tables[1]) == {"pso-cc-1", "qtable-1", "qnet-4"}
    for key, arrays in tables[1].items():
        for name, value in arrays.items():
            np.testing.assert_array_equal(tables[2][key][name], value, err_msg=f"{key} {name}")
    assert tables[1]["qnet-4"]["reward"].shape == (25, 4, 8)


def test_a_block_of_runs_is_the_same_in_any_row_size(tmp_path: Path) -> None:
    # Blocks of 10 runs: the first 10 runs of a 12-run network row are the 10-run row.
    finals = {}
    for runs in (10, 12):
        out = tmp_path / f"r{runs}"
        assert _run([*TINY, "--runs", f"qnet-1={runs}", "--rows", "qnet-1", "--out",
                     str(out)]) == 0
        finals[runs] = _arrays(out)["qnet-1"]["reward"]
    np.testing.assert_array_equal(finals[12][:10], finals[10])
    assert not np.array_equal(finals[12][10:], finals[10][:2])


def test_the_plan_covers_every_block_once_longest_first() -> None:
    settings = Settings()
    rows = list(ROWS)
    for workers in (1, 2, 3, 8, 64):
        tasks = plan_tasks(rows, settings, workers)
        for row in rows:
            spans = sorted((t.first, t.end) for t in tasks if t.key == row.key)
            assert spans[0][0] == 0 and spans[-1][1] == len(blocks_of(row, settings))
            assert all(a[1] == b[0] for a, b in itertools.pairwise(spans))
            if row.block is None or workers == 1:
                assert len(spans) == 1
        costs = [task_cost(t, settings) for t in tasks]
        assert costs == sorted(costs, reverse=True)
    assert len([t for t in plan_tasks(rows, settings, 2) if t.key == "qnet-4"]) == 2


def test_network_rows_are_cut_where_their_learners_fill_whole_lanes() -> None:
    # qnet-4's 10 blocks of 40 learners: cut 5 + 5 the two tasks hold 7 + 7 chunks of 32
    # lanes (24 lanes each computed for nothing); cut 2 + 8, 3 + 10 chunks = 13, the least
    # any cut can have. The planner takes the cut whose makespan is least, then the least CPU,
    # and no plan of the table finishes later than the even cuts would.
    from robot_agent.core.qnet_kernel import LANES
    settings = Settings()
    row = ROW_BY_KEY["qnet-4"]
    even = tasks_of(row, settings, 2)
    assert [t.end - t.first for t in even] == [5, 5]
    assert task_cost(Task("qnet-4", 0, 2), settings) + task_cost(Task("qnet-4", 2, 10), settings) \
        < sum(task_cost(t, settings) for t in even)
    rows = list(ROWS)
    for workers in (2, 3, 4):
        tasks = plan_tasks(rows, settings, workers)
        chosen = makespan([task_cost(t, settings) for t in tasks], workers)
        naive = [t for t in tasks if not t.key.startswith("qnet")] + [
            t for r in rows if r.key.startswith("qnet")
            for t in tasks_of(r, settings, len([x for x in tasks if x.key == r.key]))]
        assert chosen <= makespan([task_cost(t, settings) for t in naive], workers) + 1e-9
    lanes = [(t.end - t.first) * 10 * 4 for t in plan_tasks(rows, settings, 2)
             if t.key == "qnet-4"]
    assert sum(-(-n // LANES) for n in lanes) == -(-400 // LANES)  # 13 chunks: none wasted
