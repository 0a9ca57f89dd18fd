"""The loop's side of its shared memory: where it takes its commands and puts what it publishes.

:class:`RingBus` is the loop's :class:`~backend.runtime.loop.LoopBus`: every message goes into
the out ring (a full ring drops and counts it, never waits). :class:`RingCommands` is the loop's
command source: each tick it reads the kill count first, then at most the tick's budget of
records from the command ring, already parsed and checked by the service
(:mod:`backend.runtime.intake`). Nothing here parses, hashes or waits.
"""

from __future__ import annotations

from typing import Any, Callable

from backend.bus.commands import Command, Rejected
from backend.bus.messages import to_json
from backend.runtime.records import (COMMAND, DROPPED, EVENT, HEALTH, REJECTED, STATUS, TELEMETRY, RecordError,
                                     unpack_command, unpack_dropped, unpack_rejected)
from backend.runtime.shm import Block
from plant.io.drops import DropCounter

KILL = Command("kill")


class RingBus:
    """What the loop publishes, into the out ring."""

    def __init__(self, block: Block) -> None:
        self.ring = block.out

    def telemetry(self, payload: bytes) -> None:
        self.ring.put(TELEMETRY, payload)

    def status(self, obj: dict[str, Any]) -> None:
        self.ring.put(STATUS, to_json(obj))

    def health(self, obj: dict[str, Any]) -> None:
        self.ring.put(HEALTH, to_json(obj))

    def event(self, obj: dict[str, Any]) -> None:
        self.ring.put(EVENT, to_json(obj))


class RingCommands:
    """The loop's command source: the kill count, then the command ring's records."""

    def __init__(self, block: Block, drops: DropCounter) -> None:
        self.block, self.drops = block, drops
        self._kills = block.kills

    def __call__(self, accept: Callable[..., None], budget: int) -> None:
        kills = self.block.kills
        if kills != self._kills:
            self._kills = kills
            accept(KILL)
        for kind, data in self.block.commands.take(budget):
            try:
                if kind == COMMAND:
                    accept(unpack_command(data))
                elif kind == REJECTED:
                    what, n, code, key, error = unpack_rejected(data)
                    accept(Rejected(what, error, code), key, n)
                elif kind == DROPPED:
                    key, n, why = unpack_dropped(data)
                    self.drops.add(key, why, n)
                else:
                    raise RecordError(f"a record of unknown kind {kind}")
            except RecordError as exc:
                self.drops.drop("shm/commands", exc)

    def snapshot(self) -> dict[str, int]:
        """What the rings lost: records the service could not write, or the loop could not."""
        b = self.block
        lost = {"shm/commands": b.commands.dropped + b.commands.corrupt, "shm/out": b.out.dropped}
        return {k: n for k, n in lost.items() if n}
