"""Neural-network Q-learning, the paper's second approach (Table III).

A 9-18-A network of sigmoid units (with biases) maps the continuous proximities to the values
of the A = 3 x 3 actions (levels {-1, 0, 1} per wheel; action ``a`` is ``levels[a // 3]``
left, ``levels[a % 3]`` right). Softmax action choice as in the table (Eq. 10).

Output scaling. A sigmoid output y lies in (0, 1), but Q = r + gamma max Q' with rewards in
[0, 1] lies in [0, 1 / (1 - gamma)] = [0, 2]. The network therefore represents the scaled
value y = (1 - gamma) Q: every reachable Q maps into (0, 1), the map is linear so Eq. 9 keeps
its form, and in the scaled units the Q-learning target reads

    y_target = (1 - alpha) y(s, a) + alpha ((1 - gamma) r + gamma max_a' y(s', a'))

which is again in [0, 1] when r and the outputs are. The policy uses the unscaled
Q = y / (1 - gamma), so the paper's temperatures keep their meaning.

Each step (`update`): the target above for the chosen action only (the other outputs keep
their current value: zero error), then ``backprop_repeats`` (k = 4) gradient steps on
0.5 (y_a - y_target)^2 with the same input and target; then alpha <- alpha / 1.000001 and
T <- max(T / 1.000007, temperature_min). After ``learning_episodes`` episodes (counted by
`end_episode`) alpha is 0: the target equals the output and nothing more is learnt.

Readings the paper leaves open (options, defaults as above; `./swarm repro ablation`):
``outputs="raw"`` uses the sigmoid outputs as the Q-values themselves (no 1 / (1 - gamma)),
with the unscaled target (1 - alpha) y + alpha (r + gamma max y') clipped to [0, 1], as a
straightforward implementation would; ``schedule="episode"`` decays alpha and T once per
episode (`end_episode`) instead of every step; ``init_scale`` and ``output_bias0`` (added
to the output biases: > 0 is an optimistic start) set the initial network.

Arrays have arbitrary leading ("run") dimensions: weights (..., 18, 9) etc.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from robot_agent.core import qnet_kernel
from robot_agent.core.controller import PROXIMITY_SENSORS
from robot_agent.core.qtable import action_wheels as _table_action_wheels
from robot_agent.core.qtable import check_levels
from robot_agent.core.softmax import sample_softmax
from swarm_common.config import ConfigError, check_ranges, setting

__all__ = [
    "Gradients",
    "QNetParams",
    "QNetState",
    "act",
    "action_wheels",
    "end_episode",
    "forward",
    "gradients",
    "init",
    "loss",
    "q_target",
    "q_values",
    "update",
]


@dataclass(frozen=True)
class QNetParams:
    """Neural-network Q-learning settings; defaults are the paper's Table III where it has one."""

    hidden: int = setting(18, "hidden units", low=1, high=10_000)
    gamma: float = setting(0.5, "discount factor", low=0.0, high=1.0, high_open=True)
    alpha0: float = setting(1.0, "initial learning rate", low=0.0, high=1.0)
    alpha_decay: float = setting(1.000001, "alpha <- alpha / alpha_decay per step", low=1.0)
    learning_episodes: int = setting(1000, "alpha = 0 (no learning) from then on", low=0)
    temperature0: float = setting(20.0, "initial softmax temperature", low=0.0, low_open=True)
    temperature_decay: float = setting(1.000007, "T <- T / temperature_decay per step", low=1.0)
    temperature_min: float = setting(
        0.0, "the paper gives no floor; 0 keeps its schedule", low=0.0, high='temperature0')
    backprop_repeats: int = setting(
        4, "gradient steps per control step, same input and target", low=0, high=1000)
    learning_rate: float = setting(
        0.1,
        "Backprop step size (not in the paper). 0.1: at the initial operating point one step "
        "moves the chosen (scaled) output ~3 % of the way to its target (sigmoid slope^2 1/16 "
        "times |hidden|^2 + 1 ~ 5.5, plus the hidden layer's share; measured 3.2 %), so the 4 "
        "repeats close ~12 % per 32 ms step, and a region of the state space the robot stays in "
        "for ~1 s (30 steps) is learnt to > 95 %. Much larger steps (1.0 closes 80 % per control "
        "step) let the long runs of correlated free-space samples overwrite the rare near-wall "
        "ones (interference in online backprop); much smaller ones only slow it down.",
        low=0.0, high=100.0)
    init_scale: float = setting(
        0.5, "initial weights and biases uniform in [-init_scale, init_scale]", low=0.0,
        high=100.0)
    levels: tuple[float, ...] = setting((-1.0, 0.0, 1.0), "speed levels per wheel")
    outputs: str = setting(
        "scaled", '"scaled": Q = y / (1 - gamma); "raw": Q = y, targets clipped to 1')
    schedule: str = setting(
        "step", '"step": alpha and T decay every step; "episode": once per episode')
    output_bias0: float = setting(
        0.0, "added to the initial output biases (> 0: optimistic values)", low=-100.0, high=100.0)

    def __post_init__(self) -> None:
        check_ranges(self)
        name = type(self).__name__
        if self.outputs not in ("scaled", "raw"):
            raise ConfigError(f"{name}.outputs = {self.outputs!r}: expected 'scaled' or 'raw'")
        if self.schedule not in ("step", "episode"):
            raise ConfigError(f"{name}.schedule = {self.schedule!r}: expected 'step' or "
                              "'episode'")
        check_levels(name, self.levels)

    @property
    def actions(self) -> int:
        return len(self.levels) ** 2

    @property
    def raw(self) -> bool:
        return self.outputs == "raw"

    @property
    def divisor(self) -> float:
        """Q = y / divisor: 1 - gamma (scaled outputs) or 1 (raw)."""
        return 1.0 if self.raw else 1.0 - self.gamma


