"""The network Q-learner's arithmetic, compiled (numba): learner by learner, or in lanes.

`qnet.update` and `qnet.act` (one agent, or a batch) call `learn` and `q_values`, and the
batched Table IV runner (`swarm_batch.q_batch`, whole episodes at once) calls the lanes
kernels (`_learn_chunk` etc.); both do per learner the same scalar arithmetic in the same
order with the same `sigmoid`, so one robot and 400 batched learners get the same numbers,
bit for bit (`tests/agent/test_qnet_kernel.py`).

Two layouts. `learn` and `q_values` work on `qnet.QNetState`'s own arrays, flat (learners,
H, 9) etc., one learner after another, in scalars (`_learn_one`). The lanes kernels work on
learners packed in chunks of `LANES`: every array has the chunk first and the lane last,
e.g. hidden weights (chunks, 9, H, LANES), so each statement of a learner's arithmetic is
one loop over the lanes of a chunk, which the compiler turns into SIMD instructions over
learners (AVX2: 4 at once) while each lane still does exactly the scalar arithmetic of one
learner, in the same order. (In scalars a 9-18-9 network's step is a chain of ~100
dependent sigmoids and dot products that leaves the CPU waiting on latency; lanes keep 16
independent chains in flight.) `pack` and `unpack` convert from and to the flat layout;
spare lanes of the last chunk hold zeros and never learn.

Why `qnet` does not use the lanes (`./swarm bench qnet_step`, CPU µs per call, 2 shared
cores, AVX2). Lanes pay only where the state stays packed, as in the batched runner: at 400
learners the packed lanes take 0.36x (values) and 0.51x (learning step) the time of learner
by learner (55 and 212 against 155 and 413 µs). Behind `qnet.act` / `qnet.update`, whose
state is a `QNetState`, every call would have to pack and unpack it: with NumPy that costs
58x / 70x learner by learner for one learner (`qnet.act` 118 µs, `qnet.update` 240, against
21 and 42 now) and still 2.1x / 1.9x at 400; copying a group of `LANES` learners into and
out of the lanes inside the compiled kernel was no faster than learner by learner at any
size (at 400: values 166 against 157 µs, learning step 409 against 413): the transposing
copy costs about what the lanes save. So one learner and batches of any size run learner by
learner on the flat arrays, with no copy, and only the batched runner, which keeps its
state packed for whole episodes, runs the lanes.

The sigmoid and the softmax draw's exp are `vexp`'s (one rational function each, no library
call, so they vectorise over lanes).

`learn` (and `learn_lanes`, `_learn_chunk`) is one Q-learning step with ``repeats``
gradient steps on the chosen output, in closed form. With one input x and only output a in
error, a gradient step changes the output layer in row a only, and the hidden layer by the
rank-1 ``-lr delta_h x^T`` (bias ``-lr delta_h``), which moves the hidden pre-activation
``W1 x + b1`` by exactly ``-lr delta_h (|x|^2 + 1)``. So the repeats run on H-vectors, and
the hidden weights get one summed rank-1 update at the end: the same steps as k full
backward passes (`qnet.gradients`; a test checks it), ~10x cheaper. `_learn_chunk` starts
from the forward pass of x at the current weights (`forward`), which the batched runner
keeps from choosing the action in x (the weights do not change in between) instead of
computing it twice, and it ends with the hidden layer at x_next under the new weights,
summed while it rewrites them (the sums of `_hidden`, in its order): the runner's next
forward pass needs only the output layer (`_output_layer`), one pass over the hidden
weights fewer per step (qnet-4's learning step 373 -> 322 us).

The softmax draw (`sample`) is `softmax.sample_softmax`'s arithmetic exactly (`vexp.exp`),
lane by lane.
"""

from __future__ import annotations

import numba
import numpy as np

from robot_agent.core.vexp import exp, sigmoid
from swarm_common import jitcache

jitcache.install()  # its cached kernels go stale with every project file it imports

__all__ = ["LANES", "chunks", "forward", "learn", "learn_lanes", "pack", "q_values",
           "q_values_lanes", "sample", "scratch", "sigmoid", "unpack"]

LANES = 32  # learners per chunk (SIMD over learners)
HIDDEN = 18  # the paper's hidden units (`qnet.QNetParams.hidden`): a specialised loop
SENSORS = 9  # network inputs (controller.PROXIMITY_SENSORS)
_TINY = float(np.finfo(np.float64).tiny)


