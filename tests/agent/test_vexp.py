"""The learners' compiled exp and sigmoid: their accuracy over the whole range, their limits."""

from __future__ import annotations

import math

import numba
import numpy as np

from robot_agent.core.vexp import exp, sigmoid


@numba.njit  # not cached: it calls another file's kernels
def _sigmoids(z: np.ndarray, out: np.ndarray) -> None:
    for i in range(z.shape[0]):
        out[i] = sigmoid(z[i])


@numba.njit
def _exps(x: np.ndarray, out: np.ndarray) -> None:
    for i in range(x.shape[0]):
        out[i] = exp(x[i])


def _ulp(got: np.ndarray, exact: np.ndarray) -> float:
    """Largest error in units of the last place of the exact values (float64)."""
    spacing = np.spacing(exact.astype(np.float64))
    return float((np.abs(got.astype(np.longdouble) - exact) / spacing).max())


def test_sigmoid_is_within_three_ulp_and_saturates() -> None:
    rng = np.random.default_rng(0)
    z = np.concatenate([np.linspace(-40, 40, 400_001), rng.normal(0, 5, 100_000),
                        np.linspace(-700, 700, 10_001), [0.0, -0.0, 1e-300, -1e-300]])
    got = np.empty_like(z)
    _sigmoids(z, got)
    exact = 1 / (1 + np.exp(-z.astype(np.longdouble)))  # 64-bit mantissa
    assert _ulp(got, exact) < 3.0
    far = np.array([709.0, 1e4, np.inf, -709.0, -1e4, -np.inf])
    out = np.empty_like(far)
    _sigmoids(far, out)
    assert np.all(out[:3] == 1.0) and np.all((out[3:] >= 0.0) & (out[3:] < 1e-300))


def test_exp_is_within_two_ulp_over_its_range() -> None:
    rng = np.random.default_rng(1)
    # the softmax's arguments are (Q - max Q) / T <= 0; the rest of the range is covered too
    x = np.concatenate([np.linspace(-708, 708, 1_000_001), -rng.exponential(2.0, 200_000),
                        rng.uniform(-1e-3, 1e-3, 10_000), [-1e-300, 1e-300, 1e-20, -1e-20]])
    got = np.empty_like(x)
    _exps(x, got)
    exact = np.exp(x.astype(np.longdouble))
    assert _ulp(got, exact) < 2.0
    # and next to the C library's exp (the one it replaces): at most an ulp or two apart
    library = np.array([math.exp(v) for v in x[::50]])
    assert float((np.abs(got[::50] - library) / np.spacing(library)).max()) <= 2.0


def test_exp_limits() -> None:
    x = np.array([0.0, -0.0, -708.0, -708.5, -745.0, -1e4, -np.inf, 708.5, 1e4, np.inf, np.nan])
    out = np.empty_like(x)
    _exps(x, out)
    assert out[0] == 1.0 and out[1] == 1.0
    assert 0.0 < out[2] == out[2] and math.isclose(out[2], math.exp(-708.0), rel_tol=1e-15)
    np.testing.assert_array_equal(out[3:7], 0.0)  # below -708: 0, as the softmax wants
    assert np.all(np.isposinf(out[7:10])) and math.isnan(out[10])
