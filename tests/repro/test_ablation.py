"""`./swarm repro ablation` and the learner options of its readings in the batch runner."""

from __future__ import annotations

import argparse
import csv
import io
from pathlib import Path

import numpy as np
import pytest

from robot_agent.core import qnet, qtable
from sim_server.world.config import WorldConfig
from swarm_batch.q_batch import run_q_batch
from swarm_batch.q_reference import run_stepwise
from swarm_batch.rows import ROW_BY_KEY, Settings
from swarm_common.rng import generator
from swarmlab.repro import add_repro_arguments, repro_main
from swarmlab.repro.ablation import (
    READINGS,
    Cell,
    cell_settings,
    convergence_episode,
    parse_cell,
    run_cells,
)
from tests.repro.test_q_batch import _agent_rewards

OPTIONS = [
    ("qlearn-table", qtable.QTableParams(schedule="episode")),
    ("qlearn-table", qtable.QTableParams(q_init=2.0, q_init_noise=0.01)),
    ("qlearn-nn", qnet.QNetParams(learning_episodes=2, outputs="raw")),
    ("qlearn-nn", qnet.QNetParams(learning_episodes=2, schedule="episode", output_bias0=3.0)),
]
IDS = ["table episode", "table optimistic noisy", "network raw", "network episode optimistic"]


@pytest.mark.parametrize(("learner", "params"), OPTIONS, ids=IDS)
def test_compiled_episodes_equal_the_step_by_step_loop(learner: str, params: object) -> None:
    # The options in the compiled runner do what the cores' act/update/end_episode do.
    config = WorldConfig(robots=4)
    fast = run_q_batch(learner, config, 9, 3, generator(5, "t"), 7,  # type: ignore[arg-type]
                       params=params, episode_steps=30)  # type: ignore[arg-type]
    slow = run_stepwise(learner, config, 9, 3, generator(5, "t"), 7,  # type: ignore[arg-type]
                        params=params, episode_steps=30)  # type: ignore[arg-type]
    np.testing.assert_array_equal(fast.reward, slow.reward)
    np.testing.assert_array_equal(fast.f_i, slow.f_i)
    default = qtable.QTableParams() if learner == "qlearn-table" else qnet.QNetParams(
        learning_episodes=2)
    other = run_q_batch(learner, config, 9, 3, generator(5, "t"), 7,  # type: ignore[arg-type]
                        params=default, episode_steps=30)
    assert not np.array_equal(fast.reward, other.reward)  # the option changes something


@pytest.mark.parametrize(("learner", "params"), OPTIONS, ids=IDS)
def test_batch_of_one_equals_the_agent(learner: str, params: object) -> None:
    # The agent (QAgent: the ROS node's learner) runs the options as the batch runner does.
    episodes, steps, seed = 3, 40, 5
    res = run_q_batch(learner, WorldConfig(robots=1), 1, episodes,  # type: ignore[arg-type]
                      generator(seed, "test.learner"), seed, params=params,  # type: ignore[arg-type]
                      episode_steps=steps)
    rewards = _agent_rewards(learner, params, episodes, steps, seed)
    np.testing.assert_allclose(res.reward[0, 0], rewards, rtol=0, atol=1e-12)


def test_table4_defaults_are_untouched() -> None:
    s = Settings()
    assert s.qtable_params() == qtable.QTableParams()
    assert s.qnet_params() == qnet.QNetParams()
    for key in ("qtable-1", "qnet-4", "pso-cc-1"):
        meta = s.row_meta(ROW_BY_KEY[key])
        assert not {"qtable_options", "qnet_options", "world_options"} & set(meta)
    assert s.world(ROW_BY_KEY["qnet-4"]) == WorldConfig(robots=4)


def test_cells_apply_and_combine_readings() -> None:
    base = Settings(runs=3, scale=0.5)
    assert cell_settings(Cell(()), base) == base
    s = cell_settings(parse_cell("raw+episode+torque"), base)
    assert s.qnet_params().raw and s.qnet_params().schedule == "episode"
    assert s.qtable_params().schedule == "episode" and s.wheel_acceleration == 7.57
    assert s.runs == 3 and s.qnet_params().learning_episodes == 500
    assert cell_settings(parse_cell("state"), base).qtable_schedule == "state"
    slow = cell_settings(parse_cell("step64+torque"), base)
    world = slow.world(ROW_BY_KEY["qnet-4"])
    assert (world.control_period, world.physics_substeps, world.robots) == (0.064, 8, 4)
    assert world.wheel_acceleration == 7.57 and slow.evaluation_steps == 312
    assert parse_cell("baseline") == Cell(())
    assert parse_cell("torque").world and not parse_cell("raw+episode").world
    physics = cell_settings(parse_cell("delay1+friction+encoder"), base)
    world = physics.world(ROW_BY_KEY["pso-cc-4"])
    assert (world.actuation_delay, world.contact_friction) == (1, 1.0)
    assert physics.reward_speeds == "encoder" and parse_cell("encoder").world
    assert physics.row_meta(ROW_BY_KEY["qtable-1"])["reward_speeds"] == "encoder"
    with pytest.raises(SystemExit, match="unknown"):
        parse_cell("raw+nonsense")
    with pytest.raises(SystemExit, match="learning_rate"):
        parse_cell("lr3x+lr0.1x")
    with pytest.raises(SystemExit, match="schedule"):
        parse_cell("state+episode")
    for reading in READINGS:  # every reading alone is a valid setting
        cell_settings(parse_cell(reading), base)


