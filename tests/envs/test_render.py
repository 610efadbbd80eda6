"""Rendering: rgb_array frames (the replay's picture), "human" without a display, the
vector environments out of the box, and what Stable-Baselines3's make_vec_env does."""

from __future__ import annotations

import math
import subprocess
import sys
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.wrappers import RecordEpisodeStatistics
from pettingzoo.test import parallel_api_test, render_test
from pettingzoo.utils.conversions import parallel_to_aec

from swarmlab.envs import ENV_ID, parallel_env, render
from swarmlab.envs.single import ObstacleAvoidanceEnv
from swarmlab.envs.vector import ObstacleAvoidanceVectorEnv

ROOT = Path(__file__).resolve().parents[2]
SHAPE = (640, 800, 3)  # the replay's frame: HEIGHT x WIDTH, RGB
FORWARD = np.array([0.8, 0.8], dtype=np.float32)


def _is_frame(frame: Any) -> bool:
    return isinstance(frame, np.ndarray) and frame.shape == SHAPE and frame.dtype == np.uint8


def _renderer(env: Any) -> Any:
    """The replay renderer behind an environment's frames (built by its first render())."""
    return env.unwrapped._view.frames._renderer


def _tinted(frame: np.ndarray, at: tuple[Any, Any]) -> bool:
    """Whether the pixel at `at` is coloured (a robot's body), not the arena's white."""
    x, y = (round(float(v)) for v in at)
    return int(frame[y, x].astype(int).sum()) < 3 * 250


def test_metadata_declares_the_modes_and_the_control_rate() -> None:
    envs: list[Any] = [ObstacleAvoidanceEnv(), ObstacleAvoidanceVectorEnv(2), parallel_env()]
    for env in envs:
        assert env.metadata["render_modes"] == ["human", "rgb_array"]
        assert env.metadata["render_fps"] == pytest.approx(1 / 0.032)  # 31.25: real time
        assert env.render_mode is None
    slow = ObstacleAvoidanceEnv(world={"control_period": 0.05})
    assert slow.metadata["render_fps"] == pytest.approx(20.0)
    assert ObstacleAvoidanceEnv.metadata["render_fps"] == pytest.approx(31.25)  # untouched
    assert gymnasium.make(ENV_ID, render_mode="rgb_array").render_mode == "rgb_array"
    with pytest.raises(ValueError, match="expected None or one of 'human', 'rgb_array'"):
        ObstacleAvoidanceEnv(render_mode="ansi")
    # The ROS backend reads no poses: refused before any world starts (no ROS needed).
    for make in (ObstacleAvoidanceEnv, parallel_env):
        with pytest.raises(ValueError, match=r"backend='ros' does not render.*render_mode"):
            make(backend="ros", render_mode="rgb_array")


def test_rgb_array_frames_show_the_robots_where_they_are() -> None:
    env = gymnasium.make(ENV_ID, robots=2, render_mode="rgb_array")  # with the env checker
    env.reset(seed=3, options={"poses": [[-0.2, 0.0, 0.0], [0.25, 0.3, 1.0]]})
    first = env.render()
    assert _is_frame(first)
    pixel = _renderer(env).pixel
    assert _tinted(first, pixel(-0.2, 0.0)) and _tinted(first, pixel(0.25, 0.3))
    assert not _tinted(first, pixel(0.0, -0.3))  # the free floor
    for _ in range(40):  # robot 0 drives 0.1 m or so towards +x
        env.step(FORWARD)
    later = env.render()
    assert _is_frame(later) and not np.array_equal(first, later)
    x, y = env.unwrapped.arenas.poses()[0, 0, :2]
    assert x > -0.15 and _tinted(later, pixel(x, y))
    np.testing.assert_array_equal(env.render(), later)  # nothing moved: the same frame
    env.close()


