"""The batch engine's inner loops, compiled (numba): motion, contacts and IR beams.

With 1-4 robots per arena, NumPy calls on (worlds, robots) arrays spend most of their time in
per-call overhead: the vectorised engine's fixed cost was ~0.3-0.7 ms per control step
whatever the number of arenas, which the long, narrow Q-learning rows pay 10^6 times. These
are the same computations as plain loops, world by world (`BatchWorld` keeps the state, the
random draws and the sensor model).

The helpers of `advance` are inlined into it (``forceinline``): called as functions, every
call of `_resolve_world` (four per arena and control step) paid numba's reference counting
of its array arguments, ~50 ns, most of a one-robot arena's step; inlined, `advance` is 2-4x
faster with the same arithmetic (the same numbers, bit for bit).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from swarm_common import jitcache

jitcache.install()  # its cached kernels go stale with every project file it imports

__all__ = ["advance", "beam_distances", "noisy_proximity", "noisy_reading", "realised_speeds"]

# Taylor coefficients in h^2 of sin(h) / h and cos(h), to h^8 and h^10: the truncation error is
# below 1e-19 for |h| <= 0.125.
_SINC_SERIES = np.array([(-1.0) ** i / math.factorial(2 * i + 1) for i in range(5)])
_COS_SERIES = np.array([(-1.0) ** i / math.factorial(2 * i) for i in range(6)])


@numba.njit(cache=True, nogil=True, error_model="numpy", forceinline=True)
def _clamp(v: float, lim: float) -> float:
    """np.maximum(np.minimum(v, lim), -lim), NaN kept."""
    if v > lim:
        v = lim
    if v < -lim:
        v = -lim
    return v


@numba.njit(cache=True, nogil=True, error_model="numpy", forceinline=True)
def _overlaps(x: np.ndarray, y: np.ndarray, w: int, touch: float) -> bool:
    """Whether any two robots of world w are closer than sqrt(touch)."""
    n = x.shape[1]
    for i in range(n):
        for j in range(i + 1, n):
            dx = x[w, i] - x[w, j]
            dy = y[w, i] - y[w, j]
            if dx * dx + dy * dy < touch:
                return True
    return False


@numba.njit(cache=True, nogil=True, error_model="numpy", forceinline=True)
def _push_apart(x: np.ndarray, y: np.ndarray, w: int, r: float, lim: float, walls: bool,
                dk: np.ndarray, move: np.ndarray) -> None:
    """One Jacobi projection pass over world w, in place: the two robots of every overlapping
    pair move apart along their centre line until they touch, half each; with ``walls``
    (some robot of the pass touches a wall), mass-weighted: a robot at a wall moves only
    along it, and the pass ends clamped to the walls. (Without walls both rules agree.)

    The least (equal-mass) motion that makes a pair touch, as a frictionless impulse with the
    wall's reaction would give: robot i moves lam M_i n, robot j -lam M_j n, M = diag(free x,
    free y), lam = overlap / (n M_i n + n M_j n). (Splitting per axis instead halves how far
    a robot pinned to a wall slides along it, and pinned robots get stuck in corners.)
    """
    n = x.shape[1]
    p = 0
    for i in range(n):  # pairs i < j in row-major order; dk[p] = k (x_i - x_j, y_i - y_j)
        for j in range(i + 1, n):
            dx = x[w, i] - x[w, j]
            dy = y[w, i] - y[w, j]
            d2 = dx * dx
            d2 += dy * dy
            d2 = max(d2, 1e-24)  # coincident centres: no direction, no push (no NaN)
            d = math.sqrt(d2)
            k = max(r / d - 0.5, 0.0)  # robot i's half share moves it by k (x_i - x_j)
            dx *= k
            dy *= k
            if walls:
                fix = 0.0 if abs(x[w, i]) >= lim else 1.0
                fiy = 0.0 if abs(y[w, i]) >= lim else 1.0
                fjx = 0.0 if abs(x[w, j]) >= lim else 1.0
                fjy = 0.0 if abs(y[w, j]) >= lim else 1.0
                den = (fix + fjx) * (dx * dx) + (fiy + fjy) * (dy * dy)
                # free pair: den = 2 k^2 d^2 and robot i moves k d n; else scale by that/den
                scale = k * k * d2 * 2.0
                scale = scale / den if den > 0.0 else 0.0
                dx *= scale
                dy *= scale
                dk[p, 0], dk[p, 1] = dx * fix, dy * fiy  # robot i's move
                dk[p, 2], dk[p, 3] = dx * fjx, dy * fjy  # robot j's move, negated
            else:
                dk[p, 0], dk[p, 1] = dx, dy
                dk[p, 2], dk[p, 3] = dx, dy
            p += 1
    # Sum the moves of every robot over its pairs, in pair order (as i, then as j).
    move[:] = 0.0
    p = 0
    for i in range(n):
        for j in range(i + 1, n):
            move[i, 0] += dk[p, 0]
            move[i, 1] += dk[p, 1]
            move[j, 2] += dk[p, 2]
            move[j, 3] += dk[p, 3]
            p += 1
    for i in range(n):
        x[w, i] = x[w, i] + move[i, 0] - move[i, 2]
        y[w, i] = y[w, i] + move[i, 1] - move[i, 3]
        if walls:
            x[w, i] = _clamp(x[w, i], lim)
            y[w, i] = _clamp(y[w, i], lim)


@numba.njit(cache=True, nogil=True, error_model="numpy", forceinline=True)
def _resolve_world(x: np.ndarray, y: np.ndarray, w: int, r: float, lim: float,
                   touch: float, iterations: int, dk: np.ndarray, move: np.ndarray) -> None:
    """Project the robots of world w into the arena, |x|, |y| <= ``lim``, then out of each
    other: up to ``iterations`` Jacobi passes while a pair is closer than sqrt(touch)."""
    n = x.shape[1]
    for i in range(n):
        x[w, i] = _clamp(x[w, i], lim)
        y[w, i] = _clamp(y[w, i], lim)
    for _ in range(iterations):
        if not _overlaps(x, y, w, touch):
            return
        walls = False
        for i in range(n):
            if abs(x[w, i]) >= lim or abs(y[w, i]) >= lim:
                walls = True
        _push_apart(x, y, w, r, lim, walls, dk, move)


@numba.njit(cache=True, nogil=True, error_model="numpy", forceinline=True)
def _rub(x: np.ndarray, y: np.ndarray, w: int, start: np.ndarray, mu: float,
         lim: float) -> None:
    """Coulomb friction of world w's contacts after a substep's projection, in place.

    The projection moved robot i by c (from its free end ``start[i, 2:]``) along the contact
    normal; that is the normal impulse's displacement, so friction takes up to mu |c| off the
    tangential part of the robot's substep displacement (from ``start[i, :2]``): a robot
    pushing an obstacle within atan(mu) of its normal stays put, beyond it slides on, slower.
    (Position-based friction as in Mueller et al., Position Based Dynamics. Between two
    robots it acts on each robot's own motion, not their relative one: the same for a robot
    pushing one at rest.) Then clamped to the walls again.
    """
    n = x.shape[1]
    for i in range(n):
        cx = x[w, i] - start[i, 2]
        cy = y[w, i] - start[i, 3]
        c2 = cx * cx + cy * cy
        if c2 <= 1e-24:
            continue  # not in contact (or touching without pushing): no normal force
        c = math.sqrt(c2)
        nx = cx / c
        ny = cy / c
        dx = x[w, i] - start[i, 0]
        dy = y[w, i] - start[i, 1]
        dn = dx * nx + dy * ny
        tx = dx - dn * nx
        ty = dy - dn * ny
        t = math.sqrt(tx * tx + ty * ty)
        keep = 0.0 if t <= mu * c else 1.0 - mu * c / t
        x[w, i] = _clamp(start[i, 0] + dn * nx + keep * tx, lim)
        y[w, i] = _clamp(start[i, 1] + dn * ny + keep * ty, lim)


@numba.njit(cache=True, nogil=True, error_model="numpy", forceinline=True)
def _horner(h2: float, coefficients: np.ndarray) -> float:
    """sum_i coefficients[i] h2^i."""
    out = coefficients[-1]
    for i in range(coefficients.shape[0] - 2, -1, -1):
        out = out * h2 + coefficients[i]
    return out


@numba.njit(cache=True, nogil=True, error_model="numpy")
def advance(x: np.ndarray, y: np.ndarray, th: np.ndarray, c: np.ndarray, s: np.ndarray,
            wheels: np.ndarray, max_speed: float, separation: float, dt: float,
            substeps: int, radius: float, limit: float, tolerance: float,
            iterations: int, friction: float = 0.0) -> None:
    """One control period of every world, in place: ``substeps`` substeps of ``dt`` at the
    realised normalised wheel speeds ``wheels`` (worlds, robots, 2), each followed by the
    contact projection of its world (and, with ``friction`` mu > 0, Coulomb friction:
    `_rub`).

    Per substep a robot turns w dt and moves the chord of that arc, v dt sinc(w dt / 2),
    along the substep's mid heading: exact for free motion, as in the PyBullet world. The
    heading is kept as (c, s) = (cos, sin), advanced by rotation (float64 sin/cos cost more
    than all the rest of a robot's substep) and renormalised once per period; th is the
    angle, wrapped to (-pi, pi].
    """
    worlds, n = x.shape
    pairs = max(n * (n - 1) // 2, 1)
    dk = np.empty((pairs, 4))
    move = np.empty((n, 4))
    touch = (2.0 * radius - tolerance) ** 2
    chord = np.empty(n)
    ch = np.empty(n)
    sh = np.empty(n)
    cw = np.empty(n)
    sw = np.empty(n)
    cm = np.empty(n)
    sm = np.empty(n)
    start = np.empty((n, 4))  # with friction: each substep's start and free end (x, y)
    turn_scale = max_speed / separation * dt
    chord_scale = 0.5 * max_speed * dt
    for w in range(worlds):
        for i in range(n):
            vl, vr = wheels[w, i, 0], wheels[w, i, 1]
            turn = (vr - vl) * turn_scale
            half = turn * 0.5
            chord_i = (vl + vr) * chord_scale
            if abs(half) <= 0.125:
                # Taylor series, exact to rounding here and ~10x cheaper than sin and cos
                h2 = half * half
                sinc = _horner(h2, _SINC_SERIES)
                chord[i] = chord_i * sinc
                sh[i] = sinc * half
                ch[i] = _horner(h2, _COS_SERIES)
            else:
                sh[i] = math.sin(half)
                ch[i] = math.cos(half)
                chord[i] = chord_i * (sh[i] / half)
            cw[i] = ch[i] * ch[i] - sh[i] * sh[i]  # the full turn: double angle
            sw[i] = sh[i] * ch[i] * 2.0
            cm[i] = c[w, i] * ch[i] - s[w, i] * sh[i]  # mid heading of the first substep
            sm[i] = s[w, i] * ch[i] + c[w, i] * sh[i]
            th[w, i] += turn * substeps
        for sub in range(substeps):
            if friction > 0.0:
                for i in range(n):
                    start[i, 0] = x[w, i]
                    start[i, 1] = y[w, i]
            for i in range(n):
                x[w, i] += chord[i] * cm[i]
                y[w, i] += chord[i] * sm[i]
            if friction > 0.0:
                for i in range(n):
                    start[i, 2] = x[w, i]
                    start[i, 3] = y[w, i]
            _resolve_world(x, y, w, radius, limit, touch, iterations, dk, move)
            if friction > 0.0:
                _rub(x, y, w, start, friction, limit)
            if sub + 1 < substeps:
                for i in range(n):
                    cm[i], sm[i] = (cm[i] * cw[i] - sm[i] * sw[i],
                                    sm[i] * cw[i] + cm[i] * sw[i])
        for i in range(n):
            ce = cm[i] * ch[i] - sm[i] * sh[i]  # end heading
            se = sm[i] * ch[i] + cm[i] * sh[i]
            f = 1.5 - 0.5 * (ce * ce + se * se)  # one Newton step of 1 / |(c, s)|
            c[w, i] = ce * f
            s[w, i] = se * f
            a = th[w, i]
            if a > math.pi:
                a -= 2.0 * math.pi
            elif a <= -math.pi:
                a += 2.0 * math.pi
            if not -math.pi < a <= math.pi:  # more than one turn off
                a = (a + math.pi) % (2.0 * math.pi) - math.pi
                if a <= -math.pi:
                    a = math.pi
            th[w, i] = a


@numba.njit(cache=True, nogil=True, error_model="numpy", forceinline=True)
def realised_speeds(x: np.ndarray, y: np.ndarray, before: np.ndarray, turn: np.ndarray,
                    period: float, max_speed: float, out: np.ndarray) -> None:
    """out (worlds, robots) <- each robot's normalised forward speed over the last control
    period from its motion (both worlds: `BatchWorld.realised_speed`): the displacement
    along the period's mid heading over the chord factor of the arc, sin(turn/2) / (turn/2),
    so that free motion gives back its speed exactly (to rounding). ``before`` (4, worlds,
    robots): x, y, cos, sin before the period; ``turn`` its heading change (rad)."""
    worlds, n = x.shape
    for w in range(worlds):
        for i in range(n):
            half = 0.5 * turn[w, i]
            ch = math.cos(half)
            sh = math.sin(half)
            c0 = before[2, w, i]
            s0 = before[3, w, i]
            along = (x[w, i] - before[0, w, i]) * (c0 * ch - s0 * sh)
            along += (y[w, i] - before[1, w, i]) * (s0 * ch + c0 * sh)
            chord = 1.0 if half == 0.0 else sh / half
            out[w, i] = along / (chord * period * max_speed)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def beam_distances(x: np.ndarray, y: np.ndarray, c: np.ndarray, s: np.ndarray,
                   cos_a: np.ndarray, sin_a: np.ndarray, half_size: float, radius: float,
                   sensor_radius: float, out: np.ndarray, reach: float = np.inf) -> None:
    """out (worlds, robots, beams) <- distance (m, >= 0) from each beam's mounting point (at
    ``sensor_radius`` from the centre) to the first wall or other robot, not limited to the
    sensor's range; 0 when an obstacle covers the mounting point.

    x, y, c, s: (worlds, robots) centres and the headings' cos and sin; cos_a, sin_a: the
    beams' angles in the robot frame. Against robot j, with q = c_j - c_i in i's frame and u
    the beam's unit direction there, the beam line meets circle j at p -+ sqrt(p^2 - (|q|^2 -
    r^2)) from the centre, p = q . u; p is clamped at 0, which drops circles behind the
    robot (negative discriminant) and makes a centre inside circle j read 0.

    ``reach`` (m): only distances up to it are needed (a sensor reads 0 beyond it). Robots
    whose centre is farther than reach + sensor_radius + radius are not cast against (no
    beam can end on them within reach): every distance <= reach is exact, and the others
    stay > reach (the wall's, or a nearer robot's). The default, inf, casts against all.
    """
    worlds, robots = x.shape
    beams = cos_a.shape[0]
    r2 = radius * radius
    far = reach + sensor_radius + radius + 1e-9  # (a margin for the rounding of |q|^2)
    far2 = far * far  # inf for the default reach
    for w in range(worlds):
        for i in range(robots):
            xi, yi, ci, si = x[w, i], y[w, i], c[w, i], s[w, i]
            o = out[w, i]
            for k in range(beams):
                dx = cos_a[k] * ci - sin_a[k] * si
                dy = sin_a[k] * ci + cos_a[k] * si
                # a zero direction component divides to +inf: that wall is never met
                tx = (math.copysign(half_size, dx) - xi) / dx
                ty = (math.copysign(half_size, dy) - yi) / dy
                o[k] = min(tx, ty)
            for j in range(robots):
                if j == i:
                    continue
                qx = x[w, j] - xi
                qy = y[w, j] - yi
                if qx * qx + qy * qy > far2:
                    continue  # beyond reach: every beam on it would end farther
                fwd = qx * ci + qy * si
                left = qy * ci - qx * si
                e = qx * qx + qy * qy - r2
                for k in range(beams):
                    p = max(cos_a[k] * fwd + sin_a[k] * left, 0.0)
                    disc = p * p - e
                    if disc >= 0.0:
                        hit = p - math.sqrt(disc)
                        if hit < o[k]:
                            o[k] = hit
            for k in range(beams):
                o[k] = max(o[k] - sensor_radius, 0.0)


@numba.njit(cache=True, nogil=True, error_model="numpy", forceinline=True)
def noisy_reading(distance: float, z: float, raw_std: np.ndarray, prox: np.ndarray,
                  max_range: float, cell: float, raw_top: float) -> float:
    """The proximity read at ``distance`` with standard normal ``z`` (`noisy_proximity`)."""
    n_cells = raw_std.shape[0]
    u = min(distance, max_range) * (1.0 / cell)
    v = min(math.floor(u), n_cells - 1)
    u -= v  # position inside the cell, [0, 1]
    row = int(v)
    raw = raw_std[row, 1] * u + raw_std[row, 0]
    std = raw_std[row, 3] * u + raw_std[row, 2]
    raw *= std * z + 1.0
    raw = min(max(raw, 0.0), raw_top)
    f = math.floor(raw)
    i = int(f)
    return prox[i, 1] * (raw - f) + prox[i, 0]  # type: ignore[no-any-return]


@numba.njit(cache=True, nogil=True, error_model="numpy")
def noisy_proximity(distance: np.ndarray, z: np.ndarray, raw_std: np.ndarray,
                    prox: np.ndarray, max_range: float, cell: float, raw_top: float,
                    out: np.ndarray) -> None:
    """out[k] <- the proximity read at ``distance[k]`` with standard normal ``z[k]``: the
    raw value and its relative std, linear inside each ``cell``-wide cell of the lookup
    table (``raw_std`` rows: raw, its rise, std, its rise), times 1 + std z, then back to a
    proximity through the inverse noise-free table, linear in unit cells (``prox`` rows:
    proximity at an integer raw value and its rise to the next): `noisy_reading` of each."""
    for k in range(distance.shape[0]):
        out[k] = noisy_reading(distance[k], z[k], raw_std, prox, max_range, cell, raw_top)
