"""Neural-network Q-learning: gradients, the target, the schedules, the learning switch."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from robot_agent.core import qnet
from robot_agent.core.qnet import QNetParams

PARAMS = ("hidden_weights", "hidden_bias", "output_weights", "output_bias")


def _net(batch=(), seed=0, **kw):
    params = QNetParams(**kw)
    return qnet.init(np.random.default_rng(seed), params, batch), params


def test_shapes_and_scaling() -> None:
    st, params = _net((4, 3))
    assert st.hidden_weights.shape == (4, 3, 18, 9) and st.output_weights.shape == (4, 3, 9, 18)
    x = np.random.default_rng(1).random((4, 3, 9))
    hidden, y = qnet.forward(st, x)
    assert hidden.shape == (4, 3, 18) and y.shape == (4, 3, 9)
    assert ((y > 0) & (y < 1)).all()
    np.testing.assert_allclose(qnet.q_values(st, params, x), y / (1 - params.gamma))
    np.testing.assert_array_equal(qnet.action_wheels(np.array([0, 4, 5, 8])),
                                  [[-1, -1], [0, 0], [0, 1], [1, 1]])


def test_gradients_match_finite_differences() -> None:
    st, _ = _net((3,), seed=2, init_scale=1.5)
    rng = np.random.default_rng(3)
    x = rng.random((3, 9))
    a = np.array([0, 4, 8])
    target = rng.random(3)
    grad = qnet.gradients(st, x, a, target)
    eps = 1e-6
    for name in PARAMS:
        arr = getattr(st, name)
        numeric = np.zeros_like(arr)
        for idx in np.ndindex(arr.shape[1:]):  # the same element in every run at once
            keep = arr[(slice(None), *idx)].copy()
            arr[(slice(None), *idx)] = keep + eps
            up = qnet.loss(st, x, a, target)
            arr[(slice(None), *idx)] = keep - eps
            down = qnet.loss(st, x, a, target)
            arr[(slice(None), *idx)] = keep
            numeric[(slice(None), *idx)] = (up - down) / (2 * eps)
        np.testing.assert_allclose(getattr(grad, name), numeric, atol=1e-9, err_msg=name)
        assert np.abs(numeric).max() > 1e-4, name  # the check is not vacuous


def test_target_by_hand() -> None:
    st, params = _net()
    x, x2 = np.full(9, 0.2), np.zeros(9)
    st.alpha[...] = 0.7
    y = qnet.forward(st, x)[1]
    y2 = qnet.forward(st, x2)[1]
    expected = 0.3 * y[5] + 0.7 * (0.5 * 0.8 + 0.5 * y2.max())
    assert qnet.q_target(st, params, x, 5, 0.8, x2) == pytest.approx(expected)
    # in Q units this is Eq. 9: (1 - a) Q + a (r + g max Q')
    q, q2 = y / 0.5, y2 / 0.5
    assert qnet.q_target(st, params, x, 5, 0.8, x2) / 0.5 == pytest.approx(
        0.3 * q[5] + 0.7 * (0.8 + 0.5 * q2.max()))


def test_update_moves_the_chosen_output_only() -> None:
    st, params = _net(seed=4)
    x, x2 = np.random.default_rng(5).random((2, 9))
    before = copy.deepcopy(st)
    y0 = qnet.forward(st, x)[1]
    target = qnet.q_target(st, params, x, 2, 1.0, x2)
    # four repeated steps on the same input and target, by hand
    ref = copy.deepcopy(st)
    errors = []
    for _ in range(4):
        g = qnet.gradients(ref, x, 2, target)
        for name in PARAMS:
            getattr(ref, name).__isub__(params.learning_rate * getattr(g, name))
        errors.append(abs(qnet.forward(ref, x)[1][2] - target))
    qnet.update(st, params, x, 2, 1.0, x2)
    for name in PARAMS:
        np.testing.assert_allclose(getattr(st, name), getattr(ref, name), rtol=1e-13)
    assert errors == sorted(errors, reverse=True) and errors[-1] < abs(y0[2] - target)
    others = np.arange(9) != 2
    # the other actions' own output weights and biases are untouched ...
    np.testing.assert_array_equal(st.output_weights[others], before.output_weights[others])
    np.testing.assert_array_equal(st.output_bias[others], before.output_bias[others])
    # ... so their values move only through the shared hidden layer, much less
    y1 = qnet.forward(st, x)[1]
    assert np.abs(y1 - y0)[others].max() < 0.2 * abs(y1[2] - y0[2])


def test_schedules_and_learning_switch() -> None:
    st, params = _net(learning_episodes=2)
    rng = np.random.default_rng(6)
    x = rng.random((3, 9))
    for _ in range(10):
        qnet.update(st, params, x[0], 1, 0.5, x[1])
    assert st.alpha == pytest.approx(1.000001**-10, rel=1e-12)
    assert st.temperature == pytest.approx(20 * 1.000007**-10, rel=1e-12)
    qnet.end_episode(st, params)
    assert st.alpha > 0 and st.episodes == 1
    qnet.end_episode(st, params)
    assert st.alpha == 0 and st.episodes == 2
    frozen = copy.deepcopy(st)
    for _ in range(5):
        qnet.update(st, params, x[0], 1, 1.0, x[2])
    for name in PARAMS:
        np.testing.assert_array_equal(getattr(st, name), getattr(frozen, name))
    assert st.alpha == 0 and st.temperature < frozen.temperature and st.steps == 15


def test_learning_switch_is_per_run_in_a_batch() -> None:
    st, params = _net((2,), learning_episodes=1)
    x = np.random.default_rng(7).random((2, 9))
    qnet.end_episode(st, params, mask=np.array([True, False]))
    before = copy.deepcopy(st)
    qnet.update(st, params, x, np.array([3, 3]), np.array([1.0, 1.0]), x)
    np.testing.assert_array_equal(st.hidden_weights[0], before.hidden_weights[0])
    assert (st.hidden_weights[1] != before.hidden_weights[1]).any()


def test_batched_equals_unbatched() -> None:
    batch, params = _net((3,), seed=8)
    singles = [copy.deepcopy(qnet.QNetState(*(np.array(getattr(batch, f)[b]) for f in
                                               qnet.QNetState.__dataclass_fields__)))
               for b in range(3)]
    rng = np.random.default_rng(9)
    for _ in range(20):
        x, x2 = rng.random((2, 3, 9))
        a = rng.integers(0, 9, 3)
        r = rng.random(3)
        qnet.update(batch, params, x, a, r, x2)
        for b, s in enumerate(singles):
            qnet.update(s, params, x[b], a[b], r[b], x2[b])
    for b, s in enumerate(singles):
        for name in PARAMS:
            np.testing.assert_allclose(getattr(batch, name)[b], getattr(s, name), rtol=1e-12)


def test_learns_a_two_context_bandit() -> None:
    """Free space: forward (action 8) pays 1; a wall ahead: reverse (action 0) pays 1; every
    other action 0.2; the next context is random. Q* is 2 for the best action, 1.2 otherwise."""
    st, params = _net((10,), seed=10)
    rng = np.random.default_rng(11)
    contexts = np.zeros((2, 9))
    contexts[1, [3, 4]] = 0.9
    best = np.array([8, 0])
    c = rng.integers(0, 2, 10)
    for _ in range(4000):
        a = qnet.act(rng, st, params, contexts[c])
        c_next = rng.integers(0, 2, 10)
        qnet.update(st, params, contexts[c], a, np.where(a == best[c], 1.0, 0.2),
                    contexts[c_next])
        c = c_next
    q = qnet.q_values(st, params, np.broadcast_to(contexts[:, None], (2, 10, 9)))
    np.testing.assert_array_equal(q.argmax(-1), np.broadcast_to(best[:, None], (2, 10)))
