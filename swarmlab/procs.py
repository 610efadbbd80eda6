"""Spawn and stop the lab's processes: isolated ROS domains, stopped by process id, never by name.

`ProcessGroup` starts each node in its own session with the lab's environment, watches them,
and stops every one it started (SIGINT, then SIGTERM, then SIGKILL, each by pid). Its members
never outlive it: each gets a parent-death signal (SIGTERM) before its program starts, so a
SIGKILLed `./swarm run` still takes its world, agents and recorder with it.
`DomainLease` hands out a `ROS_DOMAIN_ID` that no other run on this host holds, with a lock
file, so parallel runs and tests never hear each other; a group's members inherit the lock,
so the domain stays taken until the last of them is gone. `DomainLease.join` takes a given
domain (`./swarm run --domain N`) shared with the other parts of the same run on this host,
and refuses one held by another run. `Restarts` is the restart policy of supervised members:
how many restarts in all, after what delay, each with its own log.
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

from swarm_common.shm import remove_zombie_segments
from swarmlab import toolchain

__all__ = ["RESTART_DELAY", "DomainBusy", "DomainLease", "ProcessGroup", "Restarts", "Spawned",
           "exit_cause", "ros_environment"]

# Fast DDS derives UDP ports from the domain id; 0-101 are safe everywhere (leases), 0-232 on
# Linux (a domain given by hand).
_DOMAINS = range(1, 102)
DOMAIN_IDS = range(0, 233)
# How long a joining part retries a lock that another part is converting to shared (s).
_JOIN_PATIENCE = 2.0
# After a supervised member died, wait this long before restarting it: longer than the
# liveliness watch of its readers (swarm_ros.topics.WATCH_LEASE, 1 s), so that the world has
# noticed the loss (and takes the robot back, re-posed) and the dead writers no longer count
# as alive (an agent refuses to drive a robot that another live writer drives).
RESTART_DELAY = 1.5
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

    @classmethod
    def join(cls, domain: int, run: str) -> DomainLease:
        """Take exactly `domain`, shared with the other parts of the run `run` on this host.

        `run` says which run this is (e.g. a digest of its settings, then a readable
        summary); parts of one run pass the same text. The first part finds the lock free,
        takes it exclusively, writes `run` beside it and shares it; later parts of the same
        run join. Raises DomainBusy if a run that leased the domain (`DomainLease()`) holds it,
        or another run (another `run` text) shares it. Leases skip a joined domain.
        """
        if domain not in DOMAIN_IDS:
            raise DomainBusy(f"ROS domain {domain}: expected an id in 0-232 (0-101 work with "
                             f"every DDS implementation)")
        _LOCK_DIR.mkdir(exist_ok=True)
        owner = _LOCK_DIR / f"{domain}.run"
        handle = open(_LOCK_DIR / f"{domain}.lock", "a")  # "a": never truncate another's lock
        deadline = time.monotonic() + _JOIN_PATIENCE
        while True:
            try:
                fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                pass
            else:  # nobody holds it: the first part of this run here
                owner.write_text(run)
                fcntl.flock(handle, fcntl.LOCK_SH)  # a conversion: later parts may join
                break
            try:
                fcntl.flock(handle, fcntl.LOCK_SH | fcntl.LOCK_NB)
            except OSError:  # held exclusively: a leased run, or a first part converting
                if time.monotonic() > deadline:
                    handle.close()
                    raise DomainBusy(
                        f"ROS domain {domain} is leased by another run on this host (a "
                        f"./swarm run without --domain, or a test): choose another --domain, "
                        f"or stop that run") from None
                time.sleep(0.05)
                continue
            holder = owner.read_text() if owner.exists() else ""
            if holder in (run, _ANY_RUN):
                break
            handle.close()
            raise DomainBusy(f"ROS domain {domain} is held on this host by another run "
                             f"({holder.partition(' ')[2] or 'unknown'}; its settings differ "
                             f"from this one's): choose another --domain, or stop that run")
        lease = cls.__new__(cls)
        lease.domain, lease._handle = domain, handle
        return lease

    def share(self) -> None:
        """Let any `join` of this domain in (a test that passes its leased domain to parts
        of a run); other leases still keep away."""
        if self._handle is None:
            raise ValueError(f"the lease of ROS domain {self.domain} was released")
        (_LOCK_DIR / f"{self.domain}.run").write_text(_ANY_RUN)
        fcntl.flock(self._handle, fcntl.LOCK_SH)

    def __enter__(self) -> DomainLease:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


class DomainBusy(RuntimeError):
    """The ROS domain asked for is held by another run on this host (one-line message)."""


_ANY_RUN = "*"


def ros_environment(domain: int | None, localhost_only: bool = True,
                    base: dict[str, str] | None = None, *,
                    discovery: str | None = None) -> dict[str, str]:
    """The lab's environment for a ROS process on `domain` (None: keep the caller's).

    Discovery: `discovery` "localhost" or "subnet" sets ROS_AUTOMATIC_DISCOVERY_RANGE to
    LOCALHOST or SUBNET; without it, LOCALHOST if `localhost_only`, else the caller's."""
    if discovery not in (None, "localhost", "subnet"):
        raise ValueError(f"discovery = {discovery!r}: expected 'localhost' or 'subnet'")
    env = toolchain.environment(base)
    if domain is not None:
        env["ROS_DOMAIN_ID"] = str(domain)
    if discovery is None and localhost_only:
        discovery = "localhost"
    if discovery is not None:
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = discovery.upper()
        env.pop("ROS_LOCALHOST_ONLY", None)
    return env


