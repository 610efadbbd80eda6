"""The live view's public WebSocket port: both names of Foxglove's protocol, one server.

Foxglove's WebSocket protocol has two subprotocol names. The published specification
(github.com/foxglove/ws-protocol, docs/spec.md) calls it `foxglove.websocket.v1`, and that is
what Lichtblick, older Foxglove Studio and scripts written against the spec offer. The
Foxglove SDK (`foxglove-sdk`, which `./swarm view` serves with) renamed it `foxglove.sdk.v1`
and accepts nothing else: the name is a constant of its Rust core
(`rust/foxglove/src/websocket/handshake.rs`: `SUBPROTOCOL`, checked in the handshake, and
any other offer gets HTTP 400), with no option in `start_server` or anywhere else to add
one (checked in foxglove-sdk 0.30.3, the pinned version, and in the SDK's newest source).
The two are, so far, the same protocol under two names (Foxglove says so, in
github.com/orgs/foxglove/discussions/1131; Lichtblick added `foxglove.sdk.v1` as an alias of
the old name on that ground, lichtblick-suite/lichtblick#819).

So the SDK listens on a loopback port of its own, and `Front` listens on the public one
and relays each connection to it byte for byte, after renaming the subprotocol in the
opening handshake only: a request that offers `foxglove.websocket.v1` but not
`foxglove.sdk.v1` reaches the SDK offering `foxglove.sdk.v1`, and the SDK's `101 Switching
Protocols` goes back naming `foxglove.websocket.v1`, what the client asked for
(`Sec-WebSocket-Accept` hangs on the client's key alone, so the handshake stays valid). A
request that offers `foxglove.sdk.v1`, or neither name, goes through untouched: the SDK
takes the one and refuses the other, as before. Past the handshake nothing is parsed or
re-framed, so every frame a client gets is the SDK's own (compression, pings, close codes
and back-pressure included: TCP carries them through).

This is a relay rather than a WebSocket proxy (a server for the client and a client of the
SDK, forwarding messages) on purpose: such a proxy would end each connection twice and have
to carry over what the SDK decides per connection (message backlog and dropping of a slow
client, close codes, frame size limits); the relay leaves it all to the SDK. It is
standard library asyncio in a thread of its own; a viewer has a handful of connections at
20 frames a second, and copying them is little work next to building the frames.

The public socket is bound with SO_REUSEADDR, as servers do: a viewer started again right
after another one on the same port finds the old connections' TIME-WAIT sockets, not a
busy port.
"""

from __future__ import annotations

import asyncio
import contextlib
import socket
import threading

__all__ = ["LEGACY", "SDK", "Front", "rename_offer", "rename_reply"]

SDK = "foxglove.sdk.v1"  # the only name the SDK accepts
LEGACY = "foxglove.websocket.v1"  # the published spec's name (Lichtblick, scripts)
_HEADER = b"sec-websocket-protocol"
_HANDSHAKE_TIMEOUT = 30.0  # s a client has to send its opening request
_CHUNK = 1 << 16


def _protocol_header(line: bytes) -> bool:
    name, colon, _ = line.partition(b":")
    return bool(colon) and name.strip().lower() == _HEADER


def _tokens(value: bytes) -> list[str]:
    return [t.strip() for t in value.decode("latin-1").split(",") if t.strip()]


def rename_offer(head: bytes) -> tuple[bytes, bool]:
    """An opening request (its head, through the blank line) as the SDK accepts it, and
    whether it was renamed: a request offering LEGACY but not SDK offers SDK instead."""
    lines = head.split(b"\r\n")
    offered = [t for line in lines[1:] if _protocol_header(line)
               for t in _tokens(line.partition(b":")[2])]
    if SDK in offered or LEGACY not in offered:
        return head, False
    out = [lines[0]]
    for line in lines[1:]:
        if _protocol_header(line):
            name, _, value = line.partition(b":")
            tokens = [SDK if t == LEGACY else t for t in _tokens(value)]
            line = name + b": " + ", ".join(tokens).encode("latin-1")
        out.append(line)
    return b"\r\n".join(out), True


