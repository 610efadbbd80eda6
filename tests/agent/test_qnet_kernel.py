"""The network learner's compiled arithmetic: the lanes layout, chunk edges."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from robot_agent.core import qnet, qnet_kernel
from robot_agent.core.qnet_kernel import LANES, pack, unpack


def test_pack_and_unpack_are_inverse() -> None:
    rng = np.random.default_rng(1)
    for learners in (1, LANES - 1, LANES, LANES + 3):
        for shape in ((learners,), (learners, 7), (learners, 18, 9), (learners, 9, 18)):
            a = rng.random(shape)
            packed = pack(a, learners)
            assert packed.shape[0] == qnet_kernel.chunks(learners)
            assert packed.shape[-1] == LANES and packed.flags.c_contiguous
            np.testing.assert_array_equal(unpack(packed, learners), a)
    w = rng.random((3, 18, 9))  # (L, H, 9) -> (C, 9, H, LANES): lane l of chunk 0 is learner l
    np.testing.assert_array_equal(pack(w, 3)[0, 4, 7, 2], w[2, 7, 4])


FIELDS = ("hidden_weights", "hidden_bias", "output_weights", "output_bias")


class _Uniforms:
    """A stand-in generator: `random` returns the given uniforms (softmax draws one per run)."""

    def __init__(self, u: np.ndarray) -> None:
        self.u = u

    def random(self, shape: tuple[int, ...]) -> np.ndarray:
        return self.u.reshape(shape)


def _same_bits(got: np.ndarray, expected: np.ndarray) -> None:
    assert got.shape == expected.shape and got.dtype == expected.dtype
    np.testing.assert_array_equal(got.view(np.uint64), expected.view(np.uint64))


@pytest.mark.parametrize(("n", "hidden"), [(1, 18), (3, 18), (33, 18), (64, 18), (33, 5)])
def test_learner_by_learner_and_lanes_agree_bit_for_bit(n: int, hidden: int) -> None:
    # qnet.act / qnet.update on a batch (learner by learner, flat layout), the lanes kernels on
    # a packed copy (the batched runner's layout, chunk edges included), and every learner
    # alone (one robot's state, no batch dimension): the same values, actions and weights,
    # bit for bit, step after step; learners with alpha 0 (from the start, or from step 4
    # on, as after the learning episodes) do not change.
    params = qnet.QNetParams(hidden=hidden)
    g, actions, chunks = params.gamma, params.actions, qnet_kernel.chunks(n)
    rng = np.random.default_rng(n + hidden)
    batch = qnet.init(rng, params, (n,))
    batch.alpha[1::3] = 0.0
    alone = [qnet.QNetState(*(np.array(getattr(batch, f)[i]) for f in
                              qnet.QNetState.__dataclass_fields__)) for i in range(n)]
    before = copy.deepcopy(batch)
    w1, b1, w2, b2 = lanes = tuple(pack(getattr(batch, f), n) for f in FIELDS)
    z, h = np.empty((2, chunks, hidden, LANES))
    y, q_lanes = np.empty((2, chunks, actions, LANES))
    drawn = np.empty((chunks, LANES), dtype=np.int64)
    for step in range(8):
        if step == 4:
            batch.alpha[::4] = 0.0
            for s in alone[::4]:
                s.alpha[()] = 0.0
        x, x_next = rng.random((2, n, 9)) * (rng.random((2, n, 9)) < 0.7)  # some exact zeros
        a = rng.integers(0, actions, n)
        r, u = rng.random((2, n))
        # The values and the softmax action.
        q = np.empty((n, actions))
        qnet_kernel.q_values(batch.hidden_weights, batch.hidden_bias, batch.output_weights,
                             batch.output_bias, x, 1.0 - g, q)
        qnet_kernel.q_values_lanes(w1, b1, w2, b2, pack(x, n), 1.0 - g, q_lanes)
        _same_bits(unpack(q_lanes, n), q)
        np.testing.assert_allclose(q, qnet.q_values(batch, params, x), rtol=1e-12)  # NumPy
        qnet_kernel.forward(w1, b1, w2, b2, pack(x, n), z, h, y)  # what the batched runner samples
        _same_bits(unpack(y, n) / (1.0 - g), q)
        chosen = qnet.act(_Uniforms(u), batch, params, x)  # type: ignore[arg-type]
        qnet_kernel.sample(y, 1.0 - g, pack(batch.temperature, n, 1.0), pack(u, n), drawn)
        np.testing.assert_array_equal(unpack(drawn, n), chosen)
        for i, s in enumerate(alone):
            assert qnet.act(_Uniforms(u[i]), s, params, x[i]) == chosen[i]  # type: ignore[arg-type]
        # The learning step.
        alpha = pack(batch.alpha, n)
        qnet.update(batch, params, x, a, r, x_next)
        qnet_kernel.learn_lanes(w1, b1, w2, b2, alpha, pack(x, n), pack(a, n), pack(r, n),
                                pack(x_next, n), g, params.learning_rate,
                                params.backprop_repeats)
        for i, s in enumerate(alone):
            qnet.update(s, params, x[i], a[i], r[i], x_next[i])
        for f, packed in zip(FIELDS, lanes, strict=True):
            got = getattr(batch, f)
            _same_bits(unpack(packed, n), got)
            _same_bits(np.stack([getattr(s, f) for s in alone]), got)
    for f in FIELDS:
        got, old = getattr(batch, f), getattr(before, f)
        np.testing.assert_array_equal(got[1::3], old[1::3])  # alpha 0 throughout
        assert not any(np.array_equal(got[i], old[i]) for i in range(n) if i % 3 != 1)
