"""Small numeric helpers on series that both the bag tools and the experiments use."""

from __future__ import annotations

import numpy as np

__all__ = ["moving_mean"]


def moving_mean(y: np.ndarray, window: int) -> np.ndarray:
    """Moving mean over `window` points; the first points average what is there so far."""
    if window <= 1 or len(y) < window:
        return y
    kernel = np.ones(window) / window
    head = np.cumsum(y[: window - 1]) / np.arange(1, window)  # shorter windows at the start
    return np.concatenate([head, np.convolve(y, kernel, mode="valid")])
