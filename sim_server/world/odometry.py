"""A robot's realised forward speed from its motion over one control period (both world
backends): what the encoders of wheels that do not slip on the floor would read."""

from __future__ import annotations

import numpy as np

from sim_server.world.khepera import KHEPERA

__all__ = ["realised_speed"]


def realised_speed(dx: np.ndarray, dy: np.ndarray, c0: np.ndarray, s0: np.ndarray,
                   turn: np.ndarray, period: float) -> np.ndarray:
    """Normalised forward speed of robots that moved by (dx, dy) in one control period
    from heading (c0, s0) = (cos, sin) while turning by ``turn`` rad: the displacement along
    the period's mid heading over the chord factor of the arc, sin(turn/2) / (turn/2), so
    that free motion gives back its speed exactly (to rounding)."""
    half = 0.5 * np.asarray(turn, dtype=np.float64)
    ch, sh = np.cos(half), np.sin(half)
    along = dx * (c0 * ch - s0 * sh) + dy * (s0 * ch + c0 * sh)
    with np.errstate(invalid="ignore", divide="ignore"):
        chord = np.where(half == 0.0, 1.0, sh / half)
    return along / (chord * period * KHEPERA.max_speed)  # type: ignore[no-any-return]
