"""The Q-learners' options for the readings the paper leaves open (`./swarm repro ablation`):
raw network outputs, per-episode schedules, initial values. Defaults are today's learners."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from robot_agent.core import qnet, qtable
from robot_agent.core.qnet import QNetParams
from robot_agent.core.qtable import QTableParams
from swarm_common.config import ConfigError

PARAMS = ("hidden_weights", "hidden_bias", "output_weights", "output_bias")


def _net(seed: int = 0, **kw: object) -> tuple[qnet.QNetState, QNetParams]:
    params = QNetParams(**kw)  # type: ignore[arg-type]
    return qnet.init(np.random.default_rng(seed), params), params


# ----------------------------------------------------------------------------- network

def test_raw_outputs_are_the_q_values() -> None:
    st, params = _net(outputs="raw")
    x = np.random.default_rng(1).random(9)
    np.testing.assert_array_equal(qnet.q_values(st, params, x), qnet.forward(st, x)[1])
    assert params.divisor == 1.0 and QNetParams().divisor == 0.5


def test_raw_target_is_unscaled_and_clipped() -> None:
    st, params = _net(seed=2, outputs="raw")
    x, x2 = np.full(9, 0.2), np.zeros(9)
    st.alpha[...] = 0.7
    y, y2 = qnet.forward(st, x)[1], qnet.forward(st, x2)[1]
    assert qnet.q_target(st, params, x, 5, 0.1, x2) == pytest.approx(
        0.3 * y[5] + 0.7 * (0.1 + 0.5 * y2.max()))
    # r + gamma max y' > 1 (a target a sigmoid cannot reach) is clipped to 1
    assert 0.3 * y[5] + 0.7 * (1.0 + 0.5 * y2.max()) > 1.0
    assert qnet.q_target(st, params, x, 5, 1.0, x2) == 1.0


def test_raw_update_is_gradient_steps_to_the_raw_target() -> None:
    st, params = _net(seed=4, outputs="raw")
    x, x2 = np.random.default_rng(5).random((2, 9))
    for reward in (0.2, 1.0):
        target = qnet.q_target(st, params, x, 2, reward, x2)
        ref = copy.deepcopy(st)
        for _ in range(params.backprop_repeats):
            g = qnet.gradients(ref, x, 2, target)
            for name in PARAMS:
                getattr(ref, name).__isub__(params.learning_rate * getattr(g, name))
        qnet.update(st, params, x, 2, reward, x2)
        for name in PARAMS:
            np.testing.assert_allclose(getattr(st, name), getattr(ref, name), rtol=1e-13)
    # the scaled learner moves elsewhere from the same start
    a, pa = _net(seed=4)
    b, pb = _net(seed=4, outputs="raw")
    qnet.update(a, pa, x, 2, 0.2, x2)
    qnet.update(b, pb, x, 2, 0.2, x2)
    assert not np.array_equal(a.output_bias, b.output_bias)


def test_network_episode_schedule_decays_once_per_episode() -> None:
    st, params = _net(schedule="episode", learning_episodes=3)
    x = np.random.default_rng(6).random((2, 9))
    for _ in range(10):
        qnet.update(st, params, x[0], 1, 0.5, x[1])
    assert st.alpha == 1.0 and st.temperature == 20.0 and st.steps == 10
    qnet.end_episode(st, params)
    assert st.alpha == 1.0 / 1.000001 and st.temperature == 20.0 / 1.000007
    qnet.end_episode(st, params)
    qnet.end_episode(st, params)
    assert st.alpha == 0.0 and st.episodes == 3
    step, sp = _net(learning_episodes=3)  # the default decays per step, never at episode end
    qnet.end_episode(step, sp)
    assert step.alpha == 1.0 and step.temperature == 20.0


def test_network_initial_weights() -> None:
    base, _ = _net(seed=3)
    optimistic, params = _net(seed=3, output_bias0=3.0)
    for name in PARAMS[:3]:
        np.testing.assert_array_equal(getattr(optimistic, name), getattr(base, name))
    np.testing.assert_array_equal(optimistic.output_bias, base.output_bias + 3.0)
    assert (qnet.q_values(optimistic, params, np.zeros(9)) > 1.5).all()  # Q ~ 1.9 of at most 2
    zero, zp = _net(seed=3, init_scale=0.0)
    assert all(not getattr(zero, name).any() for name in PARAMS)
    np.testing.assert_array_equal(qnet.q_values(zero, zp, np.zeros(9)), 1.0)  # y = 0.5


def test_network_options_are_checked() -> None:
    with pytest.raises(ConfigError, match="outputs"):
        QNetParams(outputs="linear")
    with pytest.raises(ConfigError, match="schedule"):
        QNetParams(schedule="state")


# ----------------------------------------------------------------------------- table

def test_table_initial_values() -> None:
    st = qtable.init(QTableParams(q_init=2.0), (3,))
    assert (st.q == 2.0).all()
    rng = np.random.default_rng(1)
    before = copy.deepcopy(rng.bit_generator.state)
    qtable.init(QTableParams(), (3,), rng)  # no noise: nothing drawn
    assert rng.bit_generator.state == before
    noisy = qtable.init(QTableParams(q_init=1.0, q_init_noise=0.01), (3,), rng)
    assert noisy.q.shape == (3, 512, 25) and np.abs(noisy.q - 1.0).max() <= 0.01
    assert np.unique(noisy.q).size > 1000
    with pytest.raises(ValueError, match="generator"):
        qtable.init(QTableParams(q_init_noise=0.01))


def test_table_episode_schedule_decays_once_per_episode() -> None:
    params = QTableParams(schedule="episode")
    single = qtable.init(params)
    batch = qtable.init(params, (2,))
    for _ in range(5):
        qtable.update(single, params, 3, 4, 0.5, 7)
        qtable.update(batch, params, np.array([3, 3]), np.array([4, 4]), np.array([0.5, 0.5]),
                      np.array([7, 7]))
    np.testing.assert_array_equal(batch.q[0], single.q)
    assert single.alpha == 1.0 and single.temperature == 20.0 and single.steps == 5
    qtable.end_episode(single, params)
    qtable.end_episode(batch, params)
    assert single.alpha == 1.0 / 1.0001 and single.temperature == 20.0 / 1.0008
    np.testing.assert_array_equal(batch.alpha, single.alpha)
    step = qtable.init(QTableParams())
    qtable.end_episode(step, QTableParams())  # per step (default): nothing at episode end
    assert step.alpha == 1.0 and step.temperature == 20.0


def test_table_options_are_checked() -> None:
    with pytest.raises(ConfigError, match="schedule"):
        QTableParams(schedule="visit")
    with pytest.raises(ConfigError, match="q_init_noise"):
        QTableParams(q_init_noise=-1.0)
