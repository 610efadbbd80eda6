"""`./swarm bag replay`: a recorded run as a video, the arena from above.

Its frames are `swarmlab.picture`'s: the robots, their rays and trails from the bag's
`/world/poses` and `ProximityScan`s, and the evaluations under way from its Evaluation
messages.

Frame k shows t = start + k * speed / fps, for k = 0 .. n - 1 with
n = max(1, round((end - start) * fps / speed)): the video lasts (end - start) / speed s. The
window is the poses' extent by default, and never reaches more than a pose interval past it.

MP4 (H.264, yuv420p, x264's "veryfast" preset) is written by imageio's ffmpeg plugin with
the ffmpeg binary that the imageio-ffmpeg wheel ships, in a process of its own beside the
rendering: a 20 s evaluation (500 frames at 25 fps) takes 5-7 s in all. GIF is written by
Pillow on one palette (the first frame's and every colour a replay uses); it holds every
frame until the end, so long replays are better as MP4.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from swarmlab.bag.errors import BagError, MissingDataError
from swarmlab.bag.reader import Bag, open_bag
from swarmlab.bag.series import PROXIMITY, EvaluationRecord, load_evaluations, load_poses
from swarmlab.picture import Renderer, ReplayData

__all__ = ["FORMATS", "check_options", "frame_times", "load_replay", "write_replay"]

FORMATS = (".mp4", ".gif")
GIF_MAX_FPS = 50.0  # GIF delays are in 1/100 s; viewers slow shorter ones down
def check_options(output: Path | str, start_s: float | None, end_s: float | None,
                  speed: float, fps: float, trail_s: float) -> str:
    """The output's format (".mp4" or ".gif"); BagError (one line) for a bad option."""
    suffix = Path(output).suffix.lower()
    if suffix not in FORMATS:
        raise BagError(f"-o {output}: unknown video format {suffix or '(no extension)'!r}; "
                       f"expected a file name ending in .mp4 or .gif")
    for name, value in (("--start", start_s), ("--end", end_s)):
        if value is not None and not (math.isfinite(value) and value >= 0):
            raise BagError(f"{name} {value}: expected a time in simulated seconds, >= 0")
    if start_s is not None and end_s is not None and end_s <= start_s:
        raise BagError(f"--end {end_s} is not after --start {start_s}")
    if not (math.isfinite(speed) and 0 < speed <= 10_000):
        raise BagError(f"--speed {speed}: expected a playback factor in (0, 10000] (1: real "
                       f"time, 10: ten simulated seconds per second of video)")
    if not (math.isfinite(fps) and 1 <= fps <= 120):
        raise BagError(f"--fps {fps}: expected frames per second in [1, 120]")
    if suffix == ".gif" and fps > GIF_MAX_FPS:
        raise BagError(f"--fps {fps}: a GIF plays at most {GIF_MAX_FPS:.0f} frames per second "
                       f"(its delays are in 1/100 s); use a lower --fps or .mp4")
    if not (math.isfinite(trail_s) and trail_s >= 0):
        raise BagError(f"--trail {trail_s}: expected seconds of trail, >= 0")
    return suffix


def frame_times(start_s: float, end_s: float, speed: float, fps: float) -> np.ndarray:
    """The simulated time (s) of every frame: start + k * speed / fps, k = 0 .. n - 1,
    n = max(1, round((end - start) * fps / speed))."""
    n = max(1, round((end_s - start_s) * fps / speed))
    return start_s + np.arange(n) * (speed / fps)


def _scans(bag: Bag, robots: int, start_ns: int, end_ns: int
           ) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Per robot the scans in the window, and the last one before it (the rays at start)."""
    rows: list[list[tuple[int, Any]]] = [[] for _ in range(robots)]
    lead = start_ns - 1_000_000_000  # a scan from up to 1 s before the window
    for _, t, m in bag.messages(msgtypes=[PROXIMITY], start_ns=max(0, lead),
                                end_ns=end_ns + 1):
        r = int(m.robot)
        if 0 <= r < robots:
            rows[r].append((t, m.proximity))
    stamps = [np.array([t for t, _ in r], dtype=np.int64) for r in rows]
    values = [np.array([p for _, p in r], dtype=np.float64).reshape(-1, 9) for r in rows]
    return stamps, values


class _Window(Bag):
    """`bag` seen through a window of log times, for `load_evaluations` (which reads every
    Evaluation, spread over every chunk of the bag: a long bag would be read whole)."""

    def __init__(self, bag: Bag, start_ns: int, end_ns: int) -> None:
        super().__init__(bag.path, bag.reader)
        self._info, self._info_read = bag.run_info, True
        self.window = (max(0, start_ns), end_ns)

    def messages(self, *, msgtypes: Iterable[str] = (), topics: Iterable[str] = (),
                 start_ns: int | None = None, end_ns: int | None = None
                 ) -> Iterator[tuple[str, int, Any]]:
        return super().messages(msgtypes=msgtypes, topics=topics, start_ns=self.window[0],
                                end_ns=self.window[1])


def _evaluations(bag: Bag, start_ns: int, end_ns: int) -> list[EvaluationRecord]:
    """The Evaluations that overlap [start_ns, end_ns], and the last one before it: each is
    logged when it ends, so those logged up to two evaluations' time around the window."""
    steps = bag.setting("agent", "evaluation_steps", 625)
    steps = steps if isinstance(steps, int) and not isinstance(steps, bool) and steps > 0 \
        else 625
    margin = round((2 * (steps + 1) * bag.control_period + 5.0) * 1e9)
    return [e for e in load_evaluations(_Window(bag, start_ns - margin, end_ns + margin))
            if e.end_ns >= start_ns - margin and e.start_ns <= end_ns]


