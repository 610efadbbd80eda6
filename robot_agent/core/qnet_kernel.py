"""The network Q-learner's per-step arithmetic, compiled (numba): one loop over learners.

`qnet.update` and `qnet.act` call these on flat (L, ...) views of every learner's weights,
so one robot (L = 1) and 400 batched learners run the same code. Per learner the arithmetic
is written out in scalars: a 9-18-9 network is ~600 multiply-adds, far too small for NumPy
calls on its arrays to pay for their overhead (batched NumPy took ~2 ms per step for 400
learners, this ~0.1 ms).

`learn` is one Q-learning step with ``repeats`` gradient steps on the chosen output, in
closed form. With one input x and only output a in error, a gradient step changes the output
layer in row a only, and the hidden layer by the rank-1 ``-lr delta_h x^T`` (bias
``-lr delta_h``), which moves the hidden pre-activation ``W1 x + b1`` by exactly
``-lr delta_h (|x|^2 + 1)``. So the repeats run on H-vectors, and the (H, 9) hidden weights
get one summed rank-1 update at the end: the same steps as k full backward passes
(`qnet.gradients`; a test checks it), ~10x cheaper.
"""

from __future__ import annotations

import math

import numba
import numpy as np

__all__ = ["learn", "q_values"]


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _sigmoid(z: float) -> float:
    """1 / (1 + exp(-z)) (4x cheaper than the tanh form here; exp(-z) = inf for z < -709
    gives 0, the right limit, as floating-point errors are ignored)."""
    return 1.0 / (1.0 + math.exp(-z))


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _hidden(w1: np.ndarray, b1: np.ndarray, i: int, x: np.ndarray, z: np.ndarray,
            h: np.ndarray) -> None:
    """Pre-activations z = W1 x + b1 and activations h of learner i's hidden layer.
    (Learners are indexed, not sliced: a slice is an array view, with reference counting.)"""
    for j in range(w1.shape[1]):
        acc = b1[i, j]
        for s in range(x.shape[1]):
            acc += w1[i, j, s] * x[i, s]
        z[j] = acc
        h[j] = _sigmoid(acc)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _output(w2: np.ndarray, b2: np.ndarray, i: int, h: np.ndarray, o: int) -> float:
    """Output o of learner i's network (the scaled value y in (0, 1))."""
    acc = b2[i, o]
    for j in range(h.shape[0]):
        acc += w2[i, o, j] * h[j]
    return _sigmoid(acc)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def q_values(w1: np.ndarray, b1: np.ndarray, w2: np.ndarray, b2: np.ndarray, x: np.ndarray,
             divisor: float, out: np.ndarray) -> None:
    """out (L, A) <- the outputs of every learner at x (L, 9), divided by ``divisor``."""
    hidden = w1.shape[1]
    z = np.empty(hidden)
    h = np.empty(hidden)
    for i in range(w1.shape[0]):
        _hidden(w1, b1, i, x, z, h)
        for o in range(w2.shape[1]):
            out[i, o] = _output(w2, b2, i, h, o) / divisor


@numba.njit(cache=True, nogil=True, error_model="numpy")
def learn(w1: np.ndarray, b1: np.ndarray, w2: np.ndarray, b2: np.ndarray, alpha: np.ndarray,
          x: np.ndarray, action: np.ndarray, reward: np.ndarray, x_next: np.ndarray,
          gamma: float, lr: float, repeats: int) -> None:
    """One Q-learning step per learner with alpha > 0, in place (the schedules are the caller's).

    Shapes: w1 (L, H, 9), b1 (L, H), w2 (L, A, H), b2 (L, A), alpha (L,), x and x_next
    (L, 9), action (L,) ints, reward (L,). The target of the chosen output, in the scaled
    units of `qnet` (y = (1 - gamma) Q), is fixed first, from the weights before the step:
    ``(1 - alpha) y_a + alpha ((1 - gamma) r + gamma max_a' y(x_next, a'))``; then
    ``repeats`` gradient steps of size ``lr`` on ``0.5 (y_a - target)^2``.
    """
    hidden = w1.shape[1]
    z = np.empty(hidden)
    h = np.empty(hidden)
    z_next = np.empty(hidden)
    h_next = np.empty(hidden)
    w = np.empty(hidden)
    delta_sum = np.empty(hidden)
    for i in range(w1.shape[0]):
        al = alpha[i]
        if not al > 0.0:
            continue  # not learning (any more): the target is the output, no change
        x_norm = 1.0
        for s in range(x.shape[1]):
            x_norm += x[i, s] * x[i, s]
        z_step = lr * x_norm  # a step's move of the hidden pre-activations per unit delta_h
        _hidden(w1, b1, i, x, z, h)
        a = action[i]
        for j in range(hidden):
            w[j] = w2[i, a, j]
        b = b2[i, a]
        y = _output(w2, b2, i, h, a)
        _hidden(w1, b1, i, x_next, z_next, h_next)
        top = -np.inf  # the sigmoid is monotonic: max of the outputs = sigmoid of the max
        for o in range(w2.shape[1]):
            acc = b2[i, o]
            for j in range(hidden):
                acc += w2[i, o, j] * h_next[j]
            top = max(top, acc)
        best = _sigmoid(top)
        target = (1.0 - al) * y + al * ((1.0 - gamma) * reward[i] + gamma * best)
        delta_sum[:] = 0.0
        for k in range(repeats):
            delta_out = (y - target) * y * (1.0 - y)
            step_out = lr * delta_out
            for j in range(hidden):
                delta_h = delta_out * w[j] * h[j] * (1.0 - h[j])  # through the old w
                w[j] -= step_out * h[j]
                delta_sum[j] += delta_h
                z[j] -= z_step * delta_h
            b -= step_out
            if k + 1 == repeats:
                break  # the activations after the last step are not needed
            acc = b
            for j in range(hidden):
                h[j] = _sigmoid(z[j])
                acc += w[j] * h[j]
            y = _sigmoid(acc)
        for j in range(hidden):
            d = lr * delta_sum[j]
            for s in range(x.shape[1]):
                w1[i, j, s] -= d * x[i, s]
            b1[i, j] -= d
            w2[i, a, j] = w[j]
        b2[i, a] = b
