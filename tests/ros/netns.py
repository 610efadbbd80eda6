"""Hosts for multi-host tests: Linux network namespaces joined by a bridge, on one machine.

    with Network(["a", "b", "c"], log_dir=tmp_path / "logs") as net:
        world = net.spawn("a", "world", [sys.executable, "-m", "sim_server", ...], env)
        net.cut("c"); ...; net.restore("c")
        net.stop(world)

Each host is a namespace `swl<pid><host>` (pid: this process's; host: lowercase letters)
with its loopback up and one veth `eth0` at 10.99.0.<k>/24, `multicast on`, with a route
for 224.0.0.0/4 (Fast DDS's SUBNET discovery multicasts to 239.255.0.1). The other end of
every veth is a port of the bridge `br0`, which lives in a namespace of its own,
`swl<pid>_net`, with IGMP snooping off so that multicast floods to every port: nothing is
created in the machine's own namespace, so its network configuration is never touched.
`cut(host)` takes the host's bridge port down (its `eth0` loses carrier, keeps its
addresses and routes), `restore(host)` brings it up again.

Shared memory: network namespaces share /dev/shm, so Fast DDS's SHM transport could carry
samples between hosts past a cut link. In Fast DDS 2.14 (Jazzy) it does not: each SHM
locator carries a 16-bit host id, the MD5 of the IPv4 addresses of the process's interfaces
that had carrier when its first participant was made, and a peer's SHM locators are used
only when their id equals one's own (SHMLocator::is_shm_and_from_this_host). Our hosts have
different addresses, hence different ids. Verified: SHM-only participants in two namespaces
never discover each other, and with the default transports (SHM + UDPv4) nothing arrives
while a link is down. That rests on an implementation detail (ids of 16 bits, derived from
addresses), so `host_environment` sets `FASTDDS_BUILTIN_TRANSPORTS=UDPv4` all the same
(honoured since Fast DDS 2.13, under rmw_fastrtps' SUBNET set-up too; verified: no
/dev/shm/fastrtps_* segment is mapped): every sample between hosts crosses the veths.
Discovery is SUBNET's multicast to 239.255.0.1, which reaches every host over the bridge.
Start processes with their host's link up: Fast DDS picks its locators once, at start, so a
process started during a cut stays deaf to the others after `restore` (seen with 2.14).

Cleanup runs whatever happens (exception, failed assertion, KeyboardInterrupt): every
process started here is stopped by its pid (SIGINT, SIGKILL after a grace), then the
namespaces are deleted, which takes their veths and the bridge with them. On entry,
leftovers of a crashed earlier run (`swl<pid>...` namespaces whose pid no longer exists)
are removed the same way, with the processes still inside them. Where namespaces cannot
be made (not root, no `ip`, no permission), `Network` raises `NetnsUnavailable`;
`network_or_skip` turns that into `pytest.skip(reason)`.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO

__all__ = [
    "Host",
    "NetnsUnavailable",
    "Network",
    "Process",
    "delete_namespace",
    "host_environment",
    "leftover_namespaces",
    "namespaces",
    "network_or_skip",
]

PREFIX = "swl"
SUBNET = "10.99.0"
_NAME = re.compile(rf"^{PREFIX}(\d+)([a-z]+|_net)$")
_HOST = re.compile(r"^[a-z]{1,4}$")


class NetnsUnavailable(RuntimeError):
    """Network namespaces cannot be made here (the reason says why)."""


@dataclass(frozen=True)
class Host:
    name: str
    namespace: str
    address: str
    port: str  # its veth's end on the bridge (in the bridge's namespace)


@dataclass
class Process:
    """A process started inside a host; `pid` is the program's own (`ip netns exec` execs)."""

    host: str
    name: str
    popen: subprocess.Popen[bytes]
    log_path: Path

    @property
    def pid(self) -> int:
        return self.popen.pid

    def log(self) -> str:
        return self.log_path.read_text(errors="replace") if self.log_path.exists() else ""