# ----------------------------------------------------------------------------- per chunk

@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _hidden(w1: np.ndarray, b1: np.ndarray, c: int, x: np.ndarray, xc: int, z: np.ndarray,
            h: np.ndarray) -> None:
    """z (H, LANES) = W1 x + b1 and h = sigmoid(z) of chunk c at inputs x[xc] (9, LANES):
    per lane, b1[j] + w1[j, 0] x[0] + ... + w1[j, 8] x[8], in that order."""
    for j in range(w1.shape[2]):
        for lane in range(LANES):
            acc = b1[c, j, lane]
            for s in range(SENSORS):
                acc += w1[c, s, j, lane] * x[xc, s, lane]
            z[j, lane] = acc
            h[j, lane] = sigmoid(acc)


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _outputs(w2: np.ndarray, b2: np.ndarray, c: int, h: np.ndarray, acc: np.ndarray) -> None:
    """acc (A, LANES) = W2 h + b2 of chunk c (pre-activations): per lane b2[o] + w2[o, 0] h[0]
    + w2[o, 1] h[1] + ..., in that order. (The paper's 18 hidden units get a loop of known
    length, which the compiler keeps in registers: 3x faster; the same sums.)"""
    if w2.shape[1] == HIDDEN:
        for o in range(w2.shape[2]):
            for lane in range(LANES):
                total = b2[c, o, lane]
                for j in range(HIDDEN):
                    total += w2[c, j, o, lane] * h[j, lane]
                acc[o, lane] = total
        return
    for o in range(w2.shape[2]):
        for lane in range(LANES):
            acc[o, lane] = b2[c, o, lane]
    for j in range(w2.shape[1]):
        for o in range(w2.shape[2]):
            for lane in range(LANES):
                acc[o, lane] += w2[c, j, o, lane] * h[j, lane]


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _forward_chunk(w1: np.ndarray, b1: np.ndarray, w2: np.ndarray, b2: np.ndarray, c: int,
                   x: np.ndarray, z: np.ndarray, h: np.ndarray, y: np.ndarray,
                   acc: np.ndarray) -> None:
    """The forward pass of chunk c at x[c]: z[c], h[c] (H, LANES), outputs y[c] (A, LANES)."""
    _hidden(w1, b1, c, x, c, z[c], h[c])
    _output_layer(w2, b2, c, h, y, acc)


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _output_layer(w2: np.ndarray, b2: np.ndarray, c: int, h: np.ndarray, y: np.ndarray,
                  acc: np.ndarray) -> None:
    """The outputs y[c] (A, LANES) of chunk c from its hidden layer h[c]."""
    _outputs(w2, b2, c, h[c], acc)
    for o in range(acc.shape[0]):
        for lane in range(LANES):
            y[c, o, lane] = sigmoid(acc[o, lane])


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _learn_chunk(w1: np.ndarray, b1: np.ndarray, w2: np.ndarray, b2: np.ndarray,
                 alpha: np.ndarray, c: int, x: np.ndarray, z: np.ndarray, h: np.ndarray,
                 y: np.ndarray, action: np.ndarray, reward: np.ndarray, x_next: np.ndarray,
                 gamma: float, lr: float, repeats: int, s: np.ndarray, raw: bool) -> bool:
    """One Q-learning step of every lane of chunk c whose alpha > 0, in place.

    z[c], h[c], y[c]: the forward pass of x[c] at the current weights. False if no lane
    learns (nothing changed). Else True, and z[c], h[c] hold the hidden layer at x_next[c]
    with the new weights, as `_hidden` would compute it (the same sums in the same order,
    made while the hidden weights are updated: one pass over them instead of two), so that
    `_output_layer` completes the next forward pass. ``s``: scratch (6, max(H, A, 6),
    LANES) (`scratch`). ``raw``: the target of raw outputs (`qnet.QNetParams.outputs`),
    (1 - alpha) y + alpha (r + gamma max y') clipped to [0, 1].
    """
    hidden, actions = w1.shape[2], w2.shape[2]
    learning = False
    for lane in range(LANES):
        if alpha[c, lane] > 0.0:
            learning = True
    if not learning:
        return False
    w, delta_sum, h_next, z_next, acc = s[0], s[1], s[2], s[3], s[4]
    v = s[5]  # per-lane scalars: 0 z_step, 1 y, 2 b, 3 target, 4 delta_out, 5 step_out
    zc, hc = z[c], h[c]
    for lane in range(LANES):
        x_norm = 1.0
        for i in range(SENSORS):
            x_norm += x[c, i, lane] * x[c, i, lane]
        v[0, lane] = lr * x_norm  # a step's move of the pre-activations per unit delta_h
        a = action[c, lane]
        v[1, lane] = y[c, a, lane]
        v[2, lane] = b2[c, a, lane]
        for j in range(hidden):
            w[j, lane] = w2[c, j, a, lane]
    # The bootstrap: max_a' y(x_next, a') at the weights before the step (the sigmoid is
    # monotonic: the max of the outputs is the sigmoid of the max pre-activation).
    _hidden(w1, b1, c, x_next, c, z_next, h_next)
    _outputs(w2, b2, c, h_next, acc)
    if raw:
        for lane in range(LANES):
            top = -np.inf
            for o in range(actions):
                top = max(top, acc[o, lane])
            al = alpha[c, lane]
            t = (1.0 - al) * v[1, lane] + al * (reward[c, lane] + gamma * sigmoid(top))
            v[3, lane] = min(max(t, 0.0), 1.0)
    else:
        for lane in range(LANES):
            top = -np.inf
            for o in range(actions):
                top = max(top, acc[o, lane])
            al = alpha[c, lane]
            v[3, lane] = (1.0 - al) * v[1, lane] + al * (
                (1.0 - gamma) * reward[c, lane] + gamma * sigmoid(top))
    for j in range(hidden):
        for lane in range(LANES):
            delta_sum[j, lane] = 0.0
    for k in range(repeats):
        for lane in range(LANES):
            yy = v[1, lane]
            v[4, lane] = (yy - v[3, lane]) * yy * (1.0 - yy)
            v[5, lane] = lr * v[4, lane]
        for j in range(hidden):
            for lane in range(LANES):
                hj = hc[j, lane]
                delta_h = v[4, lane] * w[j, lane] * hj * (1.0 - hj)  # through the old w
                w[j, lane] -= v[5, lane] * hj
                delta_sum[j, lane] += delta_h
                zc[j, lane] -= v[0, lane] * delta_h
        for lane in range(LANES):
            v[2, lane] -= v[5, lane]
        if k + 1 == repeats:
            break  # the activations after the last step are not needed
        for j in range(hidden):
            for lane in range(LANES):
                hc[j, lane] = sigmoid(zc[j, lane])
        if hidden == HIDDEN:  # the same sums, in registers (see `_outputs`)
            for lane in range(LANES):
                total = v[2, lane]
                for j in range(HIDDEN):
                    total += w[j, lane] * hc[j, lane]
                v[1, lane] = sigmoid(total)
        else:
            for lane in range(LANES):
                v[1, lane] = v[2, lane]
            for j in range(hidden):
                for lane in range(LANES):
                    v[1, lane] += w[j, lane] * hc[j, lane]
            for lane in range(LANES):
                v[1, lane] = sigmoid(v[1, lane])
    # The summed rank-1 step of the hidden layer, lanes not learning (any more) unchanged:
    # their step is set to 0 (w - 0 x = w, exactly). With it, the new hidden layer at
    # x_next: b1[j] + w1[j, 0] x_next[0] + ... + w1[j, 8] x_next[8], `_hidden`'s order.
    for j in range(hidden):
        for lane in range(LANES):
            delta_sum[j, lane] = lr * delta_sum[j, lane] if alpha[c, lane] > 0.0 else 0.0
            b1[c, j, lane] -= delta_sum[j, lane]
            zc[j, lane] = b1[c, j, lane]
    for i in range(SENSORS):
        for j in range(hidden):
            for lane in range(LANES):
                weight = w1[c, i, j, lane] - delta_sum[j, lane] * x[c, i, lane]
                w1[c, i, j, lane] = weight
                zc[j, lane] += weight * x_next[c, i, lane]
    for j in range(hidden):
        for lane in range(LANES):
            hc[j, lane] = sigmoid(zc[j, lane])
    for lane in range(LANES):
        if alpha[c, lane] > 0.0:
            a = action[c, lane]
            for j in range(hidden):
                w2[c, j, a, lane] = w[j, lane]
            b2[c, a, lane] = v[2, lane]
    return True


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _sample_chunk(y: np.ndarray, c: int, divisor: float, temperature: np.ndarray,
                  u: np.ndarray, out: np.ndarray, q: np.ndarray, v: np.ndarray) -> None:
    """out[c] <- each lane's softmax action over Q = y[c] / divisor at its temperature with
    the uniform u[c]: `softmax._sample_rows`'s arithmetic (inverse CDF, `vexp.exp`: the
    first action whose cumulative weight exceeds u times the total). Scratch: q (A, LANES),
    v (4, LANES)."""
    actions = y.shape[1]
    top, t, total, count = v[0], v[1], v[2], v[3]
    for o in range(actions):
        for lane in range(LANES):
            q[o, lane] = y[c, o, lane] / divisor
    for lane in range(LANES):
        top[lane] = q[0, lane]
        t[lane] = max(temperature[c, lane], _TINY)
        total[lane] = 0.0
        count[lane] = 0.0
    for o in range(1, actions):
        for lane in range(LANES):
            top[lane] = max(top[lane], q[o, lane])
    for o in range(actions):
        for lane in range(LANES):
            q[o, lane] = (q[o, lane] - top[lane]) / t[lane]
    for o in range(actions):
        for lane in range(LANES):
            q[o, lane] = exp(q[o, lane])  # in [0, 1]: no overflow at any T
    for o in range(actions):
        for lane in range(LANES):
            total[lane] += q[o, lane]
            q[o, lane] = total[lane]  # the cumulative weights
    for lane in range(LANES):
        total[lane] *= u[c, lane]  # the threshold
    for o in range(actions):
        for lane in range(LANES):
            if q[o, lane] <= total[lane]:
                count[lane] += 1.0
    for lane in range(LANES):
        out[c, lane] = min(int(count[lane]), actions - 1)


