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

The speeds are compiled (`wheel_speed`, numba): the bias and the nine products summed in
that order, so one robot on an agent and thousands of batched arenas (`swarmlab.repro.
pso_batch` calls `wheel_speed` inside its compiled evaluation) get the same bits on any CPU.
(NumPy's `matmul` leaves the order to OpenBLAS's kernels, which differ between CPUs; it was
also most of a batched evaluation's time outside the engine.)
"""

from __future__ import annotations

import math
from typing import Literal, get_args

import numba
import numpy as np

from robot_agent.core.warming import warming
from swarm_common import jitcache

jitcache.install()  # its cached kernels go stale with every project file it imports

__all__ = [
    "CONTROLS",
    "PROXIMITY_SENSORS",
    "SENSOR_THRESHOLD",
    "WEIGHTS",
    "Control",
    "binarise",
    "braitenberg",
    "kernel_control",
    "quantise",
    "warm_up",
    "wheel_speed",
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


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def wheel_speed(w: np.ndarray, i: int, wheel: int, p: np.ndarray, j: int, levels: int,
                binary: bool) -> float:
    """One wheel's speed from weights row ``w[i]`` and proximities row ``p[j]`` (2-D arrays),
    compiled: the arithmetic that defines the controller, for `braitenberg` and for the
    batched evaluations of `swarm_batch.pso_batch` alike.

    v = bias + w_1 i_1 + ... + w_9 i_9, summed in that order (``binary``: each i_k
    binarised first, as `binarise`), clipped to [-1, 1] (NaN stays NaN), then rounded to
    ``levels`` speed levels as `quantise` rounds, bit for bit (``levels`` 0: continuous).
    `kernel_control` gives (levels, binary) of a discretisation.
    """
    base = wheel * (PROXIMITY_SENSORS + 1)
    v = w[i, base]
    for k in range(PROXIMITY_SENSORS):
        x = p[j, k]
        if binary:  # NaN is no obstacle, as in `binarise`
            x = 1.0 if x >= SENSOR_THRESHOLD else 0.0
        v += w[i, base + 1 + k] * x
    if v < -1.0:
        v = -1.0
    elif v > 1.0:
        v = 1.0
    if levels == 0 or v != v:
        return v  # type: ignore[no-any-return]
    step = 2.0 / (levels - 1)
    c = np.ceil(abs(v) / step - 0.5)  # a float: ceil(-0.5) is -0.0, as NumPy's
    sign = 1.0 if v > 0.0 else -1.0 if v < 0.0 else 0.0
    return sign * c * step  # type: ignore[no-any-return]


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _speeds(w: np.ndarray, p: np.ndarray, levels: int, binary: bool, out: np.ndarray) -> None:
    """out (N, 2) <- both wheels of weights w (N or 1, 20) on proximities p (N or 1, 9)."""
    for n in range(out.shape[0]):
        i = n if w.shape[0] > 1 else 0
        j = n if p.shape[0] > 1 else 0
        out[n, 0] = wheel_speed(w, i, 0, p, j, levels, binary)
        out[n, 1] = wheel_speed(w, i, 1, p, j, levels, binary)


def braitenberg(
    weights: np.ndarray, proximity: np.ndarray, control: Control = "cc"
) -> np.ndarray:
    """Wheel speeds (..., 2) = (left, right) in [-1, 1] from weights (..., 20), proximity (..., 9).

    Leading dimensions broadcast against each other (e.g. weights (runs, robots, 20) with
    proximity (runs, robots, 9), or one weight vector for many scans). ``control`` picks the
    discretisation ("cc", "cd", "dd"; see the module docstring). The weights are laid out as in
    Eq. 4: ``weights[..., 0]`` left bias, ``[..., 1:10]`` left sensor weights,
    ``[..., 10]`` right bias, ``[..., 11:20]`` right sensor weights. Each speed is
    `wheel_speed`'s (compiled; the sum in a fixed order, so the same bits on any machine and
    for any batch shape).
    """
    levels, binary = kernel_control(control)  # a bad control: ValueError, first
    w = np.asarray(weights, dtype=np.float64)
    p = np.asarray(proximity, dtype=np.float64)
    if w.shape[-1:] != (WEIGHTS,):
        raise ValueError(f"weights have shape {w.shape}: expected (..., {WEIGHTS})")
    if p.shape[-1:] != (PROXIMITY_SENSORS,):
        raise ValueError(f"proximity has shape {p.shape}: expected (..., {PROXIMITY_SENSORS})")
    if w.ndim == 1 and p.ndim == 1:  # one controller, one scan (an agent's step)
        out = np.empty((1, 2))
        _speeds(_plain(w.reshape(1, WEIGHTS)), _plain(p.reshape(1, PROXIMITY_SENSORS)),
                levels, binary, out)
        return out[0]
    lead = np.broadcast_shapes(w.shape[:-1], p.shape[:-1])
    count = math.prod(lead)
    out = np.empty((count, 2))
    _speeds(_rows(w, lead, count), _rows(p, lead, count), levels, binary, out)
    return out.reshape(*lead, 2)


def warm_up() -> None:
    """Compile `braitenberg`'s kernel (or load it from numba's cache) now: an agent calls
    this before it joins a run, so that its first command does not wait for the compiler
    (a second or two in a fresh checkout, which a lockstep world counts as a miss). Every
    call of `braitenberg` passes the kernel the same array types (`_plain`), so this one
    compilation serves them all. Nothing inside `warming.cold()`."""
    if not warming():
        return
    braitenberg(np.zeros(WEIGHTS), np.zeros(PROXIMITY_SENSORS))


def _plain(a: np.ndarray) -> np.ndarray:
    """``a`` as a C-contiguous, writeable float64 array (a copy only if it is not one): the
    kernel's one signature (a read-only or strided array would compile another)."""
    if a.flags.c_contiguous and a.flags.writeable:
        return a
    return np.array(a, dtype=np.float64, order="C")


def kernel_control(control: Control) -> tuple[int, bool]:
    """`wheel_speed`'s (levels, binary) for a discretisation: its speed levels (0: continuous)
    and whether its sensors are binarised."""
    if control not in _SPEED_LEVELS:
        raise ValueError(f"control = {control!r}: expected one of {', '.join(CONTROLS)}")
    return _SPEED_LEVELS[control] or 0, control == "dd"


def _rows(a: np.ndarray, lead: tuple[int, ...], count: int) -> np.ndarray:
    """``a`` (..., k) as contiguous rows: (1, k) if it is one vector for all, else (count, k)."""
    if math.prod(a.shape[:-1]) == 1:
        return _plain(a.reshape(1, a.shape[-1]))
    return _plain(np.broadcast_to(a, (*lead, a.shape[-1])).reshape(count, -1))