def test_frames_are_deterministic_and_rendering_changes_no_episode() -> None:
    def play(render_mode: str | None) -> tuple[list[np.ndarray], list[Any]]:
        env = ObstacleAvoidanceEnv(robots=3, episode_steps=30, render_mode=render_mode)
        env.action_space.seed(0)
        obs, _ = env.reset(seed=8)
        frames, out = [], [obs]
        for k in range(45):  # across a reset: the panel shows the last episode's reward
            if k == 30:
                out.append(env.reset()[0])
            out.append(env.step(env.action_space.sample())[:4])
            if render_mode is not None and k % 10 == 0:
                frames.append(env.render())
        return frames, out

    a_frames, a = play("rgb_array")
    b_frames, b = play("rgb_array")
    _, plain = play(None)
    assert all(np.array_equal(x, y) for x, y in zip(a_frames, b_frames, strict=True))
    assert gymnasium.utils.env_checker.data_equivalence(a, b, exact=True)
    assert gymnasium.utils.env_checker.data_equivalence(a, plain, exact=True)


def test_render_without_a_mode_warns_and_returns_none() -> None:
    envs: list[Any] = [gymnasium.make(ENV_ID), ObstacleAvoidanceVectorEnv(2), parallel_env()]
    for env in envs:
        env.reset(seed=0)
        with pytest.warns(UserWarning, match="without a render mode returns None"):
            assert env.render() is None
    with pytest.raises(gymnasium.error.ResetNeeded):
        ObstacleAvoidanceEnv(render_mode="rgb_array").render()


