"""The Khepera III IR sensor: the real sensor's lookup table, its noise, and linearisation.

A reading is made as on the robot the paper used: the obstacle distance gives a raw value
from the measured lookup table, with Gaussian noise of the table's relative standard
deviation (as Webots' DistanceSensor does); the agent then sees that raw value linearised
through the inverse of the noise-free table and normalised to `clip(1 - d / 0.10, 0, 1)`:
1 when touching, 0 at 10 cm or more.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "CELL",
    "LOOKUP_TABLE",
    "PROX",
    "PROXIMITY_RANGE",
    "RAW_STD",
    "RAW_TOP",
    "distance_from_raw",
    "proximity_from_distance",
    "raw_from_distance",
    "ray_segments",
]

# distance (m), raw value, relative noise std — Webots' Khepera III model.
LOOKUP_TABLE = np.array(
    [
        [0.0000, 3983, 0.0015], [0.0045, 3967, 0.0010], [0.0090, 3947, 0.0024],
        [0.0135, 3561, 0.0955], [0.0180, 2645, 0.1913], [0.0225, 1945, 0.2228],
        [0.0270, 1426, 0.2336], [0.0315, 1093, 0.2315], [0.0360, 841, 0.2403],
        [0.0405, 653, 0.2669], [0.0495, 420, 0.2315], [0.0585, 284, 0.2059],
        [0.0675, 193, 0.1462], [0.0765, 138, 0.1477], [0.0855, 101, 0.1195],
        [0.0945, 78, 0.1478], [0.1035, 60, 0.2162], [0.1530, 23, 0.5235],
        [0.2520, 11, 0.8371], [0.3510, 10, 0.9243], [0.4455, 7, 1.0000],
    ],
    dtype=np.float64,
)
_D = np.ascontiguousarray(LOOKUP_TABLE[:, 0])
_RAW = np.ascontiguousarray(LOOKUP_TABLE[:, 1])
_STD = np.ascontiguousarray(LOOKUP_TABLE[:, 2])
# np.interp needs increasing x: the raw values fall with distance, so invert reversed.
_RAW_UP = np.ascontiguousarray(_RAW[::-1])
_D_DOWN = np.ascontiguousarray(_D[::-1])

PROXIMITY_RANGE = 0.10  # m: beyond it the normalised proximity is 0
MAX_RANGE = float(_D[-1])  # m: the table's last entry; a ray that hits nothing reads this


def raw_from_distance(
    distance: np.ndarray, rng: np.random.Generator | None = None
) -> np.ndarray:
    """Raw sensor value for obstacle distances (m, any shape; inf = nothing in range).

    With `rng`, Gaussian noise of the table's relative std is applied (none without).
    """
    d = np.minimum(distance, MAX_RANGE)
    raw = np.interp(d, _D, _RAW)
    if rng is not None:
        std = np.interp(d, _D, _STD)
        raw = raw * (1.0 + std * rng.standard_normal(raw.shape))
    return raw


def distance_from_raw(raw: np.ndarray) -> np.ndarray:
    """Distance (m) from a raw value through the inverse of the noise-free table."""
    return np.interp(raw, _RAW_UP, _D_DOWN)


def proximity_from_distance(
    distance: np.ndarray, rng: np.random.Generator | None = None
) -> np.ndarray:
    """The normalised proximity the agent sees, in [0, 1], for obstacle distances (m).

    Without `rng` this is exactly `clip(1 - d / 0.10, 0, 1)`; with it, the raw value is
    noisy before linearisation.
    """
    if rng is None:
        return np.clip(1.0 - np.asarray(distance, dtype=np.float64) / PROXIMITY_RANGE, 0.0, 1.0)
    d = distance_from_raw(raw_from_distance(np.asarray(distance, dtype=np.float64), rng))
    return np.clip(1.0 - d / PROXIMITY_RANGE, 0.0, 1.0)


def ray_segments(pose: np.ndarray, proximity: np.ndarray, min_length: float = 0.0) -> np.ndarray:
    """(..., 9, 4) segments x0, y0, x1, y1 of the IR rays of robots at poses (..., 3) (x, y,
    heading) that read `proximity` (..., 9; NaN and values outside [0, 1] are clipped): from
    the body surface out to the sensed obstacle (1 - p) * PROXIMITY_RANGE away (at least
    `min_length`, for drawing a touching sensor), or to the full range when nothing is
    sensed. For pictures of what a robot senses (the live view, replays)."""
    from sim_server.world.khepera import KHEPERA

    pose = np.asarray(pose, dtype=np.float64)
    p = np.clip(np.nan_to_num(np.asarray(proximity, dtype=np.float64), nan=0.0), 0.0, 1.0)
    a = pose[..., 2:3] + KHEPERA.sensor_angles
    c, s = np.cos(a), np.sin(a)
    r0 = KHEPERA.sensor_radius
    reach = np.where(p > 0, np.maximum((1.0 - p) * PROXIMITY_RANGE, min_length),
                     PROXIMITY_RANGE)
    x, y = pose[..., 0:1], pose[..., 1:2]
    return np.stack([x + r0 * c, y + r0 * s, x + (r0 + reach) * c, y + (r0 + reach) * s],
                    axis=-1)


# ------------------------------------------------------------- the response on a uniform grid
# For the batch engine's compiled read (`batch_kernels.noisy_reading`). The lookup table's
# distances are all multiples of 4.5 mm and its raw values are integers, so both directions of
# the response are linear inside every cell of a uniform grid: a table lookup plus one
# multiply-add reproduces `np.interp` over the table exactly (to rounding), at a fraction of
# the cost of its binary search.
CELL = 0.0045  # m
_N_CELLS = round(float(_D[-1]) / CELL)
if not np.allclose(_D / CELL, np.round(_D / CELL), rtol=0.0, atol=1e-9):
    raise AssertionError("LOOKUP_TABLE distances are no longer on the 4.5 mm grid")
_GRID = np.arange(_N_CELLS + 1) * CELL
_RAW_AT = np.interp(_GRID, _D, _RAW)
_STD_AT = np.interp(_GRID, _D, _STD)
# Per 4.5 mm cell: raw value and relative std at the cell's start, and their rises over it.
RAW_STD = np.ascontiguousarray(
    np.stack([_RAW_AT[:-1], np.diff(_RAW_AT), _STD_AT[:-1], np.diff(_STD_AT)], axis=1)
)
RAW_TOP = int(LOOKUP_TABLE[0, 1])  # raw value when touching; the inverse saturates
if not np.array_equal(_RAW, np.round(_RAW)):
    raise AssertionError("LOOKUP_TABLE raw values are no longer integers")
# Proximity as a function of an integer raw value k = 0 .. RAW_TOP, then per unit cell: value
# at k and rise to k + 1.
_PROX_AT = np.clip(
    1.0 - distance_from_raw(np.arange(RAW_TOP + 1, dtype=np.float64)) / PROXIMITY_RANGE,
    0.0,
    1.0,
)
PROX = np.ascontiguousarray(np.stack([_PROX_AT, np.append(np.diff(_PROX_AT), 0.0)], axis=1))
