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
lockstep), so one call of each core function per control step serves every learner.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from robot_agent.core import qnet, qtable
from sim_server.world.batch import BatchWorld
from sim_server.world.config import WorldConfig
from swarmlab.repro.pso_batch import EVALUATION_STEPS, Progress

__all__ = ["Learner", "QBatchResult", "q_steps", "run_q_batch"]

Learner = Literal["qlearn-table", "qlearn-nn"]


@dataclass
class QBatchResult:
    """Per-episode records of every run and robot: arrays (runs, robots, episodes)."""

    reward: np.ndarray  # mean reward of the episode (the episode's fitness)
    f_v: np.ndarray  # mean speed term |v_l + v_r| / 2
    f_i: np.ndarray  # mean i_max of the scans answering the actions
    episode_time: np.ndarray  # (episodes,) s of evaluation time per robot at each episode's end
    robot_steps: int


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
) -> QBatchResult:
    """`runs` independent Q-learning runs of `episodes` episodes, `config.robots` learners each.

    ``rng`` drives the learners (network initialisation, then one softmax draw per learner
    and step, batched); ``world_seed`` seeds the engine.
    """
    robots = config.robots
    shape = (runs, robots)
    world = BatchWorld(config, runs, world_seed)
    table: qtable.QTableState | None = None
    net: qnet.QNetState | None = None
    if learner == "qlearn-table":
        tp = params if isinstance(params, qtable.QTableParams) else qtable.QTableParams()
        table = qtable.init(tp, shape)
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
    )
