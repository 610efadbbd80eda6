"""`run --view`'s port probe, on real sockets: a port that only TIME-WAIT sockets hold (what a
viewer that just stopped leaves) is free; a port something listens on is not."""

from __future__ import annotations

import argparse
import errno
import socket
import time
from pathlib import Path

import pytest

from swarm_common.config import ConfigError
from swarmlab.spec import _view_ports

TIME_WAIT = "06"  # the state column of /proc/net/tcp


def _states(port: int) -> list[str]:
    """The TCP states of every socket whose local port is `port`."""
    states = []
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        path = Path(table)
        if not path.exists():
            continue
        for line in path.read_text().splitlines()[1:]:
            fields = line.split()
            if int(fields[1].rsplit(":", 1)[1], 16) == port:
                states.append(fields[3])
    return states


def _free_port() -> int:
    """A port nothing holds (a listener that never had a connection leaves nothing)."""
    with socket.create_server(("127.0.0.1", 0)) as s:
        return s.getsockname()[1]


def _time_wait_port(reuse: bool) -> int:
    """A port that only a TIME-WAIT socket holds: a server accepts a connection and closes
    it first (the side that closes first is the one left in TIME-WAIT), then stops.
    `reuse`: the server bound with SO_REUSEADDR, as servers (the viewer's among them) do."""
    server = socket.socket()
    if reuse:
        server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    server.bind(("127.0.0.1", 0))
    server.listen()
    port = server.getsockname()[1]
    with server, socket.create_connection(("127.0.0.1", port), timeout=10) as client:
        conn, _ = server.accept()
        conn.close()
        assert client.recv(1) == b""  # the server's FIN (blocking, 10 s at most)
    deadline = time.monotonic() + 10
    while _states(port) != [TIME_WAIT]:  # FIN-WAIT-2 until the client's FIN is in
        assert time.monotonic() < deadline, f"port {port}: states {_states(port)}"
        time.sleep(0.01)
    return port


def _probe(port: int) -> tuple[int, int] | None:
    return _view_ports(argparse.Namespace(view=True, view_ports=f"{port},{_free_port()}"))


def test_a_port_with_only_time_wait_sockets_is_free() -> None:
    port = _time_wait_port(reuse=True)
    # the TIME-WAIT socket is real and in the way of a bind without SO_REUSEADDR (the probe
    # as it was: "port N is not free" for about a minute after a viewer stopped)
    with socket.socket() as plain, pytest.raises(OSError) as busy:
        plain.bind(("127.0.0.1", port))
    assert busy.value.errno == errno.EADDRINUSE
    ports = _probe(port)
    assert ports is not None and ports[0] == port
    assert _states(port) == [TIME_WAIT]  # still there: the probe did not just come late
    with socket.create_server(("127.0.0.1", port)):  # and a server can bind it indeed
        pass


def test_the_probe_refuses_what_a_server_could_not_bind() -> None:
    # TIME-WAIT left by a server without SO_REUSEADDR stays in the way of any bind (Linux
    # wants the flag on both): the probe says so rather than letting the viewer fail later
    port = _time_wait_port(reuse=False)
    with pytest.raises(OSError):
        socket.create_server(("127.0.0.1", port)).close()
    with pytest.raises(ConfigError, match=f"port {port} is not free"):
        _probe(port)


@pytest.mark.parametrize("host", ["127.0.0.1", "0.0.0.0"])
def test_a_port_something_listens_on_is_not_free(host: str) -> None:
    with socket.create_server((host, 0)) as listening:  # SO_REUSEADDR too
        port = listening.getsockname()[1]
        with pytest.raises(ConfigError, match=f"--view-ports: port {port} is not free"):
            _probe(port)
