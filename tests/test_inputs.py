"""Every bad input of a run is refused before anything starts: one line naming it, exit 2.

`./swarm run` (through `swarmlab.cli.main`, in this process) and both nodes (their `main()`)
are given bad flags, settings, run folders and parameters files; each must print exactly one
line on stderr that names the bad value, return 2, and start no process (no process is
spawned, no ROS context is made, the run folder stays absent or empty). And when a process
of a run dies, the report names the cause from memory, also when its log cannot be written.
"""

from __future__ import annotations

import errno
import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from robot_agent import main as agent_main
from sim_server import configure as world_configure
from sim_server import main as world_main
from swarm_common.params_file import MAX_BYTES, MAX_DEPTH
from swarmlab import cli, output, procs, toolchain


class _Started(BaseException):
    """Raised where a process or a ROS context would have been started (nodes' `main()`
    catch Exception around rcl's start; this passes through)."""


@pytest.fixture(autouse=True)
def nothing_starts(monkeypatch: pytest.MonkeyPatch) -> None:
    def refuse(*args: Any, **kwargs: Any) -> Any:
        raise _Started("a process or a ROS context was started")

    monkeypatch.setattr(procs.ProcessGroup, "spawn", refuse)
    monkeypatch.setattr("swarm_ros.process.init_node_process", refuse)


def _refused(capsys: pytest.CaptureFixture[str], call: Callable[[], int], named: str,
             prefix: str) -> str:
    try:
        code = call()
    except SystemExit as exc:  # argparse
        code = int(exc.code or 0)
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert code == 2, err
    assert len(lines) == 1, err
    assert lines[0].startswith(prefix), lines[0]
    assert named in lines[0], lines[0]
    return lines[0]


def _run(capsys: pytest.CaptureFixture[str], out: Path, args: list[str], named: str) -> str:
    argv = ["run", "--quiet", *([] if "--record" in args else ["--no-record"]), *args]
    if "--out" not in args:
        argv += ["--out", str(out)]
    line = _refused(capsys, lambda: cli.main(argv), named, "./swarm run")
    if out.is_dir():
        assert not any(out.iterdir()), list(out.iterdir())
    return line


# --- ./swarm run -------------------------------------------------------------------------
def test_a_busy_view_port_is_refused_before_anything_starts(capsys, tmp_path) -> None:
    import socket

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        busy = taken.getsockname()[1]
        line = _run(capsys, tmp_path / "run", ["--view", "--view-ports", f"{busy},65001"],
                    str(busy))
    assert "not free" in line



@pytest.mark.parametrize(("args", "named"), [
    (["--robots", "-1"], "-1"),
    (["--robots", "0"], "--robots 0: expected a value in [1, 64]"),
    (["--robots", "x"], "'x'"),
    (["--particles", "0"], "--particles 0: expected"),
    (["--iterations", "0"], "--iterations 0: expected"),
    (["--evaluation-steps", "0"], "--evaluation-steps 0: expected"),
    (["--seed", "-3"], "-3"),
    (["--max-restarts", "-1"], "--max-restarts -1"),
    (["--domain", "999"], "--domain 999"),
    (["--algorithm", "sgd"], "'sgd'"),
    (["--world-set", "wheel_slip=abc"], "--world-set wheel_slip=abc: expected a number"),
    (["--world-set", "wheel_slip"], "'wheel_slip'"),
    (["--world-set", "no_such=1"], "no_such"),
    (["--world-set", "initial_poses=[1,2"], "initial_poses=[1,2"),
    (["--world-set", "initial_poses=" + "[" * 10_000], "nested"),
    (["--world-set", "initial_poses={a: 1, a: 2}"], "'a' is given twice"),
    (["--world-set", "wheel_slip=0", "--world-set", "wheel_slip=0.2"], "wheel_slip"),
    (["--robots", "4", "--world-set", "robots=3"], "robots=3"),
    (["--world-set", "robots=3"], "--robots 4"),
    (["--seed", "1", "--world-set", "seed=5"], "seed=5"),
    (["--world-set", "extra_subscribers=0", "--record", "all"], "extra_subscribers=0"),
    (["--view", "--view-ports", "8080"], "--view-ports 8080"),
    (["--view", "--view-ports", "80x,1"], "--view-ports 80x,1"),
    (["--view", "--view-ports", "9000,9000"], "9000,9000"),
    (["--view", "--view-ports", "0,70000"], "0,70000"),
    (["--agent-set", "algorithm=qlearn-table"], "algorithm=qlearn-table"),
    (["--agent-set", "robot=1"], "robot=1"),
    (["--agent-set", "robots=2"], "robots=2"),
    (["--control", "dd", "--agent-set", "control=cc"], "control=cc"),
    (["--final-evaluations", "2", "--agent-set", "final_evaluations=3"],
     "final_evaluations=3"),
    (["--agent-set", "checkpoint_dir=/tmp"], "checkpoint_dir"),
    (["--agent-set", "inertia=.nan"], "nan"),
    (["--robots", "1", "--world-set", "initial_poses=[5, 5, 0]"], "x = 5"),
    (["--robots", "1", "--world-set", "initial_poses=[0.45, 0, 0]"], "0.45"),
    (["--robots", "1", "--world-set", "initial_poses=[.nan, 0, 0]"], "nan"),
    (["--robots", "2", "--world-set", "initial_poses=[0, 0, 0, 0.05, 0, 0]"], "overlap"),
    (["--world-set", "clock=realtime"], "lockstep"),
])
def test_bad_run_settings_are_refused(capsys, tmp_path, args, named) -> None:
    _run(capsys, tmp_path / "run", args, named)


