"""The rig PC's link guard: a leased rig whose lease authority falls silent lands after the grace period.

The lease authority runs on the lab router's host and says every 0.5 s who holds each rig
(``access/lease``). When a rig PC's link is down, its loop holds hover on the deadman, but the
authority's landing order can no longer reach it. The guard runs on the rig PC, on its own
router, and stands in for the authority there: while a rig is armed under a lease and no lease
message has been heard for ``grace_s``, it orders the landing (``cmd/manoeuvre`` ``land`` with
the lease's epoch and its key, as the authority does) every second until the rig lands or the authority is
heard again. It listens as the ``observer`` and orders as the ``access`` identity.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import zenoh

from backend.bus import keys
from backend.bus.commands import lease_epoch, lease_key
from backend.bus.messages import MessageError, parse_bounded, to_json

log = logging.getLogger(__name__)
ORDER_EVERY_S = 1.0


@dataclass
class _Watch:
    heard: float = 0.0              # the last lease message
    leased: bool = False
    epoch: int | None = None
    armed: bool = False
    manoeuvre: str = ""
    ordered: float = 0.0


class LinkGuard:
    """Lands ``rigs`` whose lease authority has been silent for ``grace_s`` while they fly under a lease."""

    def __init__(self, listen: zenoh.Session, act: zenoh.Session, rigs: list[str], grace_s: float,
                 clock: Callable[[], float] = time.monotonic, lease_secret: str = "") -> None:
        self.act, self.grace_s, self.clock, self.lease_secret = act, grace_s, clock, lease_secret
        now = clock()
        self.rigs = {r: _Watch(heard=now) for r in rigs}
        self.landings = 0
        self._lock = threading.Lock()
        self._subs = []
        for rig in rigs:
            k = keys.RigKeys(rig)
            self._subs.append(listen.declare_subscriber(k.key("access/lease"),
                                                        lambda s, r=rig: self.on_lease(r, s.payload.to_bytes())))
            self._subs.append(listen.declare_subscriber(k.status, lambda s, r=rig: self.on_status(r, s.payload.to_bytes())))

    def on_lease(self, rig: str, data: bytes) -> None:
        epoch = lease_epoch(data[:65536])
        if epoch is None:
            return
        try:
            state = json.loads(data).get("state")
        except (ValueError, AttributeError):
            return
        with self._lock:
            w = self.rigs[rig]
            w.heard, w.epoch, w.leased = self.clock(), epoch, state == "leased"

    def on_status(self, rig: str, data: bytes) -> None:
        try:
            st = parse_bounded(data[:65537], "status", 65536, 4, finite=True)
        except MessageError:
            return
        with self._lock:
            w = self.rigs[rig]
            w.armed, w.manoeuvre = bool(st.get("armed")), str(st.get("manoeuvre") or "")[:16]

    def tick(self) -> list[str]:
        """Order the landings due now; returns the rigs ordered to land."""
        now = self.clock()
        due = []
        with self._lock:
            for rig, w in self.rigs.items():
                silent = now - w.heard > self.grace_s
                if silent and w.leased and w.armed and w.manoeuvre != "land" and now - w.ordered >= ORDER_EVERY_S:
                    w.ordered = now
                    due.append((rig, w.epoch))
        for rig, epoch in due:
            log.warning("rig %s: no word from the lease authority for %.0f s while flying under lease %s: "
                        "landing it", rig, self.grace_s, epoch)
            self.act.put(keys.RigKeys(rig).manoeuvre,
                         to_json({"name": "land", "epoch": epoch, "lease": lease_key(self.lease_secret, rig, epoch)}))
            self.landings += 1
        return [r for r, _ in due]

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
