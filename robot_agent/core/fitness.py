"""The obstacle-avoidance fitness (Eq. 1-3), per step and accumulated over an evaluation.

    f_v = mean_k |v_l,k + v_r,k| / 2        (speed term, Eq. 2)
    f_i = mean_k i_max,k                    (proximity term, Eq. 3)
    f   = f_v * (1 - f_i)                   (Eq. 1)

Computed on board from the agent's own data: ``proximity`` is the scan the agent received
(continuous, normalised, even for a DD controller: the fitness judges the world, not the
controller's view of it), ``wheels`` the normalised (left, right) command it answered with.
The Q-learners' per-step reward is `step_fitness`.

The one definition of a step's terms and reward is the three compiled scalar functions
`speed_term`, `proximity_term` and `step_reward`: `step_fitness`, `FitnessAccumulator` and
every batched form (`swarm_batch`, the environments' kernels) compute with them, inlined into
their compiled loops, so a change of the fitness is one change here.
"""

from __future__ import annotations

import numba
import numpy as np

from robot_agent.core.warming import warming
from swarm_common import jitcache

jitcache.install()  # its cached kernels go stale with every project file it imports

__all__ = ["FitnessAccumulator", "forward_speed_term", "proximity_term", "speed_term",
           "step_fitness", "step_reward", "warm_up"]


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def speed_term(left: float, right: float) -> float:
    """A step's speed term of Eq. 2, |v_l + v_r| / 2, of normalised wheel speeds."""
    return abs(left + right) * 0.5


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def forward_speed_term(forward: float) -> float:
    """The speed term of a realised normalised forward speed (the "encoder" reading, (v_l +
    v_r) / 2 of the wheels that moved the body): `speed_term` of both wheels at it, |forward|
    exactly."""
    return speed_term(forward, forward)


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def proximity_term(scan: np.ndarray) -> float:
    """A step's proximity term of Eq. 3, i_max: the largest of a scan's (9,) proximities."""
    top = scan[0]
    for j in range(1, scan.shape[0]):
        top = max(top, scan[j])
    return top  # type: ignore[no-any-return]


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def step_reward(speed: float, i_max: float) -> float:
    """A step's fitness (the Q-learners' reward): speed term times 1 - i_max."""
    return speed * (1.0 - i_max)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _step_rewards(scans: np.ndarray, wheels: np.ndarray, out: np.ndarray) -> None:
    for i in range(out.shape[0]):
        out[i] = step_reward(speed_term(wheels[i, 0], wheels[i, 1]), proximity_term(scans[i]))


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _terms(scans: np.ndarray, wheels: np.ndarray, speed: np.ndarray, i_max: np.ndarray) -> None:
    for i in range(speed.shape[0]):
        speed[i] = speed_term(wheels[i, 0], wheels[i, 1])
        i_max[i] = proximity_term(scans[i])


def step_fitness(proximity: np.ndarray, wheels: np.ndarray) -> np.ndarray:
    """Per-step fitness ``|v_l + v_r| / 2 * (1 - i_max)`` of proximity (..., 9), wheels (..., 2).

    In [0, 1] for speeds in [-1, 1] and proximities in [0, 1]; leading dimensions broadcast.
    """
    p = np.asarray(proximity, dtype=np.float64)
    w = np.asarray(wheels, dtype=np.float64)
    shape = np.broadcast_shapes(p.shape[:-1], w.shape[:-1])
    p = np.ascontiguousarray(np.broadcast_to(p, (*shape, p.shape[-1]))).reshape(-1, p.shape[-1])
    w = np.ascontiguousarray(np.broadcast_to(w, (*shape, 2))).reshape(-1, 2)
    out = np.empty(p.shape[0])
    _step_rewards(p, w, out)
    return out.reshape(shape)