# ----------------------------------------------------------------------------- per learner

@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _hidden_one(w1: np.ndarray, b1: np.ndarray, i: int, x: np.ndarray, z: np.ndarray,
                h: np.ndarray) -> None:
    """z (H,) = W1 x + b1 and h = sigmoid(z) of learner i at x[i] (flat layout: w1
    (L, H, 9)), in `_hidden`'s order. (Learners are indexed, not sliced: a slice is an array
    view, with reference counting.)"""
    for j in range(w1.shape[1]):
        acc = b1[i, j]
        for s in range(SENSORS):
            acc += w1[i, j, s] * x[i, s]
        z[j] = acc
        h[j] = sigmoid(acc)


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _output_one(w2: np.ndarray, b2: np.ndarray, i: int, h: np.ndarray, o: int) -> float:
    """Output o's pre-activation of learner i (w2 (L, A, H)), in `_outputs`'s order."""
    total: float = b2[i, o]
    for j in range(w2.shape[2]):
        total += w2[i, o, j] * h[j]
    return total


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _learn_one(w1: np.ndarray, b1: np.ndarray, w2: np.ndarray, b2: np.ndarray,
               alpha: np.ndarray, i: int, x: np.ndarray, action: np.ndarray,
               reward: np.ndarray, x_next: np.ndarray, gamma: float, lr: float, repeats: int,
               s: np.ndarray, raw: bool) -> None:
    """`_forward_chunk` of x then `_learn_chunk` for learner i alone, in the flat layout:
    the same statements in the same order, so the same numbers. ``s``: scratch (6, H)."""
    al = alpha[i]
    if not al > 0.0:
        return  # not learning (any more): the target is the output, no change
    hidden = w1.shape[1]
    z, h, z_next, h_next, w, delta_sum = s[0], s[1], s[2], s[3], s[4], s[5]
    _hidden_one(w1, b1, i, x, z, h)
    a = action[i]
    y = sigmoid(_output_one(w2, b2, i, h, a))
    x_norm = 1.0
    for k in range(SENSORS):
        x_norm += x[i, k] * x[i, k]
    z_step = lr * x_norm  # a step's move of the pre-activations per unit delta_h
    b = b2[i, a]
    for j in range(hidden):
        w[j] = w2[i, a, j]
    _hidden_one(w1, b1, i, x_next, z_next, h_next)
    top = -np.inf  # the bootstrap, at the weights before the step (as in `_learn_chunk`)
    for o in range(w2.shape[1]):
        top = max(top, _output_one(w2, b2, i, h_next, o))
    if raw:
        target = (1.0 - al) * y + al * (reward[i] + gamma * sigmoid(top))
        target = min(max(target, 0.0), 1.0)
    else:
        target = (1.0 - al) * y + al * ((1.0 - gamma) * reward[i] + gamma * sigmoid(top))
    for j in range(hidden):
        delta_sum[j] = 0.0
    for k in range(repeats):
        delta_out = (y - target) * y * (1.0 - y)
        step_out = lr * delta_out
        for j in range(hidden):
            hj = h[j]
            delta_h = delta_out * w[j] * hj * (1.0 - hj)  # through the old w
            w[j] -= step_out * hj
            delta_sum[j] += delta_h
            z[j] -= z_step * delta_h
        b -= step_out
        if k + 1 == repeats:
            break  # the activations after the last step are not needed
        for j in range(hidden):
            h[j] = sigmoid(z[j])
        total = b
        for j in range(hidden):
            total += w[j] * h[j]
        y = sigmoid(total)
    for j in range(hidden):
        d = lr * delta_sum[j]
        b1[i, j] -= d
        for k in range(SENSORS):
            w1[i, j, k] -= d * x[i, k]
        w2[i, a, j] = w[j]
    b2[i, a] = b


