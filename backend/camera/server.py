"""The camera's web server: the player page, WebRTC (aiortc) and MJPEG, each behind a signed link.

=================  ======  ==========================================================================
path               method  what
=================  ======  ==========================================================================
``/player``        GET     the player page: WebRTC first, MJPEG when WebRTC gives no frame in 4 s
``/offer``         POST    WebRTC signalling: ``{"sdp", "type": "offer"}`` in (at most 16 kB), answer out
``/mjpeg``         GET     ``multipart/x-mixed-replace`` JPEG stream
``/frame.jpg``     GET     the newest frame
=================  ======  ==========================================================================

Every request carries ``rig``, ``exp`` and ``sig`` (:func:`backend.bus.camera.check_signed`);
anything else is answered 403 with the reason. Viewers take the newest frame whenever they are
ready (:class:`backend.camera.hub.FrameHub`): a slow browser skips frames, nothing queues.
Viewers are bounded (:data:`MAX_VIEWERS` of each kind; more get 503).
"""

from __future__ import annotations

import asyncio
import fractions
import json
import logging
import threading
import time
from pathlib import Path

import av
from aiohttp import web
from aiortc import MediaStreamTrack, RTCConfiguration, RTCPeerConnection, RTCSessionDescription
from aiortc.mediastreams import MediaStreamError

from backend.bus.camera import check_signed
from backend.camera.hub import FrameHub
from backend.camera.source import CameraError

log = logging.getLogger(__name__)

PLAYER = (Path(__file__).with_name("player.html")).read_text()
MAX_VIEWERS = 8
MAX_BODY = 16 * 1024
MAX_SDP = 12 * 1024
BOUNDARY = "helilabframe"
MJPEG_QUALITY = 80
VIDEO_CLOCK = 90000


class HubTrack(MediaStreamTrack):
    """A WebRTC video track that sends the hub's newest frame each time the encoder asks."""

    kind = "video"

    def __init__(self, hub: FrameHub) -> None:
        super().__init__()
        self.hub, self.last, self.t0 = hub, 0, time.monotonic()

    async def recv(self) -> av.VideoFrame:
        while True:
            if self.readyState != "live":
                raise MediaStreamError
            frame = await self.hub.next_after(self.last, timeout=0.5)
            if frame is not None:
                break
        self.last = frame.number
        vf = av.VideoFrame.from_ndarray(frame.rgb, format="rgb24")
        vf.pts = int((frame.taken - self.t0) * VIDEO_CLOCK)
        vf.time_base = fractions.Fraction(1, VIDEO_CLOCK)
        return vf


