"""One time base per recording: the log time of every message, and every header stamp, on the wall clock.

- Telemetry is logged at its tick's time on the wall clock: the loop time ``t`` plus the epoch
  time of loop time 0, taken at the first tick (and again when the loop restarts, its ticks
  going back).
- A camera frame is logged at the wall-clock time of the tick it shows (the same anchor), or at
  its arrival before the first tick; its ``foxglove.CompressedImage.timestamp``, loop time on the
  bus, is rewritten to that log time.
- Everything else is logged at its arrival.
- The derived transforms and scene carry their telemetry's log time as stamps
  (:mod:`backend.foxglove.rig`).

Publish time is the log time, except for a camera frame: there it keeps the loop time
[ns since the loop's start] the frame shows, which the replay gives the frame back. (Telemetry
carries its loop time in its payload, ``t``; a publish time equal to the log time is also what
compresses best, about 1.2 B a tick.)
"""

from __future__ import annotations

from dataclasses import dataclass

from backend.bus.camera import Image, decode_image
from backend.bus.messages import MessageError
from backend.bus.telemetry import telemetry_time


def restamp_image(data: bytes | Image, ns: int) -> bytes:
    """``foxglove.CompressedImage`` bytes (or the decoded image) with the timestamp ``ns`` [ns]
    (:class:`MessageError` if ``data`` is not a camera image or ``ns`` out of the stamp's range)."""
    from foxglove.messages import CompressedImage, Timestamp    # only where images are recorded or replayed

    if not 0 <= ns < 2**32 * 1_000_000_000:
        raise MessageError(f"camera image: stamp {ns} ns is out of range")
    img = decode_image(data) if isinstance(data, bytes) else data
    return CompressedImage(timestamp=Timestamp(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000),
                           frame_id=img.frame_id, data=img.data, format=img.format).encode()


@dataclass
class Stamper:
    """Gives each bus message of one recording its (payload, log time, publish time) [ns]."""

    anchor_ns: int = 0       # epoch ns of loop time 0
    last_tick: int = -1      # loop ns of the last tick; -1 before the first

    def __call__(self, key: str, data: bytes, now: int) -> tuple[bytes, int, int | None]:
        """``now``: the arrival time [ns since the epoch]."""
        if key.endswith("/telemetry"):
            t = telemetry_time(data)
            if t is not None:
                tick = int(t * 1e9)
                if tick < self.last_tick or self.last_tick < 0:      # first tick, or the loop restarted
                    self.anchor_ns = now - tick
                self.last_tick = tick
                return data, self.anchor_ns + tick, None
        elif key.endswith("/camera/image"):
            try:
                img = decode_image(data)
                shown = int(round(img.t * 1e9))
                log_ns = self.anchor_ns + shown if self.last_tick >= 0 else now
                return restamp_image(img, log_ns), log_ns, shown
            except MessageError:
                pass                 # recorded as it came (the channel's codec decides)
        return data, now, None
