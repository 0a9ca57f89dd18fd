"""The records the service and the loop exchange through their rings (:mod:`backend.runtime.shm`).

Commands reach the loop already parsed and checked (sizes, ranges, the lease's key): a record
is a fixed binary layout the loop only unpacks, never parses. Rejections and drops reach it
aggregated (one record for many payloads), so the loop's counts and events stay what they were
when it subscribed itself.

==============  ========  ===================================================================
ring            kind      payload
==============  ========  ===================================================================
commands        COMMAND   a :class:`~backend.bus.commands.Command` (:func:`pack_command`)
commands        REJECTED  rejections of one command kind: count, code, key, last error
commands        DROPPED   payloads dropped on one key (a sender over its rate): count, why
out             TELEMETRY the CDR telemetry message of one tick
out             STATUS,   the JSON message, as published
                HEALTH,
                EVENT
==============  ========  ===================================================================
"""

from __future__ import annotations

import struct

from backend.bus.commands import COMMANDS, Command
from backend.control.manoeuvres import NAMES as MANOEUVRES
from backend.control.signals import REFERENCE_NAMES

COMMAND, REJECTED, DROPPED = 1, 2, 3
TELEMETRY, STATUS, HEALTH, EVENT = 1, 2, 3, 4

_HEAD = struct.Struct("<BqddBBB")      # command, epoch (-1: none), x, y, held, manoeuvre (255: none), entries
_ENTRY = struct.Struct("<Bd")          # reference entry: its index in REFERENCE_NAMES, its value
_COUNT = struct.Struct("<Q")
_NONE = 255


class RecordError(ValueError):
    """A record that does not unpack (a bug or a damaged block: counted, never applied)."""


def _strings(*parts: str) -> bytes:
    out = bytearray()
    for s in parts:
        b = s.encode()[:4000]
        out += struct.pack("<H", len(b)) + b
    return bytes(out)


def _unstrings(data: bytes, n: int) -> list[str]:
    out, at = [], 0
    for _ in range(n):
        (k,) = struct.unpack_from("<H", data, at)
        out.append(data[at + 2:at + 2 + k].decode(errors="replace"))
        at += 2 + k
    return out


def pack_command(cmd: Command) -> bytes:
    """A parsed command as its record (its lease key stays with the service, which checked it)."""
    entries = [(REFERENCE_NAMES.index(k), v) for k, v in cmd.entries.items()]
    name = MANOEUVRES.index(cmd.name) if cmd.name else _NONE
    head = _HEAD.pack(COMMANDS.index(cmd.kind), -1 if cmd.epoch is None else cmd.epoch, cmd.x, cmd.y,
                      cmd.held, name, len(entries))
    return head + b"".join(_ENTRY.pack(i, v) for i, v in entries) + cmd.sender.encode()


def unpack_command(data: bytes) -> Command:
    """The command of a record (:class:`RecordError` if it is not one)."""
    try:
        kind, epoch, x, y, held, name, n = _HEAD.unpack_from(data)
        at = _HEAD.size
        entries = {}
        for _ in range(n):
            i, v = _ENTRY.unpack_from(data, at)
            entries[REFERENCE_NAMES[i]] = v
            at += _ENTRY.size
        return Command(COMMANDS[kind], data[at:].decode(errors="replace"), x, y, bool(held), entries,
                       MANOEUVRES[name] if name != _NONE else "", None if epoch < 0 else epoch)
    except (struct.error, IndexError) as exc:
        raise RecordError(f"a command record that does not unpack: {exc}") from None


def pack_rejected(kind: str, count: int, code: str, key: str, error: str) -> bytes:
    return _COUNT.pack(count) + _strings(kind, code, key, error)


def unpack_rejected(data: bytes) -> tuple[str, int, str, str, str]:
    """(kind, count, code, key, error)."""
    try:
        (count,) = _COUNT.unpack_from(data)
        kind, code, key, error = _unstrings(data[_COUNT.size:], 4)
    except struct.error as exc:
        raise RecordError(f"a rejection record that does not unpack: {exc}") from None
    return kind, count, code, key, error


def pack_dropped(key: str, count: int, why: str) -> bytes:
    return _COUNT.pack(count) + _strings(key, why)


def unpack_dropped(data: bytes) -> tuple[str, int, str]:
    """(key, count, why)."""
    try:
        (count,) = _COUNT.unpack_from(data)
        key, why = _unstrings(data[_COUNT.size:], 2)
    except struct.error as exc:
        raise RecordError(f"a drop record that does not unpack: {exc}") from None
    return key, count, why
