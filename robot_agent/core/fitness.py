"""The obstacle-avoidance fitness (Eq. 1-3), per step and accumulated over an evaluation.

    f_v = mean_k |v_l,k + v_r,k| / 2        (speed term, Eq. 2)
    f_i = mean_k i_max,k                    (proximity term, Eq. 3)
    f   = f_v * (1 - f_i)                   (Eq. 1)

Computed on board from the agent's own data: ``proximity`` is the scan the agent received
(continuous, normalised, even for a DD controller: the fitness judges the world, not the
controller's view of it), ``wheels`` the normalised (left, right) command it answered with.
The Q-learners' per-step reward is `step_fitness`.
"""

from __future__ import annotations

import numpy as np

from robot_agent.core.softmax import float_max

__all__ = ["FitnessAccumulator", "step_fitness"]


def step_fitness(proximity: np.ndarray, wheels: np.ndarray) -> np.ndarray:
    """Per-step fitness ``|v_l + v_r| / 2 * (1 - i_max)`` of proximity (..., 9), wheels (..., 2).

    In [0, 1] for speeds in [-1, 1] and proximities in [0, 1]; leading dimensions broadcast.
    """
    p = np.asarray(proximity, dtype=np.float64)
    w = np.asarray(wheels, dtype=np.float64)
    return np.abs(w[..., 0] + w[..., 1]) * 0.5 * (1.0 - p.max(axis=-1))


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
        self._scratch = np.zeros(self.batch_shape)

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
            self.speed_sum[()] = float(self.speed_sum) + abs(left + right) * 0.5
            self.proximity_sum[()] = float(self.proximity_sum) + float_max(p)
            self.steps[()] = int(self.steps) + 1
            return
        s = self._scratch
        where = True if mask is None else mask
        np.add(w[..., 0], w[..., 1], out=s)
        np.abs(s, out=s)
        s *= 0.5
        np.add(self.speed_sum, s, out=self.speed_sum, where=where)
        np.max(p, axis=-1, out=s)
        np.add(self.proximity_sum, s, out=self.proximity_sum, where=where)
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
