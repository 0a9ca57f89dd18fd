"""Counting payloads dropped at a process boundary, and logging them at most once a second per key.

A subscriber that drops a payload it cannot decode says so: silently dropped input hides a
broken or hostile sender. Counts by key appear in the loop's ``health``.
"""

from __future__ import annotations

import logging
import threading
import time


class DropCounter:
    """Thread-safe counts of dropped payloads by key, each key logged at most every ``every_s``."""

    def __init__(self, logger: logging.Logger, every_s: float = 1.0) -> None:
        self.log, self.every_s = logger, every_s
        self.counts: dict[str, int] = {}
        self._last: dict[str, float] = {}
        self._lock = threading.Lock()

    def drop(self, key: str, why: object) -> None:
        self.add(key, why, 1)

    def add(self, key: str, why: object, count: int) -> None:
        """``count`` payloads dropped on ``key`` (counted elsewhere, reported here)."""
        now = time.monotonic()
        with self._lock:
            n = self.counts[key] = self.counts.get(key, 0) + count
            due = now - self._last.get(key, -1e9) >= self.every_s
            if due:
                self._last[key] = now
        if due:
            self.log.warning("dropped a payload on %s (%d so far): %s", key, n, why)

    def snapshot(self) -> dict[str, int]:
        with self._lock:
            return dict(self.counts)
