"""The environments' rendering: the arena from above, drawn as the lab's replay draws it.

    env = gymnasium.make("swarmlab/ObstacleAvoidance-v0", render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()  # (640, 800, 3) uint8: `swarmlab.bag.replay`'s picture

Every frame is a frame of `./swarm bag replay` (`swarmlab.picture.Renderer`, the same
code): the arena's walls, every robot's body, heading and nine IR rays (coloured by
proximity), its trail over the episode, and beside the arena, per learner, the episode under
way (a bar of how far it is) and the last episode's mean reward (the paper's fitness); a
banner when an episode ends; the clock and a timeline of the episode below. Time is the
episode's: step k is shown at k control periods.

What it costs: nothing in step() until a frame is drawn (with ``render_mode`` None, or a
render mode but no render() call: Stable-Baselines3's make_vec_env makes every training
environment with ``render_mode="rgb_array"``). From a frame on, step() keeps every robot's
pose of the episode (for the trails: about 20 microseconds a step, against 5 ms or more a
frame), until an episode ends in which no frame was drawn (so one look at an environment
does not slow the rest of its training). The replay's renderer is built at the first
render() (imports, and matplotlib draws the static parts: about 1 s); a frame then takes
5-15 ms on a 2-core machine (Pillow draws what moves). A trail begins where tracking began:
an episode first rendered half-way has no trail before that step, and no mean reward in the
panel.

``"human"`` shows the frames in a matplotlib window, drawn at every reset() and step(), at
``metadata["render_fps"]`` (one frame a control period: real time). Without a display (no
interactive matplotlib backend: no $DISPLAY, MPLBACKEND=agg) it warns once and shows
nothing, and draws nothing (step() runs at full speed).
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from swarmlab.envs.task import Arenas, TaskConfig

if TYPE_CHECKING:
    from swarmlab.picture import Renderer

__all__ = ["HUMAN_ARENAS", "RENDER_MODES", "ArenaView", "View", "Window", "check_render_mode",
           "display_backend", "instance_metadata", "render_fps", "tile", "view",
           "warn_no_render_mode"]

RENDER_MODES = ["human", "rgb_array"]
HUMAN_ARENAS = 16  # a vector environment's "human" window shows its first 16 arenas at most


def render_fps(task: TaskConfig) -> float:
    """Frames per second of real time: one frame a control period (31.25 for 32 ms)."""
    return 1.0 / task.world.control_period


def check_render_mode(render_mode: str | None, backend: str = "batch") -> str | None:
    """`render_mode` if the environment can render in it (None, "human", "rgb_array"), or
    ValueError: an unknown mode, or a mode on the ROS backend (which reads no poses)."""
    if render_mode is None:
        return None
    if render_mode not in RENDER_MODES:
        raise ValueError(f"render_mode = {render_mode!r}: expected None or one of "
                         f"{', '.join(map(repr, RENDER_MODES))}")
    if backend == "ros":
        raise ValueError(f"render_mode = {render_mode!r}: backend='ros' does not render (the "
                         "world server publishes no poses to it); use render_mode=None "
                         "(Stable-Baselines3: env_kwargs={'render_mode': None, ...})")
    return render_mode


def instance_metadata(metadata: dict[str, Any], task: TaskConfig, backend: str = "batch"
                      ) -> dict[str, Any]:
    """An environment's own metadata: its class's, with the fps of its task's control period
    and, on the ROS backend, no render modes (so `check_env` tries none)."""
    out = {**metadata, "render_fps": render_fps(task),
           "render_modes": [] if backend == "ros" else list(metadata["render_modes"])}
    return out


def warn_no_render_mode(env: Any) -> None:
    """Gymnasium's convention for render() with no render mode: a warning (and None)."""
    from gymnasium import logger

    logger.warn(f"{type(env).__name__}.render() without a render mode returns None: make "
                "the environment with render_mode='rgb_array' (frames) or 'human' (a window)",
                stacklevel=3)


def frame(env: Any, view: View | None) -> Any:
    """What `env.render()` returns: its view's frame (a tuple of them for a vector env), None
    for "human" (the view shows it), and None with Gymnasium's warning without a view."""
    if view is None:
        warn_no_render_mode(env)
        return None
    return view.render()