def load_replay(bag: Bag, start_s: float | None = None, end_s: float | None = None
                ) -> ReplayData:
    """The poses, scans and evaluations of [start_s, end_s] (default: the poses' extent).
    MissingDataError if the bag has no /world/poses there."""
    info = bag.run_info
    run_id = info.run_id if info is not None else bag.path.parent.name
    poses = load_poses(bag, start_s, end_s, max_points=10**9)
    if len(poses.stamps) == 0 or poses.x.size == 0:
        if start_s is None and end_s is None:
            raise MissingDataError(
                f"{bag.path}: no /world/poses to replay (recorded with --record learning? "
                f"replays need --record all)")
        first = next((t for _, t, _ in bag.messages(msgtypes=["geometry_msgs/msg/PoseArray"])),
                     None)
        where = ("the bag has none (recorded with --record learning? replays need --record "
                 "all)" if first is None else
                 f"the bag's poses run {first * 1e-9:.1f} - {bag.end_ns * 1e-9:.1f} s")
        raise MissingDataError(f"{bag.path}: no /world/poses in the window "
                               f"{start_s if start_s is not None else 'start'} - "
                               f"{end_s if end_s is not None else 'end'} s: {where}")
    first, last = int(poses.stamps[0]), int(poses.stamps[-1])
    step = int(np.median(np.diff(poses.stamps))) if len(poses.stamps) > 1 else 0
    start_ns = first if start_s is None else max(round(start_s * 1e9), first - step)
    end_ns = last if end_s is None else min(round(end_s * 1e9), last + step)
    if end_ns <= start_ns:  # one pose only: a window of one frame
        end_ns = start_ns + 1
    robots = int(poses.x.shape[1])
    scan_stamps, scans = _scans(bag, robots, start_ns, end_ns)
    algorithm = info.algorithm if info is not None else ""
    return ReplayData(run_id, algorithm, 0.5 * float(bag.setting("world", "arena_size", 1.0)),
                      start_ns, end_ns, poses.stamps, poses.x, poses.y, poses.heading,
                      scan_stamps, scans, _evaluations(bag, start_ns, end_ns))


def _write_gif(out: Path, frames: Iterator[Any], fps: float, renderer: Renderer) -> int:
    from PIL import Image

    images: list[Any] = []
    palette = None
    for f in frames:
        palette = palette or renderer.palette(f)
        images.append(f.quantize(palette=palette, dither=Image.Dither.NONE))
    if not images:
        return 0
    images[0].save(out, format="GIF", save_all=True, append_images=images[1:],
                   duration=round(1000 / fps), loop=0, optimize=False)
    return len(images)


def _write_mp4(out: Path, frames: Iterator[Any], fps: float, renderer: Renderer) -> int:
    import imageio.v2 as imageio

    n = 0
    writer = imageio.get_writer(out, format="FFMPEG", mode="I", fps=fps, codec="libx264",
                                quality=7, pixelformat="yuv420p", macro_block_size=16,
                                ffmpeg_log_level="quiet", output_params=["-preset", "veryfast"])
    try:
        try:
            for frame in frames:
                writer.append_data(np.asarray(frame))
                n += 1
        finally:
            writer.close()
    except OSError as exc:  # ffmpeg gone: its pipe broke (imageio says so in many lines)
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise BagError(f"-o {out}: ffmpeg stopped writing the video after {n} frames "
                       f"({first}); is the disk full?") from None
    return n


def write_replay(path: Path | str, output: Path | str, start_s: float | None = None,
                 end_s: float | None = None, speed: float = 1.0, fps: float = 25.0,
                 trail_s: float = 20.0) -> dict[str, Any]:
    """Render the bag at `path` into the video `output` (.mp4 or .gif); what was written:
    frames, the window, the robots, the seconds it took."""
    suffix = check_options(output, start_s, end_s, speed, fps, trail_s)
    out = Path(output)
    if not out.parent.is_dir():
        raise BagError(f"-o {output}: the folder {out.parent} does not exist")
    t0 = time.monotonic()
    with open_bag(path) as bag:
        data = load_replay(bag, start_s, end_s)
    loaded = time.monotonic() - t0
    times = frame_times(data.start_ns * 1e-9, data.end_ns * 1e-9, speed, fps)
    try:  # a place that cannot be written is told now, not by ffmpeg after the rendering
        with out.open("wb"):
            pass
    except OSError as exc:
        raise BagError(f"-o {output}: cannot write there: {exc.strerror or exc}") from None
    try:
        renderer = Renderer(data, trail_s, speed)
        write = _write_gif if suffix == ".gif" else _write_mp4
        n = write(out, renderer.images(times), fps, renderer)
    except BaseException:  # a full disk, Ctrl-C: no half-written video left behind
        out.unlink(missing_ok=True)
        raise
    return {"frames": n, "start_s": data.start_ns * 1e-9, "end_s": data.end_ns * 1e-9,
            "robots": data.robots, "fps": fps, "speed": speed, "video_s": n / fps,
            "load_s": loaded, "seconds": time.monotonic() - t0}
