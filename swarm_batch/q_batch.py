"""Q-learning runs (table or network) batched on the batch engine: one arena per run.

Arena i is run i; each of its robots is an independent learner (`qtable` / `qnet` state
with leading dimensions (runs, robots)), the others being its moving obstacles, with no
communication (the paper's multi-robot Q-learning). The schedule is `q_agent.QAgent`'s:

- an episode is a settling step (every robot re-posed at random, zero speed) and
  `episode_steps` steps in which every robot acts on its scan (softmax, Eq. 10);
- the reward of the action answering scan k is ``|v_l + v_r| / 2`` of that action times
  ``1 - i_max`` of scan k + 1, learnt from (Eq. 9) as soon as scan k + 1 is in; the scan
  answering an episode's last action is the next episode's settling scan, taken before the
  re-pose (so each episode has `episode_steps` rewards);
- an episode's fitness is its mean reward; the network counts finished episodes
  (`qnet.end_episode`: no learning after `learning_episodes`).

All robots of all runs start their episodes at the same step (as the agents do in
lockstep), so every step serves every learner at once.

How it runs: a whole episode (the settling step, the episode's steps and the next settling
scan) is one compiled call (`_table_episode`, `_net_episode`): the engine's step and read
(`swarm_batch.stacked`, the engine's own kernels) and the learner's arithmetic (the
table's Eq. 9 and softmax draw written out as `qtable` and `softmax` compute them; the
network's `qnet_kernel` routines) without returning to Python, which is left with the
random poses and the random numbers, drawn per episode from the same generators in the
same order as the step-by-step loop draws them (`q_reference.run_stepwise`, the reference:
a test checks both give identical numbers). That took the narrow rows from ~0.1-0.2 ms of
Python per control step to none.

Blocks (`Block`, `run_q_blocks`): several independent batches of runs, each with its own
learner generator and engine seed, stacked in one compiled run; each block's numbers are
those of `run_q_batch` on that block alone. Table IV splits its long rows into fixed blocks
of runs (`rows.Row.block`), so that a row's numbers do not depend on how its blocks are
spread over processes or cluster workers.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal, NamedTuple

import numba
import numpy as np

from robot_agent.core import qnet, qnet_kernel, qtable, vexp
from robot_agent.core.fitness import forward_speed_term, proximity_term, speed_term, step_reward
from robot_agent.core.qnet_kernel import LANES
from sim_server.world.config import WorldConfig
from swarm_batch import stacked
from swarm_batch.pso_batch import (
    EVALUATION_STEPS,
    Progress,
    RewardSpeeds,
    check_reward_speeds,
)
from swarm_batch.stacked import StackedWorlds
from swarm_common import jitcache

jitcache.install()  # its cached kernels go stale with every project file it imports

__all__ = ["Block", "Learner", "QBatchResult", "q_steps", "run_q_batch", "run_q_blocks"]

Learner = Literal["qlearn-table", "qlearn-nn"]
_TINY = float(np.finfo(np.float64).tiny)


@dataclass
class QBatchResult:
    """Per-episode records of every run and robot: arrays (runs, robots, episodes)."""

    reward: np.ndarray  # mean reward of the episode (the episode's fitness)
    f_v: np.ndarray  # mean speed term |v_l + v_r| / 2
    f_i: np.ndarray  # mean i_max of the scans answering the actions
    episode_time: np.ndarray  # (episodes,) s of evaluation time per robot at each episode's end
    robot_steps: int
    # The network learner's final weights (runs, robots, ...): hidden weights, hidden bias,
    # output weights, output bias, as `qnet.QNetState`'s; None for the table learner.
    weights: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None


@dataclass(frozen=True)
class Block:
    """A batch of `runs` runs with its own streams: ``rng`` drives its learners (network
    initialisation, then one softmax draw per learner and step), ``world_seed`` its arenas."""

    runs: int
    rng: np.random.Generator
    world_seed: int


def q_steps(episodes: int, episode_steps: int = EVALUATION_STEPS) -> int:
    """Sequential control steps of a batch, for progress bars."""
    return episodes * (episode_steps + 1) + 1


def run_q_batch(
    learner: Learner,
    config: WorldConfig,
    runs: int,
    episodes: int,
    rng: np.random.Generator,
    world_seed: int,
    *,
    params: qtable.QTableParams | qnet.QNetParams | None = None,
    episode_steps: int = EVALUATION_STEPS,
    progress: Progress | None = None,
    reward_speeds: RewardSpeeds = "command",
) -> QBatchResult:
    """`runs` independent Q-learning runs of `episodes` episodes, `config.robots` learners each.

    ``rng`` drives the learners (network initialisation, then one softmax draw per learner
    and step, batched); ``world_seed`` seeds the engine (a `BatchWorld` of `runs` arenas).
    ``reward_speeds``: the reward's speed term |v_l + v_r| / 2 from the action's commanded
    speeds ("command", the paper's) or from the robot's realised motion over the step
    ("encoder": `BatchWorld.realised_speed`, what the wheels' encoders would read).
    """
    check_reward_speeds(reward_speeds)
    return run_q_blocks(learner, config, [Block(runs, rng, world_seed)], episodes,
                        params=params, episode_steps=episode_steps, progress=progress,
                        reward_speeds=reward_speeds)[0]


# ----------------------------------------------------------------------------- compiled

class _Net(NamedTuple):
    """Every learner's network in `qnet_kernel`'s packed layout, with the runner's buffers."""

    w1: np.ndarray
    b1: np.ndarray
    w2: np.ndarray
    b2: np.ndarray
    alpha: np.ndarray  # (C, LANES)
    temperature: np.ndarray
    z: np.ndarray  # the forward pass of the last scan (from choosing the action in it)
    h: np.ndarray
    y: np.ndarray
    x: np.ndarray  # (2, C, 9, LANES): the last two scans, packed
    action: np.ndarray  # (C, LANES)
    reward: np.ndarray
    u: np.ndarray
    acc: np.ndarray  # scratch
    s: np.ndarray
    q: np.ndarray
    cum: np.ndarray  # (4, LANES) scratch of the draw


class _NetParams(NamedTuple):
    gamma: float
    learning_rate: float
    repeats: int
    alpha_decay: float
    temperature_decay: float
    temperature_min: float
    divisor: float  # Q = y / divisor: 1 - gamma (scaled outputs) or 1 (raw)
    raw: bool  # the raw outputs' target (`qnet.QNetParams.outputs`)
    per_step: bool  # the schedules decay every step (else once per episode, in Python)


class _Table(NamedTuple):
    q: np.ndarray  # (L, 512, A)
    alpha: np.ndarray  # (L,) or (L, 512) per state
    temperature: np.ndarray
    state: np.ndarray  # (2, L) the states of the last two scans
    action: np.ndarray  # (L,)
    cum: np.ndarray  # (A,) scratch


class _TableParams(NamedTuple):
    gamma: float
    alpha_decay: float
    alpha_min: float
    temperature_decay: float
    temperature_min: float
    threshold: float
    per_state: bool
    per_step: bool  # False: schedule "episode", the decay once per episode (in Python)


class _Loop(NamedTuple):
    """What a learner's episode loop shares with the engine and the records."""

    scan: np.ndarray  # (W, n, 9)
    zero: np.ndarray  # (W, n, 2) the settling command
    command: np.ndarray  # (W, n, 2)
    speed: np.ndarray  # (L,) |v_l + v_r| / 2 of each learner's last action
    sums: np.ndarray  # (3, L) reward, speed term, i_max of the episode so far
    u: np.ndarray  # the episode's softmax uniforms, block after block
    u_base: np.ndarray  # (L,) learner l's uniform of step k: u[u_base[l] + k u_stride[l]]
    u_stride: np.ndarray
    levels: np.ndarray  # speed levels per wheel


@numba.njit(cache=True, nogil=True, error_model="numpy", forceinline=True)
def _rewards(loop: _Loop, out: np.ndarray) -> None:
    """Each learner's reward of its last action, now that its answering scan is in:
    |v_l + v_r| / 2 of the action times 1 - i_max of the scan; added to the episode's sums."""
    flat = loop.scan.reshape(-1, loop.scan.shape[2])
    for i in range(flat.shape[0]):
        top = proximity_term(flat[i])
        r = step_reward(loop.speed[i], top)
        out[i] = r
        loop.sums[0, i] += r
        loop.sums[1, i] += loop.speed[i]
        loop.sums[2, i] += top


@numba.njit(cache=True, nogil=True, error_model="numpy", forceinline=True)
def _drive(loop: _Loop, action: np.ndarray) -> None:
    """Wheel commands (levels[a // n], levels[a % n]) of the actions (L,); their speed terms."""
    n = loop.levels.shape[0]
    cmd = loop.command.reshape(-1, 2)
    for i in range(cmd.shape[0]):
        left = loop.levels[action[i] // n]
        right = loop.levels[action[i] % n]
        cmd[i, 0] = left
        cmd[i, 1] = right
        loop.speed[i] = speed_term(left, right)


@numba.njit(cache=True, nogil=True, error_model="numpy", forceinline=True)
def _realised(loop: _Loop, a: stacked.Arrays) -> None:
    """The speed terms of the last actions from the robots' realised motion ("encoder")."""
    forward = a.forward.reshape(-1)
    for i in range(loop.speed.shape[0]):
        loop.speed[i] = forward_speed_term(forward[i])


@numba.njit(cache=True, nogil=True, error_model="numpy", forceinline=True)
def _table_learn(t: _Table, p: _TableParams, cur: int, reward: np.ndarray) -> None:
    """Eq. 9 for every learner (`qtable.learn_one`, the agents' own update): the previous
    state's action value moves towards reward + gamma max Q(current state, .), then the
    schedules decay."""
    for i in range(t.q.shape[0]):
        qtable.learn_one(t.q, t.alpha, t.temperature, i, t.state[1 - cur, i], t.action[i],
                         reward[i], t.state[cur, i], p.gamma, p.per_state, p.per_step,
                         p.alpha_decay, p.alpha_min, p.temperature_decay, p.temperature_min)


@numba.njit(cache=True, nogil=True, error_model="numpy", forceinline=True)
def _table_act(t: _Table, p: _TableParams, cur: int, loop: _Loop, k: int) -> None:
    """Each learner's softmax action in its current state (`softmax.sample_softmax`)."""
    actions = t.q.shape[2]
    cum = t.cum
    for i in range(t.q.shape[0]):
        s = t.state[cur, i]
        top = t.q[i, s, 0]
        for a in range(1, actions):
            top = max(top, t.q[i, s, a])
        temp = max(t.temperature[i, s] if p.per_state else t.temperature[i, 0], _TINY)
        for a in range(actions):  # the weights (a loop the compiler vectorises) ...
            cum[a] = vexp.exp((t.q[i, s, a] - top) / temp)
        total = 0.0
        for a in range(actions):  # ... then their running sum, as `softmax._sample_rows`
            total += cum[a]
            cum[a] = total
        threshold = loop.u[loop.u_base[i] + k * loop.u_stride[i]] * total
        count = 0
        for a in range(actions):
            if cum[a] <= threshold:
                count += 1
        t.action[i] = min(count, actions - 1)


@numba.njit(cache=True, nogil=True, error_model="numpy", forceinline=True)
def _table_observe(t: _Table, p: _TableParams, cur: int, scan: np.ndarray) -> None:
    """`qtable.encode_state` of every learner's scan: bit k set iff ds_k >= threshold."""
    flat = scan.reshape(-1, scan.shape[2])
    for i in range(flat.shape[0]):
        code = 0
        for k in range(flat.shape[1]):
            if flat[i, k] >= p.threshold:
                code += 1 << k
        t.state[cur, i] = code


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _table_episode(a: stacked.Arrays, k: stacked.Constants, t: _Table, p: _TableParams,
                   loop: _Loop, steps: int, reward: np.ndarray) -> None:
    """One episode of every table learner: the settling step, `steps` steps, then the next
    settling scan and the learning from it; the episode's sums in ``loop.sums``."""
    loop.sums[:] = 0.0
    stacked.step(a, k, 0, loop.zero)
    cur = 0
    for j in range(steps):
        cur ^= 1
        stacked.read(a, k, loop.scan)
        _table_observe(t, p, cur, loop.scan)
        if j > 0:
            _rewards(loop, reward)
            _table_learn(t, p, cur, reward)
        _table_act(t, p, cur, loop, j)
        _drive(loop, t.action)
        stacked.step(a, k, j + 1, loop.command)
        if k.odometry:
            _realised(loop, a)
    cur ^= 1
    stacked.read(a, k, loop.scan)
    _table_observe(t, p, cur, loop.scan)
    _rewards(loop, reward)
    _table_learn(t, p, cur, reward)


@numba.njit(cache=True, nogil=True, error_model="numpy", forceinline=True)
def _net_observe(net: _Net, cur: int, scan: np.ndarray) -> None:
    """The scans (W, n, 9) packed into net.x[cur] (C, 9, LANES)."""
    flat = scan.reshape(-1, scan.shape[2])
    x = net.x[cur]
    for i in range(flat.shape[0]):
        c, lane = i // LANES, i % LANES
        for k in range(flat.shape[1]):
            x[c, k, lane] = flat[i, k]


@numba.njit(cache=True, nogil=True, error_model="numpy", forceinline=True)
def _net_step(net: _Net, p: _NetParams, cur: int, loop: _Loop, k: int, reward: np.ndarray,
              learn: bool) -> None:
    """Every network learner's step on its current scan, chunk by chunk (while a chunk's
    weights are in cache): `qnet.update` from the last action's reward (``learn``; the
    forward pass of the previous scan is the one the action was chosen with; the update
    leaves the new hidden layer at the current scan), the schedules' decay, then `qnet.act`
    (keeping the forward pass for the next update)."""
    learners = reward.shape[0]
    for c in range(net.w1.shape[0]):
        lanes = min(LANES, learners - c * LANES)
        hidden_done = False  # the update computed the new hidden layer at the scan
        if learn:
            for lane in range(lanes):
                net.reward[c, lane] = reward[c * LANES + lane]
            hidden_done = qnet_kernel._learn_chunk(
                net.w1, net.b1, net.w2, net.b2, net.alpha, c, net.x[1 - cur], net.z, net.h,
                net.y, net.action, net.reward, net.x[cur], p.gamma, p.learning_rate, p.repeats,
                net.s, p.raw)
            for lane in range(lanes if p.per_step else 0):  # else once per episode
                if net.alpha[c, lane] > 0.0:
                    net.alpha[c, lane] /= p.alpha_decay
                net.temperature[c, lane] = max(net.temperature[c, lane] / p.temperature_decay,
                                               p.temperature_min)
        if hidden_done:
            qnet_kernel._output_layer(net.w2, net.b2, c, net.h, net.y, net.acc)
        else:
            qnet_kernel._forward_chunk(net.w1, net.b1, net.w2, net.b2, c, net.x[cur], net.z,
                                       net.h, net.y, net.acc)
        if k >= 0:
            for lane in range(lanes):
                i = c * LANES + lane
                net.u[c, lane] = loop.u[loop.u_base[i] + k * loop.u_stride[i]]
            qnet_kernel._sample_chunk(net.y, c, p.divisor, net.temperature, net.u, net.action,
                                      net.q, net.cum)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _net_episode(a: stacked.Arrays, k: stacked.Constants, net: _Net, p: _NetParams,
                 loop: _Loop, steps: int, reward: np.ndarray, action: np.ndarray) -> None:
    """One episode of every network learner (as `_table_episode`)."""
    loop.sums[:] = 0.0
    stacked.step(a, k, 0, loop.zero)
    cur = 0
    for j in range(steps):
        cur ^= 1
        stacked.read(a, k, loop.scan)
        _net_observe(net, cur, loop.scan)
        if j > 0:
            _rewards(loop, reward)
        _net_step(net, p, cur, loop, j, reward, j > 0)
        for i in range(action.shape[0]):
            action[i] = net.action[i // LANES, i % LANES]
        _drive(loop, action)
        stacked.step(a, k, j + 1, loop.command)
        if k.odometry:
            _realised(loop, a)
    cur ^= 1
    stacked.read(a, k, loop.scan)
    _net_observe(net, cur, loop.scan)
    _rewards(loop, reward)
    _net_step(net, p, cur, loop, -1, reward, True)  # learn only (the forward pass is unused)


def run_q_blocks(
    learner: Learner,
    config: WorldConfig,
    blocks: Sequence[Block],
    episodes: int,
    *,
    params: qtable.QTableParams | qnet.QNetParams | None = None,
    episode_steps: int = EVALUATION_STEPS,
    progress: Progress | None = None,
    reward_speeds: RewardSpeeds = "command",
) -> list[QBatchResult]:
    """`run_q_batch` of every block, stacked in one compiled run: block b's result is
    `run_q_batch(learner, config, b.runs, episodes, b.rng, b.world_seed, ...)`'s."""
    if learner not in ("qlearn-table", "qlearn-nn"):
        raise ValueError(f"learner = {learner!r}: expected 'qlearn-table' or 'qlearn-nn'")
    check_reward_speeds(reward_speeds)
    n = config.robots
    runs = [b.runs for b in blocks]
    worlds = StackedWorlds(config, runs, [b.world_seed for b in blocks],
                           odometry=reward_speeds == "encoder")
    total = worlds.worlds * n
    start = worlds.block_start
    # Learner i (arena w, robot r: i = w n + r) draws the uniform of step k from its block's
    # (episode_steps, runs_b, n) array of the episode.
    u_start = np.concatenate([[0], np.cumsum([episode_steps * r * n for r in runs])])
    arena = np.arange(total) // n
    block_of = np.searchsorted(start, arena, side="right") - 1
    u_base = (u_start[block_of] + (np.arange(total) - start[block_of] * n)).astype(np.int64)
    u_stride = (np.asarray(runs)[block_of] * n).astype(np.int64)
    loop = _Loop(scan=np.empty((worlds.worlds, n, stacked.BEAMS)),
                 zero=np.zeros((worlds.worlds, n, 2)), command=np.zeros((worlds.worlds, n, 2)),
                 speed=np.zeros(total), sums=np.zeros((3, total)),
                 u=np.empty(int(u_start[-1])), u_base=u_base, u_stride=u_stride,
                 levels=np.empty(0))
    reward_now = np.zeros(total)
    action_now = np.zeros(total, dtype=np.int64)
    if learner == "qlearn-table":
        tp = params if isinstance(params, qtable.QTableParams) else qtable.QTableParams()
        inits = [qtable.init(tp, (b.runs * n,), b.rng) for b in blocks]
        init = qtable.QTableState(*(np.concatenate([getattr(x, f) for x in inits])
                                    for f in ("q", "alpha", "temperature", "steps")))
        per_state = tp.schedule == "state"
        table = _Table(q=init.q, alpha=init.alpha.reshape(total, -1),
                       temperature=init.temperature.reshape(total, -1),
                       state=np.zeros((2, total), dtype=np.int64),
                       action=np.zeros(total, dtype=np.int64), cum=np.empty(tp.actions))
        table_params = _TableParams(float(tp.gamma), float(tp.alpha_decay), float(tp.alpha_min),
                                    float(tp.temperature_decay), float(tp.temperature_min),
                                    float(tp.threshold), per_state, tp.schedule != "episode")
        levels = tp.levels
    else:
        np_ = params if isinstance(params, qnet.QNetParams) else qnet.QNetParams()
        nets = [qnet.init(b.rng, np_, (b.runs, n)) for b in blocks]

        def stack(name: str) -> np.ndarray:
            return np.concatenate([getattr(s, name).reshape(b.runs * n, *getattr(
                s, name).shape[2:]) for s, b in zip(nets, blocks, strict=True)])

        pack = qnet_kernel.pack
        chunks = qnet_kernel.chunks(total)
        hidden, actions = np_.hidden, np_.actions
        net = _Net(
            w1=pack(stack("hidden_weights"), total), b1=pack(stack("hidden_bias"), total),
            w2=pack(stack("output_weights"), total), b2=pack(stack("output_bias"), total),
            alpha=pack(stack("alpha"), total), temperature=pack(stack("temperature"), total, 1.0),
            z=np.zeros((chunks, hidden, LANES)), h=np.zeros((chunks, hidden, LANES)),
            y=np.zeros((chunks, actions, LANES)), x=np.zeros((2, chunks, stacked.BEAMS, LANES)),
            action=np.zeros((chunks, LANES), dtype=np.int64), reward=np.zeros((chunks, LANES)),
            u=np.zeros((chunks, LANES)), acc=np.empty((actions, LANES)),
            s=qnet_kernel.scratch(hidden, actions), q=np.empty((actions, LANES)),
            cum=np.empty((4, LANES)))
        net_params = _NetParams(float(np_.gamma), float(np_.learning_rate),
                                int(np_.backprop_repeats), float(np_.alpha_decay),
                                float(np_.temperature_decay), float(np_.temperature_min),
                                float(np_.divisor), np_.raw, np_.schedule == "step")
        levels = np_.levels
    loop = loop._replace(levels=np.asarray(levels, dtype=np.float64))

    records = np.empty((3, total, episodes))
    worlds.prepare(0, 1)
    stacked.read(worlds.arrays, worlds.constants, loop.scan)  # the first settling scan
    for e in range(episodes):
        worlds.randomise()
        worlds.prepare(episode_steps + 1, episode_steps + 1)
        for b, block in enumerate(blocks):
            block.rng.random(out=loop.u[u_start[b]:u_start[b + 1]])
        if learner == "qlearn-table":
            _table_episode(worlds.arrays, worlds.constants, table, table_params, loop,
                           episode_steps, reward_now)
            if not table_params.per_step:  # qtable.end_episode
                np.maximum(table.alpha / tp.alpha_decay, tp.alpha_min, out=table.alpha)
                np.maximum(table.temperature / tp.temperature_decay, tp.temperature_min,
                           out=table.temperature)
        else:
            _net_episode(worlds.arrays, worlds.constants, net, net_params, loop, episode_steps,
                         reward_now, action_now)
            if not net_params.per_step:  # qnet.end_episode's decay
                np.divide(net.alpha, np_.alpha_decay, out=net.alpha, where=net.alpha > 0.0)
                np.maximum(net.temperature / np_.temperature_decay, np_.temperature_min,
                           out=net.temperature)
            if e + 1 >= np_.learning_episodes:  # qnet.end_episode
                net.alpha[...] = 0.0
        records[:, :, e] = loop.sums / episode_steps
        if progress is not None:
            progress(episode_steps + 1)
    if progress is not None:
        progress(1)
    t_e = episode_steps * config.control_period
    final = None
    if learner == "qlearn-nn":
        unpack = qnet_kernel.unpack
        final = tuple(unpack(a, total) for a in (net.w1, net.b1, net.w2, net.b2))
    out = []
    for b, block in enumerate(blocks):
        part = records[:, start[b] * n:start[b + 1] * n].reshape(3, block.runs, n, episodes)
        mine = None if final is None else tuple(
            w[start[b] * n:start[b + 1] * n].reshape(block.runs, n, *w.shape[1:]).copy()
            for w in final)
        out.append(QBatchResult(
            reward=part[0].copy(), f_v=part[1].copy(), f_i=part[2].copy(),
            episode_time=t_e * np.arange(1, episodes + 1),
            robot_steps=(q_steps(episodes, episode_steps)) * block.runs * n,
            weights=mine))  # type: ignore[arg-type]
    return out
