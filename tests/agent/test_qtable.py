"""Tabular Q-learning: state encoding, actions, Eq. 9, the schedules, a tiny MDP."""

from __future__ import annotations

import numpy as np
import pytest

from robot_agent.core import qtable
from robot_agent.core.qtable import QTableParams
from swarm_common.config import ConfigError, from_mapping


def test_state_encoding_bit_k_is_sensor_k() -> None:
    p = np.zeros((5, 9))
    p[1, 0] = 0.5  # threshold counts as obstacle
    p[2, 8] = 0.9
    p[3, [1, 3]] = [0.7, 1.0]
    p[3, 4] = 0.4999
    p[4] = 0.6
    np.testing.assert_array_equal(qtable.encode_state(p), [0, 1, 256, 2 + 8, 511])
    assert qtable.encode_state(p[2]) == 256
    assert qtable.encode_state(p.reshape(5, 1, 9)).shape == (5, 1)


def test_action_wheels() -> None:
    np.testing.assert_array_equal(qtable.action_wheels(0), [-1, -1])
    np.testing.assert_array_equal(qtable.action_wheels(24), [1, 1])
    np.testing.assert_array_equal(qtable.action_wheels(np.array([7, 14])), [[-0.5, 0], [0, 1]])
    assert {tuple(qtable.action_wheels(a)) for a in range(25)} == {
        (x, y) for x in (-1, -0.5, 0, 0.5, 1) for y in (-1, -0.5, 0, 0.5, 1)
    }
    with pytest.raises(ValueError):
        qtable.action_wheels(25)


def test_update_by_hand() -> None:
    params = QTableParams()
    st = qtable.init(params)
    st.q[3, 7] = 0.4
    st.q[5, :] = np.linspace(0, 0.8, 25)  # max Q(s') = 0.8
    st.alpha[...] = 0.6
    before = st.q.copy()
    qtable.update(st, params, 3, 7, 0.5, 5)
    # (1 - 0.6) 0.4 + 0.6 (0.5 + 0.5 * 0.8) = 0.16 + 0.54
    assert st.q[3, 7] == pytest.approx(0.70)
    before[3, 7] = st.q[3, 7]
    np.testing.assert_array_equal(st.q, before)  # nothing else moved
    assert st.alpha == pytest.approx(0.6 / 1.0001)
    assert st.temperature == pytest.approx(20 / 1.0008)
    assert st.steps == 1


def test_self_transition_bootstraps_from_the_old_value() -> None:
    params = QTableParams()
    st = qtable.init(params)
    st.q[2, 1] = 1.0  # it is also the max of s' = s
    qtable.update(st, params, 2, 1, 0.0, 2)
    assert st.q[2, 1] == pytest.approx(0.5)  # alpha 1: r + g * 1.0


def test_schedules_and_floors() -> None:
    params = QTableParams()
    st = qtable.init(params, (2,))
    s = np.zeros(2, dtype=int)
    for n in range(1, 13_001):
        qtable.update(st, params, s, s, np.zeros(2), s)
        if n == 1000:
            np.testing.assert_allclose(st.alpha, 1.0001**-1000, rtol=1e-12)
            np.testing.assert_allclose(st.temperature, 20 * 1.0008**-1000, rtol=1e-12)
        if n == 7000:  # T floor after ln(400) / ln(1.0008) = 7492 steps, alpha's after 12040
            assert (st.temperature > 0.05).all()
    np.testing.assert_array_equal(st.alpha, 0.3)
    np.testing.assert_array_equal(st.temperature, 0.05)
    np.testing.assert_array_equal(st.steps, 13_000)