def warm_up() -> None:
    """Compile (or load) what one agent's `FitnessAccumulator.add` calls now: the terms, from
    Python, for one robot's floats and scan (a PSO agent calls this before it joins a run,
    so that its first step does not wait for the compiler). Nothing inside `warming.cold()`."""
    if not warming():
        return
    FitnessAccumulator().add(np.zeros(9), np.zeros(2))


class FitnessAccumulator:
    """Running sums for the fitness of one evaluation, for every run of a batch at once.

    ``batch_shape`` is the leading shape of the scans and commands that `add` takes, e.g.
    ``()`` for one agent, ``(runs, robots)`` for the batch engine. `add` allocates nothing
    (in-place sums through a scratch buffer; for one agent without a mask, float sums written
    back into the 0-d arrays), so it can sit on the 32 ms hot path.
    """

    __slots__ = ("_scratch", "batch_shape", "proximity_sum", "speed_sum", "steps")

    def __init__(self, batch_shape: tuple[int, ...] = ()) -> None:
        self.batch_shape = tuple(batch_shape)
        self.speed_sum = np.zeros(self.batch_shape)  # sum_k |v_l + v_r| / 2
        self.proximity_sum = np.zeros(self.batch_shape)  # sum_k i_max
        self.steps = np.zeros(self.batch_shape, dtype=np.int64)
        self._scratch = np.zeros((2, *self.batch_shape))  # the step's terms

    def add(
        self, proximity: np.ndarray, wheels: np.ndarray, mask: np.ndarray | None = None
    ) -> None:
        """Add one control step: proximity (*batch_shape, 9), wheels (*batch_shape, 2).

        ``mask`` (bool, broadcastable to ``batch_shape``) limits the step to some runs, e.g.
        runs whose evaluation has already ended.
        """
        p = np.asarray(proximity, dtype=np.float64)
        w = np.asarray(wheels, dtype=np.float64)
        if p.shape != (*self.batch_shape, 9) or w.shape != (*self.batch_shape, 2):
            raise ValueError(
                f"proximity {p.shape} and wheels {w.shape}: expected "
                f"{(*self.batch_shape, 9)} and {(*self.batch_shape, 2)}"
            )
        if mask is None and not self.batch_shape:
            # One agent: the same sums in float arithmetic (bit-identical to the ufuncs
            # below), stored back into the 0-d arrays.
            left, right = w.tolist()
            self.speed_sum[()] = float(self.speed_sum) + speed_term(left, right)
            self.proximity_sum[()] = float(self.proximity_sum) + proximity_term(p)
            self.steps[()] = int(self.steps) + 1
            return
        speed, i_max = self._scratch
        where = True if mask is None else mask
        _terms(np.ascontiguousarray(p).reshape(-1, 9), np.ascontiguousarray(w).reshape(-1, 2),
               speed.reshape(-1), i_max.reshape(-1))
        np.add(self.speed_sum, speed, out=self.speed_sum, where=where)
        np.add(self.proximity_sum, i_max, out=self.proximity_sum, where=where)
        np.add(self.steps, 1, out=self.steps, where=where)

    def result(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(fitness, f_v, f_i), each of ``batch_shape``: Eq. 1-3 over the steps added so far.

        A run with no steps yet gives NaN (there is no fitness of an empty evaluation; the PSO
        core treats NaN as the worst fitness, so such a candidate can never become a best).
        """
        with np.errstate(invalid="ignore", divide="ignore"):
            f_v = self.speed_sum / self.steps
            f_i = self.proximity_sum / self.steps
        return f_v * (1.0 - f_i), f_v, f_i

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Start a new evaluation: in every run, or only where ``mask`` (bool) is true."""
        if mask is None:
            self.speed_sum.fill(0.0)
            self.proximity_sum.fill(0.0)
            self.steps.fill(0)
            return
        where = np.broadcast_to(mask, self.batch_shape)
        self.speed_sum[where] = 0.0
        self.proximity_sum[where] = 0.0
        self.steps[where] = 0
