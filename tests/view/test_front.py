"""The live view's front: how it renames the subprotocol in the opening handshake (the
relay itself, with the SDK's server behind it, is tested in tests/ros/test_view.py)."""

from __future__ import annotations

from swarmlab.view.front import LEGACY, SDK, rename_offer, rename_reply


def _request(*protocol_headers: str) -> bytes:
    lines = ["GET / HTTP/1.1", "Host: 127.0.0.1:8765", "Upgrade: websocket",
             "Connection: Upgrade", "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==",
             "Sec-WebSocket-Version: 13", *protocol_headers]
    return ("\r\n".join(lines) + "\r\n\r\n").encode()


def test_an_offer_of_the_published_name_reaches_the_sdk_under_its_own() -> None:
    head, renamed = rename_offer(_request(f"Sec-WebSocket-Protocol: x.y, {LEGACY}"))
    assert renamed
    assert head == _request(f"Sec-WebSocket-Protocol: x.y, {SDK}")
    # any spelling of the header's name, a header of its own per name
    head, renamed = rename_offer(_request("sec-websocket-protocol: x.y", f"SEC-WEBSOCKET-"
                                          f"PROTOCOL:{LEGACY}"))
    assert renamed and head.endswith(f"SEC-WEBSOCKET-PROTOCOL: {SDK}\r\n\r\n".encode())
    assert head.count(SDK.encode()) == 1 and LEGACY.encode() not in head


def test_other_offers_go_through_untouched() -> None:
    for request in (_request(f"Sec-WebSocket-Protocol: {SDK}"),
                    _request(f"Sec-WebSocket-Protocol: {LEGACY}, {SDK}"),  # SDK's choice
                    _request("Sec-WebSocket-Protocol: foxglove.websocket.v2"),
                    _request(f"X-Note: {LEGACY}"),  # not the protocol header
                    _request()):
        assert rename_offer(request) == (request, False)


def test_the_reply_names_what_the_client_asked_for() -> None:
    reply = (f"HTTP/1.1 101 Switching Protocols\r\nconnection: Upgrade\r\nupgrade: websocket"
             f"\r\nsec-websocket-protocol: {SDK}\r\nsec-websocket-accept: "
             f"s3pPLMBiTxaQ9kYGzzhZRbK+xOo=\r\n\r\n").encode()
    assert rename_reply(reply) == reply.replace(SDK.encode(), LEGACY.encode())
    refused = b"HTTP/1.1 400 Bad Request\r\ncontent-length: 0\r\n\r\n"
    assert rename_reply(refused) == refused
