"""The reference of the batched Q-learning runs: `q_batch.run_q_batch`'s runs one Python
iteration per control step, on `BatchWorld` and the learners' own `act`, `update` and
`end_episode` (no compiled loop of its own). The compiled runner draws its poses and random
numbers from the same generators in the same order, and `tests/repro/test_q_batch.py` checks
that both give identical numbers; the speed term of the commanded action is spelt here in
NumPy over all robots at once (`docs/architecture.md`, "Mirrors left")."""

from __future__ import annotations

import numpy as np

from robot_agent.core import qnet, qtable
from sim_server.world.batch import BatchWorld
from sim_server.world.config import WorldConfig
from swarm_batch.pso_batch import EVALUATION_STEPS, Progress, RewardSpeeds, check_reward_speeds
from swarm_batch.q_batch import Learner, QBatchResult

__all__ = ["run_stepwise"]


def run_stepwise(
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
    """`run_q_batch`'s runs step by step: `BatchWorld` and the cores' `act` and `update`,
    one call each per control step; the same numbers, bit for bit."""
    check_reward_speeds(reward_speeds)
    robots = config.robots
    shape = (runs, robots)
    world = BatchWorld(config, runs, world_seed)
    table: qtable.QTableState | None = None
    net: qnet.QNetState | None = None
    if learner == "qlearn-table":
        tp = params if isinstance(params, qtable.QTableParams) else qtable.QTableParams()
        table = qtable.init(tp, shape, rng)
        levels = np.asarray(tp.levels, dtype=np.float64)
    elif learner == "qlearn-nn":
        np_ = params if isinstance(params, qnet.QNetParams) else qnet.QNetParams()
        net = qnet.init(rng, np_, shape)
        levels = np.asarray(np_.levels, dtype=np.float64)
    else:
        raise ValueError(f"learner = {learner!r}: expected 'qlearn-table' or 'qlearn-nn'")
    n_levels = levels.size

    reward = np.empty((runs, robots, episodes))
    f_v = np.empty_like(reward)
    f_i = np.empty_like(reward)
    sums = np.zeros((3, runs, robots))  # reward, speed term, i_max of the current episode
    # Two proximity buffers: the scan of the previous step stays valid as the network's
    # previous state while the next one is read.
    scans = [np.empty((runs, robots, 9)), np.empty((runs, robots, 9))]
    zero = np.zeros((runs, robots, 2))
    wheels = np.empty((runs, robots, 2))
    i_max = np.empty(shape)
    rew = np.empty(shape)
    speed = np.zeros(shape)  # |v_l + v_r| / 2 of the previous action
    prev_obs: np.ndarray | None = None
    prev_action = np.zeros(shape, dtype=np.int64)

    def observe(scan: np.ndarray) -> np.ndarray:
        if table is not None:
            return qtable.encode_state(scan, tp.threshold)
        return scan

    def learn(scan: np.ndarray, obs: np.ndarray) -> None:
        """Reward and Eq. 9 update of the previous actions, now that scan k + 1 is in."""
        assert prev_obs is not None
        np.max(scan, axis=-1, out=i_max)
        np.subtract(1.0, i_max, out=rew)
        np.multiply(rew, speed, out=rew)
        if table is not None:
            qtable.update(table, tp, prev_obs, prev_action, rew, obs)
        else:
            assert net is not None
            qnet.update(net, np_, prev_obs, prev_action, rew, obs)
        sums[0] += rew
        sums[1] += speed
        sums[2] += i_max

    steps_done = 0
    flip = 0
    for e in range(episodes + 1):
        if e > 0:
            # The settling scan of the next episode answers the last action of episode e - 1.
            flip ^= 1
            scan = world.proximity(out=scans[flip])
            learn(scan, observe(scan))
            reward[:, :, e - 1] = sums[0] / episode_steps
            f_v[:, :, e - 1] = sums[1] / episode_steps
            f_i[:, :, e - 1] = sums[2] / episode_steps
            if net is not None:
                qnet.end_episode(net, np_)
            if table is not None:
                qtable.end_episode(table, tp)
            prev_obs = None
            if e == episodes:
                break
        else:
            world.proximity(out=scans[flip])  # the first settling scan: nothing to learn yet
        world.randomise_poses()
        world.step(zero)
        sums.fill(0.0)
        chunk = 1
        for k in range(episode_steps):
            flip ^= 1
            scan = world.proximity(out=scans[flip])
            obs = observe(scan)
            if k > 0:
                learn(scan, obs)
            if table is not None:
                action = qtable.act(rng, table, obs)
            else:
                assert net is not None
                action = qnet.act(rng, net, np_, obs)
            np.take(levels, action // n_levels, out=wheels[..., 0])
            np.take(levels, action % n_levels, out=wheels[..., 1])
            np.add(wheels[..., 0], wheels[..., 1], out=speed)
            np.abs(speed, out=speed)
            speed *= 0.5
            prev_obs, prev_action = obs, action
            world.step(wheels)
            if reward_speeds == "encoder":
                np.abs(world.realised_speed(), out=speed)
            chunk += 1
            if progress is not None and chunk >= 25:
                progress(chunk)
                chunk = 0
        steps_done += episode_steps + 1
        if progress is not None and chunk:
            progress(chunk)
    if progress is not None:
        progress(1)
    t_e = episode_steps * config.control_period
    return QBatchResult(
        reward=reward,
        f_v=f_v,
        f_i=f_i,
        episode_time=t_e * np.arange(1, episodes + 1),
        robot_steps=(steps_done + 1) * runs * robots,
        weights=None if net is None else (net.hidden_weights.copy(), net.hidden_bias.copy(),
                                          net.output_weights.copy(), net.output_bias.copy()),
    )
