"""Where frames come from: a V4L2 device through PyAV, or the test source drawing the simulated rig.

Both give :class:`Frame` objects paced at the asked rate, each with the loop time it shows.
The test source shows exactly the latest telemetry tick; a device's capture time is mapped onto
the loop clock from the latest tick and its arrival (:class:`LoopClock`). Errors a person can
fix (no such device, busy, no permission, a format it does not offer) are :class:`CameraError`
with what to do; the service retries.
"""

from __future__ import annotations

import errno
import io
import logging
import threading
import time
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from PIL import Image

from backend.bus.telemetry import Telemetry
from backend.camera.render import RigPainter
from plant.params import HeliParams
from plant.signals import Y_E, Y_LAM, Y_P

log = logging.getLogger(__name__)

FORMATS = ("mjpeg", "yuyv422", None)     # V4L2 pixel formats tried, in order (None: the device's default)


class CameraError(RuntimeError):
    """A camera that cannot give frames now, and what to do about it."""

    user_facing = True


@dataclass
class Frame:
    """One picture: ``rgb`` (H x W x 3 uint8), the loop time ``t`` [s] it shows (None before the
    first telemetry), the tick ``seq`` it shows (test source) and when it was taken (monotonic s)."""

    rgb: np.ndarray
    t: float | None
    seq: int | None
    taken: float
    number: int = 0                      # frames since the service started, set by the hub
    _jpeg: dict = field(default_factory=dict, repr=False)
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    def jpeg(self, quality: int = 80) -> bytes:
        """The frame as JPEG (encoded once per quality, whoever asks first)."""
        with self._lock:
            out = self._jpeg.get(quality)
            if out is None:
                buf = io.BytesIO()
                Image.fromarray(self.rgb).save(buf, "JPEG", quality=quality)
                out = self._jpeg[quality] = buf.getvalue()
            return out


class LoopClock:
    """The loop time now, from the latest telemetry tick and when it arrived (thread-safe)."""

    def __init__(self) -> None:
        self.latest: Telemetry | None = None
        self.arrived = 0.0
        self._lock = threading.Lock()

    def tick(self, tm: Telemetry) -> None:
        with self._lock:
            if self.latest is None or tm.seq != self.latest.seq:
                self.latest, self.arrived = tm, time.monotonic()

    def now(self, mono: float | None = None) -> float | None:
        """Loop time [s] at monotonic time ``mono`` (default now); None before any tick or after 2 s without one."""
        with self._lock:
            tm, at = self.latest, self.arrived
        mono = time.monotonic() if mono is None else mono
        if tm is None or mono - at > 2.0:
            return None
        return tm.t + max(0.0, mono - at)


class Source(Protocol):
    def read(self) -> Frame: ...

    def close(self) -> None: ...


class Pacer:
    """Waits for the next frame slot at ``fps`` (a late frame starts the schedule afresh)."""

    def __init__(self, fps: float) -> None:
        self.period, self.next = 1.0 / fps, time.monotonic()

    def wait(self) -> None:
        self.next += self.period
        delay = self.next - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        else:
            self.next = time.monotonic()


class TestSource:
    """The simulated rig drawn from its latest telemetry tick, ``fps`` frames a second."""

    def __init__(self, prm: HeliParams, clock: LoopClock, size: tuple[int, int], fps: float) -> None:
        self.painter, self.clock, self.pacer = RigPainter(prm, size), clock, Pacer(fps)

    def read(self) -> Frame:
        self.pacer.wait()
        tm = self.clock.latest
        if tm is None or time.monotonic() - self.clock.arrived > 2.0:
            rgb = self.painter.frame(0.0, -self.painter.prm.e_off, 0.0, 0, 0.0, "no telemetry")
            return Frame(rgb, None, None, time.monotonic())
        rgb = self.painter.frame(tm.y[Y_P], tm.y[Y_E], tm.y[Y_LAM], tm.seq, tm.t)
        return Frame(rgb, tm.t, tm.seq, time.monotonic())

    def close(self) -> None:
        pass


class V4L2Source:
    """A V4L2 device (``/dev/videoN``) through PyAV (FFmpeg's v4l2 input), converted to RGB."""

    def __init__(self, device: str, clock: LoopClock, size: tuple[int, int], fps: float) -> None:
        import av

        self.clock, self.size = clock, size
        tried = []
        for fmt in FORMATS:
            opts = {"video_size": f"{size[0]}x{size[1]}", "framerate": f"{fps:g}"}
            if fmt:
                opts["input_format"] = fmt
            try:
                self.container = av.open(device, format="v4l2", options=opts, timeout=5.0)
                self.stream = self.container.streams.video[0]
                self.frames = self.container.decode(self.stream)
                self.format = fmt or "default"
                log.info("%s: %s at %dx%d, %g fps", device, self.format, size[0], size[1], fps)
                return
            except FileNotFoundError:
                raise CameraError(f"no camera at {device}: is it plugged in? ('v4l2-ctl --list-devices' "
                                  "lists the video devices)") from None
            except PermissionError:
                raise CameraError(f"no permission to open {device}: add this user to the 'video' group") from None
            except OSError as exc:       # av.error.* are OSErrors carrying errno
                if exc.errno == errno.EBUSY:
                    raise CameraError(f"{device} is busy: another program is using the camera") from None
                if exc.errno == errno.ENOENT:
                    raise CameraError(f"no camera at {device}: is it plugged in?") from None
                tried.append(f"{fmt or 'default'}: {exc}")
            except ValueError as exc:    # av's error for a path that is not a device
                tried.append(f"{fmt or 'default'}: {exc}")
        raise CameraError(f"{device} gave no video at {size[0]}x{size[1]} ({'; '.join(tried)[:240]})")

    def read(self) -> Frame:
        try:
            frame = next(self.frames)
        except (StopIteration, OSError) as exc:
            raise CameraError(f"the camera stopped giving frames ({exc or 'end of stream'})") from None
        taken = time.monotonic()
        if (frame.width, frame.height) != self.size:
            frame = frame.reformat(width=self.size[0], height=self.size[1])
        return Frame(frame.to_ndarray(format="rgb24"), self.clock.now(taken), None, taken)

    def close(self) -> None:
        self.container.close()


def open_source(kind: str, prm: HeliParams, clock: LoopClock, size: tuple[int, int], fps: float) -> Source:
    """``kind`` is ``"test"`` or a device path."""
    if kind == "test":
        return TestSource(prm, clock, size, fps)
    return V4L2Source(kind, clock, size, fps)