def view(source: object, render_mode: str | None, *, vector: bool = False) -> View | None:
    """The `View` of an environment's arenas `source` (an `Arenas`), None without a mode."""
    if render_mode is None:
        return None
    if not isinstance(source, Arenas):
        raise TypeError(f"{type(source).__name__} does not render")
    return View(source, render_mode, vector=vector)


class View:
    """What an environment with a render mode keeps and draws: `start` after every reset,
    `record` after every step, `render` for render(). Frames are drawn by render() only,
    and in "human" mode by `start` and `record` too (for the window, when there is one).

    Until a frame is drawn, `record` keeps nothing (an environment made with a render mode but
    never rendered, as Stable-Baselines3 makes its training environments, steps at full
    speed); from then on it keeps every robot's pose of the episode, for the trails, and
    stops again after an episode in which no frame was drawn."""

    def __init__(self, source: Arenas, render_mode: str, *, vector: bool = False,
                 title: str | None = None) -> None:
        from swarmlab.envs import ENV_ID

        self.source, self.mode, self.vector = source, render_mode, vector
        title = title or ENV_ID.split("/")[-1]
        self.frames = ArenaView(source.config, source.arenas, title)
        self.window = Window(ENV_ID, render_fps(source.config)) \
            if render_mode == "human" else None

    def start(self) -> None:
        frames = self.frames
        frames.start(self.source.poses() if frames.tracking else None)
        if self.window is not None:
            self.window.reopen()
            self._show()

    def record(self, rewards: np.ndarray | None) -> None:
        frames = self.frames
        if frames.tracking:
            frames.record(self.source.poses(), rewards)
        if self.window is not None:
            self._show()

    def render(self) -> Any:
        """rgb_array: the frame (one arena) or a tuple of every arena's (vector); human: None
        (the frame is shown)."""
        if self.window is not None:
            self._show()
            return None
        frames = self._frames(self.source.arenas)
        return tuple(frames) if self.vector else frames[0]

    def close(self) -> None:
        self.frames.close()
        if self.window is not None:
            self.window.close()

    def _frames(self, n: int) -> list[np.ndarray]:
        frames = self.frames
        if frames.episode == 0:
            from gymnasium.error import ResetNeeded

            raise ResetNeeded("call reset() before render()")
        if not frames.tracking:
            frames.track(self.source.steps, self.source.poses())
        scans = self.source.all_scans()
        total = self.source.arenas
        return [frames.frame(a, scans[a], f"arena {a} ({total} arenas)" if self.vector
                             else None) for a in range(n)]

    def _show(self) -> None:
        window = self.window
        if window is None or not window.ready or self.frames.episode == 0:
            return
        if not self.vector:
            window.show(self._frames(1)[0])
            return
        frames = self._frames(min(self.source.arenas, HUMAN_ARENAS))
        if len(frames) > 4:  # a grid of more than 2 x 2: each at half the size
            frames = [f[::2, ::2] for f in frames]
        window.show(tile(frames))