def exit_cause(code: int | None) -> str:
    """How a process ended, in words: "exited with code 1", "was killed by SIGKILL (exit
    code -9)"."""
    if code is None:
        return "is still running"
    if code < 0:
        try:
            name = signal.Signals(-code).name
        except ValueError:
            name = f"signal {-code}"
        return f"was killed by {name} (exit code {code})"
    return f"exited with code {code}"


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
    ended: list[Spawned] = field(default_factory=list)  # members replaced by `respawn`

    def spawn(self, name: str, argv: Sequence[str], *, python_module: bool = True,
              capture: bool = False, log_name: str | None = None) -> Spawned:
        """Start `python -m argv...` (or argv itself) as `name`, logging to log_dir/name.log
        (log_dir/log_name.log if given).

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
            log_path = self.log_dir / f"{log_name or name}.log"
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

    def respawn(self, dead: Spawned, argv: Sequence[str], log_name: str) -> Spawned:
        """Start `python -m argv...` in the place of the exited member `dead` (same name,
        same place in `members`), logging to log_dir/log_name.log; `dead` moves to
        `ended`."""
        if dead.popen.poll() is None:
            raise ValueError(f"{dead.name} (pid {dead.pid}) is still running")
        at = self.members.index(dead)
        member = self.spawn(dead.name, argv, log_name=log_name)
        self.members.remove(member)
        self.members[at] = member
        self.ended.append(dead)
        return member

    def stop(self, grace: float = 5.0) -> dict[str, int]:
        """Stop every member: SIGINT, then SIGTERM, then SIGKILL; return their exit codes."""
        for sig, wait in ((signal.SIGINT, grace), (signal.SIGTERM, 2.0), (signal.SIGKILL, 2.0)):
            alive = [m for m in self.members if m.popen.poll() is None]
            if not alive:
                break
            for m in alive:
                try:
                    os.kill(m.pid, sig)
                    if sig != signal.SIGKILL:  # a stopped (SIGSTOP) member takes it only so
                        os.kill(m.pid, signal.SIGCONT)
                except ProcessLookupError:
                    pass
            deadline = time.monotonic() + wait
            for m in alive:
                try:
                    m.popen.wait(timeout=max(0.0, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    pass
        remove_zombie_segments()  # what killed members left in /dev/shm
        return {m.name: m.popen.returncode for m in self.members}

    def __enter__(self) -> ProcessGroup:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


@dataclass
class Restarts:
    """A restart policy: members that die are restarted, `limit` times in all (over every
    member), each `delay` seconds after its death was noticed.

    `schedule` books a restart (False once the budget is spent), `due` hands back the
    members whose delay is over, `log_name` names the k-th restart's log (name.restart<k>).
    """

    limit: int = 0
    delay: float = RESTART_DELAY
    used: int = 0
    pending: dict[str, tuple[float, Spawned]] = field(default_factory=dict)
    counts: dict[str, int] = field(default_factory=dict)

    def waiting(self, member: Spawned) -> bool:
        return member.name in self.pending

    def schedule(self, member: Spawned) -> bool:
        """Book a restart of the exited `member` after `delay`; False if the budget is spent."""
        if self.used >= self.limit:
            return False
        self.used += 1
        self.counts[member.name] = self.counts.get(member.name, 0) + 1
        self.pending[member.name] = (time.monotonic() + self.delay, member)
        return True

    def due(self) -> list[Spawned]:
        """The members whose restart is due now (taken off the pending list)."""
        now = time.monotonic()
        ready = [m for when, m in self.pending.values() if when <= now]
        for m in ready:
            del self.pending[m.name]
        return ready

    def log_name(self, member: Spawned) -> str:
        return f"{member.name}.restart{self.counts[member.name]}"