# Issue 22: settings each node takes but that cannot work in ./swarm run, empty and padded
# values, and errors that named internal classes (WorldConfig.robots) instead of the flags.
@pytest.mark.parametrize(("args", "named"), [
    (["--world-set", "max_steps=300"],
     "--world-set max_steps=300: the world would stop at step 300, before this run's"),
    (["--robots", "1", "--algorithm", "qlearn-table", "--episodes", "2", "--evaluation-steps",
      "5", "--world-set", "max_steps=100"], "max_steps is for a world run by hand"),
    (["--world-set", "startup_timeout=0.001"], "--world-set startup_timeout=0.001: expected"),
    (["--world-set", "startup_timeout=5"], "--world-set startup_timeout=5: expected 10 s or"),
    (["--world-set", "control_period=0.064"],
     "--world-set control_period=0.064: an evaluation is 625 control steps, so it would last "
     "40 s instead of 20 s; give the evaluation length in steps with it: --evaluation-steps "
     "312"),
    (["--agent-set", "inertia="], "--agent-set inertia=: expected a value after '=', got an "
                                  "empty value"),
    (["--agent-set", "inertia=  "], "--agent-set inertia=  : expected a value"),
    (["--agent-set", "inertia=x"], "--agent-set inertia=x: expected a number"),
    (["--world-set", "wheel_slip=2"], "--world-set wheel_slip=2: expected a value in"),
    (["--world-set", "on_robot_lost=fly"], "--world-set on_robot_lost=fly: expected one of"),
    (["--robots", "60"], "--robots 60: too many robots"),
    (["--agent-set", "evaluation_steps=0"], "--agent-set evaluation_steps=0: expected"),
    (["--final-evaluations", "-1"], "--final-evaluations -1: expected"),
    (["--algorithm", "qlearn-table", "--episodes", "0"], "--episodes 0: expected"),
    (["--agent-set", "inertia=.inf"], "--agent-set inertia=.inf: expected a value in"),
    (["--out", ""], "--out '': expected a folder path"),
    (["--world-set", "robots= 4"], "--world-set 'robots= 4': the value ' 4' has spaces"),
    (["--agent-set", "inertia=0.5 "], "the value '0.5 ' has spaces"),
    (["--robots", " 4"], "--robots: invalid int value: ' 4'"),
    (["--seed", "1_000"], "--seed: invalid int value: '1_000'"),
    (["--part", "agents", "--domain", "7", "--robot-ids", " 1"], "--robot-ids  1: expected"),
    (["--part", "agents", "--domain", "7", "--robot-ids", "0, 1"], "--robot-ids 0, 1"),
])
def test_settings_that_cannot_work_are_refused_naming_the_flag(capsys, tmp_path, args,
                                                               named) -> None:
    line = _run(capsys, tmp_path / "run", args, named)
    assert "Config." not in line and "Settings." not in line, line  # no internal class
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("text", ["fast", "0.1"])
def test_a_bad_discovery_window_in_the_environment_starts_nothing(
        capsys, tmp_path, monkeypatch, text) -> None:
    """Every node reads SWARM_DISCOVERY_WINDOW; the run refuses a bad one before it spawns
    the world (it once started the world, which then exited 2)."""
    monkeypatch.setenv("SWARM_DISCOVERY_WINDOW", text)
    line = _run(capsys, tmp_path / "run", [], f"SWARM_DISCOVERY_WINDOW = {text!r}")
    assert "expected seconds in [0.5, 30]" in line
    assert not (tmp_path / "run").exists()