def host_environment(env: dict[str, str], domain: int) -> dict[str, str]:
    """`env` for a ROS process on a namespace host: SUBNET discovery on `domain`, UDPv4 only."""
    out = dict(env)
    out["ROS_DOMAIN_ID"] = str(domain)
    out["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "SUBNET"
    for key in ("ROS_LOCALHOST_ONLY", "ROS_STATIC_PEERS", "FASTDDS_DEFAULT_PROFILES_FILE",
                "FASTRTPS_DEFAULT_PROFILES_FILE", "ROS_DISCOVERY_SERVER"):
        out.pop(key, None)
    out["FASTDDS_BUILTIN_TRANSPORTS"] = "UDPv4"  # no SHM: it would bypass a cut link
    return out


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    out = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=30)
    if check and out.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)}: exit {out.returncode}: {out.stderr.strip()}")
    return out


def namespaces() -> list[str]:
    """Every network namespace name on this machine (`ip netns list`)."""
    out = _ip("netns", "list", check=False)
    return [line.split()[0] for line in out.stdout.splitlines() if line.strip()]


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def leftover_namespaces() -> list[str]:
    """Namespaces of this harness whose creating process no longer exists."""
    out = []
    for name in namespaces():
        m = _NAME.match(name)
        if m and not _pid_alive(int(m.group(1))):
            out.append(name)
    return out


def delete_namespace(name: str) -> None:
    """Kill what still runs inside `name` (by pid), then delete it with its interfaces."""
    pids = _ip("netns", "pids", name, check=False).stdout.split()
    for pid in pids:
        try:
            os.kill(int(pid), signal.SIGKILL)
        except (ProcessLookupError, ValueError):
            pass
    _ip("netns", "delete", name, check=False)


def _check_usable() -> None:
    if shutil.which("ip") is None:
        raise NetnsUnavailable("no `ip` command (iproute2) on PATH")
    if os.geteuid() != 0:
        raise NetnsUnavailable(f"network namespaces need root (running as uid {os.geteuid()})")


