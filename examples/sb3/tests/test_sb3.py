"""Stable-Baselines3 on the lab's environment, and the sb3 plug-in: SB3's own loop on the
registered id as it stands, the learners on board (scan by scan, through gym_xnes's
Gymnasium adapter), batched on the vector environment, and on robots over ROS.

They need torch and stable-baselines3, which the lab's venv does not have: run them in the
sb3 venv, ``examples/sb3/make_venv.sh ./swarm test examples/sb3/tests`` (.ci/run does). The
lab's own suite does not collect them (examples/sb3/conftest.py).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import gymnasium
import numpy as np
import pytest
import torch
from stable_baselines3 import PPO, SAC
from stable_baselines3.common.env_util import make_vec_env
from swarmlab_gym_xnes import OnboardLearner
from swarmlab_sb3 import (
    PPO_SPEC,
    SAC_SPEC,
    PpoSettings,
    Randomness,
    SacSettings,
    Sb3Agent,
    make_model,
)
from swarmlab_sb3.batched import run_batched, run_lockstep

from robot_agent.core.check import check_learner
from robot_agent.core.learner import AgentContext, BatchJob, Learner
from sim_server.world.config import WorldConfig
from swarm_common.config import ConfigError

# SB3's networks here are tiny: torch's second thread only contends for the two cores.
torch.set_num_threads(1)

ROOT = Path(__file__).resolve().parents[3]
ID = "swarmlab/ObstacleAvoidance-v0"
QUIET = {"sensor_noise": False, "wheel_slip": 0}  # the world without noise: runs repeat exactly
STEPS = 12
PPO_SMALL = PpoSettings(episodes=4, final_evaluations=2, rollout_episodes=2, batch_size=8)
SAC_SMALL = SacSettings(episodes=4, final_evaluations=2, learning_starts=10, batch_size=8,
                        train_freq=2)


def _mean_reward(model, episodes: int = 3, seed: int = 100) -> float:
    env = gymnasium.make(ID)
    total = 0.0
    for k in range(episodes):
        obs, _ = env.reset(seed=seed + k)
        for _ in range(625):
            action, _ = model.predict(obs, deterministic=True)
            obs, reward, *_ = env.step(action)
            total += float(reward)
    return total / (625 * episodes)


# --- SB3 itself on the registered id, unchanged --------------------------------------------------
def test_make_vec_env_and_ppo_take_the_id_as_it_stands() -> None:
    env = make_vec_env(ID, n_envs=8)  # no env_kwargs
    model = PPO("MlpPolicy", env, seed=0)
    before = [p.detach().clone() for p in model.policy.parameters()]
    model.learn(total_timesteps=2048 * 8)  # one rollout of SB3's default size, one update
    assert model.num_timesteps == 2048 * 8
    assert any(not torch.equal(a, b) for a, b in zip(before, model.policy.parameters(),
                                                        strict=True))
    frame = env.render()  # the 8 arenas tiled, as SB3's DummyVecEnv renders
    assert isinstance(frame, np.ndarray) and frame.dtype == np.uint8
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.shape[0] > 640
    one = env.envs[0].render()
    assert one.shape == (640, 800, 3) and one.dtype == np.uint8 and one.std() > 0
    env.close()


def test_sac_learns_in_a_few_thousand_steps() -> None:
    # SB3's SAC, two settings off its defaults: the entropy coefficient learnt from 0.1 (its
    # default, from 1.0, keeps the policy near random for longer than this budget) and a
    # smaller minibatch (a quarter of the time per update). 4,000 steps: 6.4 episodes.
    env = make_vec_env(ID, n_envs=1)
    model = SAC("MlpPolicy", env, seed=0, ent_coef="auto_0.1", learning_rate=1e-3,
                batch_size=64, learning_starts=500, policy_kwargs={"net_arch": [64, 64]})
    untrained = _mean_reward(model)
    model.learn(total_timesteps=4000)
    learnt = _mean_reward(model)
    assert untrained < 0.1 and learnt > 0.5, (untrained, learnt)  # a random policy: ~0.26


# --- the plug-in on board --------------------------------------------------------------------
@pytest.mark.parametrize("spec", [PPO_SPEC, SAC_SPEC], ids=["sb3-ppo", "sb3-sac"])
def test_the_labs_learner_check_passes(spec) -> None:
    # What `./swarm learners --check sb3-ppo` runs: a short run with random scans, every
    # protocol rule, determinism, numpy's and random's global states untouched, its settings
    # as ROS parameters, its batched form loads.
    report = check_learner(spec)
    assert report.ok, "\n".join(report.lines())
    assert "batched form" in report.checks and "randomness" in report.checks
    assert report.evaluations == 6 + 2


@pytest.mark.parametrize("settings", [PPO_SMALL, SAC_SMALL], ids=["ppo", "sac"])
def test_on_board_it_is_sb3s_own_loop(settings, tmp_path: Path) -> None:
    # Drive the on-board learner with the Gymnasium environment as its world (a settling
    # step's new id = reset, a command = step), and SB3's plain model.learn() on an identical
    # environment with the same seed: the same actions and the same network, bit for bit.
    seed = 1234
    env = gymnasium.make(ID, episode_steps=STEPS, world=QUIET)
    agent = Sb3Agent(settings, STEPS, np.random.default_rng(0))
    agent_seed = int(np.random.default_rng(0).integers(2**31 - 1))
    learner = OnboardLearner(agent, STEPS)  # type: ignore[arg-type]
    arenas = env.unwrapped.arenas  # type: ignore[attr-defined]
    evaluation, onboard, actions, step = 0, [], [], 0
    while not learner.done:
        out = learner.on_scan(step, arenas.scan()[0, 0])
        onboard += out.finished
        if out.evaluation != evaluation:  # the world re-poses: the environment resets
            env.reset(seed=seed) if evaluation == 0 else env.reset()
            evaluation = out.evaluation
        elif not learner.done:
            actions.append((out.left, out.right))
            env.step(np.float32([out.left, out.right]))
        step += 1
    assert [r.kind for r in onboard] == ["episode"] * 4 + ["final"] * 2
    assert all(r.steps == STEPS for r in onboard)

    class Recorded(gymnasium.Wrapper):
        def __init__(self, env) -> None:
            super().__init__(env)
            self.actions: list[tuple[float, float]] = []
            self.resets = 0

        def reset(self, **kwargs):
            self.resets += 1
            if self.resets == 1:
                kwargs["seed"] = seed
            return self.env.reset(**kwargs)

        def step(self, action):
            a = np.float32(action)
            self.actions.append((float(a[0]), float(a[1])))
            return self.env.step(action)

    plain_env = Recorded(gymnasium.make(ID, episode_steps=STEPS, world=QUIET))
    randomness = Randomness(agent_seed)
    plain = make_model(settings, plain_env, agent_seed, STEPS, randomness)
    with randomness.torch():
        plain.learn(total_timesteps=settings.episodes * STEPS)
    assert plain_env.actions == actions[:len(plain_env.actions)]
    assert len(plain_env.actions) == settings.episodes * STEPS
    for a, b in zip(agent.model.policy.parameters(), plain.policy.parameters(), strict=True):
        assert torch.equal(a, b)
    # The lab's models log nowhere: SB3's default logger would have made its folder
    # (SB3_LOGDIR, set by conftest.py to tmp_path / "sb3-logs"; /tmp on a user's machine).
    assert not (tmp_path / "sb3-logs").exists()


def test_same_seed_same_numbers_whatever_runs_between() -> None:
    def run(seed: int, interleave: bool = False) -> list:
        learner = PPO_SPEC.build(AgentContext(0, 1, seed, STEPS, np.random.default_rng(seed)),
                                 PPO_SMALL)
        world, out, step = np.random.default_rng(99), [], 0
        while not learner.done:
            o = learner.on_scan(step, world.random(9) ** 3)
            out.append((o.left, o.right, [r.fitness for r in o.finished]))
            if interleave:  # something else draws from the global generators meanwhile
                torch.rand(3)
                np.random.rand()  # noqa: NPY002
            step += 1
        return out

    assert run(3) == run(3, interleave=True)
    assert run(3) != run(4)


def test_a_trained_policy_runs_on_a_robot_as_it_is(tmp_path: Path) -> None:
    # Train (and save) on board, then load it with episodes=0: the robot runs that policy,
    # its actions the model's deterministic ones, no learning.
    path = tmp_path / "ppo-{robot}.zip"
    trained = Sb3Agent(PpoSettings(episodes=2, final_evaluations=0, rollout_episodes=1,
                                   batch_size=12, save=str(path)), STEPS,
                       np.random.default_rng(1), robot=3)
    env = gymnasium.make(ID, episode_steps=STEPS)
    for k in range(2):
        obs, _ = env.reset(seed=k)
        trained.start_episode(obs, {})
        for _ in range(STEPS):
            obs, reward, term, trunc, _ = env.step(trained.act(obs))
            trained.observe(obs, reward, term, trunc, {})
    assert trained.done and (tmp_path / "ppo-3.zip").is_file()
    saved = PPO.load(tmp_path / "ppo-3.zip", device="cpu")  # a plain PPO reads it
    settings = PpoSettings(episodes=0, final_evaluations=2, load=str(tmp_path / "ppo-3.zip"))
    learner = PPO_SPEC.build(AgentContext(0, 1, 1, STEPS, np.random.default_rng(2)), settings)
    assert isinstance(learner, Learner) and learner.total_evaluations == 2
    world, step, finished = np.random.default_rng(7), 0, []
    while not learner.done:
        scan = (world.random(9) ** 3).astype(np.float32)
        out = learner.on_scan(step, scan)
        finished += out.finished
        if out.left or out.right:
            want, _ = saved.predict(scan, deterministic=True)
            assert (out.left, out.right) == tuple(float(v) for v in np.float32(want))
        step += 1
    assert [r.kind for r in finished] == ["final", "final"]


@pytest.mark.parametrize("key, value", [("episodes", -1), ("batch_size", 1), ("net", ()),
                                        ("learning_rate", 0.0)])
def test_bad_settings_are_refused_in_one_line(key: str, value: object) -> None:
    with pytest.raises(ConfigError) as exc:
        PpoSettings(**{key: value})  # type: ignore[arg-type]
    assert key in str(exc.value) and "\n" not in str(exc.value)


# --- batched: the leaderboard's form -------------------------------------------------------------
@pytest.mark.parametrize("spec, settings", [(PPO_SPEC, PPO_SMALL), (SAC_SPEC, SAC_SMALL)],
                         ids=["sb3-ppo", "sb3-sac"])
def test_the_batched_form_repeats_and_reports_what_the_leaderboard_needs(spec, settings) -> None:
    job = BatchJob(spec, settings, False, 2, 2, 7, evaluation_steps=STEPS)
    a, b = run_batched(job), run_batched(job)
    np.testing.assert_array_equal(a.final, b.final)
    assert a.final.shape == (2,) and np.all((a.final >= 0) & (a.final <= 1))
    assert a.how == "batched (vector env: 2 arenas x 2 robots)"
    assert a.budget_s == pytest.approx(6 * STEPS * WorldConfig().control_period)
    assert len(a.curve_t) == len(a.curve_y) == 4  # one point per learning episode
    assert spec.batched_form() is run_batched


def test_lockstep_is_the_agents_on_their_own_environments() -> None:
    # Without noise, arena i of the vector environment is the single environment seeded s + i,
    # so each agent learns exactly what it learns alone.
    n = 2
    envs = gymnasium.make_vec(ID, num_envs=n, episode_steps=STEPS, world=QUIET)
    together = run_lockstep(envs, [Sb3Agent(PPO_SMALL, STEPS, np.random.default_rng(i))
                                   for i in range(n)], seed=40)
    for i in range(n):
        env = gymnasium.make_vec(ID, num_envs=1, episode_steps=STEPS, world=QUIET)
        alone = run_lockstep(env, [Sb3Agent(PPO_SMALL, STEPS, np.random.default_rng(i))],
                             seed=40 + i)[0]
        assert [(e.kind, e.score) for e in alone] == [(e.kind, e.score) for e in together[i]]
    with pytest.raises(ValueError, match="one each"):
        run_lockstep(envs, [Sb3Agent(PPO_SMALL, STEPS, np.random.default_rng(0))])


# --- on robots, over ROS --------------------------------------------------------------------------
@pytest.fixture(scope="module")
def plugin_env(tmp_path_factory: pytest.TempPathFactory) -> dict[str, str]:
    """The two plug-ins installed by pip into a folder of the test's own (from copies: a
    build writes into its source folder), on PYTHONPATH: their entry points are what the
    lab sees."""
    target, sources = tmp_path_factory.mktemp("site"), tmp_path_factory.mktemp("source")
    for name in ("sb3", "gym_xnes"):
        shutil.copytree(ROOT / "examples" / name, sources / name,
                        ignore=shutil.ignore_patterns("build", "*.egg-info", "__pycache__",
                                                      "tests"))
    pip = subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps",
                          "--disable-pip-version-check", "--target", str(target),
                          str(sources / "sb3"), str(sources / "gym_xnes")],
                         capture_output=True, text=True, timeout=300)
    assert pip.returncode == 0, pip.stderr[-2000:]
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(target), env.get("PYTHONPATH", "")]).rstrip(":")
    return env


def _swarm(env: dict[str, str], *args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "swarmlab", *args], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=timeout)


@pytest.mark.ros
@pytest.mark.parametrize("name", ["sb3-ppo", "sb3-sac"])
def test_it_learns_on_two_robots_over_ros_recorded(plugin_env, tmp_path: Path,
                                                   name: str) -> None:
    run = tmp_path / "run"
    short = ["--agent-set", "episodes=4", "--agent-set", "final_evaluations=1"]
    if name == "sb3-ppo":
        short += ["--agent-set", "rollout_episodes=2", "--agent-set", "batch_size=20"]
    else:
        short += ["--agent-set", "learning_starts=20", "--agent-set", "batch_size=16"]
    out = _swarm(plugin_env, "run", "--algorithm", name, "--robots", "2", "--seed", "3",
                 "--evaluation-steps", "20", *short, "--world-set", "command_timeout=30",
                 "--out", str(run), "--quiet")
    assert out.returncode == 0, out.stderr[-3000:]
    result = json.loads((run / "result.json").read_text())
    assert result["status"] == "completed"
    assert result["evaluations_received"] == [5, 5]
    assert result["final"]["n"] == result["final"]["expected_n"] == 2
    assert 0.0 <= result["final"]["mean"] <= 1.0 and result["missed_commands"] == 0
    # rescore="reward": every episode's mean reward again from the recorded scans and commands
    rescore = _swarm(plugin_env, "bag", "rescore", str(run))
    assert rescore.returncode == 0, rescore.stdout + rescore.stderr
    assert "re-scored 10 evaluations" in rescore.stdout
    assert "max abs difference: 0 (" in rescore.stdout


def test_they_run_in_the_leaderboard(plugin_env, tmp_path: Path) -> None:
    out = _swarm(plugin_env, "repro", "leaderboard", "--learners", "sb3-ppo", "sb3-sac",
                 "--robots", "1", "--runs", "2", "--scale", "0.02", "--evaluation-steps", "20",
                 "--set", "sb3-ppo:episodes=4", "--set", "sb3-ppo:final_evaluations=2",
                 "--set", "sb3-sac:episodes=4", "--set", "sb3-sac:final_evaluations=2",
                 "--set", "sb3-sac:learning_starts=20", "--out", str(tmp_path / "lb"),
                 "--no-figures")
    assert out.returncode == 0, out.stderr[-3000:]
    rows = (tmp_path / "lb" / "leaderboard.csv").read_text().splitlines()
    for name in ("sb3-ppo", "sb3-sac"):
        row = next(r for r in rows if r.startswith(f"{name},"))
        assert ",1,2," in row and row.endswith("batched (vector env: 2 arenas x 1 robot)")
