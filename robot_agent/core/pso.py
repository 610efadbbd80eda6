"""Noise-resistant particle swarm optimisation (Pugh et al. 2005; the paper's Fig. 2, Table I).

The state holds P particles of D dimensions, with arbitrary leading ("run") dimensions:
positions, velocities and personal bests (..., P, D); the personal best's fitness (..., P) is
the mean of *all* its evaluations so far, ``best_count`` (..., P) how many there are.

Iteration protocol (what `run` does; an agent does the same for the particles it owns):

1. Snapshot: ``nb = neighbourhood_best(state.best_positions, state.best_fitness)``, the best
   of {left, self, right} personal bests as they stood at the end of the previous iteration.
2. Move (not in iteration 0, whose candidates are the initial positions):
   ``move(rng, state, params, nb, mask)``, Eq. 5-6.
3. Evaluate each particle's position: ``record_candidate(state, params, fc, mask)``.
   In iteration 0 the candidate becomes the personal best at once (mean fc, count 1).
4. Re-evaluate each personal best ``reevaluations`` times:
   ``record_reevaluation(state, params, fr, mask)``; the mean becomes (mean n + fr) / (n + 1).
   After the last one, the candidate replaces the personal best if fc > mean (strictly), with
   mean fc and count 1. So after iteration 0 every count is 1 + reevaluations.
5. Share the personal bests (in the distributed setting: publish them to the ring neighbours).

This is synchronous PSO: every move of iteration t uses only personal bests from the end of
iteration t - 1, and a particle's own personal best does not change before its own move. So
the order in which particles are evaluated inside an iteration, and how they are split among
robots (`particle_block`), cannot change the result: the distributed algorithm, where robot r
evaluates its block sequentially and receives the bests of its block's two outside neighbours
over topics before its next iteration, computes the same swarm as one process evaluating
all particles at once (bit for bit, given the same random draws; a test shows it). An agent
calls `move` once per iteration with its block's mask, then evaluates its particles one after
the other with one-particle masks (`particle_mask`).

NaN fitness (a broken evaluation) counts as -inf: it never beats a finite fitness, and a NaN
re-evaluation makes its personal best the worst, to be replaced by the next candidate.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import numpy as np

from swarm_common.config import check_ranges, setting

__all__ = [
    "PsoParams",
    "PsoState",
    "init",
    "move",
    "neighbourhood_best",
    "neighbourhood_best_index",
    "particle_block",
    "particle_mask",
    "record_candidate",
    "record_reevaluation",
    "ring_neighbours",
    "run",
    "swarm_best",
    "velocity_update",
]


@dataclass(frozen=True)
class PsoParams:
    """Noise-resistant PSO settings; defaults are the paper's Table I."""

    particles: int = setting(20, "N_p", low=1, high=100_000)
    iterations: int = setting(30, "N_i", low=1, high=1_000_000)
    dimensions: int = setting(20, "D (the Braitenberg weights)", low=1, high=100_000)
    inertia: float = setting(0.8, "w_I", low=0.0, high=10.0)
    w_personal: float = setting(2.0, "w_p", low=0.0, high=100.0)
    w_neighbour: float = setting(2.0, "w_n", low=0.0, high=100.0)
    init_range: float = setting(
        20.0, "positions and velocities start uniform in [-r, r]", low=0.0, high=1e9)
    v_max: float = setting(
        20.0, "velocities are clamped to [-v_max, v_max]; positions are not", low=0.0, high=1e9,
        low_open=True)
    reevaluations: int = setting(
        1, "N_re, re-evaluations of each personal best per iteration", low=0, high=1000)

    def __post_init__(self) -> None:
        check_ranges(self)


@dataclass
class PsoState:
    """The swarm, for every run of the leading dimensions (arrays are updated in place).

    ``candidate_fitness`` (..., P) holds a candidate's fitness until the re-evaluations of the
    personal best are in (-inf: none pending); ``awaiting`` (..., P) counts those still due.
    ``best_positions`` is meaningless where ``best_count`` is 0 (``best_fitness`` -inf).
    """

    positions: np.ndarray
    velocities: np.ndarray
    best_positions: np.ndarray
    best_fitness: np.ndarray
    best_count: np.ndarray
    candidate_fitness: np.ndarray
    awaiting: np.ndarray


