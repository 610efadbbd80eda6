"""The per-robot Q-learning schedule: episodes, rewards of consequences, learning."""

from __future__ import annotations

import numpy as np
import pytest

from robot_agent.core import qnet, qtable
from robot_agent.core.q_agent import QAgent, q_agent
from swarm_common.rng import generator


def _agent(algorithm: str, episodes: int = 3, steps: int = 10) -> QAgent:
    params = qtable.QTableParams() if algorithm == "qlearn-table" else qnet.QNetParams()
    return q_agent(algorithm, params, generator(2, "agent.q"), episodes, steps)


@pytest.mark.parametrize("algorithm", ["qlearn-table", "qlearn-nn"])
def test_episodes_settle_act_and_report(algorithm: str) -> None:
    agent = _agent(algorithm, episodes=3, steps=10)
    outs = [agent.on_scan(k, np.zeros(9)) for k in range(3 * 11 + 1)]
    assert agent.done
    finished = [r for o in outs for r in o.finished]
    assert [r.iteration for r in finished] == [0, 1, 2]
    assert all(r.steps == 10 and r.kind == "episode" for r in finished)
    for e in range(3):
        settle = outs[e * 11]
        assert (settle.left, settle.right, settle.evaluation) == (0.0, 0.0, e + 1)
    # In free space the reward of an action is its speed term: fitness = f_v.
    for r in finished:
        assert r.fitness == pytest.approx(r.f_v) and r.f_i == 0.0


def test_reward_is_the_consequence_of_the_action() -> None:
    agent = _agent("qlearn-table", episodes=1, steps=2)
    agent.on_scan(0, np.zeros(9))  # settle
    a = agent.on_scan(1, np.zeros(9))  # act
    b = agent.on_scan(2, np.full(9, 0.25))  # learn a's reward with i_max 0.25, act again
    end = agent.on_scan(3, np.full(9, 0.5))  # learn b's reward with i_max 0.5
    (result,) = end.finished
    speeds = [abs(a.left + a.right) / 2, abs(b.left + b.right) / 2]
    expected = (speeds[0] * 0.75 + speeds[1] * 0.5) / 2
    assert result.fitness == pytest.approx(expected)
    assert result.f_i == pytest.approx(0.375)


def test_table_learns_from_every_step() -> None:
    agent = _agent("qlearn-table", episodes=2, steps=20)
    for k in range(2 * 21 + 1):
        agent.on_scan(k, np.zeros(9))
    assert agent.table.steps == 2 * 20  # one update per acted step
    assert np.count_nonzero(agent.table.q) > 0


@pytest.mark.parametrize("algorithm", ["qlearn-table", "qlearn-nn"])
def test_kernels_are_ready_before_the_first_step(algorithm: str) -> None:
    # In a fresh interpreter: constructing the agent compiles (or loads) its kernels, so its
    # first control step does not wait for numba; the agent's own generator is untouched.
    import subprocess
    import sys
    from pathlib import Path

    code = (
        "import numpy as np\n"
        "from robot_agent.core import qnet, qnet_kernel, qtable\n"
        "from robot_agent.core.softmax import _sample_rows\n"
        "from robot_agent.core.q_agent import q_agent\n"
        "from swarm_common.rng import generator\n"
        f"algorithm = {algorithm!r}\n"
        "params = qtable.QTableParams() if algorithm == 'qlearn-table' else qnet.QNetParams()\n"
        "agent = q_agent(algorithm, params, generator(2, 'agent.q'), 3, 10)\n"
        "kernels = [_sample_rows]\n"
        "if algorithm == 'qlearn-nn':\n"
        "    kernels += [qnet_kernel.learn, qnet_kernel.q_values]\n"
        "    fresh = qnet.init(generator(2, 'agent.q'), params)\n"
        "    assert np.array_equal(agent.net.hidden_weights, fresh.hidden_weights)\n"
        "assert all(k.signatures for k in kernels), [k.signatures for k in kernels]\n"
        "print('ok')\n"
    )
    root = Path(__file__).resolve().parents[2]
    out = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True,
                         text=True, timeout=300)
    assert out.returncode == 0 and "ok" in out.stdout, out.stderr