def test_the_control_period_with_an_evaluation_length_is_accepted() -> None:
    """A period other than 32 ms goes with --evaluation-steps (tests/ros/test_control_period):
    accepted, as the run's own check sees it."""
    from swarmlab.spec import check, spec_from_args

    parser = cli.build_parser()
    for given in (["--evaluation-steps", "30"], ["--agent-set", "evaluation_steps=30"]):
        args = parser.parse_args(["run", "--robots", "2", "--world-set",
                                  "control_period=0.064", *given])
        assert check(spec_from_args(args))["world"]["control_period"] == 0.064


@pytest.mark.parametrize("where", ["/proc/x", "/sys/x", "file", "full", "nul"])
def test_bad_run_folders_are_refused(capsys, tmp_path, where) -> None:
    out = where
    if where == "file":
        (tmp_path / "file").write_text("x")
        out = str(tmp_path / "file")
    elif where == "full":
        (tmp_path / "full").mkdir()
        (tmp_path / "full" / "old").write_text("x")
        out = str(tmp_path / "full")
    elif where == "nul":
        out = str(tmp_path / "a\0b")
    line = _refused(capsys, lambda: cli.main(["run", "--quiet", "--out", out]),
                    "--out", "./swarm run")
    assert out.replace("\0", "\\x00") in line or out in line, line
    assert not Path("/proc/x").exists()


def test_a_full_disk_at_run_info_is_one_line(capsys, tmp_path, monkeypatch) -> None:
    real = Path.write_text

    def full(self: Path, *args: Any, **kwargs: Any) -> int:
        if self.name == "run_info.yaml":
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(self, *args, **kwargs)

    monkeypatch.setattr(Path, "write_text", full)
    out = tmp_path / "run"
    line = _refused(capsys, lambda: cli.main(["run", "--quiet", "--no-record", "--robots", "1",
                                              "--out", str(out)]),
                    "the disk is full", "./swarm run: cannot write the run folder")
    assert str(out) in line
    assert not (out / "processes.json").exists()


# --- the nodes' parameters files --------------------------------------------------------
def _params(path: Path, text: str | bytes) -> str:
    if isinstance(text, bytes):
        path.write_bytes(text)
    else:
        path.write_text(text)
    return str(path)


GOOD = "world_server:\n  ros__parameters:\n    poses_every: 2\n"
BAD_FILES: dict[str, tuple[str | bytes, str]] = {
    "binary": (bytes(range(256)) * 8, "binary"),
    "latin1": ("a: 'caf\xe9'\n".encode("latin-1"), "not UTF-8"),
    "empty": ("", "empty"),
    "list": ("- world_server\n- 1\n", "expected a mapping"),
    "scalar": ("5\n", "expected a mapping"),
    "big": ("# " + "x" * (2 * MAX_BYTES) + "\n", "bytes"),
    "deep": ("a: " + "[" * 10_000 + "]" * 10_000 + "\n", "nested"),
    "deeper": ("a: " + "[" * 100_000 + "]" * 100_000 + "\n", "nested"),
    "just_deep": ("n:\n  ros__parameters:\n    a: " + "[" * (MAX_DEPTH + 1) + "1"
                  + "]" * (MAX_DEPTH + 1) + "\n", "nested"),
    "duplicate": ("world_server:\n  ros__parameters:\n    poses_every: 2\n"
                  "    poses_every: 3\n", "'poses_every' is given twice"),
    "duplicate_node": (GOOD + GOOD, "'world_server' is given twice"),
    "malformed": ("world_server: [1, 2\n", "not valid YAML"),
    "no_ros_parameters": ("world_server:\n  poses_every: 3\n", "world_server.poses_every"),
    "mixed_list": ("world_server:\n  ros__parameters:\n    initial_poses: [0, 0.5, 0]\n",
                   "mixes double, integer"),
    "no_value": ("world_server:\n  ros__parameters:\n    poses_every:\n", "has no value"),
    "alias": ("world_server:\n  ros__parameters:\n    a: &x 1\n    b: *x\n", "alias"),
    "two_documents": (GOOD + "---\n" + GOOD, "second YAML document"),
}


