"""The environments' per-step arithmetic, compiled (numba): commands in, rewards out.

On (arenas, learners) arrays of a few thousand elements, NumPy's per-call cost and its slow
reductions over a length-9 axis were a third of a step's time at 1024 arenas; these loops
run the fitness's own compiled terms (`fitness.speed_term`, `proximity_term`,
`step_reward`) and the engine's command rule (tests/envs check both).
"""

from __future__ import annotations

import numba
import numpy as np

from robot_agent.core.fitness import proximity_term, speed_term, step_reward
from sim_server.world.batch_step import commanded
from swarm_common import jitcache

jitcache.install()  # its cached kernels go stale with every project file it imports

__all__ = ["commanded_wheels", "step_rewards"]


@numba.njit(cache=True, nogil=True, error_model="numpy")
def commanded_wheels(actions: np.ndarray, out: np.ndarray) -> None:
    """out (arenas, robots, 2)[:, :learners] = actions (arenas, learners, 2), non-finite
    speeds read as 0 and the rest clipped to [-1, 1] (`batch_step.commanded`, the engine's
    rule)."""
    arenas, learners, _ = actions.shape
    for a in range(arenas):
        for r in range(learners):
            for k in range(2):
                out[a, r, k] = commanded(actions[a, r, k])


@numba.njit(cache=True, nogil=True, error_model="numpy")
def step_rewards(scan: np.ndarray, wheels: np.ndarray, out: np.ndarray) -> None:
    """out (arenas, learners) = |v_l + v_r| / 2 * (1 - i_max) of wheels (arenas, robots, 2)
    and scan (arenas, robots, 9), for robots 0 .. learners - 1 (`fitness.step_fitness`)."""
    arenas, learners = out.shape
    for a in range(arenas):
        for r in range(learners):
            out[a, r] = step_reward(speed_term(wheels[a, r, 0], wheels[a, r, 1]),
                                    proximity_term(scan[a, r]))
