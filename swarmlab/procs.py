"""Spawn and stop the lab's processes: isolated ROS domains, stopped by process id, never by name.

`ProcessGroup` starts each node in its own session with the lab's environment, watches them,
and stops every one it started (SIGINT, then SIGTERM, then SIGKILL, each by pid). Its members
never outlive it: each gets a parent-death signal (SIGTERM) before its program starts, so a
SIGKILLed `./swarm run` still takes its world, agents and recorder with it.
`DomainLease` hands out a `ROS_DOMAIN_ID` that no other run on this host holds, with a lock
file, so parallel runs and tests never hear each other; a group's members inherit the lock,
so the domain stays taken until the last of them is gone.
"""

from __future__ import annotations

import fcntl
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

from swarmlab import toolchain

__all__ = ["DomainLease", "ProcessGroup", "Spawned", "ros_environment"]

# Fast DDS derives UDP ports from the domain id; 0-101 are safe everywhere.
_DOMAINS = range(1, 102)
_LOCK_DIR = Path(tempfile.gettempdir()) / "swarm-lab-domains"

# Run by a fresh `python -I -S` between fork and the member's own exec (see ProcessGroup.spawn):
# argv = [signal, expected parent pid, program, args...]. -S: no site, so no .pth start-up work.
_PARENT_DEATH_EXEC = """\
import ctypes, os, sys
sig, parent, argv = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3:]
libc = ctypes.CDLL(None, use_errno=True)
if libc.prctl(1, sig, 0, 0, 0) != 0:  # PR_SET_PDEATHSIG
    sys.exit(f"parent-death signal: prctl failed: {os.strerror(ctypes.get_errno())}")
if os.getppid() != parent:  # the parent died before prctl took effect: nobody stops us
    os.kill(os.getpid(), sig)
    os._exit(128 + sig)
try:
    os.execvp(argv[0], argv)
except OSError as exc:
    sys.stderr.write(f"cannot start {argv[0]!r}: {exc}\\n")
    os._exit(127)
"""


class DomainLease:
    """An exclusive `ROS_DOMAIN_ID` on this host, held until `release()` (or exit)."""

    def __init__(self, preferred: int | None = None) -> None:
        _LOCK_DIR.mkdir(exist_ok=True)
        order = list(_DOMAINS)
        start = (os.getpid() * 7) % len(order) if preferred is None else order.index(preferred)
        order = order[start:] + order[:start]
        for domain in order:
            handle = open(_LOCK_DIR / f"{domain}.lock", "w")
            try:
                fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                handle.close()
                continue
            self.domain = domain
            self._handle: IO[str] | None = handle
            return
        raise RuntimeError("every ROS domain id 1-101 is in use on this host; stop some runs")

    def fileno(self) -> int:
        """The lock file's descriptor (children that inherit it keep the domain taken)."""
        if self._handle is None:
            raise ValueError(f"the lease of ROS domain {self.domain} was released")
        return self._handle.fileno()

    def release(self) -> None:
        if self._handle is not None:
            fcntl.flock(self._handle, fcntl.LOCK_UN)
            self._handle.close()
            self._handle = None

    def __enter__(self) -> DomainLease:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


def ros_environment(domain: int | None, localhost_only: bool = True,
                    base: dict[str, str] | None = None) -> dict[str, str]:
    """The lab's environment for a ROS process on `domain` (None: keep the caller's)."""
    env = toolchain.environment(base)
    if domain is not None:
        env["ROS_DOMAIN_ID"] = str(domain)
    if localhost_only:
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        env.pop("ROS_LOCALHOST_ONLY", None)
    return env


@dataclass
class Spawned:
    name: str
    popen: subprocess.Popen[bytes]
    log_path: Path | None = None

    @property
    def pid(self) -> int:
        return self.popen.pid


@dataclass
class ProcessGroup:
    """The processes of one run; `stop()` ends every one of them, by pid.

    `death_signal` (default SIGTERM, None: none) is what each member gets from the kernel if
    the thread that spawned it dies, SIGKILL included; SIGTERM lets the nodes shut down
    cleanly and the recorder close its bag. Spawn from a thread that lives as long as the
    group (the main thread in `./swarm run`): the kernel sends it when that *thread* exits.
    With `lease`, every member inherits its lock file, so the domain stays taken until the
    last member is gone, even when this process is killed first.
    """

    env: dict[str, str]
    log_dir: Path | None = None
    members: list[Spawned] = field(default_factory=list)
    death_signal: signal.Signals | None = signal.SIGTERM
    lease: DomainLease | None = None

    def spawn(self, name: str, argv: Sequence[str], *, python_module: bool = True,
              capture: bool = False) -> Spawned:
        """Start `python -m argv...` (or argv itself) as `name`, logging to log_dir/name.log.

        The pid is the program's own: the parent-death signal is set by a small Python
        wrapper (`_PARENT_DEATH_EXEC`) that calls prctl(PR_SET_PDEATHSIG) and then execs the
        program in place. Not `preexec_fn`: it runs Python between fork and exec, which can
        deadlock when other threads hold locks at fork time, and this process has threads
        (DDS's, once the run's monitor exists); the wrapper costs ~15 ms per process. The
        signal survives both execs (the kernel keeps it across execve of a binary that is
        not set-uid), including the ROS wheels' bootstrapper, which re-execs the
        interpreter in place with `os.execve` (same pid) when `_ROS_WHEELS_BOOTSTRAP_COMPLETE`
        is unset; our environment sets it, so that re-exec does not even happen. A parent
        that died between fork and prctl is caught by the wrapper's getppid check.
        A program that cannot be started shows up as a member that exited with code 127.
        """
        cmd = [sys.executable, "-m", *argv] if python_module else list(argv)
        if self.death_signal is not None:
            cmd = [sys.executable, "-I", "-S", "-c", _PARENT_DEATH_EXEC,
                   str(int(self.death_signal)), str(os.getpid()), *cmd]
        log_path = None
        stdout: int | IO[bytes] = subprocess.DEVNULL
        if capture:
            stdout = subprocess.PIPE
        elif self.log_dir is not None:
            self.log_dir.mkdir(parents=True, exist_ok=True)
            log_path = self.log_dir / f"{name}.log"
            stdout = open(log_path, "wb")
        popen = subprocess.Popen(
            cmd, env=self.env, stdout=stdout,
            stderr=subprocess.STDOUT if not capture else subprocess.PIPE,
            stdin=subprocess.DEVNULL, start_new_session=True,
            pass_fds=(self.lease.fileno(),) if self.lease is not None else (),
        )
        if not isinstance(stdout, int):
            stdout.close()
        member = Spawned(name, popen, log_path)
        self.members.append(member)
        return member

    def poll(self) -> list[Spawned]:
        """Members that have exited."""
        return [m for m in self.members if m.popen.poll() is not None]

    def stop(self, grace: float = 5.0) -> dict[str, int]:
        """Stop every member: SIGINT, then SIGTERM, then SIGKILL; return their exit codes."""
        for sig, wait in ((signal.SIGINT, grace), (signal.SIGTERM, 2.0), (signal.SIGKILL, 2.0)):
            alive = [m for m in self.members if m.popen.poll() is None]
            if not alive:
                break
            for m in alive:
                try:
                    os.kill(m.pid, sig)
                except ProcessLookupError:
                    pass
            deadline = time.monotonic() + wait
            for m in alive:
                try:
                    m.popen.wait(timeout=max(0.0, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    pass
        return {m.name: m.popen.returncode for m in self.members}

    def __enter__(self) -> ProcessGroup:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
