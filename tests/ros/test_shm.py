"""Fast DDS segments of dead processes are removed, live ones kept (`swarm_common.shm`).

For real: participants on the test's domain (localhost discovery: rmw_fastrtps gives them the
shared-memory transport), one of them killed with SIGKILL. Its segment stays in /dev/shm
(the leak is real) until `remove_zombie_segments` removes it; the live one's stays, and so
does a segment whose lock file is too young to judge. The lab's process groups clean up
when they stop.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from swarm_common.shm import SHM_DIR, remove_zombie_segments

pytestmark = pytest.mark.ros

PARTICIPANT = """
import sys, rclpy
from std_msgs.msg import Empty
rclpy.init()
node = rclpy.create_node("shm_check")
node.create_publisher(Empty, "/shm_check", 1)
print("up", flush=True)
sys.stdin.read()
"""
SILENT_PARTICIPANT = PARTICIPANT.replace("sys.stdin.read()", "__import__('signal').pause()")


def _own_segments(pid: int) -> set[Path]:
    """The Fast DDS segments that process `pid` owns: those whose lock file it holds
    (/proc/locks names the holder's pid and the file's inode)."""
    inodes = {int(f[5].rsplit(":", 1)[1]) for f in
              (line.split() for line in Path("/proc/locks").read_text().splitlines())
              if f[1] == "FLOCK" and f[4] == str(pid)}
    return {SHM_DIR / p.name[:-3] for p in SHM_DIR.glob("fastrtps_*_el")
            if "_port" not in p.name and p.stat().st_ino in inodes}


def _participant(env: dict[str, str]) -> tuple[subprocess.Popen[str], set[Path]]:
    """A live participant and the segments it owns."""
    proc = subprocess.Popen([sys.executable, "-c", PARTICIPANT], env=env, text=True,
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE)
    assert proc.stdout is not None
    line = proc.stdout.readline()  # "" if it failed: the assert below names its exit code
    assert line == "up\n", f"the participant did not start (exit {proc.poll()})"
    own = _own_segments(proc.pid)
    assert own, "the participant owns no segment in /dev/shm"
    return proc, own


def _end(proc: subprocess.Popen[str]) -> None:
    if proc.poll() is None:
        proc.kill()
    proc.wait(timeout=30)


def test_a_killed_participants_segment_is_removed_and_a_live_ones_kept(ros_env) -> None:
    killed, theirs = _participant(ros_env)
    live, ours = _participant(ros_env)
    try:
        os.kill(killed.pid, signal.SIGKILL)
        killed.wait(timeout=30)
        assert all(p.exists() for p in theirs), "nothing was left: no leak to clean"
        # Too young to judge: a lock file not yet MIN_AGE old is left alone.
        remove_zombie_segments()
        assert all(p.exists() for p in theirs)
        removed = remove_zombie_segments(now=time.time() + 3600)
        assert removed >= len(theirs)
        assert not any(p.exists() or Path(f"{p}_el").exists() for p in theirs)
        assert all(p.exists() for p in ours), "a live participant's segment was removed"
    finally:
        _end(killed)
        _end(live)


def test_a_stopped_process_group_removes_what_its_killed_member_left(processes) -> None:
    member = processes.spawn("participant", [sys.executable, "-c", SILENT_PARTICIPANT],
                             python_module=False, capture=True)
    assert member.popen.stdout.readline() == b"up\n"
    segments = _own_segments(member.pid)
    assert segments
    for path in segments:  # as old as a run's: past MIN_AGE
        os.utime(f"{path}_el", (time.time() - 3600,) * 2)
    os.kill(member.pid, signal.SIGKILL)
    member.popen.wait(timeout=30)
    assert all(p.exists() for p in segments)
    processes.stop()
    assert not any(p.exists() for p in segments)