# ----------------------------------------------------------------------------- kernels

def scratch(hidden: int, actions: int) -> np.ndarray:
    """The scratch of `_learn_chunk` for a network of these sizes."""
    return np.empty((6, max(hidden, actions, 6), LANES))


@numba.njit(cache=True, nogil=True, error_model="numpy")
def forward(w1: np.ndarray, b1: np.ndarray, w2: np.ndarray, b2: np.ndarray, x: np.ndarray,
            z: np.ndarray, h: np.ndarray, y: np.ndarray) -> None:
    """The forward pass of every chunk: z, h (C, H, LANES), y (C, A, LANES) at x (C, 9,
    LANES). Shapes: w1 (C, 9, H, LANES), b1 (C, H, LANES), w2 (C, H, A, LANES),
    b2 (C, A, LANES)."""
    acc = np.empty((w2.shape[2], LANES))
    for c in range(w1.shape[0]):
        _forward_chunk(w1, b1, w2, b2, c, x, z, h, y, acc)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def q_values_lanes(w1: np.ndarray, b1: np.ndarray, w2: np.ndarray, b2: np.ndarray,
                   x: np.ndarray, divisor: float, out: np.ndarray) -> None:
    """`q_values` in the lanes layout: out (C, A, LANES) at x (C, 9, LANES)."""
    hidden, actions = w1.shape[2], w2.shape[2]
    z = np.empty((1, hidden, LANES))
    h = np.empty((1, hidden, LANES))
    acc = np.empty((actions, LANES))
    for c in range(w1.shape[0]):
        _hidden(w1, b1, c, x, c, z[0], h[0])
        _outputs(w2, b2, c, h[0], acc)
        for o in range(actions):
            for lane in range(LANES):
                out[c, o, lane] = sigmoid(acc[o, lane]) / divisor


