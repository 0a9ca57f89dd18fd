"""The rig's commands, taken in by the service so that the loop process never sees a payload.

Each command key (``cmd/joystick``, ``cmd/reference``, ``cmd/arm``, ``cmd/manoeuvre``) queues in a
Zenoh ring of its own (:data:`QUEUE`): under a flood the oldest go, no Python runs for them, and a
flood on one key never drowns another. :meth:`CommandIntake.pump`, on the service's outbox
thread, takes at most :data:`PER_PUMP` of each key per pump and handles each: its size checked
before it is copied, parsed with bounds (:func:`~backend.bus.commands.parse_command`), its lease
key checked where leases are enforced, its sender held to :data:`RATE_HZ`, and only then written
into the loop's command ring as a record the loop unpacks (:mod:`backend.runtime.records`).
Any other ``cmd/*`` key is refused as an unknown command. A kill (``cmd/kill``, whatever its
payload) is a callback of its own that bumps the block's kill count, which the loop reads first
every tick: no flood can delay it; its payload is judged too, so a malformed one is counted. Rejections and drops are counted here and handed to the loop
aggregated, so its ``rejected`` events and its health count them.

Every writer of the ring and the block's words holds :attr:`CommandIntake.lock`: the ring has
one writer, whichever thread is writing.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any, Callable

import zenoh

from backend.bus import keys
from backend.bus.commands import COMMANDS, MAX_COMMAND_BYTES, Command, LeaseCheck, Rejected, parse_command
from backend.runtime.loop import REFERENCE_RANGES
from backend.runtime.records import COMMAND, DROPPED, REJECTED, pack_command, pack_dropped, pack_rejected
from backend.runtime.shm import Block
from plant.io.zenoh_plant import source_of

log = logging.getLogger(__name__)
QUEUE = 64                 # samples each command key queues in Zenoh between two pumps
PER_PUMP = {"joystick": 8, "reference": 8, "arm": 4, "manoeuvre": 4}   # taken at most a pump, by key
OTHER_PER_PUMP = 8         # samples of other cmd/* keys looked at a pump (unknown commands)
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
        self._queues: dict[str, Any] = {}
        self._other: Any = None
        self._pumping = threading.Lock()               # pump and close: never at once
        self.passed = 0                               # commands written into the ring
        self.pumps = 0

    def attach(self, session: Any) -> None:
        """Subscribe to the command keys and ``cmd/kill`` on ``session`` (the service's)."""
        self._queues = {kind: session.declare_subscriber(getattr(self.keys, kind), zenoh.handlers.RingChannel(QUEUE))
                        for kind in PER_PUMP}
        self._other = session.declare_subscriber(self.keys.commands, zenoh.handlers.RingChannel(QUEUE))
        self._subs = [*self._queues.values(), self._other,
                      session.declare_subscriber(self.keys.kill, lambda sample: self.kill())]

    def pump(self) -> None:
        """Handle what queued since the last pump (at most :data:`PER_PUMP` a key), then :meth:`flush`."""
        with self._pumping:
            self.pumps += 1
            for kind, queue in self._queues.items():
                for _ in range(PER_PUMP[kind]):
                    sample = queue.try_recv()
                    if sample is None:
                        break
                    self._sample(sample)
            for _ in range(OTHER_PER_PUMP if self._other is not None else 0):
                sample = self._other.try_recv()
                if sample is None:
                    break
                if str(sample.key_expr).rsplit("/", 1)[-1] not in PER_PUMP:   # unknown keys, and a
                    self._sample(sample)                 # kill's payload, judged and counted
        self.flush()

    def _sample(self, sample: Any) -> None:
        key = str(sample.key_expr)
        n = len(sample.payload)
        data = sample.payload.to_bytes() if n <= MAX_COMMAND_BYTES else None   # never copy a flood
        self.take(key.rsplit("/", 1)[-1], data, source_of(sample), keys.suffix(key), n)

    def close(self) -> None:
        with self._pumping:
            for sub in self._subs:
                sub.undeclare()
            self._subs, self._queues, self._other = [], {}, None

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
        if kind not in COMMANDS:                     # one name for all unknown keys: a sender naming
            cmd, key = Rejected("unknown", cmd.error[:200], cmd.code), "cmd/*"   # new keys grows nothing
        if isinstance(cmd, Command) and cmd.kind == "kill":
            return                                   # its own subscriber has bumped the count already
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
