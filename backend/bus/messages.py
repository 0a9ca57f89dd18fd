"""Message codecs of the bus: CDR telemetry, JSON commands and status, binary plant I/O.

Every payload is put with a Zenoh :class:`zenoh.Encoding` naming its versioned schema, e.g.
``application/cdr;helilab/msg/Telemetry.v1``. Telemetry is CDR (little endian) laid out as the
ROS 2 message :data:`TELEMETRY_MSG`, so an MCAP recording of the bus opens in Foxglove as is.
Low-rate messages are JSON objects. The plant I/O protocol is fixed binary, simple enough for
a microcontroller running zenoh-pico:

========================  ================================================================
key                       payload (little endian)
========================  ================================================================
io/encoders (plant out)   uint32 seq, int64 t_ns (plant clock), int32 counts travel, pitch,
                          elevation (channel order of the Q8-USB), 24 bytes
io/volts (plant in)       uint32 seq, float32 Vf, float32 Vb [V], 12 bytes
========================  ================================================================
"""

from __future__ import annotations

import json
import math
import struct
from dataclasses import dataclass
from typing import Any

import zenoh

from backend.config import ESTIMATORS, MODES

SCHEMA_VERSION = 1
TELEMETRY_SCHEMA = "helilab/msg/Telemetry"
TELEMETRY_MSG = """\
# helilab/msg/Telemetry, version 1: one loop tick
float64 t          # s, loop time since start
uint32 seq         # tick number
uint32 flags       # fault bits: 1 non_finite, 2 plant_timeout, 4 deadman, 8 killed, 16 saturated
float32[3] y       # measured p, e, lam [rad]
float32[6] xhat    # estimate p, pdot, e, edot, lam, lamdot [rad, rad/s]
float32[6] r       # reference p_c, edot_c, e_c, lamdot_c [rad, rad/s], vs_ff, vd_ff [V]
float32[2] u       # motor volts Vf, Vb [V]
uint8 mode         # 0 feedforward, 1 pd, 2 lqr, 3 lqr_i
uint8 estimator    # 0 derivative, 1 full, 2 elev_travel, 3 kalman
uint8 armed        # 1 when the controller drives the motors
"""
_CDR_LE = b"\x00\x01\x00\x00"
_TELEMETRY = struct.Struct("<4sdII3f6f6f2fBBB")
_ENCODERS = struct.Struct("<Iqiii")
_VOLTS = struct.Struct("<Iff")


class MessageError(ValueError):
    """A payload that does not decode to the message its key carries."""


def encoding(kind: str, name: str) -> zenoh.Encoding:
    """The versioned encoding of a message, e.g. ``encoding("json", "Joystick")``."""
    base = {"json": zenoh.Encoding.APPLICATION_JSON, "cdr": zenoh.Encoding.APPLICATION_CDR,
            "bin": zenoh.Encoding.APPLICATION_OCTET_STREAM}[kind]
    return base.with_schema(f"helilab/msg/{name}.v{SCHEMA_VERSION}")


TELEMETRY_ENCODING = encoding("cdr", "Telemetry")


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
        return {"t": self.t, "seq": self.seq, "flags": self.flags, "y": list(self.y),
                "xhat": list(self.xhat), "r": list(self.r), "u": list(self.u),
                "mode": self.mode, "estimator": self.estimator, "armed": self.armed}


def pack_telemetry(t: float, seq: int, flags: int, y: list[float], xhat: list[float],
                   r: list[float], u: list[float], mode: str, estimator: str, armed: bool) -> bytes:
    """CDR bytes of one tick (:data:`TELEMETRY_MSG`), 91 bytes."""
    return _TELEMETRY.pack(_CDR_LE, t, seq & 0xFFFFFFFF, flags, *y, *xhat, *r, *u,
                           MODES.index(mode), ESTIMATORS.index(estimator), int(armed))


def telemetry_time(data: bytes) -> float | None:
    """The tick time ``t`` [s] of telemetry bytes without decoding the rest; None if too short."""
    if len(data) < 12 or data[:4] != _CDR_LE:
        return None
    return struct.unpack_from("<d", data, 4)[0]


def unpack_telemetry(data: bytes) -> Telemetry:
    if len(data) != _TELEMETRY.size or data[:4] != _CDR_LE:
        raise MessageError(f"telemetry must be {_TELEMETRY.size} bytes of little-endian CDR, got {len(data)}")
    v = _TELEMETRY.unpack(data)
    try:
        mode, est = MODES[v[21]], ESTIMATORS[v[22]]
    except IndexError:
        raise MessageError("telemetry holds an unknown mode or estimator") from None
    return Telemetry(v[1], v[2], v[3], v[4:7], v[7:13], v[13:19], v[19:21], mode, est, bool(v[23]))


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


def pack_encoders(seq: int, t_ns: int, counts: tuple[int, int, int]) -> bytes:
    """Plant I/O: encoder counts [travel, pitch, elevation] out of the rig."""
    return _ENCODERS.pack(seq & 0xFFFFFFFF, t_ns, *counts)


def unpack_encoders(data: bytes) -> tuple[int, int, tuple[int, int, int]]:
    if len(data) != _ENCODERS.size:
        raise MessageError(f"encoders must be {_ENCODERS.size} bytes, got {len(data)}")
    seq, t_ns, a, b, c = _ENCODERS.unpack(data)
    return seq, t_ns, (a, b, c)


def pack_volts(seq: int, vf: float, vb: float) -> bytes:
    """Plant I/O: motor volts into the rig."""
    return _VOLTS.pack(seq & 0xFFFFFFFF, vf, vb)


def unpack_volts(data: bytes) -> tuple[int, float, float]:
    if len(data) != _VOLTS.size:
        raise MessageError(f"volts must be {_VOLTS.size} bytes, got {len(data)}")
    return _VOLTS.unpack(data)