@numba.njit(cache=True, nogil=True, error_model="numpy")
def learn_lanes(w1: np.ndarray, b1: np.ndarray, w2: np.ndarray, b2: np.ndarray,
                alpha: np.ndarray, x: np.ndarray, action: np.ndarray, reward: np.ndarray,
                x_next: np.ndarray, gamma: float, lr: float, repeats: int,
                raw: bool = False) -> None:
    """`learn` in the lanes layout (`pack`): w1 (C, 9, H, LANES), b1 (C, H, LANES), w2 (C, H,
    A, LANES), b2 (C, A, LANES), alpha (C, LANES), x and x_next (C, 9, LANES), action
    (C, LANES) ints, reward (C, LANES)."""
    chunks, hidden, actions = w1.shape[0], w1.shape[2], w2.shape[2]
    z = np.empty((chunks, hidden, LANES))
    h = np.empty((chunks, hidden, LANES))
    y = np.empty((chunks, actions, LANES))
    acc = np.empty((actions, LANES))
    s = np.empty((6, max(hidden, actions, 6), LANES))
    for c in range(chunks):
        _forward_chunk(w1, b1, w2, b2, c, x, z, h, y, acc)
        _learn_chunk(w1, b1, w2, b2, alpha, c, x, z, h, y, action, reward, x_next, gamma, lr,
                     repeats, s, raw)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def q_values(w1: np.ndarray, b1: np.ndarray, w2: np.ndarray, b2: np.ndarray, x: np.ndarray,
             divisor: float, out: np.ndarray) -> None:
    """out (L, A) <- the outputs of every learner at x (L, 9), divided by ``divisor``.

    Flat layout (`qnet.QNetState`'s): w1 (L, H, 9), b1 (L, H), w2 (L, A, H), b2 (L, A);
    learner by learner (see the module doc).
    """
    z, h = np.empty(w1.shape[1]), np.empty(w1.shape[1])
    for i in range(w1.shape[0]):
        _hidden_one(w1, b1, i, x, z, h)
        for o in range(w2.shape[1]):
            out[i, o] = sigmoid(_output_one(w2, b2, i, h, o)) / divisor