def rename_reply(head: bytes) -> bytes:
    """The SDK's reply to a renamed request, naming LEGACY where it chose SDK."""
    lines = head.split(b"\r\n")
    for k, line in enumerate(lines[1:], start=1):
        if _protocol_header(line) and _tokens(line.partition(b":")[2]) == [SDK]:
            lines[k] = line.partition(b":")[0] + b": " + LEGACY.encode()
    return b"\r\n".join(lines)


class Front:
    """Listens on (host, port) and relays every connection to the SDK's server on
    127.0.0.1:`backend`, renaming the subprotocol in the handshake (see the module)."""

    def __init__(self, host: str, port: int, backend: int) -> None:
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        # create_server sets SO_REUSEADDR (POSIX); a busy port raises OSError here
        self.sock = socket.create_server((host, port), family=family, backlog=64)
        self.port: int = self.sock.getsockname()[1]
        self.backend = backend
        self.loop = asyncio.new_event_loop()
        self.connections: set[asyncio.Task[None]] = set()
        self.server: asyncio.Server | None = None
        self.serving = threading.Event()
        self.thread = threading.Thread(target=self._run, name="view-front", daemon=True)
        self.thread.start()
        # the socket listens already (connections wait in its backlog); this is only so
        # that stop() finds the loop in run_forever
        self.serving.wait(10.0)

    def _run(self) -> None:
        asyncio.set_event_loop(self.loop)
        try:
            self.server = self.loop.run_until_complete(
                asyncio.start_server(self._connection, sock=self.sock))
            self.serving.set()
            self.loop.run_forever()
        finally:
            self.serving.set()
            self.loop.close()

    def stop(self, grace: float = 1.0, timeout: float = 5.0) -> None:
        """Close the port and, after up to `grace` s for them to end (as they do once the
        SDK's server has stopped and said goodbye), every connection; end the thread."""
        if self.thread.is_alive():
            with contextlib.suppress(RuntimeError, TimeoutError):  # RuntimeError: loop closed
                asyncio.run_coroutine_threadsafe(self._shutdown(grace),
                                                 self.loop).result(timeout)
            with contextlib.suppress(RuntimeError):
                self.loop.call_soon_threadsafe(self.loop.stop)
            self.thread.join(timeout)
        self.sock.close()  # closed with the server already, unless that never started

    async def _shutdown(self, grace: float) -> None:
        if self.server is not None:
            self.server.close()
        if self.connections:
            await asyncio.wait(list(self.connections), timeout=grace)
        for task in list(self.connections):
            task.cancel()
        await asyncio.gather(*self.connections, return_exceptions=True)
        if self.server is not None:
            await self.server.wait_closed()

    async def _connection(self, reader: asyncio.StreamReader,
                          writer: asyncio.StreamWriter) -> None:
        task = asyncio.current_task()
        assert task is not None
        self.connections.add(task)
        upstream: asyncio.StreamWriter | None = None
        try:
            head = await asyncio.wait_for(reader.readuntil(b"\r\n\r\n"), _HANDSHAKE_TIMEOUT)
            head, renamed = rename_offer(head)
            sdk_reader, upstream = await asyncio.open_connection("127.0.0.1", self.backend)
            upstream.write(head)
            reply = await asyncio.wait_for(sdk_reader.readuntil(b"\r\n\r\n"),
                                           _HANDSHAKE_TIMEOUT)
            writer.write(rename_reply(reply) if renamed else reply)
            # what either side sent past its head is still in its reader: relayed next
            await asyncio.gather(_pump(reader, upstream), _pump(sdk_reader, writer))
        except (OSError, EOFError, asyncio.LimitOverrunError, TimeoutError):
            pass  # a client that left or sent no request, or the SDK gone: drop it
        except asyncio.CancelledError:
            pass  # stop(): ends quietly (asyncio would log a cancelled connection task)
        finally:
            for w in (writer, upstream):
                if w is not None:
                    w.close()
            self.connections.discard(task)


async def _pump(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
    """Copy until end of stream, then pass the end on (half-close, as TCP does)."""
    try:
        while data := await reader.read(_CHUNK):
            writer.write(data)
            await writer.drain()
        if writer.can_write_eof() and not writer.is_closing():
            writer.write_eof()
    except OSError:
        writer.close()  # the other direction sees its end too