def init(
    rng: np.random.Generator, params: PsoParams, batch_shape: tuple[int, ...] = ()
) -> PsoState:
    """A fresh swarm per run: positions, then velocities, drawn uniform in +-init_range."""
    shape = (*batch_shape, params.particles, params.dimensions)
    r = params.init_range
    positions = rng.uniform(-r, r, shape)
    velocities = rng.uniform(-r, r, shape)
    return PsoState(
        positions=positions,
        velocities=velocities,
        best_positions=positions.copy(),
        best_fitness=np.full(shape[:-1], -np.inf),
        best_count=np.zeros(shape[:-1], dtype=np.int64),
        candidate_fitness=np.full(shape[:-1], -np.inf),
        awaiting=np.zeros(shape[:-1], dtype=np.int64),
    )


def ring_neighbours(particle: int, particles: int) -> tuple[int, int]:
    """(left, right) ring neighbours of ``particle`` among ``particles``, wrapping around."""
    if not 0 <= particle < particles:
        raise ValueError(f"particle = {particle}: expected 0 <= particle < {particles}")
    return (particle - 1) % particles, (particle + 1) % particles


def _finite_or_worst(fitness: np.ndarray | float) -> np.ndarray:
    f = np.asarray(fitness, dtype=np.float64)
    return np.where(np.isnan(f), -np.inf, f)


def neighbourhood_best_index(best_fitness: np.ndarray) -> np.ndarray:
    """Per particle (..., P), the index of the best personal best among {left, self, right}.

    Ties: self wins over the neighbours, and the left neighbour (j - 1) over the right
    (j + 1); NaN counts as -inf.
    """
    f = _finite_or_worst(best_fitness)
    p = f.shape[-1]
    own = np.arange(p)
    index = np.broadcast_to(own, f.shape).copy()
    best = f.copy()
    for shift in (1, -1):  # left neighbour first, then right: strict > keeps earlier winners
        other = np.roll(f, shift, axis=-1)
        better = other > best
        index[better] = np.broadcast_to((own - shift) % p, f.shape)[better]
        np.maximum(best, other, out=best)
    return index


def neighbourhood_best(best_positions: np.ndarray, best_fitness: np.ndarray) -> np.ndarray:
    """Per particle, the position (..., P, D) of the best of {left, self, right} personal bests
    (ties as in `neighbourhood_best_index`). A fresh array: a snapshot, not a view."""
    index = neighbourhood_best_index(best_fitness)
    return np.take_along_axis(best_positions, index[..., None], axis=-2)


def _selection(state: PsoState, mask: np.ndarray | None) -> np.ndarray:
    shape = state.best_count.shape
    return np.ones(shape, bool) if mask is None else np.broadcast_to(mask, shape)


def velocity_update(
    state: PsoState,
    params: PsoParams,
    neighbour_best: np.ndarray,
    r_personal: np.ndarray,
    r_neighbour: np.ndarray,
) -> np.ndarray:
    """Eq. 5 with the given uniforms (..., P, D): new velocities, clamped to +-v_max (new array)."""
    x = state.positions
    v = params.inertia * state.velocities
    v += params.w_personal * r_personal * (state.best_positions - x)
    v += params.w_neighbour * r_neighbour * (neighbour_best - x)
    return np.clip(v, -params.v_max, params.v_max, out=v)


def move(
    rng: np.random.Generator,
    state: PsoState,
    params: PsoParams,
    neighbour_best: np.ndarray,
    mask: np.ndarray | None = None,
) -> None:
    """Eq. 5-6 in place for the particles where ``mask`` (..., P) is true (default: all).

    Random draws: ``u = rng.random((2, *positions.shape))``, one independent U(0, 1) per
    particle, dimension and term (u[0] personal, u[1] neighbour), as in Eq. 5's per-dimension
    rand(). The whole array is drawn whatever the mask, so the stream used does not depend on
    which particles move. Raises if a moving particle has no personal best yet.
    """
    sel = _selection(state, mask)
    if np.any(sel & (state.best_count == 0)):
        raise ValueError("move: a particle has no personal best yet; iteration 0 evaluates "
                         "the initial positions without moving (record_candidate first)")
    u = rng.random((2, *state.positions.shape))
    v = velocity_update(state, params, neighbour_best, u[0], u[1])
    np.copyto(state.velocities, v, where=sel[..., None])
    np.add(state.positions, v, out=state.positions, where=sel[..., None])


def _replace_best(state: PsoState, where: np.ndarray, fitness: np.ndarray) -> None:
    np.copyto(state.best_positions, state.positions, where=where[..., None])
    np.copyto(state.best_fitness, fitness, where=where)
    state.best_count[where] = 1


def _settle(state: PsoState, where: np.ndarray) -> None:
    """Where the re-evaluations are all in: the candidate replaces the best if strictly better."""
    replace = where & (state.candidate_fitness > state.best_fitness)
    _replace_best(state, replace, state.candidate_fitness)
    state.candidate_fitness[where] = -np.inf