@numba.njit(cache=True, nogil=True, error_model="numpy")
def learn(w1: np.ndarray, b1: np.ndarray, w2: np.ndarray, b2: np.ndarray, alpha: np.ndarray,
          x: np.ndarray, action: np.ndarray, reward: np.ndarray, x_next: np.ndarray,
          gamma: float, lr: float, repeats: int, raw: bool = False) -> None:
    """One Q-learning step per learner with alpha > 0, in place (the schedules are the caller's).

    Flat layout (as `q_values`), learner by learner: alpha (L,), x and x_next (L, 9),
    action (L,) ints, reward (L,). The target of the chosen output, in the scaled units of
    `qnet` (y = (1 - gamma) Q), is fixed first, from the weights before the step:
    ``(1 - alpha) y_a + alpha ((1 - gamma) r + gamma max_a' y(x_next, a'))``; then
    ``repeats`` gradient steps of size ``lr`` on ``0.5 (y_a - target)^2``. ``raw``: raw
    outputs' target, ``(1 - alpha) y_a + alpha (r + gamma max_a' y')`` clipped to [0, 1].
    """
    s = np.empty((6, w1.shape[1]))
    for i in range(w1.shape[0]):
        _learn_one(w1, b1, w2, b2, alpha, i, x, action, reward, x_next, gamma, lr, repeats, s,
                   raw)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def sample(y: np.ndarray, divisor: float, temperature: np.ndarray, u: np.ndarray,
           out: np.ndarray) -> None:
    """out (C, LANES) <- softmax actions of Q = y / divisor (C, A, LANES) at temperature
    (C, LANES) with uniforms u (C, LANES): `softmax.sample_softmax`'s draw, lane by lane."""
    q = np.empty((y.shape[1], LANES))
    v = np.empty((4, LANES))
    for c in range(y.shape[0]):
        _sample_chunk(y, c, divisor, temperature, u, out, q, v)


# ----------------------------------------------------------------------------- packing

def chunks(learners: int) -> int:
    """Chunks of `LANES` that hold `learners` learners."""
    return -(-learners // LANES)


def pack(values: np.ndarray, learners: int, fill: float = 0.0) -> np.ndarray:
    """(learners, *dims) -> (chunks, *dims', LANES), the packed layout of `qnet_kernel`.

    Inner dims are reversed for weight matrices: hidden weights (L, H, 9) -> (C, 9, H, LANES),
    output weights (L, A, H) -> (C, H, A, LANES); vectors (L, n) -> (C, n, LANES); per-learner
    values (L,) -> (C, LANES). Spare lanes get ``fill``.
    """
    a = np.asarray(values)
    if a.shape[0] != learners:
        raise ValueError(f"pack: {a.shape[0]} rows for {learners} learners")
    c = chunks(learners)
    padded = np.full((c * LANES, *a.shape[1:]), fill, dtype=a.dtype)
    padded[:learners] = a
    if a.ndim == 3:
        padded = padded.transpose(0, 2, 1)
    lanes = padded.reshape(c, LANES, *padded.shape[1:])
    return np.ascontiguousarray(np.moveaxis(lanes, 1, -1))


def unpack(packed: np.ndarray, learners: int, out: np.ndarray | None = None) -> np.ndarray:
    """The inverse of `pack`: (chunks, *dims', LANES) -> (learners, *dims), into `out` if given."""
    flat = np.moveaxis(packed, -1, 1).reshape(-1, *packed.shape[1:-1])[:learners]
    if flat.ndim == 3:
        flat = flat.transpose(0, 2, 1)
    if out is None:
        return np.ascontiguousarray(flat)
    out[...] = flat
    return out
