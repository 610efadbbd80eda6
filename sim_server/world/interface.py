"""What every world backend offers: arrays in, arrays out, shaped (robots, ...).

The PyBullet world (`pybullet_world.PyBulletWorld`) implements this for one arena; the batch
engine (`batch.BatchWorld`) implements the same calls with a leading worlds dimension
(shapes (worlds, robots, ...)).
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from sim_server.world.config import WorldConfig

__all__ = ["World"]


class World(Protocol):
    config: WorldConfig

    @property
    def time(self) -> float:
        """Simulated time in seconds since the world was made."""
        ...

    @property
    def step_count(self) -> int:
        """Number of control periods stepped."""
        ...

    def poses(self) -> np.ndarray:
        """Ground truth, shape (robots, 3): x, y (m, arena centred on 0), heading (rad)."""
        ...

    def set_poses(self, poses: np.ndarray) -> None:
        """Place the robots at `poses` (robots, 3) exactly (tests, pictures)."""
        ...

    def place_robot(self, robot: int, pose: np.ndarray) -> None:
        """Place robot `robot` at `pose` (x, y, heading) exactly, at rest; the others stay."""
        ...

    def randomise_poses(self, which: np.ndarray | None = None) -> None:
        """Give the robots where `which` (robots,) is true (all if None) a random valid pose:
        uniform inside the arena, clear of walls and other robots, uniform heading."""
        ...

    def proximity(self) -> np.ndarray:
        """The nine normalised proximities of each robot, shape (robots, 9), in [0, 1]."""
        ...

    def step(self, wheels: np.ndarray) -> None:
        """Advance one control period with normalised wheel speeds (robots, 2) in [-1, 1]
        (left, right); slip noise is applied to the realised speeds."""
        ...

    def close(self) -> None:
        """Release the backend's resources."""
        ...
