"""Softmax action choice (Eq. 10): probabilities, stability, sampling frequencies."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from robot_agent.core.softmax import sample_softmax, softmax


def test_probabilities_match_eq_10() -> None:
    q = np.array([0.1, 0.5, -0.3, 0.5])
    t = 0.7
    e = np.exp(q / t)
    np.testing.assert_allclose(softmax(q, t), e / e.sum())


def test_stable_for_large_values_and_tiny_temperatures() -> None:
    q = np.array([[1000.0, 999.0, -1000.0], [0.0, 0.0, 1.0]])
    p = softmax(q, np.array([0.05, 1e-320]))
    assert np.isfinite(p).all()
    np.testing.assert_allclose(p[0], [1 / (1 + np.exp(-20)), np.exp(-20) / (1 + np.exp(-20)), 0])
    np.testing.assert_array_equal(p[1], [0, 0, 1])
    # T = 0 is greedy, uniform among exact ties
    np.testing.assert_array_equal(softmax(np.array([2.0, 1.0, 2.0]), 0.0), [0.5, 0, 0.5])


def test_sampling_frequencies_chi_square() -> None:
    q = np.array([0.2, 1.0, 0.0, 0.6, 0.9])
    t = 0.3
    n = 40_000
    actions = sample_softmax(np.random.default_rng(4), np.broadcast_to(q, (n, 5)), t)
    counts = np.bincount(actions, minlength=5)
    assert stats.chisquare(counts, n * softmax(q, t)).pvalue > 1e-3


def test_one_uniform_per_run_and_never_a_zero_probability_action() -> None:
    q = np.array([[0.0, -np.inf, 1.0], [5.0, 5.0, -np.inf]])
    rng = np.random.default_rng(8)
    a = sample_softmax(rng, np.broadcast_to(q, (3000, 2, 3)), np.array([1.0, 1.0]))
    assert a.shape == (3000, 2)
    assert not (a[:, 0] == 1).any() and not (a[:, 1] == 2).any()
    # consumption: exactly rng.random(batch shape)
    u = np.random.default_rng(8).random((3000, 2))
    assert rng.random() == np.random.default_rng(8).random(6001)[-1]
    cum0 = np.cumsum(np.exp(q[0] - 1.0))
    np.testing.assert_array_equal(a[:, 0], np.searchsorted(cum0, u[:, 0] * cum0[-1], "right"))


@pytest.mark.parametrize("t", [20.0, 1.0, 0.05])
def test_unbatched_scalar(t) -> None:
    a = sample_softmax(np.random.default_rng(0), np.array([0.0, 1.0]), np.float64(t))
    assert a.shape == () and a in (0, 1)
