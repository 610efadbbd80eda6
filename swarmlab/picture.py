"""The picture of the arena from above at any simulated time: what `./swarm bag replay` films
and what the environments' `render()` returns (one picture, drawn in one place).

Every frame shows, at one simulated time t: each robot's body and heading (its latest pose at
or before t); its nine IR rays (its latest scan at or before t: each ray runs from the body's
surface to the distance its proximity p stands for, (1 - p) x 10 cm but at least 5 mm,
coloured by p; a ray that sees nothing is drawn at its full 10 cm); its trail (the last
`trail_s` seconds, broken where the world re-posed it, faint before the last re-pose); and
beside the arena, per robot, the evaluation under way (kind, id, a bar of how far it is) and
the last one's fitness. When evaluations end, a banner gives their mean fitness and the
robots' rims thicken for a moment; a timeline under the arena marks every evaluation's start
and end in the window.

Speed: matplotlib draws the static parts once (arena, axes, colour bar, timeline, names);
each frame, Pillow draws what moves onto a copy of them (the arena's part at twice the size,
then scaled down: antialiased), about 6 ms a frame for 4 robots on this 2-core machine
(matplotlib's own artists, even blitted, took 120 ms: its text layout alone 90).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from sim_server.world.khepera import KHEPERA
from sim_server.world.sensor import ray_segments

__all__ = ["HEIGHT", "WIDTH", "Evaluation", "Renderer", "ReplayData", "repose_jumps"]

WIDTH, HEIGHT, DPI = 800, 640, 100  # pixels (multiples of 16: H.264 macroblocks)
FLASH_S = 0.8  # s of video that a finished evaluation's banner stays up
FLASH_MAX_S = 5.0  # ... but at most this many simulated seconds (fast playback)
SUPERSAMPLE = 2  # frames are drawn at twice the size, then scaled down (antialiasing)
_RADIUS = KHEPERA.body_radius
_MIN_RAY = 0.005  # m: a touching sensor's ray (length 0) is drawn this long


class Evaluation(Protocol):
    """What the picture reads of an evaluation (a bag's `swarmlab.bag.series.EvaluationRecord`,
    or the environments' own)."""

    @property
    def robot(self) -> int: ...
    @property
    def kind(self) -> str: ...
    @property
    def evaluation(self) -> int: ...
    @property
    def iteration(self) -> int: ...
    @property
    def particle(self) -> int: ...
    @property
    def fitness(self) -> float: ...
    @property
    def start_ns(self) -> int: ...
    @property
    def end_ns(self) -> int: ...


@dataclass(frozen=True)
class ReplayData:
    """What a replay draws, for the window [start_ns, end_ns] of simulated time.

    Poses: stamps (n,) ns, x/y/heading (n, robots); scans: per robot, stamps (m,) ns and
    proximities (m, 9); evaluations: those around the window (`_evaluations`)."""

    run_id: str
    algorithm: str
    half: float  # m: half the arena's side
    start_ns: int
    end_ns: int
    stamps: np.ndarray
    x: np.ndarray
    y: np.ndarray
    heading: np.ndarray
    scan_stamps: list[np.ndarray]
    scans: list[np.ndarray]
    evaluations: Sequence[Evaluation]

    @property
    def robots(self) -> int:
        return int(self.x.shape[1])


def _label(e: Evaluation) -> str:
    if e.kind == "episode":
        return f"episode {e.iteration}"
    if e.particle >= 0:
        return f"{e.kind} #{e.evaluation} (it {e.iteration}, p {e.particle})"
    return f"{e.kind} #{e.evaluation}"


def repose_jumps(x: np.ndarray, y: np.ndarray, stamps: np.ndarray) -> np.ndarray:
    """jump[i] (n, ...): the move from pose i - 1 to pose i is a re-pose, a step no wheel could
    make between the two stamps (ns); x, y (n,) or (n, robots)."""
    jump = np.zeros(x.shape, dtype=bool)
    if len(x) > 1:
        dt = np.diff(stamps) * 1e-9
        dt = dt.reshape(-1, *([1] * (x.ndim - 1)))
        jump[1:] = np.hypot(np.diff(x, axis=0), np.diff(y, axis=0)) > (
            1.5 * KHEPERA.max_speed * dt + 0.005)
    return jump


class Renderer:
    """Draws frames of `data`, WIDTH x HEIGHT pixels, for any simulated time: `render(t_s)`.

    The static parts are drawn once by matplotlib. Each frame copies them; what moves in the
    arena (trails, rays, bodies, headings) is drawn with Pillow at `SUPERSAMPLE` times the
    size and scaled down (which antialiases it), the texts of the panel (cached per text),
    the clock and the timeline's cursor at the frame's own size."""

    def __init__(self, data: ReplayData, trail_s: float = 20.0, speed: float = 1.0) -> None:
        import matplotlib
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.colorbar import Colorbar
        from matplotlib.colors import LinearSegmentedColormap, Normalize, to_rgb
        from matplotlib.figure import Figure
        from matplotlib.font_manager import FontProperties, findfont
        from matplotlib.patches import Rectangle
        from PIL import Image, ImageFont

        self.data, self.trail_ns = data, round(trail_s * 1e9)
        self.flash_ns = round(min(FLASH_S * speed, FLASH_MAX_S) * 1e9)
        robots, half, ss = data.robots, data.half, SUPERSAMPLE
        cycle = matplotlib.rcParams["axes.prop_cycle"].by_key()["color"]
        rgb = [np.array(to_rgb(cycle[r % len(cycle)])) for r in range(robots)]
        self.colours = [tuple(int(255 * v) for v in c) for c in rgb]
        self.trail_colours = [tuple(int(255 * (0.35 + 0.65 * v)) for v in c) for c in rgb]
        self.faint_colours = [tuple(int(255 * (0.75 + 0.25 * v)) for v in c) for c in rgb]
        fig = Figure(figsize=(WIDTH / DPI, HEIGHT / DPI), dpi=DPI * ss)
        canvas = FigureCanvasAgg(fig)
        ax = fig.add_axes((0.08, 0.16, 0.6, 0.76))  # square: 486 px high
        ax.add_patch(Rectangle((-half, -half), 2 * half, 2 * half, fill=False, lw=2.0,
                               color="0.2"))
        margin = 0.03 * half
        ax.set_xlim(-half - margin, half + margin)
        ax.set_ylim(-half - margin, half + margin)
        ax.set_aspect("equal", adjustable="box")
        ax.set_xlabel("x (m)", fontsize=8)
        ax.set_ylabel("y (m)", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.set_title(f"{data.run_id}  ({data.algorithm or 'unknown learner'}, {robots} "
                     f"robot{'s' * (robots != 1)})", fontsize=9, loc="left")
        cmap = LinearSegmentedColormap.from_list(
            "proximity", ["#a6cee3", "#fdbf6f", "#ff7f00", "#e31a1c"])
        self.ray_colours = [tuple(int(255 * v) for v in cmap(k / 255)[:3]) for k in range(256)]
        # The timeline of the window: every evaluation's start (solid) and end (dotted).
        tl = fig.add_axes((0.08, 0.045, 0.6, 0.04))
        t0, t1 = data.start_ns * 1e-9, data.end_ns * 1e-9
        tl.set_xlim(t0, t1)
        tl.set_ylim(0, 1)
        tl.set_yticks([])
        tl.tick_params(labelsize=7)
        tl.set_xlabel("simulated time (s); marks: evaluations start (solid), end (dotted)",
                      fontsize=7, labelpad=1)
        inside = [e for e in data.evaluations if e.end_ns >= data.start_ns
                  and e.start_ns <= data.end_ns]
        tl.vlines(sorted({e.start_ns * 1e-9 for e in inside}), 0, 1, color="0.45", lw=0.8)
        tl.vlines(sorted({e.end_ns * 1e-9 for e in inside}), 0, 1, color="0.2", lw=0.8,
                  linestyles="dotted")
        # Beside the arena: the colour bar of the rays and one block per robot.
        cax = fig.add_axes((0.75, 0.16, 0.2, 0.02))
        bar = Colorbar(cax, cmap=cmap, norm=Normalize(0.0, 1.0), orientation="horizontal")
        bar.set_label("IR proximity (ray: 10 cm at 0)", fontsize=7)
        cax.tick_params(labelsize=7)
        self.row = min(0.16, 0.68 / max(robots, 1))
        for r in range(robots):
            fig.text(0.75, 0.9 - r * self.row, f"robot {r}", color=cycle[r % len(cycle)],
                     fontsize=9, fontweight="bold", va="top")
        canvas.draw()
        big = Image.frombuffer("RGBA", canvas.get_width_height(), canvas.buffer_rgba(),
                               "raw", "RGBA", 0, 1).convert("RGB")
        # The arena's box in the supersampled picture (even edges: it scales down exactly).
        H2 = big.size[1]
        bx0, by0, bx1, by1 = ax.bbox.extents
        box = (ss * math.floor(bx0 / ss), ss * math.floor((H2 - by1) / ss),
               ss * math.ceil(bx1 / ss), ss * math.ceil((H2 - by0) / ss))
        self.arena = big.crop(box)
        self.arena_at = (box[0] // ss, box[1] // ss)
        self.background = big.reduce(ss) if ss > 1 else big
        # Data -> pixels, y down: of the supersampled arena crop, and of the frame.
        (ax0, ay0), (ax1, ay1) = ax.transData.transform([(0.0, 0.0), (1.0, 1.0)])
        self.sx, self.sy = ax1 - ax0, -(ay1 - ay0)
        self.ox, self.oy = ax0 - box[0], (H2 - ay0) - box[1]
        (tx0, ty0), (tx1, ty1) = tl.transData.transform([(t0, 0.0), (t1, 1.0)])
        self.timeline = (tx0 / ss, tx1 / ss, (H2 - ty1) / ss, (H2 - ty0) / ss, t0, t1)
        self.clock_at = (bx1 / ss, (H2 - by1) / ss - 3)
        fig.clear()
        self.font = ImageFont.truetype(findfont(FontProperties(family="DejaVu Sans Mono")),
                                       round(8 * DPI / 72))
        self.panel_x = 0.75 * WIDTH
        self._sprites: dict[tuple[str, tuple[int, int, int]], tuple[Any, int, int]] = {}
        self.update(data)
        self.drawn_xy = np.zeros((robots, 2))  # the centres the last frame drew (m)

    def update(self, data: ReplayData) -> None:
        """Draw `data` from now on: what moves (poses, scans) and the panel's evaluations.
        The static parts stay those of the data the renderer was made with (title, window and
        timeline marks, robot names), so `data` must have the same robots, arena and window.
        The environments' live view (`swarmlab.envs.render`) updates it as an episode grows."""
        self.data = data
        self.jump = repose_jumps(data.x, data.y, data.stamps)
        # Evaluations by robot, in time order, for the panel.
        self.by_robot: list[list[Evaluation]] = [[] for _ in range(data.robots)]
        for e in sorted(data.evaluations, key=lambda e: (e.start_ns, e.end_ns)):
            if 0 <= e.robot < data.robots:
                self.by_robot[e.robot].append(e)
        self.ends = [np.array([e.end_ns for e in ev], dtype=np.int64) for ev in self.by_robot]
        self.starts = [np.array([e.start_ns for e in ev], dtype=np.int64)
                       for ev in self.by_robot]

    def pixel(self, x: np.ndarray | float, y: np.ndarray | float) -> tuple[Any, Any]:
        """Where arena point (x, y) m is in a frame (pixels, y down)."""
        ss = SUPERSAMPLE
        return ((self.ox + self.sx * np.asarray(x)) / ss + self.arena_at[0],
                (self.oy + self.sy * np.asarray(y)) / ss + self.arena_at[1])

    def _px(self, x: Any, y: Any) -> tuple[Any, Any]:
        return self.ox + self.sx * x, self.oy + self.sy * y

    def _pose_index(self, t_ns: int) -> int:
        return max(0, int(np.searchsorted(self.data.stamps, t_ns, side="right")) - 1)

    def _trail(self, r: int, i: int, t_ns: int) -> list[tuple[np.ndarray, np.ndarray]]:
        """The pieces of robot r's trail up to pose i (the last trail_s seconds)."""
        stamps = self.data.stamps
        first = min(int(np.searchsorted(stamps, max(self.data.start_ns, t_ns - self.trail_ns))),
                    i)
        x, y = self.data.x[first:i + 1, r], self.data.y[first:i + 1, r]
        cuts = [0, *(np.flatnonzero(self.jump[first + 1:i + 1, r]) + 1).tolist(), len(x)]
        return [(x[a:b], y[a:b]) for a, b in itertools.pairwise(cuts) if b - a > 1]

    def status(self, r: int, t_ns: int) -> tuple[str, float | None, Evaluation | None]:
        """Robot r's panel text at t, the fraction done of its evaluation under way (None:
        between evaluations), and the evaluation that ended within the flash before t."""
        ev = self.by_robot[r]
        k = int(np.searchsorted(self.starts[r], t_ns, side="right")) - 1
        now = ev[k] if k >= 0 and ev[k].start_ns <= t_ns <= ev[k].end_ns else None
        done = int(np.searchsorted(self.ends[r], t_ns, side="right")) - 1
        last = ev[done] if done >= 0 else None
        head = _label(now) if now is not None else (
            "between evaluations" if ev else "no evaluations recorded")
        fraction = None if now is None else \
            (t_ns - now.start_ns) / max(now.end_ns - now.start_ns, 1)
        tail = f"last: {last.fitness:.3f} ({_label(last).split(' (')[0]})" \
            if last is not None else "last: -"
        fresh = last if last is not None and t_ns - last.end_ns <= self.flash_ns else None
        return f"{head}\n{tail}", fraction, fresh

    def _text(self, image: Any, at: tuple[float, float], text: str,
              fill: tuple[int, int, int], banner: bool = False) -> None:
        """Paste `text` (top-left at `at`), rendered once per (text, colour) and cached."""
        from PIL import Image, ImageDraw

        key = (("banner:" if banner else "") + text, fill)
        if key not in self._sprites:
            if len(self._sprites) > 1024:
                self._sprites.clear()
            probe = ImageDraw.Draw(Image.new("L", (1, 1)))
            pad = 5 if banner else 0
            left, t, r, b = probe.multiline_textbbox((0, 0), text, font=self.font, spacing=3)
            sprite = Image.new("RGBA", (int(r - left) + 2 * pad + 2,
                                        int(b - t) + 2 * pad + 2))
            draw = ImageDraw.Draw(sprite)
            if banner:
                draw.rounded_rectangle((0, 0, sprite.width - 1, sprite.height - 1), radius=5,
                                       fill=(255, 255, 204, 255), outline=(100, 100, 100, 255))
            draw.multiline_text((pad - left + 1, pad - t + 1), text, font=self.font,
                                fill=(*fill, 255), spacing=3)
            self._sprites[key] = sprite, int(left) - pad, int(t) - pad
        sprite, dx, dy = self._sprites[key]
        image.paste(sprite, (round(at[0]) + dx, round(at[1]) + dy), sprite)

    def render_image(self, t_s: float) -> Any:
        """The frame at simulated time t_s as a Pillow RGB image (WIDTH x HEIGHT)."""
        from PIL import ImageDraw

        d, ss = self.data, SUPERSAMPLE
        t_ns = round(t_s * 1e9)
        i = self._pose_index(t_ns)
        arena = self.arena.copy()
        draw = ImageDraw.Draw(arena, "RGBA")
        x, y, h = d.x[i], d.y[i], d.heading[i]
        px, py = self._px(x, y)
        radius = _RADIUS * self.sx
        for r in range(d.robots):  # trails under everything; before the last re-pose, faint
            pieces = self._trail(r, i, t_ns)
            for k, (tx, ty) in enumerate(pieces):
                qx, qy = self._px(tx, ty)
                draw.line(list(zip(qx.tolist(), qy.tolist(), strict=True)),
                          fill=self.trail_colours[r] if k == len(pieces) - 1 else
                          self.faint_colours[r], width=ss)
        texts = [self.status(r, t_ns) for r in range(d.robots)]
        for r in range(d.robots):
            k = int(np.searchsorted(d.scan_stamps[r], t_ns, side="right")) - 1
            p = d.scans[r][k] if k >= 0 else np.zeros(9)
            rays = ray_segments(np.array([x[r], y[r], h[r]]), p, min_length=_MIN_RAY)
            ax0, ay0 = self._px(rays[:, 0], rays[:, 1])
            ax1, ay1 = self._px(rays[:, 2], rays[:, 3])
            shade = np.clip(np.round(p * 255), 0, 255).astype(int)
            for j in np.argsort(p, kind="stable").tolist():  # the nearest on top
                draw.line([(ax0[j], ay0[j]), (ax1[j], ay1[j])],
                          fill=self.ray_colours[shade[j]], width=2 * ss)
            colour, fresh = self.colours[r], texts[r][2]
            box = (px[r] - radius, py[r] - radius, px[r] + radius, py[r] + radius)
            draw.ellipse(box, fill=(*colour, 90), outline=colour,
                         width=(4 if fresh is not None else 2) * ss)
            hx, hy = self._px(x[r] + _RADIUS * math.cos(h[r]), y[r] + _RADIUS * math.sin(h[r]))
            draw.line([(px[r], py[r]), (hx, hy)], fill=colour, width=2 * ss)
        frame = self.background.copy()
        frame.paste(arena.reduce(ss) if ss > 1 else arena, self.arena_at)
        draw = ImageDraw.Draw(frame)
        ended: list[Evaluation] = []
        for r, (text, fraction, fresh) in enumerate(texts):
            top = (0.1 + r * self.row) * HEIGHT + 17  # under the robot's name
            self._text(frame, (self.panel_x, top), text,
                       (179, 0, 0) if fresh is not None else (25, 25, 25))
            if fraction is not None:  # how far the evaluation under way is
                bx, by, bw = self.panel_x, top + 30, 0.2 * WIDTH
                draw.rectangle((bx, by, bx + bw, by + 4), outline=(150, 150, 150))
                draw.rectangle((bx, by, bx + bw * min(fraction, 1.0), by + 4),
                               fill=self.colours[r])
            if fresh is not None:
                ended.append(fresh)
        if ended:
            what = sorted({_label(e).split(" (")[0] for e in ended})
            mean = float(np.mean([e.fitness for e in ended]))
            self._text(frame, (self.panel_x, 10),  # above the robots
                       f"{what[0]}{' ...' if len(what) > 1 else ''} ended\n"
                       f"fitness: mean {mean:.3f} of {len(ended)}", (25, 25, 25), banner=True)
        tx0, tx1, ty_top, ty_bottom, t0, t1 = self.timeline
        cx = tx0 + (tx1 - tx0) * (t_s - t0) / max(t1 - t0, 1e-9)
        draw.line([(cx, ty_top), (cx, ty_bottom)], fill=(227, 26, 28), width=2)
        draw.text(self.clock_at, f"t = {t_s:8.2f} s", font=self.font, fill=(25, 25, 25),
                  anchor="rd")
        self.drawn_xy = np.stack([x, y], axis=-1)
        return frame

    def render(self, t_s: float) -> np.ndarray:
        """The frame at simulated time t_s: an RGB uint8 array (HEIGHT, WIDTH, 3)."""
        return np.asarray(self.render_image(t_s))

    def images(self, times: np.ndarray) -> Iterator[Any]:
        for t in times:
            yield self.render_image(float(t))


    def palette(self, first: Any) -> Any:
        """A 256-colour palette for every frame of a GIF: that of the first frame beside a
        swatch of every colour a later frame may bring (rays, robots, trails, banner)."""
        from PIL import Image

        blends = [tuple(int(255 - (255 - v) * 90 / 255) for v in c) for c in self.colours]
        colours = [*self.ray_colours, *self.colours, *self.trail_colours,
                   *self.faint_colours, *blends,
                   (255, 255, 204), (179, 0, 0), (227, 26, 28)]
        swatch = np.repeat(np.array(colours, dtype=np.uint8)[None, :, :], 16, axis=0)
        sample = Image.new("RGB", (max(first.width, swatch.shape[1]), first.height + 16),
                           (255, 255, 255))
        sample.paste(first, (0, 0))
        sample.paste(Image.fromarray(swatch), (0, first.height))
        return sample.quantize(colors=256, method=Image.Quantize.MEDIANCUT)
