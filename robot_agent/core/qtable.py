"""Tabular Q-learning, the paper's first approach (Table II).

States: the 9 proximities binarised at 0.5 (>= 0.5 is 1, as in the DD controller), encoded as
an integer in [0, 512) with bit k = sensor ds_k (the paper's "9^2 states" is a slip for 2^9).
Actions: the 25 pairs (left level, right level) of the speed levels {-1, -0.5, 0, 0.5, 1};
action ``a`` is ``levels[a // 5]`` on the left wheel and ``levels[a % 5]`` on the right.
Reward: the per-step fitness. Policy: softmax with temperature T (Eq. 10). Learning: Eq. 9,

    Q(s, a) <- (1 - alpha) Q(s, a) + alpha (r + gamma max_a' Q(s', a')),

then, every step, alpha <- max(alpha / 1.0001, 0.3) and T <- max(T / 1.0008, 0.05)
(``schedule="step"``, the reading of Table II we use). ``schedule="state"`` keeps an alpha and
a T per state instead, decayed each time that state is learnt in: a reading under which rare
states keep exploring (an experiment on the paper's slow convergence, not the default).
``schedule="episode"`` decays them once per episode instead (`end_episode`), with the same
factors: the reading "k counts episodes" (an experiment too, `./swarm repro ablation`).

Initial values (not in the paper): Q = ``q_init`` everywhere (default 0), plus uniform noise
in +-``q_init_noise`` (default 0: none) drawn from the generator given to `init`.

Every array of `QTableState` has arbitrary leading ("run") dimensions; `act` and `update` take
states/actions/rewards of that leading shape and work in place, without per-step allocation
beyond a few run-sized index arrays, for one agent or thousands of runs at once.

Eq. 9 and the schedules' step are one compiled function, `learn_one` (a learner's update);
`update` runs it over the runs, and the batched Table IV runner (`swarm_batch.q_batch`)
inlines it into its compiled episodes.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numba
import numpy as np

from robot_agent.core.controller import PROXIMITY_SENSORS, SENSOR_THRESHOLD
from robot_agent.core.softmax import sample_softmax
from swarm_common import jitcache
from swarm_common.config import ConfigError, check_range, check_ranges, setting

jitcache.install()  # its cached kernels go stale with every project file it imports

__all__ = [
    "STATES",
    "QTableParams",
    "QTableState",
    "act",
    "action_wheels",
    "encode_state",
    "end_episode",
    "init",
    "learn_one",
    "update",
]

STATES = 2**PROXIMITY_SENSORS
_BITS = 1 << np.arange(PROXIMITY_SENSORS, dtype=np.int64)
_BIT_VALUES = tuple(int(b) for b in _BITS)
_STATE_SCALARS = tuple(np.int64(k) for k in range(STATES))  # encode_state's 0-d results


def check_levels(owner: str, levels: tuple[float, ...]) -> None:
    """Speed levels must be at least 2 distinct, increasing values in [-1, 1]."""
    if len(levels) < 2 or any(b <= a for a, b in itertools.pairwise(levels)):
        raise ConfigError(f"{owner}.levels = {levels!r}: expected >= 2 increasing values")
    for v in levels:
        check_range(owner, "levels", v, -1.0, 1.0)


@dataclass(frozen=True)
class QTableParams:
    """Tabular Q-learning settings; defaults are the paper's Table II."""

    gamma: float = setting(0.5, "discount factor", low=0.0, high=1.0, high_open=True)
    alpha0: float = setting(1.0, "initial learning rate", low=0.0, high=1.0, low_open=True)
    alpha_decay: float = setting(1.0001, "alpha <- alpha / alpha_decay per step", low=1.0)
    alpha_min: float = setting(0.3, "floor of the learning rate", low=0.0, high='alpha0')
    temperature0: float = setting(20.0, "initial softmax temperature", low=0.0, low_open=True)
    temperature_decay: float = setting(1.0008, "T <- T / temperature_decay per step", low=1.0)
    temperature_min: float = setting(
        0.05, "floor of the softmax temperature", low=0.0, high='temperature0')
    threshold: float = setting(
        SENSOR_THRESHOLD, "proximity >= threshold is an obstacle bit", low=0.0, high=1.0,
        low_open=True)
    levels: tuple[float, ...] = setting((-1.0, -0.5, 0.0, 0.5, 1.0), "speed levels per wheel")
    schedule: str = setting(
        "step", 'alpha and T decay: "step" every step, "state" per state, "episode"')
    q_init: float = setting(
        0.0, "initial Q of every state and action (the paper gives none)", low=-100.0, high=100.0)
    q_init_noise: float = setting(
        0.0, "plus uniform noise in +-q_init_noise (0: none)", low=0.0, high=100.0)

    def __post_init__(self) -> None:
        check_ranges(self)
        name = type(self).__name__
        if self.schedule not in ("step", "state", "episode"):
            raise ConfigError(f"{name}.schedule = {self.schedule!r}: expected 'step', 'state' "
                              "or 'episode'")
        check_levels(name, self.levels)

    @property
    def actions(self) -> int:
        return len(self.levels) ** 2