def test_convergence_episode() -> None:
    curve = np.concatenate([np.linspace(0.2, 0.8, 50), np.full(150, 0.8)])
    reward = np.broadcast_to(curve, (3, 2, 200))
    e = convergence_episode(reward, (150, 200))
    assert e is not None and 50 < e < 60  # the trailing mean lags the curve
    assert convergence_episode(reward, (150, 200), smooth=1) == 46  # 0.2 + 0.6 e/49 >= 0.76
    assert convergence_episode(np.ones((1, 1, 5)), (3, 5)) == 0


def _run(argv: list[str]) -> int:
    parser = argparse.ArgumentParser()
    add_repro_arguments(parser)
    return repro_main(parser.parse_args(["ablation", *argv]))


TINY = ["--runs", "2", "--scale", "0.004", "--evaluation-steps", "8", "--final-evaluations",
        "2", "--seed", "3", "--rows", "pso-dd-1", "qtable-1", "qnet-4"]


def test_end_to_end(tmp_path: Path) -> None:
    out = tmp_path / "a"
    assert _run([*TINY, "--readings", "raw", "episode+torque", "--out", str(out)]) == 0
    text = (out / "ablation.md").read_text()
    for cell in ("baseline", "raw", "episode+torque"):
        assert f"| {cell} |" in text
    with (out / "ablation.csv").open() as f:
        got = {(r["cell"], r["row"]): r for r in csv.DictReader(f)}
    # a learner-side reading keeps the baseline's PSO rows; a world reading runs its own
    assert got["raw", "pso-dd-1"]["source"] == "baseline"
    assert got["episode+torque", "pso-dd-1"]["source"] == "episode+torque"
    assert got["raw", "qtable-1"]["mean"] == got["baseline", "qtable-1"]["mean"]  # table as is
    assert got["raw", "qnet-4"]["mean"] != got["baseline", "qnet-4"]["mean"]
    assert (out / "cells" / "raw" / "qnet-4.npz").exists()
    assert not (out / "cells" / "raw" / "pso-dd-1.npz").exists()
    assert not (out / "cells" / "raw" / "qtable-1.npz").exists()  # a network reading
    assert got["raw", "qtable-1"]["source"] == "baseline"
    assert got["episode+torque", "qtable-1"]["source"] == "episode+torque"
    # --resume keeps everything: the same report numbers, nothing run
    assert _run([*TINY, "--readings", "raw", "episode+torque", "--out", str(out),
                 "--resume"]) == 0
    with (out / "ablation.csv").open() as f:
        again = {(r["cell"], r["row"]): r for r in csv.DictReader(f)}
    assert again == got


def test_new_world_readings_and_the_q_curves_figure(tmp_path: Path) -> None:
    # The world readings run every row (PSO too) and change them; --figures draws the
    # baseline's and a cell's Q curves beside the paper's levels.
    out = tmp_path / "w"
    argv = [*TINY, "--readings", "friction+encoder", "delay1", "--figures",
            "friction+encoder", "--out", str(out)]
    assert _run(argv) == 0
    with (out / "ablation.csv").open() as f:
        got = {(r["cell"], r["row"]): r for r in csv.DictReader(f)}
    for cell in ("friction+encoder", "delay1"):
        assert got[cell, "pso-dd-1"]["source"] == cell
        assert got[cell, "qtable-1"]["mean"] != got["baseline", "qtable-1"]["mean"]
    assert (out / "q_curves.png").stat().st_size > 10_000
    assert "## Network rows: saturated" in (out / "ablation.md").read_text()
    assert got["delay1", "qnet-4"]["diverged"] == "0"
    assert 0.0 <= float(got["delay1", "qnet-4"]["hidden_saturation"]) <= 1.0
    with pytest.raises(SystemExit, match="not among the cells"):
        _run([*TINY, "--readings", "delay1", "--figures", "friction", "--out", str(out)])


def test_report_of_q_rows_only(tmp_path: Path) -> None:
    out = tmp_path / "q"
    argv = [a for a in TINY if a != "pso-dd-1"]
    assert _run([*argv, "--readings", "optimistic", "--out", str(out)]) == 0
    text = (out / "ablation.md").read_text()
    assert "| optimistic |" in text and "PSO rows" not in text


def test_numbers_do_not_depend_on_jobs() -> None:
    base = Settings(seed=3, runs=2, scale=0.004, evaluation_steps=8, final_evaluations=2)
    rows = [ROW_BY_KEY["qtable-4"], ROW_BY_KEY["qnet-1"]]
    cells = [Cell(()), parse_cell("optimistic")]
    one = run_cells(cells, rows, base, jobs=1)
    two = run_cells(cells, rows, base, jobs=2)
    for cell in one:
        for key in one[cell]:
            np.testing.assert_array_equal(one[cell][key].arrays["reward"],
                                          two[cell][key].arrays["reward"])


def test_help_lists_every_reading(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        _run(["--help"])
    text = capsys.readouterr().out
    for name, reading in READINGS.items():
        assert f"  {name} " in text and reading.summary[:30] in " ".join(text.split())


def test_a_row_with_another_cells_settings_runs_once() -> None:
    # delay1+raw's PSO row has delay1's settings (raw is a network reading): one run, both.
    base = Settings(seed=3, runs=2, scale=0.004, evaluation_steps=8, final_evaluations=2)
    log = io.StringIO()
    got = run_cells([Cell(()), parse_cell("delay1"), parse_cell("delay1+raw")],
                    [ROW_BY_KEY["pso-dd-1"]], base, log=log)
    assert got["delay1+raw"]["pso-dd-1"] is got["delay1"]["pso-dd-1"]
    assert "3 cells, 2 tasks" in log.getvalue()
