"""The latest frame, handed to every viewer: a slow viewer skips frames, nothing queues.

The capture thread hands each frame to :meth:`FrameHub.publish`; async viewers (MJPEG responses,
WebRTC tracks) await :meth:`FrameHub.next_after` on the server's event loop, which returns the
newest frame after the one they sent last. There is one slot, never a queue.
"""

from __future__ import annotations

import asyncio
import threading

from backend.camera.source import Frame


class FrameHub:
    """One slot holding the newest :class:`Frame`; waiters on one asyncio loop are woken per frame."""

    def __init__(self) -> None:
        self.latest: Frame | None = None
        self.count = 0
        self._lock = threading.Lock()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._event: asyncio.Event | None = None

    def attach(self, loop: asyncio.AbstractEventLoop) -> None:
        """Wake waiters on ``loop`` (call from the loop's thread, before any viewer waits)."""
        self._loop, self._event = loop, asyncio.Event()

    def publish(self, frame: Frame) -> None:
        """Replace the slot's frame (any thread) and wake the waiters."""
        with self._lock:
            self.count += 1
            frame.number = self.count
            self.latest = frame
        loop = self._loop
        if loop is not None and not loop.is_closed():
            try:
                loop.call_soon_threadsafe(self._wake)
            except RuntimeError:          # the loop closed meanwhile
                pass

    def _wake(self) -> None:
        ev, self._event = self._event, asyncio.Event()
        if ev is not None:
            ev.set()

    async def next_after(self, number: int, timeout: float = 1.0) -> Frame | None:
        """The newest frame whose number is above ``number``, or None after ``timeout`` s without one."""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout
        while True:
            frame = self.latest
            if frame is not None and frame.number > number:
                return frame
            left = deadline - loop.time()
            if left <= 0 or self._event is None:
                return None
            try:
                await asyncio.wait_for(self._event.wait(), left)
            except asyncio.TimeoutError:
                return None
