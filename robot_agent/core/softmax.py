"""Softmax (Boltzmann) action choice, Eq. 10: p(s, a) = exp(Q(s,a)/T) / sum_a' exp(Q(s,a')/T).

Shared by the tabular and the neural-network Q-learners. Numerically stable at any
temperature: the maximum Q is subtracted first, so the best action has weight exp(0) = 1 and
nothing overflows; a temperature of 0 (or below the smallest positive float) acts greedily,
choosing uniformly among exactly tied maxima.
"""

from __future__ import annotations

import numpy as np

__all__ = ["sample_softmax", "softmax"]

_TINY = float(np.finfo(np.float64).tiny)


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


def _weights(values: np.ndarray, temperature: np.ndarray | float) -> np.ndarray:
    """Unnormalised softmax weights exp((Q - max Q) / T) in (0, 1], a fresh (..., A) array."""
    q = np.asarray(values, dtype=np.float64)
    t_scalar = _scalar(temperature) if q.ndim == 1 else None
    if t_scalar is not None:  # one row, one temperature: no broadcasting needed
        t: np.ndarray | float = float_maximum(t_scalar, _TINY)
        z = q - np.maximum.reduce(q)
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

    Inverse-CDF sampling: exactly one uniform draw per leading index (``rng.random(shape)``),
    so a batch consumes its generator in one call, and an action of probability 0 is never
    chosen. (If rounding puts the draw at the very top of the cumulative sum, which happens
    with probability about 1e-16, the last action is returned.)
    """
    cum = _weights(values, temperature)
    np.cumsum(cum, axis=-1, out=cum)
    if cum.ndim == 1:  # one row: the same draw and count on scalars
        u_scalar = rng.random() * float(cum[-1])
        return np.intp(min(np.count_nonzero(cum <= u_scalar), cum.shape[-1] - 1))
    u = rng.random(cum.shape[:-1])
    u *= cum[..., -1]
    # The first action whose cumulative weight exceeds u = the number of those that do not.
    action = np.count_nonzero(cum <= u[..., None], axis=-1)
    return np.minimum(action, cum.shape[-1] - 1)