def test_batched_equals_unbatched() -> None:
    params = QTableParams()
    rng = np.random.default_rng(0)
    batch = qtable.init(params, (3, 2))
    singles = [[qtable.init(params) for _ in range(2)] for _ in range(3)]
    for _ in range(200):
        s, s2 = rng.integers(0, 512, (2, 3, 2))
        a = rng.integers(0, 25, (3, 2))
        r = rng.random((3, 2))
        qtable.update(batch, params, s, a, r, s2)
        for i in range(3):
            for j in range(2):
                qtable.update(singles[i][j], params, s[i, j], a[i, j], r[i, j], s2[i, j])
    for i in range(3):
        for j in range(2):
            np.testing.assert_array_equal(batch.q[i, j], singles[i][j].q)
            assert batch.temperature[i, j] == singles[i][j].temperature
    probe = rng.integers(0, 512, (3, 2))
    a = qtable.act(np.random.default_rng(1), batch, probe)
    assert a.shape == (3, 2) and ((a >= 0) & (a < 25)).all()


def test_learns_a_tiny_mdp() -> None:
    """Table state 0: action 24 pays 1 and leads to state 3, anything else pays 0 and stays.
    State 3: action 0 pays 0.5 and leads back to 0, anything else pays 0 and stays.
    Q*(0, 24) = 5/3, Q*(3, 0) = 4/3, Q*(0, other) = 5/6, Q*(3, other) = 2/3."""
    params = QTableParams()
    runs = 8
    st = qtable.init(params, (runs,))
    rng = np.random.default_rng(3)
    s = np.zeros(runs, dtype=int)
    rewards = []
    for _ in range(12_000):
        a = qtable.act(rng, st, s)
        good = np.where(s == 0, a == 24, a == 0)
        r = np.where(good, np.where(s == 0, 1.0, 0.5), 0.0)
        s_next = np.where(good, 3 - s, s)
        qtable.update(st, params, s, a, r, s_next)
        rewards.append(r)
        s = s_next
    np.testing.assert_allclose(st.q[:, 0, 24], 5 / 3, atol=1e-3)
    np.testing.assert_allclose(st.q[:, 3, 0], 4 / 3, atol=1e-3)
    np.testing.assert_array_equal(st.q[:, [0, 3]].argmax(-1), [[24, 0]] * runs)
    assert np.mean(rewards[-1000:]) > 0.74  # the optimal loop pays 0.75 per step


def test_params_are_checked() -> None:
    with pytest.raises(ConfigError, match="alpha_min"):
        QTableParams(alpha_min=2.0)
    with pytest.raises(ConfigError, match="levels"):
        from_mapping(QTableParams, {"levels": [0.0, -1.0]})
    assert from_mapping(QTableParams, {"gamma": 0.9}).gamma == 0.9


def test_per_state_schedules_decay_only_the_state_learnt_in() -> None:
    params = qtable.QTableParams(schedule="state")
    st = qtable.init(params, (2,))
    assert st.alpha.shape == st.temperature.shape == (2, qtable.STATES)
    qtable.update(st, params, np.array([3, 5]), np.array([1, 2]), np.array([1.0, 0.5]),
                  np.array([4, 4]))
    assert st.q[0, 3, 1] == 1.0 and st.q[1, 5, 2] == 0.5  # alpha0 = 1 of those states
    assert st.alpha[0, 3] == pytest.approx(1 / 1.0001) and st.alpha[1, 5] == st.alpha[0, 3]
    assert st.temperature[0, 3] == pytest.approx(20 / 1.0008)
    untouched = np.ones((2, qtable.STATES), dtype=bool)
    untouched[0, 3] = untouched[1, 5] = False
    assert (st.alpha[untouched] == 1.0).all() and (st.temperature[untouched] == 20.0).all()
    assert list(st.steps) == [1, 1]
    with pytest.raises(ValueError, match="schedule"):
        qtable.QTableParams(schedule="visit")


def test_per_state_temperature_drives_the_choice_in_that_state() -> None:
    params = qtable.QTableParams(schedule="state")
    st = qtable.init(params)
    st.q[3, 7] = st.q[4, 7] = 1.0
    st.temperature[3], st.temperature[4] = 1e-9, 1e9  # greedy in state 3, uniform in 4
    rng = np.random.default_rng(0)
    assert {int(qtable.act(rng, st, 3)) for _ in range(50)} == {7}
    assert len({int(qtable.act(rng, st, 4)) for _ in range(50)}) > 10
