"""The telemetry message, built from one field table and the signal tables it carries.

Telemetry is CDR (little endian) laid out as the ROS 2 message :data:`TELEMETRY_MSG`, so a
recording of the bus opens in ROS 2 tooling and Foxglove as it is. The message text, the struct
layout, unpacking, the flat column names of exports and the console's buffer all derive from
:data:`FIELDS`; an entry added to a signal table appears everywhere at once.
"""

from __future__ import annotations

import struct
import time
from dataclasses import dataclass
from typing import Any, Callable, Sequence

from backend.bus.messages import MessageError, encoding
from backend.control.config import ESTIMATORS
from backend.control.modes import WIRE_NAMES
from backend.control.faults import fault_bits_text
from backend.control.signals import REFERENCE
from plant.signals import INPUT, OUTPUT, STATE, SignalTable

SCHEMA_VERSION = 1
TELEMETRY_SCHEMA = "helilab/msg/Telemetry"
_CODES = {"float64": "d", "float32": "f", "uint32": "I", "uint8": "B"}
_CDR_LE = b"\x00\x01\x00\x00"


@dataclass(frozen=True)
class Field:
    """One field of the message: a scalar, or an array whose entries are a signal table's."""

    name: str
    type: str
    doc: str
    table: SignalTable | None = None
    choices: tuple[str, ...] = ()   # an index into these names (mode, estimator)

    @property
    def size(self) -> int:
        return len(self.table) if self.table is not None else 1

    def columns(self) -> tuple[str, ...]:
        """Flat column names: ``y_p``, ``xhat_edot`` ... or the field's own name."""
        if self.table is None:
            return (self.name,)
        return tuple(f"{self.name}_{n}" for n in self.table.names)

    def line(self) -> str:
        kind = f"{self.type}[{self.size}]" if self.table is not None else self.type
        doc = self.doc
        if self.table is not None:
            doc += " " + ", ".join(f"{s.name} [{s.unit}]" for s in self.table)
        if self.choices:
            doc += ": " + ", ".join(f"{i} {c}" for i, c in enumerate(self.choices))
        return f"{kind} {self.name}  # {doc}"


FIELDS: tuple[Field, ...] = (
    Field("t", "float64", "s, tick index times the period (seq * dt)"),
    Field("seq", "uint32", "tick index since start; a skipped tick is a gap"),
    Field("flags", "uint32", "fault bits: " + fault_bits_text()),
    Field("y", "float32", "measured", OUTPUT),
    Field("xhat", "float32", "estimate", STATE),
    Field("r", "float32", "reference", REFERENCE),
    Field("u", "float32", "motor volts as written", INPUT),
    Field("mode", "uint8", "controller", choices=WIRE_NAMES),
    Field("estimator", "uint8", "estimator", choices=ESTIMATORS),
    Field("armed", "uint8", "1 when the controller drives the motors"),
)
FIELD = {f.name: f for f in FIELDS}
TELEMETRY_MSG = "".join(
    [f"# {TELEMETRY_SCHEMA}, version {SCHEMA_VERSION}: one loop tick\n"] + [f.line() + "\n" for f in FIELDS])
_STRUCT = struct.Struct("<4s" + "".join(f"{f.size}{_CODES[f.type]}" for f in FIELDS))
TELEMETRY_SIZE = _STRUCT.size
# where each field's values sit in the unpacked tuple (after the 4-byte CDR header)
_SLICES: dict[str, slice] = {}
_at = 1
for _f in FIELDS:
    _SLICES[_f.name] = slice(_at, _at + _f.size)
    _at += _f.size
COLUMNS: tuple[str, ...] = tuple(c for f in FIELDS for c in f.columns())


def __getattr__(name: str) -> Any:
    """``TELEMETRY_ENCODING`` and ``BATCH_ENCODING``, made when first asked for: the loop process
    packs telemetry and never loads Zenoh."""
    if name in ("TELEMETRY_ENCODING", "BATCH_ENCODING"):
        value = globals()[name] = encoding("cdr", "Telemetry" if name == "TELEMETRY_ENCODING" else "TelemetryBatch")
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