class ArenaView:
    """The episode of `arenas` arenas as the replay draws it: `start` at every reset,
    `track` once (from then on it keeps the episode), `record` every step (the poses, for
    the trails, and the learners' rewards), `frame` to draw one arena."""

    def __init__(self, task: TaskConfig, arenas: int = 1, title: str = "") -> None:
        self.task, self.arenas = task, int(arenas)
        self.title = title
        self.period_ns = round(task.world.control_period * 1e9)
        robots, learners = task.robots, task.learners
        self._poses = np.zeros((task.episode_steps + 1, self.arenas, robots, 3))
        self._rewards = np.zeros((self.arenas, learners))  # their sums since `_first`
        self._stamps = np.arange(task.episode_steps + 1, dtype=np.int64) * self.period_ns
        self.tracking = False  # whether `record` keeps the steps
        self._drawn = False  # whether a frame was drawn in this episode
        self.episode = 0  # episodes started; 1 is the first
        self.steps = 0  # the episode's steps so far (while tracking)
        self._first = 0  # the first step kept: 0, or the step at which tracking began
        # The episode before, if it was kept whole (the panel's "last", the banner): its
        # steps and the learners' mean rewards (arenas, learners).
        self._previous: tuple[int, np.ndarray] | None = None
        self._renderer: Renderer | None = None

    def start(self, poses: np.ndarray | None) -> None:
        """A new episode at `poses` (arenas, robots, 3; None when not tracking). Tracking
        stops after an episode in which no frame was drawn (until the next frame)."""
        whole = self.tracking and self._first == 0 and self.steps > 0
        self._previous = (self.steps, self._rewards / self.steps) if whole else None
        self.tracking = self.tracking and self._drawn
        self._drawn = False
        self.episode += 1
        self.steps = self._first = 0
        self._rewards[:] = 0.0
        if poses is not None and self.tracking:
            self._poses[0] = poses

    def track(self, step: int, poses: np.ndarray) -> None:
        """Keep the episode from now on: it is at `step`, the robots at `poses`."""
        self.tracking = True
        self.steps = self._first = min(int(step), len(self._poses) - 1)
        self._poses[self.steps] = poses
        self._rewards[:] = 0.0

    def record(self, poses: np.ndarray, rewards: np.ndarray | None) -> None:
        """One step: every robot's new pose (arenas, robots, 3) and the learners' rewards
        (arenas, learners) of the step (None: a vector environment's autoreset step)."""
        if self.steps + 1 >= len(self._poses):  # cannot be: the episode is over
            return
        self.steps += 1
        self._poses[self.steps] = poses
        if rewards is not None:
            self._rewards += rewards

    def frame(self, arena: int, scans: np.ndarray, label: str | None = None) -> np.ndarray:
        """Arena `arena` now, with every robot's current scan (robots, 9): an RGB uint8 array
        (640, 800, 3); `label` (e.g. "arena 3 (64 arenas)") goes under the colour bar."""
        if not self.tracking:
            raise RuntimeError("track() the episode before drawing it")
        self._drawn = True
        renderer = self._renderer
        data = self._data(arena, scans)
        if renderer is None:
            from swarmlab.picture import Renderer

            renderer = self._renderer = Renderer(data)
        else:
            renderer.update(data)
        image = renderer.render_image(self.steps * self.period_ns * 1e-9)
        if label:
            from PIL import ImageDraw

            from swarmlab.picture import HEIGHT

            ImageDraw.Draw(image).text((renderer.panel_x, HEIGHT - 46), label,
                                       font=renderer.font, fill=(25, 25, 25))
        return np.asarray(image)

    def close(self) -> None:
        self._renderer = None

    def _data(self, arena: int, scans: np.ndarray) -> Any:
        from swarmlab.picture import ReplayData

        task, first, k, period = self.task, self._first, self.steps, self.period_ns
        poses = self._poses[first: k + 1, arena]
        stamps = self._stamps[first: k + 1]
        end = task.episode_steps * period
        # An episode kept only in part has no mean reward: it never ends in the panel.
        shown_end = end if first == 0 else end + 1
        evaluations = []
        for r in range(task.learners):
            # The episode under way, [0, episode_steps] periods (its mean reward is shown
            # once it ended), and the one before it, ended at 0.
            mean = float(self._rewards[arena, r]) / max(k, 1)
            evaluations.append(_episode(r, self.episode, mean, 0, shown_end))
            if self._previous is not None:
                steps, means = self._previous
                evaluations.append(_episode(r, self.episode - 1, float(means[arena, r]),
                                            -steps * period, 0))
        now = stamps[-1:]
        return ReplayData(
            run_id=self.title, algorithm=_roles(task), half=task.world.half_size,
            start_ns=0, end_ns=int(end), stamps=stamps, x=poses[:, :, 0],
            y=poses[:, :, 1], heading=poses[:, :, 2],
            scan_stamps=[now] * task.robots,
            scans=[np.asarray(scans[r], dtype=np.float64)[None] for r in range(task.robots)],
            evaluations=evaluations)


@dataclass(frozen=True)
class _Episode:
    """An episode as the picture shows it (`swarmlab.picture.Evaluation`)."""

    robot: int
    evaluation: int  # the episode
    fitness: float  # its mean reward so far
    start_ns: int
    end_ns: int
    kind: str = "episode"
    particle: int = -1

    @property
    def iteration(self) -> int:
        return self.evaluation


def _episode(robot: int, episode: int, mean: float, start_ns: int, end_ns: int) -> _Episode:
    return _Episode(robot, episode, mean, int(start_ns), int(end_ns))