@dataclass
class QTableState:
    """A learner's table and schedules; leading dimensions are runs.

    q (..., 512, A) action values, 0 at the start; alpha (...) learning rate; temperature (...)
    softmax temperature (both (..., 512), one per state, with ``schedule="state"``); steps
    (...) updates so far.
    """

    q: np.ndarray
    alpha: np.ndarray
    temperature: np.ndarray
    steps: np.ndarray


def init(params: QTableParams, batch_shape: tuple[int, ...] = (),
         rng: np.random.Generator | None = None) -> QTableState:
    """A fresh learner per run of ``batch_shape``: Q = q_init (0), alpha = alpha0,
    T = temperature0. With ``q_init_noise`` > 0, plus uniform(-noise, noise) drawn from
    ``rng`` (required then; nothing is drawn otherwise)."""
    shape = tuple(batch_shape)
    schedules = (*shape, STATES) if params.schedule == "state" else shape
    q = np.zeros((*shape, STATES, params.actions))
    if params.q_init:
        q += params.q_init
    if params.q_init_noise:
        if rng is None:
            raise ValueError("QTableParams.q_init_noise > 0 needs a generator (init's rng)")
        q += rng.uniform(-params.q_init_noise, params.q_init_noise, q.shape)
    return QTableState(
        q=q,
        alpha=np.full(schedules, params.alpha0),
        temperature=np.full(schedules, params.temperature0),
        steps=np.zeros(shape, dtype=np.int64),
    )


def encode_state(proximity: np.ndarray, threshold: float = SENSOR_THRESHOLD) -> np.ndarray:
    """The table state (...) in [0, 512) of proximity (..., 9): bit k set iff ds_k >= threshold."""
    p = np.asarray(proximity)
    if p.shape[-1:] != (PROXIMITY_SENSORS,):
        raise ValueError(f"proximity has shape {p.shape}: expected (..., {PROXIMITY_SENSORS})")
    if p.ndim == 1 and p.dtype == np.float64 and isinstance(threshold, float):
        # One scan: the same comparisons on floats, the same sum of bits.
        code = 0
        for bit, value in zip(_BIT_VALUES, p.tolist(), strict=True):
            if value >= threshold:
                code += bit
        return _STATE_SCALARS[code]  # type: ignore[return-value]  # np.int64, as before
    return (p >= threshold) @ _BITS


