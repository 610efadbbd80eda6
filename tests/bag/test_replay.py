"""`./swarm bag replay`: the renderer and the command, on bags written without ROS."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from swarmlab.bag.reader import open_bag
from swarmlab.bag.replay import frame_times, load_replay
from swarmlab.bag.series import EvaluationRecord
from swarmlab.cli import main as swarm
from swarmlab.picture import HEIGHT, WIDTH, Renderer, ReplayData
from tests.bag.conftest import RecordedRun
from tests.bag.synthetic import write_bag

ROOT = Path(__file__).resolve().parents[2]
# The synthetic Q-learning bag: 2 robots, 4 episodes of 25 steps + 1 settling step each,
# STEPS steps of 32 ms, a pose per step (circles of 0.3 m, a lap per 200 steps).
STEPS = 105


@pytest.fixture(scope="module")
def bags(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("replay")
    assert write_bag(root / "poses", "qlearn-table", robots=2, poses=True)["steps"] == STEPS
    write_bag(root / "learning", "qlearn-table", robots=2)  # no /world/poses
    return {"poses": root / "poses", "learning": root / "learning"}


@pytest.mark.parametrize(("start", "end", "speed", "fps", "frames"), [
    (0.0, 2.0, 1.0, 25.0, 50), (0.0, 2.0, 2.0, 10.0, 10), (0.5, 1.5, 0.5, 20.0, 40),
    (1.0, 1.01, 1.0, 25.0, 1), (0.0, 600.0, 10.0, 25.0, 1500)])
def test_frame_times(start: float, end: float, speed: float, fps: float, frames: int) -> None:
    times = frame_times(start, end, speed, fps)
    assert len(times) == frames
    assert times[0] == start and times[-1] < end + 1e-9
    assert np.allclose(np.diff(times), speed / fps)


def test_load_replay_window(bags: dict[str, Path]) -> None:
    with open_bag(bags["poses"]) as bag:
        whole = load_replay(bag)
        part = load_replay(bag, 1.0, 2.0)
        beyond = load_replay(bag, 2.0, 1000.0)
    assert whole.robots == 2 and len(whole.stamps) == STEPS
    assert whole.start_ns == 0 and whole.end_ns == (STEPS - 1) * 32_000_000
    assert part.start_ns == 1_000_000_000 and part.end_ns == 2_000_000_000
    assert np.all((part.stamps >= 1e9) & (part.stamps <= 2e9))
    assert beyond.end_ns == STEPS * 32_000_000  # not past the last pose + one interval
    assert [len(s) for s in part.scans] == [len(s) for s in part.scan_stamps]
    assert all(s[0] < 1e9 for s in part.scan_stamps)  # the scan in force at the start
    assert len(whole.evaluations) == 2 * 4


def test_robots_move_and_are_drawn_where_they_are(bags: dict[str, Path]) -> None:
    with open_bag(bags["poses"]) as bag:
        data = load_replay(bag)
    renderer = Renderer(data, trail_s=0.0)
    first, later = renderer.render(0.0), renderer.render(1.6)
    assert first.shape == later.shape == (HEIGHT, WIDTH, 3) and first.dtype == np.uint8
    i = int(np.searchsorted(data.stamps, 1.6e9, side="right")) - 1
    assert np.allclose(renderer.drawn_xy, np.stack([data.x[i], data.y[i]], axis=-1))
    start = np.stack([data.x[0], data.y[0]], axis=-1)
    assert np.all(np.hypot(*(renderer.drawn_xy - start).T) > 0.2)  # a quarter lap on
    # Robot 0's body is drawn at its pose, and gone from where it was.
    x0, y0 = (round(v) for v in renderer.pixel(data.x[0, 0], data.y[0, 0]))
    x1, y1 = (round(v) for v in renderer.pixel(data.x[i, 0], data.y[i, 0]))
    background = np.asarray(renderer.background)
    assert np.abs(first[y0, x0].astype(int) - background[y0, x0]).sum() > 60
    assert np.abs(later[y1, x1].astype(int) - background[y1, x1]).sum() > 60
    assert np.array_equal(later[y0, x0], background[y0, x0])
    assert not np.array_equal(first, later)


def _one_robot(proximity: np.ndarray, evaluations: list[EvaluationRecord]) -> ReplayData:
    stamps = np.arange(0, 101, dtype=np.int64) * 32_000_000
    n = len(stamps)
    return ReplayData("test", "qlearn-table", 0.5, 0, int(stamps[-1]), stamps,
                      np.zeros((n, 1)), np.zeros((n, 1)), np.zeros((n, 1)),
                      [stamps], [np.tile(proximity, (n, 1))], evaluations)


def test_rays_are_coloured_by_proximity_and_end_at_the_obstacle() -> None:
    p = np.zeros(9)
    p[3] = 1.0  # ds3 (13.3 deg left of ahead) touches an obstacle; the others see nothing
    renderer = Renderer(_one_robot(p, []), trail_s=0.0)
    frame = renderer.render(1.0).astype(int)
    angles = np.deg2rad([129.2, 76.8, 42.9, 13.3, -13.3, -42.9, -76.8, -129.2, 180.0])

    def at(angle: float, r: float) -> np.ndarray:
        x, y = renderer.pixel(r * np.cos(angle), r * np.sin(angle))
        return frame[round(y), round(x)]

    free = at(angles[4], 0.064 + 0.09)  # a free ray, 9 cm out: light blue
    assert free[2] > 180 and free[0] < 200
    touching = at(angles[3], 0.0665)  # just outside the body: red
    assert touching[0] > 180 and touching[1] < 120 and touching[2] < 120
    assert at(angles[3], 0.064 + 0.05).sum() > 700  # its ray stops at the obstacle: white


def _episode(robot: int, k: int, first: int, last: int, fitness: float) -> EvaluationRecord:
    return EvaluationRecord(robot, "qlearn-table", "episode", k + 1, k, -1, fitness, 0.0, 0.0,
                            last - first + 1, first, last, first * 32_000_000,
                            last * 32_000_000, last * 32_000_000, (), 0.032 * (last - first))


def test_the_panel_follows_evaluations_and_marks_their_ends() -> None:
    evaluations = [_episode(0, 0, 1, 40, 0.25), _episode(0, 1, 42, 81, 0.5)]
    renderer = Renderer(_one_robot(np.zeros(9), evaluations), speed=1.0)
    text, fraction, fresh = renderer.status(0, round(0.5e9))
    assert text.startswith("episode 0") and "last: -" in text and fresh is None
    assert fraction == pytest.approx((0.5 - 0.032) / (39 * 0.032))
    text, fraction, fresh = renderer.status(0, round(1.3e9))  # 0.02 s after episode 0 ended
    assert fraction is None and text.startswith("between evaluations")
    assert fresh is not None and fresh.iteration == 0 and "last: 0.250" in text
    text, _, fresh = renderer.status(0, round(2.3e9))  # 1 s after: the flash is over
    assert text.startswith("episode 1") and fresh is None
    # The frame at an end shows the banner (above the panel).
    during, after = renderer.render(1.3), renderer.render(2.3)
    assert not np.array_equal(during[:int(0.1 * HEIGHT), 600:],
                              after[:int(0.1 * HEIGHT), 600:])


def _frames(path: Path) -> np.ndarray:
    import imageio.v3 as iio

    if path.suffix == ".gif":
        return np.asarray(iio.imread(path, index=None))
    import imageio.v2 as iio2

    reader = iio2.get_reader(path, format="FFMPEG")
    try:
        return np.stack([np.asarray(f) for f in reader])
    finally:
        reader.close()


@pytest.mark.parametrize(("suffix", "args", "frames"), [
    (".mp4", ["--start", "0.5", "--end", "2.5", "--fps", "10"], 20),
    (".gif", ["--start", "0", "--end", "3", "--speed", "2", "--fps", "10"], 15),
    (".mp4", ["--speed", "4"], 21)])  # the whole bag: 3.328 s at 25 fps, x4
def test_replay_command_writes_a_readable_video(bags: dict[str, Path], tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str],
                                                suffix: str, args: list[str],
                                                frames: int) -> None:
    out = tmp_path / f"run{suffix}"
    assert swarm(["bag", "replay", str(bags["poses"]), "-o", str(out), *args]) == 0
    assert f"wrote {out}: {frames} frames" in capsys.readouterr().out
    video = _frames(out)
    assert video.shape[0] == frames and video.shape[1:3] == (HEIGHT, WIDTH)
    assert not np.array_equal(video[0], video[-1])  # the robots moved
    if suffix == ".mp4":
        import imageio.v2 as iio2

        with iio2.get_reader(out, format="FFMPEG") as reader:
            meta = reader.get_meta_data()
        assert meta["codec"] == "h264" and meta["fps"] == pytest.approx(
            float(args[args.index("--fps") + 1]) if "--fps" in args else 25.0)


@pytest.mark.parametrize(("args", "says"), [
    (["MISSING", "-o", "x.mp4"], "no such bag"),
    (["BAG", "-o", "x.avi"], "unknown video format '.avi'"),
    (["BAG", "-o", "x"], "unknown video format '(no extension)'"),
    (["BAG", "-o", "x.mp4", "--start", "2", "--end", "1"], "--end 1.0 is not after --start"),
    (["BAG", "-o", "x.mp4", "--start", "nan"], "--start nan: expected a time"),
    (["BAG", "-o", "x.mp4", "--end", "-3"], "--end -3.0: expected a time"),
    (["BAG", "-o", "x.mp4", "--start", "soon"], "argument --start: invalid float value"),
    (["BAG", "-o", "x.mp4", "--start", "50"], "no /world/poses in the window 50.0 - end s"),
    (["BAG", "-o", "x.mp4", "--speed", "0"], "--speed 0.0: expected a playback factor"),
    (["BAG", "-o", "x.mp4", "--fps", "0.5"], "--fps 0.5: expected frames per second"),
    (["BAG", "-o", "x.gif", "--fps", "60"], "a GIF plays at most 50 frames per second"),
    (["BAG", "-o", "NOFOLDER/x.mp4"], "does not exist"),
    (["LEARNING", "-o", "x.mp4"], "no /world/poses to replay (recorded with --record learning"),
    (["BAG"], "the following arguments are required: -o/--output"),
])
def test_bad_input_is_one_line_and_exit_2(bags: dict[str, Path], tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str],
                                          args: list[str], says: str) -> None:
    names = {"BAG": str(bags["poses"]), "LEARNING": str(bags["learning"]),
             "MISSING": str(tmp_path / "missing"), "x.mp4": str(tmp_path / "x.mp4"),
             "x.gif": str(tmp_path / "x.gif"), "x.avi": str(tmp_path / "x.avi"),
             "x": str(tmp_path / "x"), "NOFOLDER/x.mp4": str(tmp_path / "no" / "x.mp4")}
    argv = ["bag", "replay", *(names.get(a, a) for a in args)]
    try:
        code = swarm(argv)
    except SystemExit as exc:  # argparse's own errors
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2, err
    assert says in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1, err
    assert not any(tmp_path.glob("x*"))  # nothing written


def test_replay_needs_no_ros_and_never_prints_a_traceback(bags: dict[str, Path],
                                                          tmp_path: Path) -> None:
    code = ("import sys; import swarmlab.bag.replay; "
            "bad = [m for m in sys.modules if m.split('.')[0] in ('rclpy', 'swarm_msgs')]; "
            "assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT)
    out = subprocess.run([sys.executable, "-m", "swarmlab.bag.cli", "replay",
                          str(bags["learning"]), "-o", str(tmp_path / "x.mp4")],
                         cwd=ROOT, capture_output=True, text=True)
    assert out.returncode == 2 and "Traceback" not in out.stderr
    assert out.stderr.startswith("./swarm bag replay: ") and "--record learning" in out.stderr


@pytest.mark.ros
def test_replay_of_a_real_run(recorded_run: RecordedRun, tmp_path: Path,
                              capsys: pytest.CaptureFixture[str]) -> None:
    """The recorded PSO run (tests/bag/conftest.py): real poses with re-poses, real scans."""
    with open_bag(recorded_run.bag) as bag:
        data = load_replay(bag)
    assert data.robots == recorded_run.robots and data.algorithm == "pso"
    assert all(len(s) > 0 for s in data.scans)
    renderer = Renderer(data)
    assert renderer.jump.any()  # the world re-posed the robots between evaluations
    middle = (data.start_ns + data.end_ns) // 2
    kinds = {renderer.status(r, middle)[0].split(" #")[0] for r in range(data.robots)}
    assert kinds <= {"candidate", "reevaluation", "final", "between evaluations"}
    out = tmp_path / "run.gif"
    assert swarm(["bag", "replay", str(recorded_run.bag), "-o", str(out), "--speed", "4",
                  "--fps", "10"]) == 0
    frames = len(frame_times(data.start_ns * 1e-9, data.end_ns * 1e-9, 4.0, 10.0))
    assert f"{frames} frames" in capsys.readouterr().out
    assert _frames(out).shape[0] == frames


@pytest.mark.parametrize("damage", ["cut", "flip", "no-metadata"])
def test_a_damaged_bag_is_one_line(bags: dict[str, Path], tmp_path: Path,
                                   capsys: pytest.CaptureFixture[str], damage: str) -> None:
    import shutil

    bag = tmp_path / "bag"
    shutil.copytree(bags["poses"], bag)
    mcap = next(bag.glob("*.mcap"))
    data = bytearray(mcap.read_bytes())
    if damage == "cut":  # as a killed recorder leaves it
        mcap.write_bytes(bytes(data[: len(data) // 2]))
    elif damage == "flip":  # a chunk's payload
        for k in range(len(data) // 3, len(data) // 3 + 16):
            data[k] ^= 0xFF
        mcap.write_bytes(bytes(data))
    else:
        (bag / "metadata.yaml").unlink()
    code = swarm(["bag", "replay", str(bag), "-o", str(tmp_path / "x.mp4")])
    err = capsys.readouterr().err
    assert code == 2 and "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert str(bag) in err and ("repair" in err or "verify" in err)


def test_an_output_that_cannot_be_written_is_one_line(bags: dict[str, Path],
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    target = Path("/proc/replay-test.mp4")  # /proc takes no new files, even from root
    code = swarm(["bag", "replay", str(bags["poses"]), "-o", str(target)])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1, err
    assert f"-o {target}: cannot write there" in err and not target.exists()
