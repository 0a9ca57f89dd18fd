"""JSON messages of the bus: encodings, decoding with a clear error, and the operator's commands.

Every payload is put with a Zenoh :class:`zenoh.Encoding` naming its versioned schema, e.g.
``application/json;helilab/msg/Status.v1``. Telemetry (CDR) is in :mod:`backend.bus.telemetry`,
the plant I/O protocol (binary) in :mod:`plant.io.codec`.
"""

from __future__ import annotations

import json
import math
from typing import Any

import zenoh

SCHEMA_VERSION = 1


class MessageError(ValueError):
    """A payload that does not decode to the message its key carries."""

    user_facing = True   # the command prints it and exits 2


def encoding(kind: str, name: str) -> zenoh.Encoding:
    """The versioned encoding of a message, e.g. ``encoding("json", "Joystick")``."""
    base = {"json": zenoh.Encoding.APPLICATION_JSON, "cdr": zenoh.Encoding.APPLICATION_CDR,
            "bin": zenoh.Encoding.APPLICATION_OCTET_STREAM}[kind]
    return base.with_schema(f"helilab/msg/{name}.v{SCHEMA_VERSION}")


def to_json(obj: dict[str, Any]) -> bytes:
    return json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()


def from_json(data: bytes, what: str) -> dict[str, Any]:
    """Decode a JSON object or raise :class:`MessageError` saying what was expected."""
    try:
        obj = json.loads(data) if data else {}
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise MessageError(f"{what}: payload is not JSON ({exc})") from None
    if not isinstance(obj, dict):
        raise MessageError(f"{what}: payload must be a JSON object")
    return obj


def _number(obj: dict, key: str, what: str, lo: float = -math.inf, hi: float = math.inf,
            default: float | None = None) -> float:
    if key not in obj:
        if default is None:
            raise MessageError(f"{what}: missing {key!r}")
        return default
    v = obj[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise MessageError(f"{what}: {key!r} must be a finite number, got {v!r}")
    if not lo <= v <= hi:
        raise MessageError(f"{what}: {key!r} = {v} is outside [{lo}, {hi}]")
    return float(v)


def parse_joystick(data: bytes) -> tuple[float, float, bool]:
    """Joystick ``{"x": .., "y": .., "held": bool}``, axes in [-1, 1] (x right +, y down +)."""
    obj = from_json(data, "joystick")
    x = _number(obj, "x", "joystick", -1.0, 1.0)
    y = _number(obj, "y", "joystick", -1.0, 1.0)
    held = obj.get("held", True)
    if not isinstance(held, bool):
        raise MessageError("joystick: 'held' must be true or false")
    return x, y, held


def parse_reference(data: bytes, names: tuple[str, ...]) -> dict[str, float]:
    """Reference entries by name, e.g. ``{"p_c": 0.1, "edot_c": 0.05}``; unknown names rejected."""
    obj = from_json(data, "reference")
    unknown = set(obj) - set(names)
    if unknown:
        raise MessageError(f"reference: unknown entries {sorted(unknown)}; known: {list(names)}")
    return {k: _number(obj, k, "reference") for k in obj}


MAX_MANOEUVRE_BYTES = 256   # {"name": "takeoff"} is 19 bytes; anything far larger is not one


def parse_manoeuvre(data: bytes, names: tuple[str, ...]) -> str:
    """A manoeuvre ``{"name": "takeoff" | "land" | "cancel"}``: exactly one entry, a known name.

    ``names`` are the known names (:data:`backend.control.manoeuvres.NAMES`). The size is
    checked before decoding, which also bounds the nesting a hostile payload could carry.
    """
    if len(data) > MAX_MANOEUVRE_BYTES:
        raise MessageError(f"manoeuvre: payload of {len(data)} bytes; at most {MAX_MANOEUVRE_BYTES}")
    obj = from_json(data, "manoeuvre")
    if set(obj) != {"name"}:
        raise MessageError(f"manoeuvre: payload must be exactly {{\"name\": ...}}, got entries {sorted(obj)}")
    name = obj["name"]
    if not isinstance(name, str) or name not in names:
        raise MessageError(f"manoeuvre: 'name' must be one of {list(names)}, got {name!r}")
    return name