def _roles(task: TaskConfig) -> str:
    """The title's "(..., N robots)" part: how many learn, and what the others run."""
    learners = f"{task.learners} learner{'s' * (task.learners != 1)}"
    if task.learners == task.robots:
        return learners
    others = {"avoider": "avoiders", "still": "still ones"}.get(str(task.others),
                                                                "fixed speeds")
    return f"{learners} + {others}"


def tile(frames: Sequence[np.ndarray]) -> np.ndarray:
    """Frames (each (H, W, 3)) in a grid of ceil(sqrt(n)) columns, white where none is."""
    n = len(frames)
    cols = math.ceil(math.sqrt(n))
    rows = math.ceil(n / cols)
    h, w, c = frames[0].shape
    grid = np.full((rows * h, cols * w, c), 255, dtype=np.uint8)
    for i, f in enumerate(frames):
        r, q = divmod(i, cols)
        grid[r * h:(r + 1) * h, q * w:(q + 1) * w] = f
    return grid


def display_backend() -> str | None:
    """The matplotlib backend that can show a window here, or None (no display, or a
    non-interactive backend such as Agg: headless machines, MPLBACKEND=agg)."""
    try:
        import matplotlib.pyplot as plt  # a GUI backend that cannot start here raises
        from matplotlib.backends import backend_registry

        backend = str(plt.get_backend())
        canvas = backend_registry.load_backend_module(backend).FigureCanvas
        interactive = getattr(canvas, "required_interactive_framework", None) is not None
    except Exception:  # e.g. MPLBACKEND=TkAgg without a display
        return None
    return backend if interactive else None


class Window:
    """A matplotlib window showing frames at `fps` (real time): what "human" renders to.

    Opened at the first frame; without a display (`display_backend` None) it warns once and
    shows nothing (`show` is then a no-op and `ready` False, so no frame is drawn for it). A
    window the user closed reopens at the next `reopen` (the environments' reset)."""

    def __init__(self, title: str, fps: float) -> None:
        self.title, self.fps = title, fps
        self._backend: str | None = None
        self._checked = False
        self._figure: Any = None
        self._image: Any = None
        self._closed = False
        self._due = 0.0  # time.monotonic() when the next frame is due

    @property
    def ready(self) -> bool:
        """Whether a frame given to `show` would be shown (checks the display once, and
        whether the user closed the window)."""
        if not self._checked:
            self._checked = True
            self._backend = display_backend()
            if self._backend is None:
                self._warn("matplotlib has no interactive backend: no $DISPLAY, or "
                           "MPLBACKEND=agg")
        if self._gone():  # closed by the user: shown again from the next reset on
            self._closed = True
        return self._backend is not None and not self._closed

    def reopen(self) -> None:
        self._gone()
        self._closed = False

    def _gone(self) -> bool:
        """Whether the user closed the window (it is then forgotten)."""
        if self._figure is None:
            return False
        import matplotlib.pyplot as plt

        if plt.fignum_exists(self._figure.number):
            return False
        self._figure = self._image = None
        return True

    def show(self, frame: np.ndarray) -> None:
        if not self.ready:
            return
        import matplotlib.pyplot as plt

        if self._figure is None:
            h, w = frame.shape[:2]
            try:
                figure = plt.figure(figsize=(w / 100, h / 100), dpi=100)  # one per window
            except Exception as exc:  # a display that does not answer (a stale $DISPLAY)
                self._warn(f"{self._backend} could not open a window: {exc}")
                self._backend = None
                return
            manager = figure.canvas.manager
            if manager is not None:
                manager.set_window_title(self.title)
            ax = figure.add_axes((0.0, 0.0, 1.0, 1.0))
            ax.set_axis_off()
            self._image = ax.imshow(frame, interpolation="antialiased")
            self._figure = figure
            plt.show(block=False)
        else:
            self._image.set_data(frame)
        canvas = self._figure.canvas
        canvas.draw_idle()
        now = time.monotonic()
        canvas.start_event_loop(max(self._due - now, 0.001))  # draws it, keeps the pace
        self._due = max(self._due, now) + 1.0 / self.fps

    def _warn(self, why: str) -> None:
        warnings.warn(f"render_mode='human': no display here ({why}), so nothing is shown "
                      "and no frame is drawn; use render_mode='rgb_array' for frames",
                      RuntimeWarning, stacklevel=6)

    def close(self) -> None:
        if self._figure is not None:
            import matplotlib.pyplot as plt

            plt.close(self._figure)
        self._figure = self._image = None