@dataclass
class QNetState:
    """A learner's network and schedules; leading dimensions are runs.

    hidden_weights (..., H, 9), hidden_bias (..., H), output_weights (..., A, H),
    output_bias (..., A); alpha (...), temperature (...), steps (...) updates so far,
    episodes (...) episodes ended so far.
    """

    hidden_weights: np.ndarray
    hidden_bias: np.ndarray
    output_weights: np.ndarray
    output_bias: np.ndarray
    alpha: np.ndarray
    temperature: np.ndarray
    steps: np.ndarray
    episodes: np.ndarray


class Gradients(NamedTuple):
    """d loss / d parameter, same shapes as the corresponding `QNetState` arrays."""

    hidden_weights: np.ndarray
    hidden_bias: np.ndarray
    output_weights: np.ndarray
    output_bias: np.ndarray


def init(
    rng: np.random.Generator, params: QNetParams, batch_shape: tuple[int, ...] = ()
) -> QNetState:
    """A fresh learner per run: weights and biases uniform in +-init_scale (drawn in the order
    hidden weights, hidden bias, output weights, output bias), alpha0, temperature0."""
    shape = tuple(batch_shape)
    h, a, s = params.hidden, params.actions, params.init_scale

    def draw(*dims: int) -> np.ndarray:
        return rng.uniform(-s, s, (*shape, *dims))

    hidden_weights, hidden_bias, output_weights = draw(h, PROXIMITY_SENSORS), draw(h), draw(a, h)
    output_bias = draw(a)
    if params.output_bias0:
        output_bias += params.output_bias0
    return QNetState(
        hidden_weights=hidden_weights,
        hidden_bias=hidden_bias,
        output_weights=output_weights,
        output_bias=output_bias,
        alpha=np.full(shape, params.alpha0 if params.learning_episodes > 0 else 0.0),
        temperature=np.full(shape, params.temperature0),
        steps=np.zeros(shape, dtype=np.int64),
        episodes=np.zeros(shape, dtype=np.int64),
    )


def _sigmoid(z: np.ndarray) -> np.ndarray:
    """0.5 (1 + tanh(z / 2)): never overflows, unlike 1 / (1 + exp(-z)) for large negative z."""
    return 0.5 * (1.0 + np.tanh(0.5 * z))  # type: ignore[no-any-return]


