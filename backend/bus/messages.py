"""JSON messages of the bus: encodings, and bounded decoding with a clear error.

Every payload is put with a Zenoh :class:`zenoh.Encoding` naming its versioned schema, e.g.
``application/json;helilab/msg/Status.v1``. Telemetry (CDR) is in :mod:`backend.bus.telemetry`,
the plant I/O protocol (binary) in :mod:`plant.io.codec`, the operator's commands in
:mod:`backend.bus.commands`. Decoding checks size and nesting depth before parsing and refuses
integers beyond the float range while it parses, so a payload can cost only bounded work and
raise only :class:`MessageError`.
"""

from __future__ import annotations

import json
import math
from typing import TYPE_CHECKING, Any

from backend.errors import LabError

if TYPE_CHECKING:                # the loop process imports this module and never loads Zenoh
    import zenoh

SCHEMA_VERSION = 1
MAX_QUERY_BYTES = 65536
MAX_QUERY_DEPTH = 8
MAX_FLOAT_DIGITS = 309        # an integer with more digits is beyond the float range (1.8e308)


class MessageError(LabError, ValueError):
    """A payload that does not decode to the message its key carries (code ``malformed``)."""

    code = "malformed"


def encoding(kind: str, name: str) -> zenoh.Encoding:
    """The versioned encoding of a message, e.g. ``encoding("json", "Joystick")``."""
    import zenoh

    base = {"json": zenoh.Encoding.APPLICATION_JSON, "cdr": zenoh.Encoding.APPLICATION_CDR,
            "bin": zenoh.Encoding.APPLICATION_OCTET_STREAM}[kind]
    return base.with_schema(f"helilab/msg/{name}.v{SCHEMA_VERSION}")


def to_json(obj: dict[str, Any]) -> bytes:
    return json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()


def _depth_ok(data: bytes, max_depth: int) -> bool:
    """Whether no array or object in ``data`` nests deeper than ``max_depth`` (strings skipped)."""
    if data.count(b"[") + data.count(b"{") <= max_depth:     # the common case, at C speed
        return True
    depth, in_str, esc = 0, False, False
    for ch in data:
        if in_str:
            if esc:
                esc = False
            elif ch == 0x5C:          # backslash
                esc = True
            elif ch == 0x22:          # quote
                in_str = False
        elif ch == 0x22:
            in_str = True
        elif ch in (0x5B, 0x7B):      # [ {
            depth += 1
            if depth > max_depth:
                return False
        elif ch in (0x5D, 0x7D):
            depth -= 1
    return True


def _int(text: str) -> int | float:
    if len(text.lstrip("-")) > MAX_FLOAT_DIGITS:
        raise MessageError(f"integer with {len(text)} digits is beyond the float range")
    v = int(text)
    if not math.isfinite(float(v)):
        raise MessageError("integer beyond the float range")
    return v


def _finite_float(text: str) -> float:
    v = float(text)
    if not math.isfinite(v):
        raise MessageError(f"number {text[:24]} is beyond the float range")
    return v


def _no_constant(text: str) -> float:
    raise MessageError(f"{text} is not a finite number")


def _overflow_to_inf(text: str) -> float:
    try:
        return _int(text)
    except MessageError:
        return math.copysign(math.inf, -1.0 if text.startswith("-") else 1.0)


def parse_bounded(data: bytes, what: str, max_bytes: int, max_depth: int, finite: bool) -> dict[str, Any]:
    """A JSON object from ``data`` or :class:`MessageError` (size, depth, numbers, not JSON).

    ``finite`` refuses NaN, infinity and out-of-range numbers; otherwise they parse to float
    NaN or infinity and the receiver says which entry is not finite.
    """
    if len(data) > max_bytes:
        raise MessageError(f"{what}: payload of {len(data)} bytes exceeds {max_bytes}")
    if not data:
        return {}
    if not _depth_ok(data, max_depth):
        raise MessageError(f"{what}: payload nests deeper than {max_depth}")
    hooks = ({"parse_int": _int, "parse_float": _finite_float, "parse_constant": _no_constant} if finite
             else {"parse_int": _overflow_to_inf})
    try:
        obj = json.loads(data, **hooks)
    except MessageError as exc:
        raise MessageError(f"{what}: {exc}") from None
    except (UnicodeDecodeError, ValueError, RecursionError, OverflowError) as exc:
        raise MessageError(f"{what}: payload is not JSON ({type(exc).__name__}: {str(exc)[:80]})") from None
    if not isinstance(obj, dict):
        raise MessageError(f"{what}: payload must be a JSON object")
    return obj


def from_json(data: bytes, what: str) -> dict[str, Any]:
    """A JSON object or :class:`MessageError`: at most 64 kB, depth 8 (queries, recorder and replay
    commands); NaN and infinity parse, for the receiver to name the entry."""
    return parse_bounded(data, what, MAX_QUERY_BYTES, MAX_QUERY_DEPTH, finite=False)


MAX_MANOEUVRE_BYTES = 256   # {"name": "takeoff"} is 19 bytes; anything far larger is not one


def parse_manoeuvre(data: bytes, names: tuple[str, ...]) -> str:
    """A manoeuvre ``{"name": "takeoff" | "land" | "cancel"}``: exactly one entry, a known name.

    ``names`` are the known names (:data:`backend.control.manoeuvres.NAMES`). The size is
    checked before decoding, which also bounds the nesting a hostile payload could carry.
    """
    if len(data) > MAX_MANOEUVRE_BYTES:
        raise MessageError(f"manoeuvre: payload of {len(data)} bytes; at most {MAX_MANOEUVRE_BYTES}")
    obj = from_json(data, "manoeuvre")
    if "name" not in obj or set(obj) - {"name", "epoch", "lease", "client"}:
        raise MessageError(f"manoeuvre: payload must be exactly {{\"name\": ...}} (with an optional lease "
                           f"'epoch' and 'lease' key), got entries {sorted(obj)[:6]}")
    name = obj["name"]
    if not isinstance(name, str) or name not in names:
        raise MessageError(f"manoeuvre: 'name' must be one of {list(names)}, got {name!r}")
    return name
