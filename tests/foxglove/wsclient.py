"""A small client of the Foxglove WebSocket protocol, for tests: what Foxglove's app sends and reads."""

from __future__ import annotations

import asyncio
import json
import struct
import time
from typing import Any

import websockets

SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
OP_MESSAGE_DATA = 1       # server binary: u32 subscription id, u64 log time [ns], payload
OP_PLAYBACK_CONTROL = 3   # client binary: u8 command, f32 speed, u8 had_seek, u64 seek [ns], u32 len, request id


class FoxgloveClient:
    """Connect, collect the server's JSON messages and the data of subscribed channels."""

    def __init__(self, ws: Any) -> None:
        self.ws = ws
        self.info: dict[str, Any] = {}
        self.channels: dict[str, dict[str, Any]] = {}         # topic -> advertised channel
        self.json: list[dict[str, Any]] = []
        self.data: dict[int, list[tuple[int, bytes, float]]] = {}   # subscription -> (log ns, payload, recv s)
        self._subs: dict[int, str] = {}
        self._task = asyncio.get_running_loop().create_task(self._read())

    @classmethod
    async def connect(cls, port: int) -> "FoxgloveClient":
        ws = await websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=SUBPROTOCOLS, max_size=None)
        return cls(ws)

    async def _read(self) -> None:
        async for msg in self.ws:
            if isinstance(msg, str):
                obj = json.loads(msg)
                self.json.append(obj)
                if obj["op"] == "serverInfo":
                    self.info = obj
                elif obj["op"] == "advertise":
                    for ch in obj["channels"]:
                        self.channels[ch["topic"]] = ch
            elif msg[0] == OP_MESSAGE_DATA:
                sub, ns = struct.unpack_from("<IQ", msg, 1)
                self.data.setdefault(sub, []).append((ns, bytes(msg[13:]), time.monotonic()))

    async def until(self, cond, timeout: float, what: str) -> None:
        deadline = time.monotonic() + timeout
        while not cond():
            if time.monotonic() > deadline:
                raise TimeoutError(f"timed out waiting for {what}")
            await asyncio.sleep(0.05)

    async def send(self, obj: dict[str, Any]) -> None:
        await self.ws.send(json.dumps(obj))

    async def subscribe(self, topic: str, sub_id: int) -> None:
        await self.until(lambda: topic in self.channels, 20, f"the channel {topic}")
        await self.send({"op": "subscribe", "subscriptions": [{"id": sub_id, "channelId": self.channels[topic]["id"]}]})

    async def parameters(self, names: list[str], request: str) -> dict[str, Any]:
        """getParameters -> {name: value} of the reply with this request id."""
        await self.send({"op": "getParameters", "parameterNames": names, "id": request})
        await self.until(lambda: self._reply(request) is not None, 10, f"parameters {request}")
        return {p["name"]: p.get("value") for p in self._reply(request)["parameters"]}

    def _reply(self, request: str) -> dict[str, Any] | None:
        for obj in self.json:
            if obj["op"] == "parameterValues" and obj.get("id") == request:
                return obj
        return None

    async def set_parameters(self, params: dict[str, Any], request: str) -> None:
        await self.send({"op": "setParameters", "id": request,
                         "parameters": [{"name": k, "value": v} for k, v in params.items()]})

    def statuses(self) -> list[dict[str, Any]]:
        return [o for o in self.json if o["op"] == "status"]

    async def playback(self, pause: bool, speed: float, seek_ns: int | None, request: str) -> None:
        rid = request.encode()
        await self.ws.send(struct.pack("<BBfBQI", OP_PLAYBACK_CONTROL, int(pause), speed, seek_ns is not None,
                                       seek_ns or 0, len(rid)) + rid)

    async def close(self) -> None:
        await self.ws.close()
        self._task.cancel()