@dataclass(frozen=True)
class Telemetry:
    """One tick as published (float32 fields as the wire carries them)."""

    t: float
    seq: int
    flags: int
    y: tuple[float, ...]
    xhat: tuple[float, ...]
    r: tuple[float, ...]
    u: tuple[float, ...]
    mode: str
    estimator: str
    armed: bool

    def to_dict(self) -> dict[str, Any]:
        return {f.name: (list(getattr(self, f.name)) if f.table is not None else getattr(self, f.name))
                for f in FIELDS}

    def row(self) -> list[float]:
        """Every column of :data:`COLUMNS` as a number (mode and estimator as their index)."""
        out: list[float] = []
        for f in FIELDS:
            v = getattr(self, f.name)
            if f.table is not None:
                out.extend(v)
            elif f.choices:
                out.append(float(f.choices.index(v)))
            else:
                out.append(float(v))
        return out


def pack_telemetry(t: float, seq: int, flags: int, y: Sequence[float], xhat: Sequence[float],
                   r: Sequence[float], u: Sequence[float], mode: str, estimator: str, armed: bool) -> bytes:
    """CDR bytes of one tick (:data:`TELEMETRY_MSG`), :data:`TELEMETRY_SIZE` bytes."""
    return _STRUCT.pack(_CDR_LE, t, seq & 0xFFFFFFFF, flags, *y, *xhat, *r, *u,
                        WIRE_NAMES.index(mode), ESTIMATORS.index(estimator), int(armed))


def telemetry_time(data: bytes) -> float | None:
    """The tick time ``t`` [s] of telemetry bytes without decoding the rest; None if too short."""
    if len(data) < 12 or data[:4] != _CDR_LE:
        return None
    return struct.unpack_from("<d", data, 4)[0]


def unpack_telemetry(data: bytes) -> Telemetry:
    """Decode one tick; :class:`MessageError` for anything that is not exactly the message."""
    if len(data) != _STRUCT.size or data[:4] != _CDR_LE:
        raise MessageError(f"telemetry must be {_STRUCT.size} bytes of little-endian CDR, got {len(data)}")
    v = _STRUCT.unpack(data)
    values: dict[str, Any] = {}
    for f in FIELDS:
        sl = _SLICES[f.name]
        if f.table is not None:
            values[f.name] = v[sl]
        elif f.choices:
            i = v[sl.start]
            if i >= len(f.choices):
                raise MessageError(f"telemetry holds an unknown {f.name} index {i}")
            values[f.name] = f.choices[i]
        else:
            values[f.name] = v[sl.start]
    values["armed"] = bool(values["armed"])
    return Telemetry(**values)


# --- batches: every tick, a few dozen messages a second ---------------------------------------
BATCH_S = 0.04           # a batch holds the ticks of at most this long (25 batches a second at 500 Hz)
MAX_BATCH = 64           # ... and at most this many


def pack_batch(messages: Sequence[bytes]) -> bytes:
    """Telemetry messages of consecutive ticks as one batch (``telemetry/batch``): their bytes
    one after another, each :data:`TELEMETRY_SIZE` long."""
    return b"".join(messages)


def unpack_batch(data: bytes) -> list[Telemetry]:
    """The ticks of a batch, oldest first; :class:`MessageError` for one that is not a batch."""
    n, rest = divmod(len(data), TELEMETRY_SIZE)
    if rest or not 0 < n <= MAX_BATCH:
        raise MessageError(f"telemetry batch: {len(data)} bytes is not 1..{MAX_BATCH} messages of "
                           f"{TELEMETRY_SIZE} bytes")
    return [unpack_telemetry(data[i * TELEMETRY_SIZE:(i + 1) * TELEMETRY_SIZE]) for i in range(n)]


def last_of_batch(data: bytes) -> bytes:
    """The last tick's message of a batch (unchecked: :func:`unpack_telemetry` checks it)."""
    return data[-TELEMETRY_SIZE:] if len(data) >= TELEMETRY_SIZE else data


class Batcher:
    """Collects telemetry messages and puts them as one batch when the oldest is :data:`BATCH_S`
    old or :data:`MAX_BATCH` have come (:meth:`due` puts one that waits when no tick comes)."""

    def __init__(self, put: Callable[[bytes], None], every_s: float = BATCH_S,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.put, self.every_s, self.clock = put, every_s, clock
        self._items: list[bytes] = []
        self._since = 0.0
        self.batches = 0

    def add(self, message: bytes) -> None:
        if len(message) != TELEMETRY_SIZE:
            return
        if not self._items:
            self._since = self.clock()
        self._items.append(message)
        if len(self._items) >= MAX_BATCH:
            self.flush()
        else:
            self.due()

    def due(self) -> None:
        if self._items and self.clock() - self._since >= self.every_s:
            self.flush()

    def flush(self) -> None:
        if self._items:
            items, self._items = self._items, []
            self.put(pack_batch(items))
            self.batches += 1