@pytest.mark.parametrize("how", ["--params-file", "--ros-args"])
@pytest.mark.parametrize("name", sorted(BAD_FILES))
def test_bad_params_files_are_refused(capsys, tmp_path, name, how) -> None:
    text, named = BAD_FILES[name]
    path = _params(tmp_path / f"{name}.yaml", text)
    args = ["--params-file", path] if how == "--params-file" else ["--ros-args",
                                                                    "--params-file", path]
    line = _refused(capsys, lambda: world_main.main(["--robots", "1", *args]), named,
                    "sim_server: ")
    assert path in line
    line = _refused(capsys, lambda: agent_main.main(["--robot", "0", "--robots", "1", *args]),
                    named, "robot_agent: ")
    assert path in line


@pytest.mark.parametrize("what", ["folder", "missing", "device"])
def test_params_files_that_are_not_files(capsys, tmp_path, what) -> None:
    path = {"folder": str(tmp_path), "missing": str(tmp_path / "none.yaml"),
            "device": "/dev/zero"}[what]
    named = {"folder": "is a folder", "missing": "does not exist",
             "device": "not a regular file"}[what]
    _refused(capsys, lambda: world_main.main(["--params-file", path]), named, "sim_server: ")
    _refused(capsys, lambda: world_main.main(["--ros-args", "--params-file", path]), named,
             "sim_server: ")


# --- the nodes' flags and --set ---------------------------------------------------------
@pytest.mark.parametrize(("argv", "named"), [
    (["--robots", "x"], "'x'"),
    (["--robots", "4", "--set", "robots=3"], "robots=3"),
    (["--seed", "1", "--set", "seed=2"], "seed=2"),
    (["--set", "wheel_slip=abc"], "--set wheel_slip=abc: expected a number"),
    (["--set", "wheel_slip=[1"], "wheel_slip=[1"),
    (["--robots", "1", "--set", "initial_poses=[.nan, 0, 0]"], "nan"),
    (["--robots", "1", "--set", "initial_poses=[0, 0, .inf]"], "inf"),
    (["--robots", "1", "--set", "initial_poses=[5, 5, 0]"], "outside"),
    (["--robots", "1", "--set", "arena_size=2", "--set", "initial_poses=[0.95, 0, 0]"],
     "0.95"),
    (["--ros-args", "-p", "poses_every"], "poses_every"),
    (["--ros-args", "--params-file"], "--params-file"),
    (["--ros-args", "-p", "initial_poses:=" + "[" * 500], "nested"),
    (["--set", "wheel_slip=2"], "--set wheel_slip=2: expected a value in [0.0, 1.0)"),
    (["--set", "robots= 4"], "the value ' 4' has spaces"),
    (["--set", "startup_timeout=0.001"], "--set startup_timeout=0.001: expected a value in "
                                         "[1.0, 86400.0]"),
    (["--robots", " 4"], "--robots: invalid int value: ' 4'"),
    (["--robots", "0"], "--robots 0: expected a value in [1, 64]"),
])
def test_bad_world_flags_are_refused(capsys, argv, named) -> None:
    _refused(capsys, lambda: world_main.main(argv), named, "sim_server: ")


