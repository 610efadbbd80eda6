"""A learner from a separate package runs in the lab without one line of ours changed.

The example plug-ins (examples/cma_es, CMA-ES of the Braitenberg weights; examples/gym_xnes,
xNES of a linear policy written against the Gymnasium API) are installed by pip into a folder
of the test's own, outside the venv; with that folder on PYTHONPATH their entry points
(`swarmlab.learners`: cma-es, gym-xnes) are what the lab sees. Then: `./swarm learners` lists
them, recorded `./swarm run`s complete with their final performance (cma-es on 4 robots,
gym-xnes on 2), the bag tools read them (`bag info`, `bag rescore` from their declared
scoring), their settings are checked before anything starts, the leaderboard ranks them (gym-
xnes through the batched form it declares), and the Gymnasium learner also trains on the
environment's ROS backend.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import pytest

from swarmlab import toolchain

pytestmark = pytest.mark.ros

EXAMPLES = [toolchain.ROOT / "examples" / name for name in ("cma_es", "gym_xnes")]
SHORT = ["--agent-set", "generations=2", "--agent-set", "population=2",
         "--agent-set", "final_evaluations=1", "--evaluation-steps", "20"]
EVALUATIONS = 2 * (2 + 1) + 1  # per robot: generations x (population + re-evaluation) + finals
XNES_EVALUATIONS = 2 * 2 + 1  # per robot: generations x population + finals


@pytest.fixture(scope="module")
def plugin_env(tmp_path_factory: pytest.TempPathFactory) -> dict[str, str]:
    target = tmp_path_factory.mktemp("site")
    # Built from copies: a build writes egg-info into its source folder, and an egg-info on
    # the path (examples/conftest.py puts the examples there) would register the plug-in
    # for the rest of the test session. Their dependencies (cma, cmaes, gymnasium) are the
    # venv's.
    sources = tmp_path_factory.mktemp("source")
    for example in EXAMPLES:
        shutil.copytree(example, sources / example.name,
                        ignore=shutil.ignore_patterns("build", "*.egg-info", "__pycache__"))
    pip = subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps",
                          "--disable-pip-version-check", "--target", str(target),
                          *(str(sources / e.name) for e in EXAMPLES)],
                         capture_output=True, text=True, timeout=300)
    assert pip.returncode == 0, pip.stderr[-2000:]
    assert (target / "swarmlab_cma_es").is_dir() and (target / "swarmlab_gym_xnes").is_dir()
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(target), env.get("PYTHONPATH", "")]).rstrip(":")
    return env


def _swarm(env: dict[str, str], *args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "swarmlab", *args], cwd=toolchain.ROOT,
                          env=env, capture_output=True, text=True, timeout=timeout)


@pytest.mark.parametrize("name", ["cma-es", "gym-xnes"])
def test_not_installed_it_is_unknown(name: str) -> None:
    out = _swarm(dict(os.environ), "learners", name)
    assert out.returncode == 2
    assert name in out.stderr and "pso, qlearn-nn, qlearn-table" in out.stderr


def test_installed_it_is_listed_with_its_settings(plugin_env) -> None:
    out = _swarm(plugin_env, "learners")
    assert out.returncode == 0, out.stderr
    assert "cma-es  (swarmlab_cma_es)" in out.stdout
    assert "generations = 23" in out.stdout and "sigma0 = 5.0 (0.0, 1000000.0]" in out.stdout
    assert "gym-xnes  (swarmlab_gym_xnes)" in out.stdout
    assert "batched form swarmlab_gym_xnes.batched:run_batched" in out.stdout
    assert "population = 12" in out.stdout
    for name in ("pso", "qlearn-table", "qlearn-nn"):
        assert f"{name}  (" in out.stdout


def test_its_settings_are_checked_before_anything_starts(plugin_env, tmp_path) -> None:
    out = _swarm(plugin_env, "run", "--algorithm", "cma-es", "--agent-set", "population=1",
                 "--out", str(tmp_path / "run"))
    assert out.returncode == 2
    assert "population" in out.stderr and len(out.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "run").exists()
    out = _swarm(plugin_env, "run", "--algorithm", "cma-es", "--particles", "4",
                 "--out", str(tmp_path / "run"))
    assert out.returncode == 2 and "particles" in out.stderr


def test_a_recorded_four_robot_run_and_its_bag(plugin_env, tmp_path) -> None:
    run = tmp_path / "run"
    out = _swarm(plugin_env, "run", "--algorithm", "cma-es", "--robots", "4", "--seed", "3",
                 *SHORT, "--out", str(run), "--quiet")
    assert out.returncode == 0, out.stderr[-3000:]
    result = json.loads((run / "result.json").read_text())
    assert result["status"] == "completed"
    assert result["evaluations_received"] == [EVALUATIONS] * 4
    assert result["final"]["n"] == result["final"]["expected_n"] == 4
    assert 0.0 <= result["final"]["mean"] <= 1.0
    assert result["config"]["learner"]["generations"] == 2
    assert result["missed_commands"] == 0
    info = _swarm(plugin_env, "bag", "info", str(run))
    assert info.returncode == 0, info.stderr
    assert "cma-es" in info.stdout and "final evaluations of each robot's incumbent" in info.stdout
    rescore = _swarm(plugin_env, "bag", "rescore", str(run))
    assert rescore.returncode == 0, rescore.stdout + rescore.stderr


def test_the_gymnasium_learner_runs_recorded_on_two_robots(plugin_env, tmp_path) -> None:
    run = tmp_path / "run"
    out = _swarm(plugin_env, "run", "--algorithm", "gym-xnes", "--robots", "2", "--seed", "3",
                 *SHORT, "--out", str(run), "--quiet")
    assert out.returncode == 0, out.stderr[-3000:]
    result = json.loads((run / "result.json").read_text())
    assert result["status"] == "completed"
    assert result["evaluations_received"] == [XNES_EVALUATIONS] * 2
    assert result["final"]["n"] == result["final"]["expected_n"] == 2
    assert 0.0 <= result["final"]["mean"] <= 1.0 and result["missed_commands"] == 0
    assert [e["episode"] for e in result["episodes"]] == list(range(XNES_EVALUATIONS))
    info = _swarm(plugin_env, "bag", "info", str(run))
    assert info.returncode == 0, info.stderr
    assert "gym-xnes" in info.stdout and "each robot's search mean" in info.stdout
    # rescore="reward": every episode's mean reward again from the recorded scans and commands
    rescore = _swarm(plugin_env, "bag", "rescore", str(run))
    assert rescore.returncode == 0, rescore.stdout + rescore.stderr
    assert f"re-scored {2 * XNES_EVALUATIONS} evaluations" in rescore.stdout
    assert "max abs difference: 0 (" in rescore.stdout  # the float32 commands, bit for bit


def test_the_gymnasium_learner_trains_on_the_ros_backend(plugin_env) -> None:
    # The same `train` loop, the environment's world a world server process in lockstep.
    code = (
        "import gymnasium, numpy as np, swarmlab.envs\n"
        "from swarmlab_gym_xnes import PolicySearch, XnesSettings, task_spaces, train\n"
        "env = gymnasium.make(swarmlab.envs.ENV_ID, robots=2, backend='ros', episode_steps=10)\n"
        "search = PolicySearch(*task_spaces(), XnesSettings(generations=1, population=2,\n"
        "                      final_evaluations=1), np.random.default_rng(1))\n"
        "try:\n"
        "    episodes = train(env, search, seed=5)\n"
        "finally:\n"
        "    env.close()\n"
        "print(len(episodes), [e.kind for e in episodes], [e.steps for e in episodes],\n"
        "      all(0.0 <= e.score <= 1.0 for e in episodes))\n")
    out = subprocess.run([sys.executable, "-c", code], cwd=toolchain.ROOT, env=plugin_env,
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.strip() == "3 ['candidate', 'candidate', 'final'] [10, 10, 10] True"


def test_they_run_in_the_leaderboard(plugin_env, tmp_path) -> None:
    out = _swarm(plugin_env, "repro", "leaderboard", "--learners", "cma-es", "gym-xnes", "pso",
                 "--robots", "1", "--runs", "3", "--scale", "0.05", "--evaluation-steps", "20",
                 "--set", "cma-es:generations=2", "--set", "cma-es:population=3",
                 "--set", "cma-es:final_evaluations=2", "--set", "gym-xnes:generations=2",
                 "--set", "gym-xnes:population=3", "--set", "gym-xnes:final_evaluations=2",
                 "--out", str(tmp_path / "lb"), "--no-figures")
    assert out.returncode == 0, out.stderr[-3000:]
    rows = (tmp_path / "lb" / "leaderboard.csv").read_text().splitlines()
    cma = next(r for r in rows if r.startswith("cma-es,"))
    assert ",1,3," in cma and cma.endswith("generic driver")
    xnes = next(r for r in rows if r.startswith("gym-xnes,"))
    assert ",1,3," in xnes and xnes.endswith("batched (vector env: 3 arenas x 1 robot)")
    assert any(r.startswith("pso,") and "table4 row pso-cc-1" in r for r in rows)


def test_the_documented_install_keeps_the_source_clean_and_the_suite_its_own(
        tmp_path) -> None:
    """`./swarm learners --install` (the README's way): the plug-in is seen by every command,
    its source folder is left as it was, the suite does not see it, `--remove` undoes it."""
    source = tmp_path / "cma_es"  # a user's checkout of a plug-in
    shutil.copytree(EXAMPLES[0], source,
                    ignore=shutil.ignore_patterns("build", "*.egg-info", "__pycache__"))
    before = sorted(p.relative_to(source) for p in source.rglob("*"))
    env = toolchain.environment({**os.environ, "SWARM_LEARNERS_DIR": str(tmp_path / "mine")})
    out = _swarm(env, "learners", "--install", str(source))
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith("installed swarmlab-cma-es 0.1.0 into ") and "cma-es" in out.stdout
    assert sorted(p.relative_to(source) for p in source.rglob("*")) == before  # no build/
    listed = _swarm(env, "learners", "--brief")
    assert listed.returncode == 0 and "cma-es  (swarmlab_cma_es)" in listed.stdout, listed
    suite = _swarm(env, "test", "-q", "-p", "no:cacheprovider",
                   "tests/ros/test_plugins.py::test_not_installed_it_is_unknown")
    assert suite.returncode == 0, suite.stdout[-2000:]
    gone = _swarm(env, "learners", "--remove", "swarmlab-cma-es")
    assert gone.returncode == 0 and "removed swarmlab-cma-es 0.1.0" in gone.stdout, gone
    assert _swarm(env, "learners", "cma-es").returncode == 2
    assert not any((tmp_path / "mine").iterdir())