def forward(state: QNetState, proximity: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(hidden (..., H), output (..., A)) activations for proximity (..., 9), in NumPy.

    The outputs are the scaled values y = (1 - gamma) Q in (0, 1); see `q_values`. This and
    `loss`, `gradients`, `q_target` are the reference definitions; `act` and `update` run
    the same arithmetic compiled (`qnet_kernel`), per learner in scalars.
    """
    x = np.asarray(proximity, dtype=np.float64)
    if x.shape[-1:] != (PROXIMITY_SENSORS,):
        raise ValueError(f"proximity has shape {x.shape}: expected (..., {PROXIMITY_SENSORS})")
    hidden = _sigmoid(np.matmul(state.hidden_weights, x[..., None])[..., 0] + state.hidden_bias)
    output = _sigmoid(np.matmul(state.output_weights, hidden[..., None])[..., 0]
                      + state.output_bias)
    return hidden, output


def _flat(state: QNetState) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(L, ...) views of the weights and biases of the L learners (so updates land in state)."""
    n = state.alpha.size
    arrays = (state.hidden_weights, state.hidden_bias, state.output_weights, state.output_bias)
    views = []
    for array in arrays:
        if not (array.flags.c_contiguous and array.dtype == np.float64):
            raise ValueError("QNetState weights must be C-contiguous float64 (in-place update)")
        views.append(array.reshape(n, *array.shape[state.alpha.ndim:]))
    w1, b1, w2, b2 = views
    return w1, b1, w2, b2


def _per_learner(values: Any, shape: tuple[int, ...], dtype: type) -> np.ndarray:
    """``values`` of the batch shape (or one value for all) as a contiguous (L,) array."""
    return np.ascontiguousarray(np.broadcast_to(np.asarray(values, dtype=dtype), shape)).ravel()


def _inputs(proximity: Any, shape: tuple[int, ...]) -> np.ndarray:
    """Proximities (batch shape, 9) as a contiguous (L, 9) array."""
    x = np.ascontiguousarray(proximity, dtype=np.float64)
    if x.shape != (*shape, PROXIMITY_SENSORS):
        raise ValueError(f"proximity has shape {x.shape}: expected {(*shape, PROXIMITY_SENSORS)}")
    return x.reshape(-1, PROXIMITY_SENSORS)


def q_values(state: QNetState, params: QNetParams, proximity: np.ndarray) -> np.ndarray:
    """Q (..., A) of every action in the state seen as proximity (..., 9), in [0, 1/(1-gamma)].

    NumPy, broadcasting proximity against the learners; `act` computes the same compiled.
    """
    q = forward(state, proximity)[1]
    np.divide(q, params.divisor, out=q)
    return q


def _one_hot(action: np.ndarray | int, actions: int) -> np.ndarray:
    return np.arange(actions) == np.asarray(action)[..., None]


def loss(
    state: QNetState, proximity: np.ndarray, action: np.ndarray | int, target: np.ndarray | float
) -> np.ndarray:
    """0.5 (y_action - target)^2 per run (...): the error of the chosen output only."""
    y = forward(state, proximity)[1]
    y_a = np.take_along_axis(y, np.asarray(action)[..., None], axis=-1)[..., 0]
    return 0.5 * (y_a - target) ** 2


def gradients(
    state: QNetState, proximity: np.ndarray, action: np.ndarray | int, target: np.ndarray | float
) -> Gradients:
    """The analytic gradient of `loss` with respect to every weight and bias, per run.

    Only the chosen output has an error, so the output layer's gradient is zero outside row
    ``action``, and the hidden layer sees that one output's error through its weights.
    """
    x = np.asarray(proximity, dtype=np.float64)
    hidden, y = forward(state, x)
    chosen = _one_hot(action, y.shape[-1])
    delta_out = np.where(chosen, (y - np.asarray(target)[..., None]) * y * (1.0 - y), 0.0)
    delta_hidden = np.matmul(delta_out[..., None, :], state.output_weights)[..., 0, :]
    delta_hidden *= hidden * (1.0 - hidden)
    return Gradients(
        hidden_weights=delta_hidden[..., :, None] * x[..., None, :],
        hidden_bias=delta_hidden,
        output_weights=delta_out[..., :, None] * hidden[..., None, :],
        output_bias=delta_out,
    )


def act(
    rng: np.random.Generator, state: QNetState, params: QNetParams, proximity: np.ndarray
) -> np.ndarray:
    """Softmax action(s) (...) for proximity (..., 9) of the batch shape (`q_values`, Eq. 10);
    one uniform draw per run; no state change."""
    shape = state.alpha.shape
    q = np.empty((*shape, params.actions))
    qnet_kernel.q_values(*_flat(state), _inputs(proximity, shape), params.divisor,
                         q.reshape(-1, params.actions))
    return sample_softmax(rng, q, state.temperature)


def action_wheels(
    action: np.ndarray | int, levels: tuple[float, ...] = QNetParams.levels
) -> np.ndarray:
    """Wheel speeds (..., 2) of action(s): (levels[a // n], levels[a % n]), n = len(levels)."""
    return _table_action_wheels(action, levels)


def q_target(
    state: QNetState,
    params: QNetParams,
    proximity: np.ndarray,
    action: np.ndarray | int,
    reward: np.ndarray | float,
    proximity_next: np.ndarray,
) -> np.ndarray:
    """The scaled Q-learning target (...) of the chosen output, Eq. 9 in units of y:
    (1 - alpha) y(s, a) + alpha ((1 - gamma) r + gamma max_a' y(s', a')); with raw outputs
    (1 - alpha) y(s, a) + alpha (r + gamma max_a' y(s', a')) clipped to [0, 1]."""
    g, alpha = params.gamma, state.alpha
    y = forward(state, proximity)[1]
    y_a = np.take_along_axis(y, np.asarray(action)[..., None], axis=-1)[..., 0]
    bootstrap = forward(state, proximity_next)[1].max(axis=-1)
    if params.raw:
        target = (1.0 - alpha) * y_a + alpha * (np.asarray(reward) + g * bootstrap)
        return np.clip(target, 0.0, 1.0)  # type: ignore[no-any-return]
    return (1.0 - alpha) * y_a + alpha * ((1.0 - g) * np.asarray(reward) + g * bootstrap)


def update(
    state: QNetState,
    params: QNetParams,
    proximity: np.ndarray,
    action: np.ndarray | int,
    reward: np.ndarray | float,
    proximity_next: np.ndarray,
) -> None:
    """One Q-learning step per run on the network, then the per-step decays, in place.

    The target of the chosen action (`q_target`) is fixed, then ``backprop_repeats`` plain
    gradient steps of size ``learning_rate`` on `loss` follow, with the same input and target
    each time (as in the paper): the result equals applying `gradients` that many times
    (`qnet_kernel.learn`, in closed form). Runs whose alpha is 0 do not learn (their target
    would equal their output: zero error).
    """
    alpha, steps = state.alpha, state.steps
    shape = alpha.shape
    action_array = _per_learner(action, shape, np.int64)
    if action_array.size and (action_array.min() < 0 or action_array.max() >= params.actions):
        raise ValueError(f"action out of range [0, {params.actions}): {action!r}")
    qnet_kernel.learn(*_flat(state), alpha.reshape(-1), _inputs(proximity, shape), action_array,
                      _per_learner(reward, shape, np.float64), _inputs(proximity_next, shape),
                      params.gamma, params.learning_rate, params.backprop_repeats, params.raw)
    if params.schedule == "step":
        _decay(state, params)
    steps += 1


def _decay(state: QNetState, params: QNetParams, mask: np.ndarray | None = None) -> None:
    """One step of both schedules (where ``mask``): alpha <- alpha / decay where it is > 0,
    T <- max(T / decay, temperature_min)."""
    alpha, temperature = state.alpha, state.temperature
    learning = alpha > 0.0 if mask is None else (alpha > 0.0) & mask
    np.divide(alpha, params.alpha_decay, out=alpha, where=learning)
    if mask is None:
        np.divide(temperature, params.temperature_decay, out=temperature)
        np.maximum(temperature, params.temperature_min, out=temperature)
    else:
        np.copyto(temperature, np.maximum(temperature / params.temperature_decay,
                                          params.temperature_min), where=mask)


def end_episode(state: QNetState, params: QNetParams, mask: np.ndarray | None = None) -> None:
    """Count one finished episode (in every run, or where ``mask``); with
    ``schedule="episode"`` the one decay of alpha and T first; learning stops (alpha = 0)
    once ``learning_episodes`` episodes have ended."""
    if params.schedule == "episode":
        _decay(state, params, mask)
    np.add(state.episodes, 1, out=state.episodes, where=True if mask is None else mask)
    state.alpha[state.episodes >= params.learning_episodes] = 0.0
