"""The rig's commands, taken in by the service so that the loop process never sees a payload.

Every ``cmd/*`` sample is handled on a Zenoh thread of the service: its size checked before it
is copied, parsed with bounds (:func:`~backend.bus.commands.parse_command`), its lease key
checked where leases are enforced, its sender held to :data:`RATE_HZ`, and only then written into
the loop's command ring as a record the loop unpacks (:mod:`backend.runtime.records`). A kill
(``cmd/kill``, whatever its payload) bumps the block's kill count, which the loop reads first
every tick: no flood can delay it. Rejections and drops are counted here and handed to the
loop aggregated by :meth:`CommandIntake.flush`, so the loop's ``rejected`` events and its
health count them as before.

Every writer of the ring and the block's words holds :attr:`CommandIntake.lock`: the ring has
one writer, whichever Zenoh thread is writing.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any, Callable

from backend.bus import keys
from backend.bus.commands import MAX_COMMAND_BYTES, Command, LeaseCheck, Rejected, parse_command
from backend.runtime.loop import REFERENCE_RANGES
from backend.runtime.records import COMMAND, DROPPED, REJECTED, pack_command, pack_dropped, pack_rejected
from backend.runtime.shm import Block

log = logging.getLogger(__name__)
RATE_HZ = 1000.0           # commands a second one sender may send (a console sends about 50)
BURST = 200                # ... and in one burst
MAX_SENDERS = 512          # senders remembered for their rate; beyond, the quietest are forgotten


class Bucket:
    """A token bucket: ``rate`` a second, ``burst`` at once."""

    __slots__ = ("tokens", "at")

    def __init__(self, now: float) -> None:
        self.tokens, self.at = float(BURST), now

    def take(self, now: float) -> bool:
        self.tokens = min(float(BURST), self.tokens + (now - self.at) * RATE_HZ)
        self.at = now
        if self.tokens >= 1.0:
            self.tokens -= 1.0
            return True
        return False


class CommandIntake:
    """Parses, checks and rate-limits the rig's commands into ``block``'s command ring."""

    def __init__(self, block: Block, rig_keys: keys.RigKeys, lease: LeaseCheck | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.block, self.keys, self.lease, self.clock = block, rig_keys, lease, clock
        self.lock = threading.Lock()
        self._buckets: dict[str, Bucket] = {}
        self._rejected: dict[str, list[Any]] = {}     # kind -> [count, code, key, last error]
        self._dropped: dict[str, list[Any]] = {}      # key -> [count, why]
        self._subs: list[Any] = []
        self.passed = 0                               # commands written into the ring

    def attach(self, session: Any) -> None:
        """Subscribe to ``cmd/*`` and ``cmd/kill`` on ``session`` (the service's)."""
        from plant.io.zenoh_plant import source_of

        def on_command(sample: Any) -> None:        # a Zenoh thread
            key = str(sample.key_expr)
            n = len(sample.payload)
            data = sample.payload.to_bytes() if n <= MAX_COMMAND_BYTES else None   # never copy a flood
            self.take(key.rsplit("/", 1)[-1], data, source_of(sample), keys.suffix(key), n)

        self._subs = [session.declare_subscriber(self.keys.commands, on_command),
                      session.declare_subscriber(self.keys.kill, lambda sample: self.kill())]

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
        self._subs = []

    def heard_lease(self, data: bytes) -> None:
        """An ``access/lease`` message: the check's key for a new epoch, the epoch for the loop."""
        if self.lease is not None:
            self.lease.heard(data)
            with self.lock:
                self.block.epoch = self.lease.epoch

    def kill(self) -> None:
        with self.lock:
            self.block.kill()

    def take(self, kind: str, data: bytes | None, source: str = "", key: str = "", size: int = 0) -> None:
        """One command payload (``None``: one of ``size`` bytes, too large to read); never raises."""
        key = key or f"cmd/{kind[:40]}"
        if data is None:
            cmd: Command | Rejected = Rejected(kind[:40], f"{kind[:40]}: payload of {size} bytes exceeds "
                                               f"{MAX_COMMAND_BYTES}")
        else:
            cmd = parse_command(kind, data, REFERENCE_RANGES, source)
        if isinstance(cmd, Command) and cmd.kind == "kill":
            self.kill()                              # its own subscriber has bumped the count too
            return
        if isinstance(cmd, Command) and self.lease is not None:
            why = self.lease.refusal(cmd.epoch, cmd.lease)
            if why:
                cmd = Rejected(cmd.kind, f"{cmd.kind}: no_lease: only the holder of the rig's lease may send "
                                         f"it: {why}", "no_lease")
        with self.lock:
            if isinstance(cmd, Rejected):
                self._count(self._rejected, cmd.kind, [0, cmd.code, key, cmd.error])
            elif not self._allowed(source):
                self._count(self._dropped, key, [0, f"{source or 'a sender'} sends over {RATE_HZ:g} a second"])
            elif self.block.commands.put(COMMAND, pack_command(cmd)):
                self.passed += 1

    @staticmethod
    def _count(table: dict[str, list[Any]], name: str, fresh: list[Any]) -> None:
        entry = table.get(name)
        if entry is None:
            entry = table[name] = fresh
        else:
            entry[1:] = fresh[1:]
        entry[0] += 1

    def _allowed(self, source: str) -> bool:
        now = self.clock()
        bucket = self._buckets.get(source)
        if bucket is None:
            if len(self._buckets) >= MAX_SENDERS:    # forget the one heard longest ago
                del self._buckets[min(self._buckets, key=lambda s: self._buckets[s].at)]
            bucket = self._buckets[source] = Bucket(now)
        return bucket.take(now)

    def flush(self) -> None:
        """Hand the rejections and drops counted so far to the loop (those that fit in the ring)."""
        with self.lock:
            for kind, (n, code, key, error) in list(self._rejected.items()):
                if self.block.commands.put(REJECTED, pack_rejected(kind, n, code, key, error)):
                    del self._rejected[kind]
            for key, (n, why) in list(self._dropped.items()):
                if self.block.commands.put(DROPPED, pack_dropped(key, n, why)):
                    del self._dropped[key]
