"""The linear Braitenberg controller of the paper (Eq. 4) and its discretisations.

    v_l = w0  + sum_{k=1..9} i_k w_k
    v_r = w10 + sum_{k=1..9} i_k w_{k+10}

clipped to [-1, 1] (normalised wheel speeds). `i_1..i_9` are the normalised proximities
ds0..ds8 in [0, 1]. Discretisations (Section III):

- ``"cc"``: continuous sensors, continuous speeds;
- ``"cd"``: continuous sensors, speeds to the nearest of {-1, 0, 1};
- ``"dd"``: sensors binarised at 0.5 (a proximity >= 0.5 counts as 1, below as 0), speeds to
  the nearest of {-1, -0.5, 0, 0.5, 1}.

Every function broadcasts over arbitrary leading ("run", "robot") dimensions.
"""

from __future__ import annotations

import math
from typing import Literal, get_args

import numpy as np

__all__ = [
    "CONTROLS",
    "PROXIMITY_SENSORS",
    "SENSOR_THRESHOLD",
    "WEIGHTS",
    "Control",
    "binarise",
    "braitenberg",
    "quantise",
]

Control = Literal["cc", "cd", "dd"]
CONTROLS: tuple[Control, ...] = get_args(Control)
PROXIMITY_SENSORS = 9
WEIGHTS = 2 * (PROXIMITY_SENSORS + 1)  # a bias and one weight per sensor, per wheel
SENSOR_THRESHOLD = 0.5  # half the 10 cm sensor range (paper, Section III)

# Number of evenly spaced speed levels in [-1, 1] per discretisation (None: continuous).
_SPEED_LEVELS: dict[str, int | None] = {"cc": None, "cd": 3, "dd": 5}


def binarise(proximity: np.ndarray, threshold: float = SENSOR_THRESHOLD) -> np.ndarray:
    """1.0 where ``proximity >= threshold``, else 0.0 (same shape, float64).

    The threshold itself counts as "obstacle": a reading of exactly 0.5 is 1. The tabular
    Q-learner's state encoding uses the same rule, so DD-PSO and Q-learning see the same world.
    """
    return (np.asarray(proximity) >= threshold).astype(np.float64)


def quantise(speeds: np.ndarray, levels: int) -> np.ndarray:
    """Each speed in [-1, 1] to the nearest of `levels` evenly spaced values from -1 to 1.

    Ties at exact midpoints go to the level nearer zero (e.g. 0.5 -> 0 with 3 levels,
    -0.75 -> -0.5 with 5), i.e. to the slower speed: the rule is symmetric under v -> -v, so
    a mirrored controller gives mirrored speeds, and it never rounds a tie towards a faster,
    riskier command. Input outside [-1, 1] must be clipped first. `levels` is odd, so that 0
    (standing still) is a level: the rounding below counts on it.
    """
    if levels < 3 or levels % 2 == 0:
        raise ValueError(f"levels = {levels}: expected an odd number of speed levels, at "
                         f"least 3 (0 among them)")
    step = 2.0 / (levels - 1)
    v = np.asarray(speeds, dtype=np.float64)
    # ceil(x - 0.5) is round-half-down on |v|, hence ties towards zero for both signs.
    if v.ndim == 0:
        return np.sign(v) * np.ceil(np.abs(v) / step - 0.5) * step
    if v.shape == (2,):  # one wheel pair: the same operations on floats, if all are finite
        pair = _quantise_floats(v.tolist(), step)
        if pair is not None:
            return np.array(pair)
    # The same operations in the same order, in place in two fresh arrays.
    mag = np.abs(v)
    np.divide(mag, step, out=mag)
    np.subtract(mag, 0.5, out=mag)
    np.ceil(mag, out=mag)
    out = np.sign(v)
    np.multiply(out, mag, out=out)
    np.multiply(out, step, out=out)
    return out


def _quantise_floats(speeds: list[float], step: float) -> list[float] | None:
    """`quantise` of a few floats, bit for bit, or None where that needs NumPy (some v or
    |v| / step not finite). np.sign gives -1, 0 or 1 (0 for -0.0), np.ceil keeps the sign
    of a zero result (np.ceil(-0.3) is -0.0)."""
    out = []
    for v in speeds:
        m = abs(v) / step - 0.5
        if not -math.inf < m < math.inf:
            return None
        c = float(math.ceil(m))
        if c == 0.0:
            c = math.copysign(0.0, m)
        sign = 1.0 if v > 0.0 else -1.0 if v < 0.0 else 0.0
        out.append(sign * c * step)
    return out


def braitenberg(
    weights: np.ndarray, proximity: np.ndarray, control: Control = "cc"
) -> np.ndarray:
    """Wheel speeds (..., 2) = (left, right) in [-1, 1] from weights (..., 20), proximity (..., 9).

    Leading dimensions broadcast against each other (e.g. weights (runs, robots, 20) with
    proximity (runs, robots, 9), or one weight vector for many scans). ``control`` picks the
    discretisation ("cc", "cd", "dd"; see the module docstring). The weights are laid out as in
    Eq. 4: ``weights[..., 0]`` left bias, ``[..., 1:10]`` left sensor weights,
    ``[..., 10]`` right bias, ``[..., 11:20]`` right sensor weights.
    """
    if control not in _SPEED_LEVELS:
        raise ValueError(f"control = {control!r}: expected one of {', '.join(CONTROLS)}")
    w = np.asarray(weights, dtype=np.float64)
    p = np.asarray(proximity, dtype=np.float64)
    if w.shape[-1:] != (WEIGHTS,):
        raise ValueError(f"weights have shape {w.shape}: expected (..., {WEIGHTS})")
    if p.shape[-1:] != (PROXIMITY_SENSORS,):
        raise ValueError(f"proximity has shape {p.shape}: expected (..., {PROXIMITY_SENSORS})")
    if control == "dd":
        p = binarise(p)
    w = w.reshape(*w.shape[:-1], 2, PROXIMITY_SENSORS + 1)  # (..., wheel, bias + sensors)
    speeds = w[..., 0] + np.matmul(w[..., 1:], p[..., :, None])[..., 0]
    levels = _SPEED_LEVELS[control]
    if speeds.shape == (2,):  # one controller: clip (and quantise) two floats, bit for bit
        # np.maximum(v, -1) then np.minimum(v, 1), as below; NaN stays NaN.
        pair = [-1.0 if v < -1.0 else 1.0 if v > 1.0 else v for v in speeds.tolist()]
        if levels is not None:
            quantised = _quantise_floats(pair, 2.0 / (levels - 1))
            if quantised is None:
                return quantise(np.array(pair), levels)
            pair = quantised
        return np.array(pair)
    # np.clip's result, without its Python wrapper (NaN stays NaN in both).
    np.maximum(speeds, -1.0, out=speeds)
    np.minimum(speeds, 1.0, out=speeds)
    return speeds if levels is None else quantise(speeds, levels)
