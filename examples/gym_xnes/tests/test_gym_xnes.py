"""The Gymnasium xNES plug-in: the learner on a Gymnasium environment, on board (scan by scan,
as the agent node feeds it), and batched on a vector environment; the same numbers each way."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest
from gymnasium import spaces
from swarmlab_gym_xnes import (
    SPEC,
    LinearPolicy,
    OnboardLearner,
    PolicySearch,
    XnesSettings,
    task_spaces,
    train,
    train_vector,
)
from swarmlab_gym_xnes.batched import RobotsVectorEnv, run_batched, vector_env

import swarmlab.envs
from robot_agent.core.check import check_learner
from robot_agent.core.learner import AgentContext, BatchJob, Learner
from sim_server.world.config import WorldConfig
from swarm_common.config import ConfigError
from swarmlab.envs import parallel_env
from swarmlab.envs.task import action_space, observation_space, task_config

SMALL = XnesSettings(generations=3, population=4, final_evaluations=2)
QUIET = {"sensor_noise": False, "wheel_slip": 0}  # the world without noise: runs repeat exactly
STEPS = 12


def _search(seed: int, settings: XnesSettings = SMALL) -> PolicySearch:
    return PolicySearch(*task_spaces(), settings, np.random.default_rng(seed))


def _scans(learner: Learner, seed: int = 99) -> tuple[list, list]:
    """Feed random scans until done: every (step, scan, command) and the Evaluations."""
    world = np.random.default_rng(seed)
    log, finished, step = [], [], 0
    while not learner.done:
        scan = world.random(9) ** 3
        out = learner.on_scan(step, scan)
        assert -1.0 <= out.left <= 1.0 and -1.0 <= out.right <= 1.0
        log.append((step, scan, out))
        finished += out.finished
        step += 1
    return log, finished


# --- the learner on board ---------------------------------------------------------------------
def test_it_speaks_the_learner_protocol_with_its_schedule() -> None:
    learner = SPEC.build(AgentContext(0, 1, 1, STEPS, np.random.default_rng(1)), SMALL)
    assert isinstance(learner, Learner) and isinstance(learner, OnboardLearner)
    _, finished = _scans(learner)
    assert len(finished) == learner.total_evaluations == 3 * 4 + 2
    assert [r.kind for r in finished] == ["candidate"] * 12 + ["final"] * 2
    assert [r.iteration for r in finished] == [0] * 4 + [1] * 4 + [2] * 4 + [3, 3]
    assert [r.evaluation for r in finished] == list(range(1, 15))
    assert all(r.steps == STEPS and r.end_step - r.start_step + 1 == STEPS for r in finished)
    # The finals run the search's mean, which xNES moved from where it started.
    search = learner.search
    finals = [r.position for r in finished if r.kind == "final"]
    assert np.array_equal(finals[0], finals[1]) and np.array_equal(finals[0], search.mean)
    start = np.random.default_rng(1).uniform(-SMALL.init_range, SMALL.init_range, 20)
    assert not np.allclose(search.mean, start)


def test_onboard_rewards_are_what_bag_rescore_recomputes() -> None:
    # rescore="reward": the command answering scan k is judged on scan k + 1, with the speeds
    # as the WheelSpeeds message carries them (float32).
    learner = SPEC.build(AgentContext(0, 1, 2, STEPS, np.random.default_rng(2)), SMALL)
    log, finished = _scans(learner)
    scans = {step: scan for step, scan, _ in log}
    commands = {step: np.float32([out.left, out.right]).astype(np.float64)
                for step, _, out in log}
    for r in finished:
        steps = range(r.start_step, r.end_step + 1)
        speed = np.array([abs(commands[k][0] + commands[k][1]) * 0.5 for k in steps])
        i_max = np.array([scans[k + 1].max() for k in steps])
        assert r.fitness == np.cumsum(speed * (1 - i_max))[-1] / len(speed)
        assert r.f_v == pytest.approx(speed.mean()) and r.f_i == pytest.approx(i_max.mean())
    # Every episode begins with a settling step: zero speed, a new evaluation id.
    for r in finished:
        settle = next(out for step, _, out in log if step == r.start_step - 1)
        assert (settle.left, settle.right, settle.evaluation) == (0.0, 0.0, r.evaluation)


def test_same_seed_same_numbers_and_numpys_global_state_untouched() -> None:
    before = np.random.get_state()[1].copy()  # noqa: NPY002 - the legacy global state itself

    def run(seed: int) -> list:
        learner = SPEC.build(AgentContext(0, 1, seed, STEPS, np.random.default_rng(seed)), SMALL)
        return [(r.kind, r.fitness, r.position.tolist()) for r in _scans(learner)[1]]

    a, b, c = run(3), run(3), run(4)
    assert a == b and a != c
    assert np.array_equal(np.random.get_state()[1], before)  # noqa: NPY002


def test_on_board_it_is_the_gymnasium_loop() -> None:
    # Drive the on-board learner with the Gymnasium environment as its world (a settling
    # step's new id = reset, a command = step) and the plain Gymnasium loop `train` with an
    # identical environment: the same policies, the same scores, bit for bit.
    env = gymnasium.make(swarmlab.envs.ENV_ID, episode_steps=STEPS, world=QUIET)
    learner = OnboardLearner(_search(5), STEPS)
    arenas = env.unwrapped.arenas  # type: ignore[attr-defined]
    evaluation, onboard, step = 0, [], 0
    while not learner.done:
        out = learner.on_scan(step, arenas.scan()[0, 0])  # the scan, float64
        onboard += out.finished
        if out.evaluation != evaluation:  # the world re-poses: the environment resets
            env.reset(seed=11) if evaluation == 0 else env.reset()
            evaluation = out.evaluation
        elif not learner.done:
            env.step(np.float32([out.left, out.right]))
        step += 1
    plain = train(gymnasium.make(swarmlab.envs.ENV_ID, episode_steps=STEPS, world=QUIET),
                  _search(5), seed=11)
    assert [(e.kind, e.score) for e in plain] == [(r.kind, r.fitness) for r in onboard]
    assert all(np.array_equal(e.theta, r.position) for e, r in zip(plain, onboard, strict=True))


# --- the learner on Gymnasium environments ------------------------------------------------------
def test_its_spaces_are_the_environments() -> None:
    task = task_config()
    assert task_spaces() == (observation_space(task), action_space(task))
    env = gymnasium.make(swarmlab.envs.ENV_ID)
    assert task_spaces() == (env.observation_space, env.action_space)


def test_train_runs_the_schedule_on_the_registered_environment() -> None:
    env = gymnasium.make(swarmlab.envs.ENV_ID, episode_steps=STEPS)
    search = _search(6)
    episodes = train(env, search, seed=3)
    assert search.done and len(episodes) == search.total_episodes == 14
    assert all(e.steps == STEPS and 0.0 <= e.score <= 1.0 for e in episodes)
    with pytest.raises(RuntimeError, match="over"):
        search.start_episode(np.zeros(9, np.float32), {})


def test_train_vector_is_n_single_environments() -> None:
    # Without noise the vector environment's arenas are the single environments seeded
    # s + i, bit for bit; so is every search's run, autoresets and all.
    n = 3
    envs = gymnasium.make_vec(swarmlab.envs.ENV_ID, num_envs=n, episode_steps=STEPS,
                              world=QUIET)
    batched = train_vector(envs, [_search(20 + i) for i in range(n)], seed=40)
    for i in range(n):
        env = gymnasium.make(swarmlab.envs.ENV_ID, episode_steps=STEPS, world=QUIET)
        alone = train(env, _search(20 + i), seed=40 + i)
        assert [(e.kind, e.score) for e in alone] == [(e.kind, e.score) for e in batched[i]]


def test_train_vector_checks_what_it_is_given() -> None:
    envs = gymnasium.make_vec(swarmlab.envs.ENV_ID, num_envs=2, episode_steps=STEPS)
    with pytest.raises(ValueError, match="one each"):
        train_vector(envs, [_search(1)])
    other = PolicySearch(spaces.Box(0, 1, (4,), np.float32), task_spaces()[1], SMALL,
                         np.random.default_rng(1))
    with pytest.raises(ValueError, match="spaces"):
        train_vector(envs, [_search(1), other])
    same_step = gymnasium.make_vec(swarmlab.envs.ENV_ID, num_envs=2, autoreset_mode="SameStep")
    with pytest.raises(ValueError, match="NEXT_STEP"):
        train_vector(same_step, [_search(1), _search(2)])


def test_robots_vector_env_is_the_labs_environments() -> None:
    # One robot per arena: the lab's vector environment, step for step.
    rng = np.random.default_rng(0)
    mine = RobotsVectorEnv(3, WorldConfig(robots=1), episode_steps=5)
    labs = gymnasium.make_vec(swarmlab.envs.ENV_ID, num_envs=3, episode_steps=5)
    assert mine.single_observation_space == labs.single_observation_space
    a, b = mine.reset(seed=8)[0], labs.reset(seed=8)[0]
    np.testing.assert_array_equal(a, b)
    for _ in range(12):  # across two autoresets
        actions = rng.uniform(-1, 1, (3, 2)).astype(np.float32)
        for x, y in zip(mine.step(actions), labs.step(actions), strict=True):
            if isinstance(x, np.ndarray):
                np.testing.assert_array_equal(x, y)
    # Several robots per arena, all learning: robot i of arena a is sub-environment a * N + i,
    # each as PettingZoo's environment of that arena sees it (without noise: exactly).
    world = WorldConfig(robots=3, sensor_noise=False, wheel_slip=0)
    mine = RobotsVectorEnv(2, world, episode_steps=5)
    assert mine.num_envs == 6
    obs = mine.reset(seed=4)[0]
    actions = rng.uniform(-1, 1, (6, 2)).astype(np.float32)
    obs, rewards, _, truncated, _ = mine.step(actions)
    for a in range(2):
        one = parallel_env(robots=3, episode_steps=5, world=QUIET)
        one.reset(seed=4 + a)
        o, r, *_ = one.step({f"robot_{i}": actions[a * 3 + i] for i in range(3)})
        for i in range(3):
            np.testing.assert_array_equal(obs[a * 3 + i], o[f"robot_{i}"])
            assert rewards[a * 3 + i] == r[f"robot_{i}"]
    assert not truncated.any()


def test_the_batched_form_repeats_and_reports_what_the_leaderboard_needs() -> None:
    job = BatchJob(SPEC, SMALL, False, 2, 2, 7, evaluation_steps=STEPS)
    a, b = run_batched(job), run_batched(job)
    np.testing.assert_array_equal(a.final, b.final)
    assert a.final.shape == (2,) and np.all((a.final >= 0) & (a.final <= 1))
    assert a.how == "batched (vector env: 2 arenas x 2 robots)"
    t_e = STEPS * WorldConfig().control_period
    assert a.budget_s == pytest.approx(14 * t_e)
    assert len(a.curve_t) == len(a.curve_y) == 12  # one point per learning episode
    assert np.all(np.diff(a.curve_t) > 0)
    assert SPEC.batched_form() is run_batched
    assert isinstance(vector_env(2, WorldConfig(robots=1), STEPS).unwrapped,
                      swarmlab.envs.ObstacleAvoidanceVectorEnv)


# --- the policy and the settings ------------------------------------------------------------
def test_the_policy_stays_in_its_bounds_and_batches_exactly() -> None:
    observation_space, action_space = spaces.Box(-5, 5, (3,)), spaces.Box(0.0, 2.0, (2,))
    policy = LinearPolicy(observation_space, action_space)
    assert policy.size == 2 * (3 + 1)
    rng = np.random.default_rng(0)
    thetas, obs = rng.normal(0, 10, (50, 8)), rng.uniform(-5, 5, (50, 3))
    batch = policy.act_batch(thetas, obs)
    assert batch.dtype == np.float32 and np.all((batch >= 0.0) & (batch <= 2.0))
    for i in range(50):
        np.testing.assert_array_equal(policy.act(thetas[i], obs[i]), batch[i])
    with pytest.raises(ValueError, match="Box"):
        LinearPolicy(spaces.Discrete(4), action_space)
    with pytest.raises(ValueError, match="finite"):
        LinearPolicy(observation_space, spaces.Box(-np.inf, np.inf, (2,)))


@pytest.mark.parametrize("key, value", [("population", 1), ("sigma0", 0.0),
                                        ("generations", 0), ("final_evaluations", -1)])
def test_bad_settings_are_refused_in_one_line(key: str, value: object) -> None:
    with pytest.raises(ConfigError) as exc:
        XnesSettings(**{key: value})  # type: ignore[arg-type]
    assert key in str(exc.value) and "\n" not in str(exc.value)


def test_the_labs_learner_check_passes() -> None:
    # What `./swarm learners --check gym-xnes` runs: a short run with random scans, every
    # protocol rule, determinism, its settings as ROS parameters, its batched form loads.
    report = check_learner(SPEC)
    assert report.ok, "\n".join(report.lines())
    assert report.lines()[0].startswith("gym-xnes: ok (") and "batched form" in report.checks
    assert report.evaluations == 3 * 4 + 2