@pytest.mark.parametrize(("argv", "named"), [
    (["--robot", "0", "--algorithm", "pso", "--set", "algorithm=qlearn-table"],
     "algorithm=qlearn-table"),
    (["--robot", "0", "--set", "robot=1"], "robot=1"),
    (["--robot", "0", "--checkpoint-dir", "/tmp/a", "--set", "checkpoint_dir=/tmp/b"],
     "checkpoint_dir"),
    (["--robot", "0", "--particles", "0"], "--particles 0: expected"),
    (["--robot", "5", "--robots", "2"], "--robot 5: expected 0 <= robot < robots = 2"),
    (["--robot", " 1"], "--robot: invalid int value: ' 1'"),
    (["--robot", "0", "--set", "inertia="], "--set inertia=: expected a value"),
    (["--robot", "0", "--set", "particles=0"], "--set particles=0: expected a value in"),
    (["--robot", "0", "--set", "inertia=0.5", "--set", "inertia=0.6"], "inertia"),
])
def test_bad_agent_flags_are_refused(capsys, argv, named) -> None:
    _refused(capsys, lambda: agent_main.main(argv), named, "robot_agent: ")


def test_initial_poses_inside_the_arena_are_accepted() -> None:
    _, server, _ = world_configure.parse_settings(
        ["--robots", "2", "--set", "initial_poses=[0.436, -0.436, 3.0, 0, 0, 0]"])
    assert server.initial_poses[0] == 0.436


# --- why a process died -----------------------------------------------------------------
@pytest.fixture
def real_spawn(monkeypatch: pytest.MonkeyPatch) -> None:
    """These tests start small Python children: undo `nothing_starts`."""
    monkeypatch.undo()


def test_a_death_is_explained_from_memory_when_the_log_cannot_be_written(
        tmp_path, real_spawn) -> None:
    (tmp_path / "child.log").symlink_to("/dev/full")  # every write: ENOSPC
    group = output.TeeGroup(env=dict(os.environ), log_dir=tmp_path, death_signal=None)
    child = ("import sys\nfor i in range(30): print('line', i)\nsys.stdout.flush()\n"
             "raise OSError(28, 'No space left on device')\n")
    member = group.spawn("child", [sys.executable, "-c", child], python_module=False)
    member.popen.wait(timeout=30)
    report = output.death_report([member], group)
    group.close()
    assert "child (pid" in report and "exited with code 1" in report
    assert "could not be written" in report and "kept in memory" in report
    assert "the disk is full" in report
    assert "OSError: [Errno 28] No space left on device" in report
    assert "line 29" in report


def test_a_death_names_its_signal_and_keeps_the_log(tmp_path, real_spawn) -> None:
    group = output.TeeGroup(env=dict(os.environ), log_dir=tmp_path, death_signal=None)
    child = "import os, signal\nprint('about to go', flush=True)\nos.kill(os.getpid(), 9)\n"
    member = group.spawn("child", [sys.executable, "-c", child], python_module=False)
    member.popen.wait(timeout=30)
    report = output.death_report([member], group)
    group.close()
    assert "exited with code -9 (killed by SIGKILL)" in report
    assert "about to go" in report
    assert (tmp_path / "child.log").read_text() == "about to go\n"


def test_write_errors_are_one_line(tmp_path) -> None:
    full = OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    line = output.write_error(tmp_path, full)
    assert line == (f"cannot write the run folder {tmp_path}: No space left on device (the "
                    f"disk is full: free some space, or pass another --out)")
    named = OSError(errno.EACCES, "Permission denied", str(tmp_path / "logs" / "run.log"))
    assert output.write_error(tmp_path, named) == (
        f"cannot write the run folder {tmp_path} (logs/run.log): Permission denied")


def test_the_runner_reports_a_bad_out_from_a_shell(tmp_path) -> None:
    """The real command line, end to end: one line and exit 2 (no traceback)."""
    done = subprocess.run([sys.executable, "-m", "swarmlab", "run", "--out", "/proc/x/run"],
                          capture_output=True, text=True, timeout=60,
                          env=toolchain.environment())
    assert done.returncode == 2, done.stderr
    assert done.stderr.count("\n") == 1 and "/proc/x/run" in done.stderr, done.stderr
