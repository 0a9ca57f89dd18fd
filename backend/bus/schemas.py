"""Schemas of every channel a recording holds, so Foxglove and the ``mcap`` CLI read it unchanged.

Telemetry is recorded as the CDR bytes the bus carries, with its ROS 2 message definition
(``ros2msg``). JSON messages are recorded as they are, each with a JSON Schema. The binary
plant I/O messages are recorded decoded, as JSON with a schema.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any, Callable

from backend.bus.messages import to_json
from backend.bus.telemetry import TELEMETRY_MSG, TELEMETRY_SCHEMA
from backend.control.signals import REFERENCE
from plant.io.codec import unpack_encoders, unpack_volts

NUM = {"type": "number"}
INT = {"type": "integer"}
BOOL = {"type": "boolean"}
STR = {"type": "string"}


def _obj(props: dict[str, Any], required: tuple[str, ...] = (), extra: bool = True) -> dict[str, Any]:
    return {"type": "object", "properties": props, "required": list(required), "additionalProperties": extra}


JSON_SCHEMAS: dict[str, dict[str, Any]] = {
    "Status": _obj({"seq": INT, "armed": BOOL, "faults": {"type": "array", "items": STR}, "mode": STR,
                    "estimator": STR, "deadman": BOOL, "rate_hz": NUM, "last_error": STR, "stopped": BOOL},
                   ("seq", "armed", "faults", "mode", "estimator")),
    "Health": _obj({k: NUM for k in ("period_ms", "rate_hz", "lateness_p50_ms", "lateness_p99_ms",
                                     "lateness_max_ms", "cost_p50_ms", "cost_p99_ms")}
                   | {"overruns": INT, "ticks": INT, "stalls": INT, "max_stall_ms": NUM,
                      "drops": {"type": "object", "additionalProperties": INT},
                      "rejected": {"type": "object", "additionalProperties": INT}},
                   ("period_ms", "overruns", "ticks")),
    "Event": _obj({"event": STR, "seq": INT, "error": STR, "command": STR, "count": INT, "late_ms": NUM,
                   "mode": STR, "estimator": STR}, ("event",)),
    "ConfigChanged": _obj({"version": INT, "applied_seq": INT, "patch": _obj({}), "config": _obj({})},
                          ("version", "config")),
    "Joystick": _obj({"x": NUM, "y": NUM, "held": BOOL, "client": STR}, ()),
    "Reference": _obj({sig.name: {**NUM, "description": f"{sig.meaning} [{sig.unit}]"} for sig in REFERENCE}, ()),
    "Arm": _obj({}, ()),
    "Kill": _obj({}, ()),
    "Encoders": _obj({"seq": INT, "t_ns": INT, "travel": INT, "pitch": INT, "elevation": INT},
                     ("seq", "t_ns", "travel", "pitch", "elevation"), extra=False),
    "Volts": _obj({"seq": INT, "vf": NUM, "vb": NUM}, ("seq", "vf", "vb"), extra=False),
    "ReplayStatus": _obj({"t": NUM, "duration": NUM, "paused": BOOL, "speed": NUM, "file": STR},
                         ("t", "duration", "paused", "speed")),
    "RecorderStatus": _obj({"recording": BOOL, "file": STR, "messages": INT,
                            "sessions": {"type": "array", "items": STR}}, ("recording",)),
}


def _encoders_json(data: bytes) -> bytes:
    seq, t_ns, (travel, pitch, elevation) = unpack_encoders(data)
    return to_json({"seq": seq, "t_ns": t_ns, "travel": travel, "pitch": pitch, "elevation": elevation})


def _volts_json(data: bytes) -> bytes:
    seq, vf, vb = unpack_volts(data)
    return to_json({"seq": seq, "vf": vf, "vb": vb})


@dataclass(frozen=True)
class ChannelSpec:
    """How a key is recorded: schema name/encoding/data, message encoding, payload transform."""

    schema_name: str
    schema_encoding: str
    schema_data: bytes
    message_encoding: str
    transform: Callable[[bytes], bytes] | None = None


# key suffix after helilab/<rig>/ -> JSON schema name
_JSON_KEYS = {"status": "Status", "health": "Health", "event": "Event", "config/changed": "ConfigChanged",
              "cmd/joystick": "Joystick", "cmd/reference": "Reference", "cmd/arm": "Arm", "cmd/kill": "Kill",
              "replay/status": "ReplayStatus", "record/status": "RecorderStatus"}


def json_spec(name: str, transform: Callable[[bytes], bytes] | None = None) -> ChannelSpec:
    return ChannelSpec(f"helilab/msg/{name}", "jsonschema", json.dumps(JSON_SCHEMAS[name]).encode(), "json",
                       transform)


def channel_spec(suffix: str) -> ChannelSpec | None:
    """The recording spec of a key suffix (``telemetry``, ``cmd/joystick``, ...); None: not recorded."""
    if suffix == "telemetry":
        return ChannelSpec(TELEMETRY_SCHEMA, "ros2msg", TELEMETRY_MSG.encode(), "cdr")
    if suffix == "io/encoders":
        return json_spec("Encoders", _encoders_json)
    if suffix == "io/volts":
        return json_spec("Volts", _volts_json)
    if suffix in _JSON_KEYS:
        return json_spec(_JSON_KEYS[suffix])
    return None
