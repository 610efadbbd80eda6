"""A deterministic linear policy between two Gymnasium `Box` spaces, squashed into the action
bounds: ``a = low + (high - low) * (1 + tanh(W o + b)) / 2``.

Nothing here knows the robot: the sizes and bounds come from the spaces, so the policy is the
same for any environment with a 1-D Box observation and a bounded 1-D Box action. For the
obstacle-avoidance task (9 proximities in, 2 wheel speeds in [-1, 1] out) it has 2 x (9 + 1)
= 20 parameters, as many as the paper's Braitenberg controller, but acts through tanh (smooth
saturation) instead of a clip.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces

__all__ = ["LinearPolicy"]


class LinearPolicy:
    """``theta`` = W (actions x observations, row-major) then b (actions): `size` numbers."""

    def __init__(self, observation_space: spaces.Space[Any],
                 action_space: spaces.Space[Any]) -> None:
        for what, space in (("observation", observation_space), ("action", action_space)):
            if not isinstance(space, spaces.Box) or len(space.shape) != 1:
                raise ValueError(f"{what} space {space}: expected a 1-D gymnasium.spaces.Box")
        assert isinstance(action_space, spaces.Box)
        if not (np.isfinite(action_space.low).all() and np.isfinite(action_space.high).all()):
            raise ValueError(f"action space {action_space}: expected finite bounds")
        self.observation_space, self.action_space = observation_space, action_space
        self.observations = int(observation_space.shape[0])  # type: ignore[index]
        self.actions = int(action_space.shape[0])
        self.size = self.actions * (self.observations + 1)
        self._low = np.asarray(action_space.low, dtype=np.float64)
        self._span = np.asarray(action_space.high, dtype=np.float64) - self._low

    def act(self, theta: np.ndarray, observation: Any) -> np.ndarray:
        """The action for one observation, of the action space's dtype."""
        return self.act_batch(np.asarray(theta)[None], np.asarray(observation)[None])[0]

    def act_batch(self, thetas: np.ndarray, observations: Any) -> np.ndarray:
        """Actions (n, actions) for n parameter vectors (n, size) and observations
        (n, observations), row i with policy i; row i equals `act` of its own (same
        arithmetic, element by element)."""
        n, m = self.actions, self.observations
        t = np.asarray(thetas, dtype=np.float64)
        o = np.asarray(observations, dtype=np.float64)
        w = t[:, : n * m].reshape(-1, n, m)
        z = (w * o[:, None, :]).sum(axis=-1) + t[:, n * m:]
        a = self._low + self._span * (0.5 + 0.5 * np.tanh(z))
        return np.clip(a, self.action_space.low, self.action_space.high).astype(
            self.action_space.dtype)