def action_wheels(
    action: np.ndarray | int, levels: tuple[float, ...] = QTableParams.levels
) -> np.ndarray:
    """Wheel speeds (..., 2) = (levels[a // n], levels[a % n]) of action(s) a, n = len(levels)."""
    a = np.asarray(action)
    n = len(levels)
    if a.size and (a.min() < 0 or a.max() >= n * n):
        raise ValueError(f"action out of range [0, {n * n}): {a.min()}..{a.max()}")
    lv = np.asarray(levels, dtype=np.float64)
    return np.stack([lv[a // n], lv[a % n]], axis=-1)


def is_index(x: object) -> bool:
    """Whether x is one integer index (a Python or NumPy integer, not a bool or an array)."""
    return isinstance(x, (int, np.integer)) and not isinstance(x, bool)


def _rows(q: np.ndarray, s: np.ndarray | int) -> np.ndarray:
    """The action values (..., A) of state(s) s (...) in table q (..., S, A) (read only: for
    one table and an integer state, a view of its row)."""
    if q.ndim == 2 and is_index(s):
        return q[s]
    return np.take_along_axis(q, np.asarray(s)[..., None, None], axis=-2)[..., 0, :]


def _per_state(state: QTableState) -> bool:
    """Whether the schedules are per state (``schedule="state"``): alpha is (..., 512)."""
    return state.alpha.ndim == state.q.ndim - 1


def _at(values: np.ndarray, s: np.ndarray | int) -> np.ndarray:
    """values (..., 512) at state(s) s (...): each run's entry of its state."""
    return np.take_along_axis(values, np.asarray(s)[..., None], axis=-1)[..., 0]


def act(rng: np.random.Generator, state: QTableState, s: np.ndarray | int) -> np.ndarray:
    """Softmax action(s) (...) in state(s) ``s`` (...), at each run's current temperature.

    Draws exactly one uniform per run from ``rng``. Does not change ``state``.
    """
    temperature = state.temperature
    if _per_state(state):
        temperature = _at(temperature, s)
    return sample_softmax(rng, _rows(state.q, s), temperature)


def update(
    state: QTableState,
    params: QTableParams,
    s: np.ndarray | int,
    a: np.ndarray | int,
    r: np.ndarray | float,
    s_next: np.ndarray | int,
) -> None:
    """One Q-learning step (Eq. 9) per run, then the alpha and T decays (per step, or of
    state s with per-state schedules), in place.

    ``s``, ``a``, ``s_next`` are int arrays (or scalars) of the batch shape, ``r`` the rewards.
    The bootstrap ``max Q(s', .)`` is read before Q(s, a) is written, so s' = s uses the old
    value, as in the textbook update.
    """
    q = state.q
    if not q.flags.c_contiguous:
        raise ValueError("QTableState.q must be C-contiguous (in-place update)")
    batch_shape = q.shape[:-2]
    learners = math.prod(batch_shape)
    per_state = _per_state(state)
    schedules = STATES if per_state else 1
    alpha, temperature = state.alpha, state.temperature
    if not (alpha.flags.c_contiguous and temperature.flags.c_contiguous):
        raise ValueError("QTableState.alpha and temperature must be C-contiguous")
    _learn(q.reshape(learners, *q.shape[-2:]), alpha.reshape(learners, schedules),
           temperature.reshape(learners, schedules), _per_run(s, batch_shape, np.int64),
           _per_run(a, batch_shape, np.int64), _per_run(r, batch_shape, np.float64),
           _per_run(s_next, batch_shape, np.int64), float(params.gamma), per_state,
           params.schedule != "episode", float(params.alpha_decay), float(params.alpha_min),
           float(params.temperature_decay), float(params.temperature_min))
    state.steps += 1


def _per_run(values: object, batch_shape: tuple[int, ...], dtype: type) -> np.ndarray:
    """``values`` (a scalar, or of the batch shape) as a contiguous 1-d array, one per run."""
    v: np.ndarray = np.asarray(values, dtype=dtype)
    if v.shape != batch_shape:
        v = np.broadcast_to(v, batch_shape)
    return np.ascontiguousarray(v).reshape(-1)


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def learn_one(q: np.ndarray, alpha: np.ndarray, temperature: np.ndarray, i: int, s: int,
              a: int, r: float, s_next: int, gamma: float, per_state: bool, per_step: bool,
              alpha_decay: float, alpha_min: float, temperature_decay: float,
              temperature_min: float) -> None:
    """Eq. 9 for learner ``i`` of q (learners, 512, A): Q(s, a) moves towards r + gamma
    max Q(s', .) (read before the write: s' = s bootstraps from the old value) at rate
    alpha; then, per step, alpha <- max(alpha / alpha_decay, alpha_min) and T likewise.
    alpha and temperature (learners, K): one schedule per learner (K = 1), or one per state
    (K = 512, only state s's moves)."""
    actions = q.shape[2]
    bootstrap = q[i, s_next, 0]
    for b in range(1, actions):
        bootstrap = max(bootstrap, q[i, s_next, b])
    k = s if per_state else 0
    rate = alpha[i, k]
    q[i, s, a] = (1.0 - rate) * q[i, s, a] + rate * (r + gamma * bootstrap)
    if per_step:
        alpha[i, k] = max(rate / alpha_decay, alpha_min)
        temperature[i, k] = max(temperature[i, k] / temperature_decay, temperature_min)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _learn(q: np.ndarray, alpha: np.ndarray, temperature: np.ndarray, s: np.ndarray,
           a: np.ndarray, r: np.ndarray, s_next: np.ndarray, gamma: float, per_state: bool,
           per_step: bool, alpha_decay: float, alpha_min: float, temperature_decay: float,
           temperature_min: float) -> None:
    for i in range(q.shape[0]):
        learn_one(q, alpha, temperature, i, s[i], a[i], r[i], s_next[i], gamma, per_state,
                  per_step, alpha_decay, alpha_min, temperature_decay, temperature_min)


def _decay(state: QTableState, params: QTableParams) -> None:
    """One step of both schedules: alpha <- max(alpha / decay, min), T likewise."""
    alpha, temperature = state.alpha, state.temperature
    np.divide(alpha, params.alpha_decay, out=alpha)
    np.maximum(alpha, params.alpha_min, out=alpha)
    np.divide(temperature, params.temperature_decay, out=temperature)
    np.maximum(temperature, params.temperature_min, out=temperature)


def end_episode(state: QTableState, params: QTableParams) -> None:
    """At the end of an episode: with ``schedule="episode"`` the one decay of alpha and T
    (the same factors as per step); otherwise nothing."""
    if params.schedule == "episode":
        _decay(state, params)
