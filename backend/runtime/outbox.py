"""The service's side of the loop's out ring: what the loop published, put on the bus.

A thread drains the ring every :data:`DRAIN_S` and puts each record on its key (telemetry,
status, health, event), and the telemetry once more in batches (``telemetry/batch``,
:class:`~backend.bus.telemetry.Batcher`: every tick, 25 messages a second) for who follows the
rig rather than records it; the calibrator gets every telemetry sample from here, not through
the bus. Before each drain it pumps the commands that queued into the loop's command ring
(:meth:`~backend.runtime.intake.CommandIntake.pump`): one thread, one wake-up, for both ways.
The loop never waits for it: when the service is slow the ring fills and the loop counts what
it drops.
"""

from __future__ import annotations

import logging
import threading
from typing import Any, Callable

import zenoh

from backend.bus import keys
from backend.bus.messages import encoding
from backend.bus.telemetry import BATCH_ENCODING, TELEMETRY_ENCODING, Batcher
from backend.runtime.records import EVENT, HEALTH, STATUS, TELEMETRY
from backend.runtime.shm import Block

log = logging.getLogger(__name__)
DRAIN_S = 0.005            # a telemetry sample reaches the bus at most this much later
PER_DRAIN = 4096           # records taken at most in one drain


class Outbox:
    """Drains ``block``'s out ring onto ``session`` on its own thread (:meth:`start`, :meth:`stop`)."""

    def __init__(self, block: Block, session: zenoh.Session, rig_keys: keys.RigKeys,
                 on_telemetry: Callable[[bytes], None] | None = None,
                 before: Callable[[], None] | None = None, drain_s: float = DRAIN_S) -> None:
        drop = zenoh.CongestionControl.DROP
        k = rig_keys
        self.block, self.on_telemetry, self.before, self.drain_s = block, on_telemetry, before, drain_s
        self._pubs: dict[int, Any] = {
            TELEMETRY: session.declare_publisher(k.telemetry, encoding=TELEMETRY_ENCODING,
                                                 congestion_control=drop, express=False),
            STATUS: session.declare_publisher(k.status, encoding=encoding("json", "Status")),
            HEALTH: session.declare_publisher(k.health, encoding=encoding("json", "Health")),
            EVENT: session.declare_publisher(k.event, encoding=encoding("json", "Event")),
        }
        self._batch_pub = session.declare_publisher(k.telemetry_batch, encoding=BATCH_ENCODING,
                                                    congestion_control=drop)
        self.batcher = Batcher(self._batch_pub.put)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"outbox-{k.rig}", daemon=True)
        self.failures = 0

    def start(self) -> "Outbox":
        self._thread.start()
        return self

    def stop(self) -> None:
        """Drain what is left, stop the thread, undeclare the publishers."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(5.0)
        self.drain()
        self.batcher.flush()
        for pub in (*self._pubs.values(), self._batch_pub):
            pub.undeclare()

    def drain(self) -> int:
        """Put everything waiting in the ring; how many records."""
        if self.before is not None:
            self.before()
        records = self.block.out.take(PER_DRAIN)
        for kind, data in records:
            pub = self._pubs.get(kind)
            if pub is None:
                continue
            pub.put(data)
            if kind == TELEMETRY:
                self.batcher.add(data)
                self._consume(data)
        self.batcher.due()
        return len(records)

    def _consume(self, data: bytes) -> None:
        """Hand one tick to the telemetry consumer (the calibrator): its bug costs the bus nothing."""
        if self.on_telemetry is None:
            return
        try:
            self.on_telemetry(data)
        except Exception:
            self.failures += 1
            if self.failures == 1:
                log.exception("the telemetry consumer failed (logged once; counted after)")

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                n = self.drain()
            except Exception:          # a bus that fails now and then: logged, drained again
                log.exception("the outbox failed to publish the loop's records")
                n = 0
            if n < PER_DRAIN:
                self._stop.wait(self.drain_s)