class Network:
    """Hosts `names` (network namespaces) on one bridged subnet; a context manager."""

    def __init__(self, names: Sequence[str], log_dir: Path, grace: float = 5.0) -> None:
        bad = [n for n in names if not _HOST.match(n)]
        if bad or len(set(names)) != len(names) or not names:
            raise ValueError(f"host names {list(names)}: expected distinct names of 1-4 "
                             "lowercase letters")
        self.names = list(names)
        self.log_dir = log_dir
        self.grace = grace
        self.bridge_namespace = f"{PREFIX}{os.getpid()}_net"
        self.hosts = {n: Host(n, f"{PREFIX}{os.getpid()}{n}", f"{SUBNET}.{k + 1}", f"v{n}")
                      for k, n in enumerate(self.names)}
        self.processes: list[Process] = []
        self._made: list[str] = []

    # -- building and tearing down ------------------------------------------------------------

    def __enter__(self) -> Network:
        _check_usable()
        for name in leftover_namespaces():
            delete_namespace(name)
        try:
            self._add_namespace(self.bridge_namespace)
        except RuntimeError as exc:  # e.g. no CAP_SYS_ADMIN in a container
            raise NetnsUnavailable(f"cannot make a network namespace: {exc}") from exc
        try:
            self._build()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _add_namespace(self, name: str) -> None:
        _ip("netns", "add", name)
        self._made.append(name)

    def _build(self) -> None:
        br = self.bridge_namespace
        _ip("-n", br, "link", "set", "lo", "up")
        _ip("-n", br, "link", "add", "br0", "type", "bridge", "mcast_snooping", "0")
        _ip("-n", br, "link", "set", "br0", "up")
        for host in self.hosts.values():
            ns = host.namespace
            self._add_namespace(ns)
            # Created inside the bridge's namespace, the peer straight inside the host's:
            # no interface ever appears in the machine's own namespace.
            _ip("-n", br, "link", "add", host.port, "type", "veth",
                "peer", "name", "eth0", "netns", ns)
            _ip("-n", br, "link", "set", host.port, "master", "br0", "up")
            _ip("-n", ns, "link", "set", "lo", "up")
            _ip("-n", ns, "addr", "add", f"{host.address}/24", "dev", "eth0")
            _ip("-n", ns, "link", "set", "eth0", "multicast", "on", "up")
            _ip("-n", ns, "route", "add", "224.0.0.0/4", "dev", "eth0")

    def close(self) -> None:
        """Stop every process started here (by pid), then delete every namespace made here."""
        try:
            self.stop_all()
        finally:
            for name in reversed(self._made):
                delete_namespace(name)
            self._made.clear()

    # -- processes ----------------------------------------------------------------------------

    def spawn(self, host: str, name: str, argv: Sequence[str],
              env: dict[str, str]) -> Process:
        """Start `argv` inside `host` with `env`, in a session of its own, logging to
        log_dir/name.log (stdout and stderr). Its pid is the program's own: `ip netns exec`
        and `setpriv` exec in place. It gets SIGTERM should this process die first."""
        ns = self.hosts[host].namespace
        self.log_dir.mkdir(parents=True, exist_ok=True)
        log_path = self.log_dir / f"{name}.log"
        log: IO[bytes] = open(log_path, "wb")
        # setpriv (util-linux) sets a parent-death signal, then execs: if this test process
        # dies without cleaning up (SIGKILL), its processes still get SIGTERM.
        guard = ["setpriv", "--pdeathsig", "TERM"] if shutil.which("setpriv") else []
        try:
            popen = subprocess.Popen(["ip", "netns", "exec", ns, *guard, *argv], env=env,
                                     stdout=log, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL, start_new_session=True)
        finally:
            log.close()
        process = Process(host, name, popen, log_path)
        self.processes.append(process)
        return process

    def stop(self, process: Process, grace: float | None = None) -> int:
        """SIGINT `process` by pid, SIGKILL it after `grace` s; its exit code."""
        return self._stop([process], self.grace if grace is None else grace)[0]

    def stop_all(self, grace: float | None = None) -> list[int]:
        return self._stop(self.processes, self.grace if grace is None else grace)

    @staticmethod
    def _stop(processes: Sequence[Process], grace: float) -> list[int]:
        for sig, wait in ((signal.SIGINT, grace), (signal.SIGKILL, 5.0)):
            alive = [p for p in processes if p.popen.poll() is None]
            for p in alive:
                try:
                    os.kill(p.pid, sig)
                except ProcessLookupError:
                    pass
            deadline = time.monotonic() + wait
            for p in alive:
                try:
                    p.popen.wait(timeout=max(0.0, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    pass
        return [p.popen.returncode for p in processes]

    # -- links --------------------------------------------------------------------------------

    def cut(self, host: str) -> None:
        """Take `host`'s link down (its bridge port): nothing goes in or out of it."""
        _ip("-n", self.bridge_namespace, "link", "set", self.hosts[host].port, "down")

    def restore(self, host: str) -> None:
        """Bring `host`'s link up again."""
        _ip("-n", self.bridge_namespace, "link", "set", self.hosts[host].port, "up")

    def run(self, host: str, *argv: str, timeout: float = 30) -> subprocess.CompletedProcess[str]:
        """Run a short command inside `host` and return its result (e.g. `ip addr`)."""
        return subprocess.run(["ip", "netns", "exec", self.hosts[host].namespace, *argv],
                              capture_output=True, text=True, timeout=timeout)


def network_or_skip(names: Sequence[str], log_dir: Path) -> Network:
    """A built (entered) `Network` of hosts `names`; the test is skipped, with the reason,
    where namespaces cannot be made. Close it (`close()`) when done."""
    import pytest

    net = Network(names, log_dir=log_dir)
    try:
        return net.__enter__()
    except NetnsUnavailable as exc:
        pytest.skip(str(exc))
