"""The relay in front of the SDK's server: a client offering either protocol name connects."""

from __future__ import annotations

import asyncio
import json

import foxglove
import pytest
import websockets
from foxglove.websocket import Capability

from backend.foxglove.relay import MAX_HEAD, SDK_NAME, SPEC_NAME, SubprotocolRelay, offered, rewrite_request, \
    rewrite_response

REQUEST = (b"GET / HTTP/1.1\r\nHost: x\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
           b"Sec-WebSocket-Protocol: %s\r\nSec-WebSocket-Version: 13\r\n\r\n")


def test_only_the_spec_name_is_renamed_and_the_answer_named_back():
    head, renamed = rewrite_request(REQUEST % SPEC_NAME.encode())
    assert renamed and offered(head) == [SDK_NAME]
    assert head.endswith(b"Sec-WebSocket-Version: 13\r\nSec-WebSocket-Protocol: foxglove.sdk.v1\r\n\r\n")
    for offer in (b"foxglove.sdk.v1, foxglove.websocket.v1", b"foxglove.sdk.v1", b"other"):
        assert rewrite_request(REQUEST % offer) == (REQUEST % offer, False)
    two_lines = b"GET / HTTP/1.1\r\nsec-websocket-protocol: a\r\nSec-WebSocket-Protocol: foxglove.websocket.v1\r\n\r\n"
    assert offered(two_lines) == ["a", SPEC_NAME] and offered(rewrite_request(two_lines)[0]) == [SDK_NAME]
    answer = b"HTTP/1.1 101 Switching Protocols\r\nsec-websocket-protocol: foxglove.sdk.v1\r\n\r\n"
    assert offered(rewrite_response(answer)) == [SPEC_NAME]
    refusal = b"HTTP/1.1 400 Bad Request\r\ncontent-length: 0\r\n\r\n"
    assert rewrite_response(refusal) == refusal


@pytest.fixture
def relayed():
    server = foxglove.start_server(name="relayed", port=0, capabilities=[Capability.Parameters])
    relay = SubprotocolRelay("127.0.0.1", 0)
    relay.start(server.port)
    try:
        yield relay.port, server.port
    finally:
        relay.close()
        server.stop()


async def _hello(port: int, protocols: list[str]) -> tuple[str | None, dict]:
    async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=protocols) as ws:
        return ws.subprotocol, json.loads(await asyncio.wait_for(ws.recv(), 10))


@pytest.mark.parametrize("protocols,chosen", [([SPEC_NAME], SPEC_NAME), ([SDK_NAME], SDK_NAME),
                                              ([SDK_NAME, SPEC_NAME], SDK_NAME)])
def test_a_client_offering_either_name_gets_the_servers_info(relayed, protocols, chosen):
    port, direct = relayed
    got, info = asyncio.run(_hello(port, protocols))
    assert got == chosen and info["op"] == "serverInfo" and info["name"] == "relayed"
    if protocols == [SPEC_NAME]:                    # what the SDK's server alone refuses
        with pytest.raises(websockets.exceptions.InvalidStatus):
            asyncio.run(_hello(direct, protocols))


def test_an_oversized_handshake_is_dropped_and_the_relay_keeps_serving(relayed):
    import socket

    port, _ = relayed
    with socket.create_connection(("127.0.0.1", port), 10) as s:
        s.sendall(b"GET / HTTP/1.1\r\nX: " + b"a" * (MAX_HEAD + 8192))
        s.settimeout(10)
        try:
            answer = s.recv(100)
        except ConnectionResetError:                        # closed with the rest unread
            answer = b""
        assert answer == b""                                # closed, nothing answered
    assert asyncio.run(_hello(port, [SPEC_NAME]))[0] == SPEC_NAME
