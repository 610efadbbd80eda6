"""Softmax (Boltzmann) action choice, Eq. 10: p(s, a) = exp(Q(s,a)/T) / sum_a' exp(Q(s,a')/T).

Shared by the tabular and the neural-network Q-learners. Numerically stable at any
temperature: the maximum Q is subtracted first, so the best action has weight exp(0) = 1 and
nothing overflows; a temperature of 0 (or below the smallest positive float) acts greedily,
choosing uniformly among exactly tied maxima.
"""

from __future__ import annotations

import bisect

import numpy as np

__all__ = ["sample_softmax", "softmax"]

_TINY = float(np.finfo(np.float64).tiny)
_ACTION_SCALARS = tuple(np.intp(k) for k in range(256))  # sample_softmax's 0-d results


def _scalar(x: np.ndarray | float) -> float | None:
    """``x`` as a float if it is a Python float or int (or np.float64) or a 0-d array, else None."""
    if isinstance(x, (float, int)) or (isinstance(x, np.ndarray) and x.ndim == 0):
        return float(x)
    return None


def float_maximum(a: float, b: float) -> float:
    """``np.maximum(a, b)`` of two floats, bit for bit, without a ufunc call when they differ.

    Ties (e.g. -0.0 and 0.0, whose result depends on NumPy's loop) and NaN go to NumPy.
    """
    if a > b:
        return a
    if a < b:
        return b
    return float(np.maximum(a, b))


def float_max(a: np.ndarray) -> float:
    """``float(a.max())`` of a short 1-d float64 array, bit for bit, via Python's max.

    Without NaN the maximum value is unique, and so are its bits unless it is a zero (-0.0
    and 0.0 tie, and which one NumPy returns depends on its loop): NaN and zero maxima are
    left to NumPy.
    """
    values = a.tolist()
    m = max(values)
    total = sum(values)  # NaN if any value is NaN
    if m != 0.0 and total == total:
        return m  # type: ignore[no-any-return]
    return float(np.maximum.reduce(a))


def _weights(values: np.ndarray, temperature: np.ndarray | float) -> np.ndarray:
    """Unnormalised softmax weights exp((Q - max Q) / T) in (0, 1], a fresh (..., A) array."""
    q = np.asarray(values, dtype=np.float64)
    t_scalar = _scalar(temperature) if q.ndim == 1 else None
    if t_scalar is not None:  # one row, one temperature: no broadcasting needed
        t: np.ndarray | float = float_maximum(t_scalar, _TINY)
        z = q - float_max(q)
    else:
        t = np.maximum(np.asarray(temperature, dtype=np.float64), _TINY)[..., None]
        z = q - q.max(axis=-1, keepdims=True)
    _scaled_exp(z, t)
    return z


@np.errstate(over="ignore", under="ignore")  # cheaper per call than a `with` block
def _scaled_exp(z: np.ndarray, t: np.ndarray | float) -> None:
    """z <- exp(z / t) in place. A tiny T sends (Q - max)/T to -inf: exp gives 0, which is the
    intended limit."""
    np.divide(z, t, out=z)
    np.exp(z, out=z)


def softmax(values: np.ndarray, temperature: np.ndarray | float) -> np.ndarray:
    """Action probabilities (..., A) for values (..., A) and temperature (...) (or a scalar)."""
    w = _weights(values, temperature)
    w /= w.sum(axis=-1, keepdims=True)
    return w


def sample_softmax(
    rng: np.random.Generator, values: np.ndarray, temperature: np.ndarray | float
) -> np.ndarray:
    """One action index (...) per leading index, drawn with the softmax probabilities.

    Inverse-CDF sampling: exactly one uniform draw per leading index (``rng.random(shape)``;
    for one row ``rng.random()``, the same draw), so a batch consumes its generator in one
    call, and an action of probability 0 is never chosen. (If rounding puts the draw at the
    very top of the cumulative sum, which happens with probability about 1e-16, the last
    action is returned.)
    """
    cum = _weights(values, temperature)
    np.add.accumulate(cum, axis=-1, out=cum)  # np.cumsum
    if cum.ndim == 1:  # one row: the same draw (a float) and the same count
        cum_list = cum.tolist()
        u_scalar = rng.random() * cum_list[-1]
        if u_scalar == u_scalar:  # no NaN: cum is non-decreasing, so a bisection counts
            count = bisect.bisect_right(cum_list, u_scalar)
        else:
            count = int(np.count_nonzero(cum <= u_scalar))
        action_index = min(count, len(cum_list) - 1)
        if action_index < len(_ACTION_SCALARS):
            return _ACTION_SCALARS[action_index]  # type: ignore[return-value]  # np.intp
        return np.intp(action_index)  # type: ignore[return-value]  # a 0-d result, as before
    u = rng.random(cum.shape[:-1])
    u *= cum[..., -1]
    # The first action whose cumulative weight exceeds u = the number of those that do not.
    action = np.count_nonzero(cum <= u[..., None], axis=-1)
    return np.minimum(action, cum.shape[-1] - 1)