class CameraServer:
    """Serves ``hub``'s frames for rig ``rig`` on ``host:port`` from its own thread and event loop."""

    def __init__(self, hub: FrameHub, rig: str, secret: bytes, host: str, port: int) -> None:
        self.hub, self.rig, self.secret, self.host, self.port = hub, rig, secret, host, port
        self.mjpeg_viewers = 0
        self.peers: set[RTCPeerConnection] = set()
        self.refused = 0
        self.sent_bytes = 0
        self._loop = asyncio.new_event_loop()
        self._runner: web.AppRunner | None = None
        self._thread = threading.Thread(target=self._loop.run_forever, name="helilab-camera-web", daemon=True)

    @property
    def viewers(self) -> int:
        return self.mjpeg_viewers + len(self.peers)

    def start(self) -> int:
        """Start serving; returns the port (the one asked, or the one the OS chose for 0)."""
        self._thread.start()
        fut = asyncio.run_coroutine_threadsafe(self._start(), self._loop)
        try:
            return fut.result(10.0)
        except OSError as exc:
            self.stop()
            raise CameraError(f"cannot serve the camera on {self.host}:{self.port} ({exc.strerror or exc}): "
                              "is another camera service running? pick another --port") from None

    async def _start(self) -> int:
        self.hub.attach(asyncio.get_running_loop())
        app = web.Application(client_max_size=MAX_BODY, middlewares=[self._signed])
        app.router.add_get("/player", self._player)
        app.router.add_post("/offer", self._offer)
        app.router.add_get("/mjpeg", self._mjpeg)
        app.router.add_get("/frame.jpg", self._frame)
        self._runner = web.AppRunner(app, access_log=None, handle_signals=False)
        await self._runner.setup()
        site = web.TCPSite(self._runner, self.host, self.port)
        await site.start()
        self.port = site._server.sockets[0].getsockname()[1]     # type: ignore[union-attr]
        return self.port

    def stop(self) -> None:
        if self._loop.is_running():
            asyncio.run_coroutine_threadsafe(self._close(), self._loop).result(5.0)
            self._loop.call_soon_threadsafe(self._loop.stop)
            self._thread.join(5.0)

    async def _close(self) -> None:
        for pc in list(self.peers):
            await pc.close()
        if self._runner is not None:
            await self._runner.cleanup()

    @web.middleware
    async def _signed(self, request: web.Request, handler) -> web.StreamResponse:
        q = request.query
        why = "wrong rig" if q.get("rig") != self.rig else check_signed(self.secret, self.rig, q.get("exp", ""),
                                                                          q.get("sig", ""))
        if why:
            self.refused += 1
            return web.Response(status=403, text=f"camera: refused ({why}); open the video from the console\n")
        resp = await handler(request)
        if not resp.prepared:               # a stream set its own headers when it started
            resp.headers["Cache-Control"] = "no-store"
            resp.headers["Referrer-Policy"] = "no-referrer"
        return resp

    async def _player(self, request: web.Request) -> web.Response:
        return web.Response(text=PLAYER, content_type="text/html")

    async def _frame(self, request: web.Request) -> web.Response:
        frame = self.hub.latest
        if frame is None:
            return web.Response(status=503, text="camera: no frame yet\n")
        data = await asyncio.get_running_loop().run_in_executor(None, frame.jpeg, MJPEG_QUALITY)
        return web.Response(body=data, content_type="image/jpeg")

    async def _offer(self, request: web.Request) -> web.Response:
        if len(self.peers) >= MAX_VIEWERS:
            return web.Response(status=503, text=f"camera: {MAX_VIEWERS} WebRTC viewers already\n")
        try:
            body = json.loads(await request.read())
            sdp, kind = body["sdp"], body["type"]
            if not isinstance(sdp, str) or len(sdp) > MAX_SDP or kind != "offer":
                raise ValueError("an offer is {\"sdp\": text of at most 12 kB, \"type\": \"offer\"}")
        except web.HTTPRequestEntityTooLarge:
            raise
        except (ValueError, KeyError, TypeError) as exc:
            return web.Response(status=400, text=f"camera: bad offer ({str(exc)[:120]})\n")
        pc = RTCPeerConnection(RTCConfiguration(iceServers=[]))
        self.peers.add(pc)

        @pc.on("connectionstatechange")
        async def on_state() -> None:
            if pc.connectionState in ("failed", "closed"):
                self.peers.discard(pc)
                await pc.close()

        try:
            pc.addTrack(HubTrack(self.hub))
            await pc.setRemoteDescription(RTCSessionDescription(sdp=sdp, type="offer"))
            await pc.setLocalDescription(await pc.createAnswer())
        except Exception as exc:          # aiortc raises many kinds on a hostile SDP
            self.peers.discard(pc)
            await pc.close()
            return web.Response(status=400, text=f"camera: offer refused ({type(exc).__name__})\n")
        asyncio.get_running_loop().call_later(15.0, self._drop_unconnected, pc)
        return web.json_response({"sdp": pc.localDescription.sdp, "type": pc.localDescription.type})

    def _drop_unconnected(self, pc: RTCPeerConnection) -> None:
        if pc in self.peers and pc.connectionState != "connected":
            self.peers.discard(pc)
            asyncio.ensure_future(pc.close())

    async def _mjpeg(self, request: web.Request) -> web.StreamResponse:
        if self.mjpeg_viewers >= MAX_VIEWERS:
            return web.Response(status=503, text=f"camera: {MAX_VIEWERS} MJPEG viewers already\n")
        resp = web.StreamResponse(headers={"Content-Type": f"multipart/x-mixed-replace; boundary={BOUNDARY}",
                                           "Cache-Control": "no-store", "Referrer-Policy": "no-referrer"})
        await resp.prepare(request)
        self.mjpeg_viewers += 1
        loop, last = asyncio.get_running_loop(), 0
        try:
            while True:
                frame = await self.hub.next_after(last, timeout=1.0)
                if frame is None:
                    continue
                last = frame.number
                data = await loop.run_in_executor(None, frame.jpeg, MJPEG_QUALITY)
                part = (f"--{BOUNDARY}\r\nContent-Type: image/jpeg\r\nContent-Length: {len(data)}\r\n\r\n"
                        ).encode() + data + b"\r\n"
                await resp.write(part)           # waits while the browser is slow: frames are skipped
                self.sent_bytes += len(part)
        except ConnectionResetError:           # the browser left (a closed tab cancels the handler instead)
            pass
        finally:
            self.mjpeg_viewers -= 1
        return resp
