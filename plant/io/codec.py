"""The plant I/O protocol's fixed binary payloads, simple enough for a microcontroller.

========================  ================================================================
payload                   layout (little endian)
========================  ================================================================
encoders (plant out)      uint32 seq, int64 t_ns (plant clock), int32 counts travel, pitch,
                          elevation (channel order of the Q8-USB), 24 bytes
volts (plant in)          uint32 seq, float32 Vf, float32 Vb [V], 12 bytes
========================  ================================================================

Each is put with the encoding ``application/octet-stream;helilab/msg/<Name>.v1``.

Bridge rules (what the rig's side does with volts, :class:`BridgeGate`): each motor is clamped
to +-v_max, a non-finite volt is 0 V, a payload that does not decode is dropped and counted
(never fatal), a ``seq`` that is not newer is ignored, and volts older than the watchdog
(100 ms) give 0 V. After the watchdog has tripped (and at start) the bridge holds 0 V until a
0 V packet arrives: the loop always writes 0 V first, so a packet delayed in transport from
before a stall can never restart the motors.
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


def _safe_volt(v: float, v_max: float) -> float:
    return min(max(v, -v_max), v_max) if math.isfinite(v) else 0.0


def safe_volts(vf: float, vb: float, v_max: float) -> tuple[float, float]:
    """The bridge's rule for volts received: non-finite -> 0 V, then clamped to +-``v_max`` [V]."""
    return _safe_volt(vf, v_max), _safe_volt(vb, v_max)


SEQ_MOD = 1 << 32


class BridgeGate:
    """The bridge's side of the volts rules: what reaches the motors, given what arrived.

    ``receive`` is called for each decoded packet (``now`` [s], any monotonic clock),
    ``output`` each sample; both are cheap and never raise.
    """

    def __init__(self, v_max: float, watchdog_s: float = 0.1) -> None:
        self.v_max, self.watchdog_s = v_max, watchdog_s
        self.volts = (0.0, 0.0)
        self.heard = -math.inf
        self.last_seq: int | None = None
        self.tripped = True

    def receive(self, seq: int, vf: float, vb: float, now: float) -> None:
        self._watchdog(now)
        if not self.tripped and self.last_seq is not None:
            d = (seq - self.last_seq) % SEQ_MOD
            if not 0 < d < SEQ_MOD // 2:
                return                      # an old or repeated packet
        volts = safe_volts(vf, vb, self.v_max)
        if self.tripped and volts != (0.0, 0.0):
            return                          # resume only from 0 V
        self.tripped = False
        self.volts, self.heard, self.last_seq = volts, now, seq

    def _watchdog(self, now: float) -> None:
        if now - self.heard > self.watchdog_s:
            self.tripped = True
            self.volts = (0.0, 0.0)

    def output(self, now: float) -> tuple[float, float]:
        """The volts to apply now [V]."""
        self._watchdog(now)
        return self.volts
