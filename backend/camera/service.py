"""``helilab camera``: one rig's camera service, in its own process.

It captures (:mod:`backend.camera.source`), hands each frame to the viewers
(:mod:`backend.camera.server`), puts every ``1/record_fps`` s a JPEG on ``camera/image``
(``foxglove.CompressedImage``, the loop time it shows as its timestamp) for the recorder and the
replay, puts ``camera/status`` at 2 Hz (frame rate, size, player URL, source, error) and holds
the ``camera/alive`` liveliness token while it runs. A source that fails (no device, busy,
unplugged) is reported in the status and retried every :data:`RETRY_S`; the service itself
keeps serving. Nothing here touches the loop: a camera that dies takes only itself down.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque

import zenoh

from backend.bus.camera import CameraStatus, encode_image, status_json
from backend.bus.keys import RigKeys
from backend.bus.messages import MessageError, encoding
from backend.bus.telemetry import unpack_batch
from backend.camera.hub import FrameHub
from backend.camera.server import CameraServer
from backend.camera.source import CameraError, LoopClock, Source, open_source
from plant.io.drops import DropCounter
from plant.params import HeliParams

log = logging.getLogger(__name__)
for _name in ("aioice", "aiortc"):          # their per-connection ICE chatter is debug detail here
    logging.getLogger(_name).setLevel(logging.WARNING)

RETRY_S = 2.0
STATUS_HZ = 2.0
FAILURE_LOG_S = 10.0      # a failing status is logged at most this often
RECORD_QUALITY = 70
IMAGE_ENCODING = zenoh.Encoding.APPLICATION_PROTOBUF.with_schema("foxglove.CompressedImage")


class FrameRate:
    """When the last frames were taken: added to by the capture thread, counted by the status
    thread, both under one lock."""

    def __init__(self, keep: int = 240) -> None:
        self._times: deque[float] = deque(maxlen=keep)
        self._lock = threading.Lock()

    def taken(self, t: float) -> None:
        """A frame was taken at ``t`` (monotonic s)."""
        with self._lock:
            self._times.append(t)

    def per_second(self, now: float) -> float:
        """Frames taken in the second before ``now`` (monotonic s)."""
        with self._lock:
            times = tuple(self._times)
        return float(sum(1 for t in times if now - t <= 1.0))


class CameraService:
    """Captures from ``source`` (``"test"`` or a device path) for rig ``rig`` and serves it."""

    def __init__(self, session: zenoh.Session, rig: str, prm: HeliParams, source: str, size: tuple[int, int],
                 fps: float, secret: bytes, host: str = "127.0.0.1", port: int = 8090, public_url: str = "",
                 record_fps: float = 10.0) -> None:
        self.session, self.keys, self.prm = session, RigKeys(rig), prm
        self.source, self.size, self.fps, self.record_fps = source, size, fps, record_fps
        self.clock = LoopClock()
        self.hub = FrameHub()
        self.server = CameraServer(self.hub, rig, secret, host, port)
        self.port = self.server.start()
        self.url = public_url.rstrip("/") or f"http://{host}:{self.port}"
        self.error = ""
        self.recorded = 0
        self.rate = FrameRate()
        self._stop = threading.Event()
        self.drops = DropCounter(log)
        self._tel = session.declare_subscriber(self.keys.telemetry_batch, self._on_telemetry)
        self._img = session.declare_publisher(self.keys.camera_image, encoding=IMAGE_ENCODING)
        self._status = session.declare_publisher(self.keys.camera_status, encoding=encoding("json", "CameraStatus"))
        self._token = session.liveliness().declare_token(self.keys.camera_alive)
        self._threads = [threading.Thread(target=self._capture, name="helilab-camera-capture", daemon=True),
                         threading.Thread(target=self._report, name="helilab-camera-status", daemon=True)]
        for th in self._threads:
            th.start()

    def _on_telemetry(self, sample: zenoh.Sample) -> None:
        try:
            self.clock.tick(unpack_batch(sample.payload.to_bytes())[-1])   # the clock keeps the latest
        except MessageError as exc:
            self.drops.drop(self.keys.telemetry_batch, exc)

    @property
    def measured_fps(self) -> float:
        return self.rate.per_second(time.monotonic())

    def status(self) -> CameraStatus:
        return CameraStatus(self.measured_fps, self.size[0], self.size[1], self.url, self.source, self.error)

    def _report(self) -> None:
        """The status at ``STATUS_HZ`` until closed: one that fails is logged (at most every
        ``FAILURE_LOG_S``) and the next goes out, so the consoles never lose the camera to it."""
        failed_at = -FAILURE_LOG_S
        while not self._stop.wait(1.0 / STATUS_HZ):
            try:
                self._status.put(status_json(self.status()))
            except Exception:             # noqa: BLE001: the status thread must outlive any one status
                now = time.monotonic()
                if now - failed_at >= FAILURE_LOG_S:
                    log.exception("a camera status failed; the next one goes out")
                    failed_at = now

    def _capture(self) -> None:
        said = ""
        while not self._stop.is_set():
            try:
                src = open_source(self.source, self.prm, self.clock, self.size, self.fps)
            except CameraError as exc:
                self.error = str(exc)
                if self.error != said:
                    log.warning("%s; retrying every %.0f s", exc, RETRY_S)
                    said = self.error
                self._stop.wait(RETRY_S)
                continue
            if said:
                log.info("camera %s is giving frames again", self.source)
            self.error = said = ""
            try:
                self._frames(src)
            except CameraError as exc:
                self.error = said = str(exc)
                log.warning("%s; retrying every %.0f s", exc, RETRY_S)
                self._stop.wait(RETRY_S)
            finally:
                src.close()

    def _frames(self, src: Source) -> None:
        next_record = 0.0
        while not self._stop.is_set():
            frame = src.read()
            self.rate.taken(frame.taken)
            self.hub.publish(frame)
            if frame.t is not None and frame.taken >= next_record:
                next_record = max(next_record + 1.0 / self.record_fps, frame.taken - 0.5 / self.record_fps)
                self._img.put(encode_image(frame.jpeg(RECORD_QUALITY), frame.t))
                self.recorded += 1

    def close(self) -> None:
        self._stop.set()
        for th in self._threads:
            th.join(3.0)
        self._token.undeclare()
        self._tel.undeclare()
        self.server.stop()