def test_rendering_costs_nothing_until_the_first_frame() -> None:
    # Made with a render mode but never rendered (Stable-Baselines3's training envs): step()
    # keeps nothing, and neither matplotlib nor the replay is imported.
    code = (
        "import sys, numpy as np, gymnasium, swarmlab.envs\n"
        "from swarmlab.envs import parallel_env\n"
        "env = gymnasium.make('swarmlab/ObstacleAvoidance-v0', render_mode='rgb_array')\n"
        "vec = gymnasium.make_vec('swarmlab/ObstacleAvoidance-v0', 4, render_mode='rgb_array')\n"
        "par = parallel_env(robots=2, render_mode='rgb_array')\n"
        "env.reset(seed=0); vec.reset(seed=0); par.reset(seed=0)\n"
        "for _ in range(700):\n"
        "    if env.step(env.action_space.sample())[3]: env.reset()\n"
        "    vec.step(vec.action_space.sample())\n"
        "    if not par.agents: par.reset()\n"
        "    par.step({a: par.action_space(a).sample() for a in par.agents})\n"
        "views = [env.unwrapped._view, vec._view, par._view]\n"
        "heavy = ('matplotlib', 'PIL', 'swarmlab.bag.replay')\n"
        "print([v.frames.tracking for v in views], sorted(set(heavy) & set(sys.modules)))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                         text=True, timeout=180)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[False, False, False] []"


def test_a_view_tracks_the_episode_from_its_first_frame() -> None:
    env = ObstacleAvoidanceEnv(episode_steps=20, render_mode="rgb_array")
    env.reset(seed=1)
    for _ in range(8):
        env.step(FORWARD)
    frames = env._view.frames  # type: ignore[union-attr]
    assert not frames.tracking
    env.render()  # half-way: tracked from step 8 on (no trail before it)
    assert frames.tracking and (frames._first, frames.steps) == (8, 8)
    for _ in range(12):
        env.step(FORWARD)
    assert frames.steps == 20
    env.render()
    status = _renderer(env).status(0, 20 * 32_000_000)
    assert status[1] is not None and status[2] is None  # a part-kept episode never "ends"
    env.reset()  # a whole episode from here on
    for _ in range(20):
        env.step(FORWARD)
    env.render()
    text, _, ended = _renderer(env).status(0, 20 * 32_000_000)
    assert ended is not None and ended.iteration == 2
    assert "last: " in text and "episode 2" in text
    assert 0.0 < ended.fitness <= 1.0
    # An episode with no frame drawn: tracking stops at its end, until the next frame.
    env.reset()
    for _ in range(20):
        env.step(FORWARD)
    assert frames.tracking
    env.reset()
    assert not frames.tracking
    env.step(FORWARD)
    assert frames.steps == 0  # nothing kept
    env.reset()
    env.render()
    assert frames.tracking and (frames._first, frames.steps, frames.episode) == (0, 0, 5)


def test_passes_gymnasiums_checker_while_rendering() -> None:
    env = gymnasium.make(ENV_ID, robots=2, render_mode="rgb_array", episode_steps=40)
    with warnings.catch_warnings():  # check_env tries "human" too: headless, it warns
        warnings.simplefilter("ignore", RuntimeWarning)
        check_env(env.unwrapped)
    collected = gymnasium.make(ENV_ID, render_mode="rgb_array_list")  # RenderCollection
    collected.reset(seed=0)
    collected.step(FORWARD)
    frames = collected.render()
    assert isinstance(frames, list) and len(frames) == 2 and all(map(_is_frame, frames))


@pytest.mark.parametrize("mode", ["sync", "async"])
def test_make_vec_sync_and_async_work_out_of_the_box(mode: str) -> None:
    envs = gymnasium.make_vec(ENV_ID, num_envs=4, vectorization_mode=mode)
    obs, _ = envs.reset(seed=0)
    assert obs.shape == (4, 9) and obs.dtype == np.float32
    for _ in range(3):
        obs, rewards, terminated, truncated, _ = envs.step(envs.action_space.sample())
    assert rewards.shape == (4,) and not terminated.any() and not truncated.any()
    envs.close()
    # And rendering: a tuple of one frame per sub-environment, as gymnasium's own envs.
    envs = gymnasium.make_vec(ENV_ID, num_envs=2, vectorization_mode=mode,
                              render_mode="rgb_array", robots=2)
    envs.reset(seed=0)
    envs.step(envs.action_space.sample())
    frames = envs.render()
    assert envs.render_mode == "rgb_array" and isinstance(frames, tuple)
    assert len(frames) == 2 and all(map(_is_frame, frames))
    assert not np.array_equal(frames[0], frames[1])  # seeds 0 and 1: other poses
    envs.close()


def test_vector_env_classes_from_make_thunks() -> None:
    thunks: list[Callable[[], gymnasium.Env[Any, Any]]] = [
        lambda: gymnasium.make(ENV_ID) for _ in range(3)]
    for cls in (gymnasium.vector.SyncVectorEnv, gymnasium.vector.AsyncVectorEnv):
        envs = cls(thunks)
        envs.reset(seed=5)
        for _ in range(630):  # past a truncation: gymnasium's own autoreset
            _, _, _, truncated, _ = envs.step(envs.action_space.sample())
        assert envs.num_envs == 3 and not truncated.any()
        envs.close()


def test_native_vector_env_renders_every_arena() -> None:
    envs = gymnasium.make_vec(ENV_ID, num_envs=3, render_mode="rgb_array", episode_steps=10)
    assert isinstance(envs, ObstacleAvoidanceVectorEnv)
    envs.reset(seed=0)
    first = envs.render()
    assert isinstance(first, tuple) and len(first) == 3 and all(map(_is_frame, first))
    assert not np.array_equal(first[0], first[1])
    actions = np.tile(FORWARD, (3, 1))
    for _ in range(5):
        envs.step(actions)
    later = envs.render()
    assert all(not np.array_equal(a, b) for a, b in zip(first, later, strict=True))
    for _ in range(6):  # the truncation, then NEXT_STEP's reset step
        envs.step(actions)
    assert envs.arenas.steps == 0 and envs._view.frames.episode == 2  # type: ignore[union-attr]
    assert all(map(_is_frame, envs.render()))
    envs.close()
    # SAME_STEP: the truncating step's frame is already the next episode's first.
    same = ObstacleAvoidanceVectorEnv(2, episode_steps=4, autoreset_mode="SameStep",
                                      render_mode="rgb_array")
    same.reset(seed=0)
    same.render()
    for _ in range(4):
        same.step(np.tile(FORWARD, (2, 1)))
    assert same._view.frames.steps == 0 and same._view.frames.episode == 2  # type: ignore[union-attr]


def test_pettingzoo_api_and_render_tests() -> None:
    with pytest.warns(UserWarning, match="'options' ignored"):
        parallel_api_test(parallel_env(robots=3, render_mode="rgb_array"), num_cycles=50)

    def make(render_mode: str | None = None) -> Any:
        return parallel_to_aec(parallel_env(robots=2, render_mode=render_mode))

    with warnings.catch_warnings():  # its "human" pass: headless here, it warns
        warnings.simplefilter("ignore", RuntimeWarning)
        render_test(make)
    env = parallel_env(robots=3, render_mode="rgb_array")
    env.reset(seed=2)
    first = env.render()
    while env.agents:
        env.step({a: FORWARD for a in env.agents})
    last = env.render()
    assert _is_frame(first) and _is_frame(last) and not np.array_equal(first, last)
    text, _, ended = _renderer(env).status(2, 625 * 32_000_000)  # every learner's panel
    assert ended is not None and text.startswith("episode 1")


def test_human_without_a_display_warns_once_and_draws_nothing() -> None:
    if render.display_backend() is not None:
        pytest.skip("this machine has a display")
    env = ObstacleAvoidanceEnv(render_mode="human", episode_steps=5)
    with pytest.warns(RuntimeWarning, match="no display here"):
        env.reset(seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # once only
        for _ in range(5):
            env.step(FORWARD)
        assert env.render() is None
        env.reset()
    assert not env._view.frames.tracking  # type: ignore[union-attr]
    env.close()


def test_human_window_shows_every_step_in_real_time(monkeypatch: pytest.MonkeyPatch) -> None:
    # A display as far as the window knows: matplotlib's Agg canvas stands in for a GUI one.
    import matplotlib.pyplot as plt

    monkeypatch.setattr(render, "display_backend", lambda: "agg")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # Agg's "cannot be shown"
        env = ObstacleAvoidanceEnv(render_mode="human", episode_steps=8)
        env.reset(seed=0)
        window = env._view.window  # type: ignore[union-attr]
        assert window is not None and window._figure is not None
        first = np.array(window._image.get_array())
        assert first.shape == SHAPE
        start = time.monotonic()
        for _ in range(8):
            env.step(FORWARD)
        elapsed = time.monotonic() - start
        assert elapsed >= 7 / 31.25  # paced at render_fps: a control period a frame
        assert not np.array_equal(first, window._image.get_array())
        assert env.render() is None
        plt.close(window._figure)  # the user closes the window: shown again after reset
        env.reset()
        assert window._figure is not None and plt.fignum_exists(window._figure.number)
        env.close()
        assert window._figure is None
        # The vector env: one window, its arenas side by side.
        vec = ObstacleAvoidanceVectorEnv(3, render_mode="human")
        vec.reset(seed=0)
        shown = vec._view.window._image.get_array()  # type: ignore[union-attr]
        assert shown.shape == (2 * 640, 2 * 800, 3)
        vec.close()


def _tile_images(images: list[np.ndarray]) -> np.ndarray:
    """stable_baselines3.common.vec_env.base_vec_env.tile_images: a grid, ceil(sqrt(n))
    columns, black where there is no image."""
    n = len(images)
    h, w, c = images[0].shape
    rows = math.ceil(math.sqrt(n))
    cols = math.ceil(n / rows)
    padded = images + [images[0] * 0 for _ in range(n, rows * cols)]
    grid = np.array(padded).reshape(rows, cols, h, w, c).transpose(0, 2, 1, 3, 4)
    return grid.reshape(rows * h, cols * w, c)


class _DummyVecEnv:
    """What stable_baselines3's DummyVecEnv does with the environments (SB3 2.x, reduced):
    the checks of its constructor, seeding at reset, autoreset, render's tiled images."""

    def __init__(self, env_fns: list[Callable[[], Any]]) -> None:
        self.envs = [fn() for fn in env_fns]
        if len({id(env.unwrapped) for env in self.envs}) != len(self.envs):
            raise ValueError("the same environment instance twice")
        self.num_envs = len(self.envs)
        modes = [env.get_wrapper_attr("render_mode") for env in self.envs]
        assert all(m == modes[0] for m in modes)
        self.render_mode = modes[0]
        space = self.envs[0].observation_space
        self.buf_obs = np.zeros((self.num_envs, *space.shape), dtype=space.dtype)
        self._seeds: list[int | None] = [None] * self.num_envs

    def seed(self, seed: int) -> None:
        self._seeds = [seed + i for i in range(self.num_envs)]

    def reset(self) -> np.ndarray:
        for i, env in enumerate(self.envs):
            self.buf_obs[i], _ = env.reset(seed=self._seeds[i])
        self._seeds = [None] * self.num_envs
        return self.buf_obs.copy()

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[Any]]:
        rewards, dones, infos = np.zeros(self.num_envs), np.zeros(self.num_envs, bool), []
        for i, env in enumerate(self.envs):
            obs, rewards[i], terminated, truncated, info = env.step(actions[i])
            dones[i] = terminated or truncated
            info["TimeLimit.truncated"] = truncated and not terminated
            if dones[i]:
                info["terminal_observation"] = obs
                obs, _ = env.reset()
            self.buf_obs[i] = obs
            infos.append(info)
        return self.buf_obs.copy(), rewards, dones, infos

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        return _tile_images([env.render() for env in self.envs])

    def close(self) -> None:
        for env in self.envs:
            env.close()


def _sb3_make_vec_env(env_id: str, n_envs: int, seed: int | None = None,
                      env_kwargs: dict[str, Any] | None = None) -> _DummyVecEnv:
    """stable_baselines3.common.env_util.make_vec_env with its defaults: render_mode
    "rgb_array" unless env_kwargs say otherwise, falling back only on TypeError; the
    action space seeded by rank; a Monitor (here gymnasium's RecordEpisodeStatistics)."""
    env_kwargs = env_kwargs or {}

    def make_env(rank: int) -> Callable[[], Any]:
        def _init() -> Any:
            kwargs = {"render_mode": "rgb_array"}
            kwargs.update(env_kwargs)
            try:
                env = gymnasium.make(env_id, **kwargs)
            except TypeError:
                env = gymnasium.make(env_id, **env_kwargs)
            if seed is not None:
                env.action_space.seed(seed + rank)
            return RecordEpisodeStatistics(env)
        return _init

    vec = _DummyVecEnv([make_env(i) for i in range(n_envs)])
    if seed is not None:
        vec.seed(seed)
    return vec


def test_stable_baselines3_make_vec_env_works() -> None:
    def run(seed: int) -> tuple[list[np.ndarray], list[dict[str, Any]]]:
        vec = _sb3_make_vec_env(ENV_ID, n_envs=4, seed=seed,
                                env_kwargs={"robots": 2, "episode_steps": 25})
        assert vec.render_mode == "rgb_array"
        out, episodes = [vec.reset()], []
        for _ in range(60):  # two episodes and more: autoreset by the VecEnv
            actions = np.stack([env.action_space.sample() for env in vec.envs])
            obs, rewards, _, infos = vec.step(actions)
            out.append(obs)
            episodes += [info["episode"] for info in infos if "episode" in info]
            assert obs.shape == (4, 9) and rewards.shape == (4,)
        assert all(not env.unwrapped._view.frames.tracking for env in vec.envs)
        image = vec.render()
        assert image is not None and image.shape == (2 * 640, 2 * 800, 3)
        assert image.dtype == np.uint8
        vec.close()
        return out, episodes

    a, episodes = run(7)
    b, _ = run(7)
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    assert len(episodes) == 8 and all(int(e["l"]) == 25 for e in episodes)
    # The ROS backend does not render: the documented way through make_vec_env.
    with pytest.raises(ValueError, match="env_kwargs=\\{'render_mode': None"):
        _sb3_make_vec_env(ENV_ID, 1, env_kwargs={"backend": "ros"})