def record_candidate(
    state: PsoState,
    params: PsoParams,
    fitness: np.ndarray | float,
    mask: np.ndarray | None = None,
) -> None:
    """Record the evaluation of the particles' current positions (where ``mask``), in place.

    ``fitness`` broadcasts to (..., P), so one agent can pass a scalar with a one-particle mask.
    A particle without a personal best adopts its position as the best (mean fitness, count
    1); otherwise the fitness waits for the personal best's re-evaluations (compared at once
    when ``reevaluations`` is 0).
    """
    sel = _selection(state, mask)
    f = np.broadcast_to(_finite_or_worst(fitness), sel.shape)
    first = sel & (state.best_count == 0)
    _replace_best(state, first, f)
    np.copyto(state.candidate_fitness, f, where=sel & ~first)
    state.awaiting[sel] = params.reevaluations
    if params.reevaluations == 0:
        _settle(state, sel)


def record_reevaluation(
    state: PsoState,
    params: PsoParams,
    fitness: np.ndarray | float,
    mask: np.ndarray | None = None,
) -> None:
    """Record a re-evaluation of the personal bests (where ``mask``), in place.

    The best's mean fitness becomes (mean n + fitness) / (n + 1). After the iteration's last
    re-evaluation the pending candidate replaces the best if its fitness is strictly higher.
    Raises if a selected particle has no re-evaluation due (no `record_candidate` first).
    """
    sel = _selection(state, mask)
    if np.any(sel & (state.awaiting <= 0)):
        raise ValueError("record_reevaluation: no re-evaluation is due for a selected particle "
                         "(call record_candidate for it first in this iteration)")
    f = np.broadcast_to(_finite_or_worst(fitness), sel.shape)
    n = state.best_count
    with np.errstate(invalid="ignore"):  # -inf * 0 outside the selection, discarded below
        mean = (state.best_fitness * n + f) / (n + 1)  # selected: n >= 1, so -inf stays -inf
    np.copyto(state.best_fitness, mean, where=sel)
    n[sel] += 1
    state.awaiting[sel] -= 1
    _settle(state, sel & (state.awaiting == 0))


def swarm_best(state: PsoState) -> tuple[np.ndarray, np.ndarray]:
    """(position (..., D), fitness (...)) of the best personal best; ties: the lowest index."""
    f = _finite_or_worst(state.best_fitness)
    index = np.argmax(f, axis=-1)
    position = np.take_along_axis(state.best_positions, index[..., None, None], axis=-2)
    return position[..., 0, :], np.take_along_axis(f, index[..., None], axis=-1)[..., 0]


def particle_block(robot: int, robots: int, particles: int) -> range:
    """The particles robot ``robot`` of ``robots`` owns: a contiguous block of ceil(P/N).

    The last robots may get fewer, and those beyond the end none (an empty range): with
    P < N, or e.g. 20 particles on 6 robots (blocks of 4: robot 5 gets none). A robot with no
    particle evaluates nothing; it only takes part as an obstacle.
    """
    if robots < 1 or particles < 1:
        raise ValueError(f"robots = {robots}, particles = {particles}: expected both >= 1")
    if not 0 <= robot < robots:
        raise ValueError(f"robot = {robot}: expected 0 <= robot < {robots}")
    size = math.ceil(particles / robots)
    return range(min(robot * size, particles), min((robot + 1) * size, particles))


def particle_mask(indices: Iterable[int], particles: int) -> np.ndarray:
    """A bool mask (P,) selecting ``indices`` (e.g. a `particle_block` or one particle)."""
    mask = np.zeros(particles, dtype=bool)
    mask[list(indices)] = True
    return mask


def run(
    rng: np.random.Generator,
    params: PsoParams,
    evaluate: Callable[[np.ndarray], np.ndarray],
    batch_shape: tuple[int, ...] = (),
) -> tuple[PsoState, np.ndarray]:
    """The whole protocol of the module docstring with a vectorised ``evaluate``.

    ``evaluate(positions (..., P, D)) -> fitness (..., P)`` is called once per candidate round
    and once per re-evaluation round. Returns the final state and the swarm-best fitness after
    each iteration, (iterations, ...).
    """
    state = init(rng, params, batch_shape)
    history = []
    for iteration in range(params.iterations):
        if iteration > 0:
            move(rng, state, params, neighbourhood_best(state.best_positions, state.best_fitness))
        record_candidate(state, params, evaluate(state.positions))
        for _ in range(params.reevaluations):
            record_reevaluation(state, params, evaluate(state.best_positions))
        history.append(swarm_best(state)[1])
    return state, np.stack(history)
