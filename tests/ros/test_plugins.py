"""A learner from a separate package runs in the lab without one line of ours changed.

The example plug-in (examples/cma_es, CMA-ES of the Braitenberg weights) is installed by pip
into a folder of the test's own, outside the venv; with that folder on PYTHONPATH its entry
point (`swarmlab.learners`: cma-es) is what the lab sees. Then: `./swarm learners` lists it,
a recorded 4-robot `./swarm run --algorithm cma-es` completes with its final performance, the
bag tools read it (`bag info`, `bag rescore` from its declared scoring), and its settings are
checked before anything starts.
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

EXAMPLE = toolchain.ROOT / "examples" / "cma_es"
SHORT = ["--agent-set", "generations=2", "--agent-set", "population=2",
         "--agent-set", "final_evaluations=1", "--evaluation-steps", "20"]
EVALUATIONS = 2 * (2 + 1) + 1  # per robot: generations x (population + re-evaluation) + finals


@pytest.fixture(scope="module")
def plugin_env(tmp_path_factory: pytest.TempPathFactory) -> dict[str, str]:
    target = tmp_path_factory.mktemp("site")
    # Built from a copy: a build writes egg-info into its source folder, and an egg-info on
    # the path (examples/conftest.py puts the examples there) would register the plug-in
    # for the rest of the test session.
    source = tmp_path_factory.mktemp("source") / "cma_es"
    shutil.copytree(EXAMPLE, source, ignore=shutil.ignore_patterns("build", "*.egg-info",
                                                                   "__pycache__"))
    pip = subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps",
                          "--disable-pip-version-check", "--target", str(target),
                          str(source)], capture_output=True, text=True, timeout=300)
    assert pip.returncode == 0, pip.stderr[-2000:]
    assert (target / "swarmlab_cma_es").is_dir()
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(target), env.get("PYTHONPATH", "")]).rstrip(":")
    return env


def _swarm(env: dict[str, str], *args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "swarmlab", *args], cwd=toolchain.ROOT,
                          env=env, capture_output=True, text=True, timeout=timeout)


def test_not_installed_it_is_unknown() -> None:
    out = _swarm(dict(os.environ), "learners", "cma-es")
    assert out.returncode == 2
    assert "cma-es" in out.stderr and "pso, qlearn-nn, qlearn-table" in out.stderr


def test_installed_it_is_listed_with_its_settings(plugin_env) -> None:
    out = _swarm(plugin_env, "learners")
    assert out.returncode == 0, out.stderr
    assert "cma-es  (swarmlab_cma_es)" in out.stdout
    assert "generations = 23" in out.stdout and "sigma0 = 5.0 (0.0, 1000000.0]" in out.stdout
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


def test_it_runs_in_the_leaderboard(plugin_env, tmp_path) -> None:
    out = _swarm(plugin_env, "repro", "leaderboard", "--learners", "cma-es", "pso",
                 "--robots", "1", "--runs", "3", "--scale", "0.05", "--evaluation-steps", "20",
                 "--set", "cma-es:generations=2", "--set", "cma-es:population=3",
                 "--set", "cma-es:final_evaluations=2", "--out", str(tmp_path / "lb"),
                 "--no-figures")
    assert out.returncode == 0, out.stderr[-3000:]
    rows = (tmp_path / "lb" / "leaderboard.csv").read_text().splitlines()
    cma = next(r for r in rows if r.startswith("cma-es,"))
    assert ",1,3," in cma and cma.endswith("generic driver")
    assert any(r.startswith("pso,") and "table4 row pso-cc-1" in r for r in rows)
