"""Softmax (Boltzmann) action choice, Eq. 10: p(s, a) = exp(Q(s,a)/T) / sum_a' exp(Q(s,a')/T).

Shared by the tabular and the neural-network Q-learners. Numerically stable at any
temperature: the maximum Q is subtracted first, so the best action has weight exp(0) = 1 and
nothing overflows; a temperature of 0 (or below the smallest positive float) acts greedily,
choosing uniformly among exactly tied maxima.
"""

from __future__ import annotations

import numba
import numpy as np

from robot_agent.core import vexp
from swarm_common import jitcache

jitcache.install()  # its cached kernels go stale with every project file it imports

__all__ = ["sample_softmax", "softmax"]

_TINY = float(np.finfo(np.float64).tiny)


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
    t = np.maximum(np.asarray(temperature, dtype=np.float64), _TINY)[..., None]
    z = q - q.max(axis=-1, keepdims=True)
    # A tiny T sends (Q - max)/T to -inf: exp gives 0, which is the intended limit.
    with np.errstate(over="ignore", under="ignore"):
        np.divide(z, t, out=z)
        np.exp(z, out=z)
    return z


def softmax(values: np.ndarray, temperature: np.ndarray | float) -> np.ndarray:
    """Action probabilities (..., A) for values (..., A) and temperature (...) (or a scalar)."""
    w = _weights(values, temperature)
    w /= w.sum(axis=-1, keepdims=True)
    return w


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _sample_rows(values: np.ndarray, temperature: np.ndarray, u: np.ndarray,
                 out: np.ndarray) -> None:
    """out[i] <- the action of row i of values (L, A) drawn with its softmax weights at
    temperature[i], by inverse CDF with the uniform u[i]: the first action whose cumulative
    weight exceeds u[i] times the total (the last action if rounding puts it at the top).
    The weights are `vexp.exp`'s (compiled arithmetic, the same in every learner's kernel)."""
    actions = values.shape[1]
    cum = np.empty(actions)
    for i in range(values.shape[0]):
        row = values[i]
        top = row[0]
        for a in range(1, actions):
            top = max(top, row[a])
        t = max(temperature[i], _TINY)
        for a in range(actions):  # the weights, in [0, 1]: no overflow at any T
            cum[a] = vexp.exp((row[a] - top) / t)
        total = 0.0
        for a in range(actions):  # the running sum
            total += cum[a]
            cum[a] = total
        threshold = u[i] * total
        count = 0
        for a in range(actions):
            if cum[a] <= threshold:
                count += 1
        out[i] = min(count, actions - 1)


def sample_softmax(
    rng: np.random.Generator, values: np.ndarray, temperature: np.ndarray | float
) -> np.ndarray:
    """One action index (...) per leading index of values (..., A), drawn with the softmax
    probabilities at temperature (...) (or one for all).

    Inverse-CDF sampling with exactly one uniform draw per leading index, ``rng.random(
    shape)`` (for one row the same draw as ``rng.random()``), so a batch consumes its
    generator in one call; an action of probability 0 is never chosen. Compiled
    (`_sample_rows`): one robot and thousands of batched learners run the same code.
    """
    q = np.ascontiguousarray(values, dtype=np.float64)
    shape = q.shape[:-1]
    u = np.asarray(rng.random(shape), dtype=np.float64).reshape(-1)
    t = np.ascontiguousarray(np.broadcast_to(np.asarray(temperature, dtype=np.float64), shape))
    out = np.empty(shape, dtype=np.intp)
    _sample_rows(q.reshape(-1, q.shape[-1]), t.reshape(-1), u, out.reshape(-1))
    return out[()] if out.ndim == 0 else out  # type: ignore[no-any-return]
