"""An agent's warm-up compiles (or loads) every kernel its steps call, with the argument types
they call it with: its first command, first fitness term and first learning step never wait
for the compiler (which a lockstep world counts as a miss, and on a clean machine takes
seconds per kernel)."""

from __future__ import annotations

import subprocess
import sys

import numba.core.registry
import numpy as np
import pytest

from robot_agent.core import controller, fitness, pso, q_agent, qnet, qnet_kernel, qtable, softmax
from robot_agent.core.pso_agent import PsoAgent

MODULES = (controller, fitness, qnet, qnet_kernel, qtable, softmax)


def _compiled() -> dict[str, int]:
    """Every compiled function of the agents' cores: how many signatures it has now."""
    return {f"{m.__name__}.{name}": len(f.signatures) for m in MODULES
            for name, f in vars(m).items() if isinstance(f, numba.core.registry.CPUDispatcher)}


def _drive(agent, steps: int) -> None:
    rng = np.random.default_rng(3)
    for step in range(steps):
        agent.on_scan(step, rng.random(9))


@pytest.mark.parametrize("algorithm", ["qlearn-table", "qlearn-nn"])
def test_a_q_agents_steps_compile_nothing_after_its_warm_up(algorithm: str) -> None:
    params = qtable.QTableParams() if algorithm == "qlearn-table" else qnet.QNetParams()
    agent = q_agent.q_agent(algorithm, params, np.random.default_rng(1), episodes=3,
                            episode_steps=5)  # the factory warms up
    before = _compiled()
    assert any(before.values())
    _drive(agent, 20)  # acts, learns, ends episodes
    assert agent.done
    assert _compiled() == before


def test_a_pso_agents_steps_compile_nothing_after_its_warm_up() -> None:
    agent = PsoAgent(0, 1, pso.PsoParams(particles=2, iterations=1), "cc",
                     np.random.default_rng(1), evaluation_steps=4, final_evaluations=1)
    before = _compiled()
    _drive(agent, 60)
    assert agent.done
    assert _compiled() == before


# In a fresh interpreter: what a run's spec check compiles (nothing) against what building the
# same learners does outside `cold()` (the warm-up: the check can fail).
SPEC_CHECK = """
import argparse, sys
from robot_agent.configure import build_learner
from robot_agent.main import parse_arguments
from swarmlab.spec import add_run_arguments, check, spec_from_args
from tests.agent.test_warm_up import _compiled
parser = argparse.ArgumentParser()
add_run_arguments(parser)
for algorithm in ("pso", "qlearn-table", "qlearn-nn"):
    check(spec_from_args(parser.parse_args(["--algorithm", algorithm, "--robots", "2"])))
print(sum(_compiled().values()), "scipy.linalg" in sys.modules)
if sys.argv[1] == "warm":
    for algorithm in ("pso", "qlearn-table", "qlearn-nn"):
        build_learner(*parse_arguments(["--robot", "0", "--robots", "2", "--algorithm",
                                        algorithm])[:2])
    print(sum(_compiled().values()))
"""


def test_a_runs_spec_check_builds_its_learners_cold() -> None:
    out = subprocess.run([sys.executable, "-c", SPEC_CHECK, "warm"], capture_output=True,
                         text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    checked, built = out.stdout.splitlines()
    assert checked == "0 False"  # no kernel compiled or loaded, numba's BLAS probe not made
    assert int(built) > 0
