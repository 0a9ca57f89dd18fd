"""The plant I/O protocol's fixed binary payloads, simple enough for a microcontroller.

========================  ================================================================
payload                   layout (little endian)
========================  ================================================================
encoders (plant out)      uint32 seq, int64 t_ns (plant clock), int32 counts travel, pitch,
                          elevation (channel order of the Q8-USB), 24 bytes
volts (plant in)          uint32 seq, float32 Vf, float32 Vb [V], 12 bytes
========================  ================================================================

Each is put with the encoding ``application/octet-stream;helilab/msg/<Name>.v1``.

Bridge rules (what the rig's side does with volts, :func:`safe_volts`): each motor is clamped
to +-v_max, a non-finite volt is 0 V, a payload that does not decode is dropped and counted
(never fatal), and volts older than the watchdog (100 ms) give 0 V.
"""

from __future__ import annotations

import math
import struct

ENCODERS_SCHEMA = "helilab/msg/Encoders.v1"
VOLTS_SCHEMA = "helilab/msg/Volts.v1"
_ENCODERS = struct.Struct("<Iqiii")
_VOLTS = struct.Struct("<Iff")
ENCODERS_SIZE, VOLTS_SIZE = _ENCODERS.size, _VOLTS.size


class CodecError(ValueError):
    """A payload that is not the I/O protocol message its key carries."""

    user_facing = True   # the command prints it and exits 2


def pack_encoders(seq: int, t_ns: int, counts: tuple[int, int, int]) -> bytes:
    """Encoder counts [travel, pitch, elevation] out of the rig."""
    return _ENCODERS.pack(seq & 0xFFFFFFFF, t_ns, *counts)


def unpack_encoders(data: bytes) -> tuple[int, int, tuple[int, int, int]]:
    if len(data) != _ENCODERS.size:
        raise CodecError(f"encoders must be {_ENCODERS.size} bytes, got {len(data)}")
    seq, t_ns, a, b, c = _ENCODERS.unpack(data)
    return seq, t_ns, (a, b, c)


def pack_volts(seq: int, vf: float, vb: float) -> bytes:
    """Motor volts into the rig."""
    return _VOLTS.pack(seq & 0xFFFFFFFF, vf, vb)


def unpack_volts(data: bytes) -> tuple[int, float, float]:
    if len(data) != _VOLTS.size:
        raise CodecError(f"volts must be {_VOLTS.size} bytes, got {len(data)}")
    return _VOLTS.unpack(data)


def safe_volts(vf: float, vb: float, v_max: float) -> tuple[float, float]:
    """The bridge's rule for volts received: non-finite -> 0 V, then clamped to +-``v_max`` [V]."""
    return tuple(min(max(v, -v_max), v_max) if math.isfinite(v) else 0.0 for v in (vf, vb))  # type: ignore[return-value]
