"""Schemas of every channel a recording holds, so Foxglove and the ``mcap`` CLI read it unchanged.

Telemetry is recorded as the CDR bytes the bus carries, with its ROS 2 message definition
(``ros2msg``). JSON messages are recorded as they are, each with a JSON Schema. The binary
plant I/O messages are recorded decoded, as JSON with a schema.

Every property of every JSON Schema has a ``type`` and every object its ``properties`` (Foxglove's
JSON Schema parser drops a channel otherwise); the configuration's schema is built from the
configuration's own dataclasses, so an entry added there is typed here at once.
"""

from __future__ import annotations

import dataclasses
import json
import typing
from dataclasses import dataclass
from typing import Any, Callable

from backend.bus.camera import image_schema
from backend.bus.messages import to_json
from backend.bus.telemetry import TELEMETRY_MSG, TELEMETRY_SCHEMA
from backend.control.config import LabConfig, Weights
from backend.control.modes import MODES
from backend.control.signals import REFERENCE
from plant.io.codec import unpack_encoders, unpack_volts
from plant.params import HeliParams

NUM = {"type": "number"}
INT = {"type": "integer"}
BOOL = {"type": "boolean"}
STR = {"type": "string"}
STRS = {"type": "array", "items": STR}
NUMS = {"type": "array", "items": NUM}
MATRIX = {"type": "array", "items": NUMS, "description": "rows"}
POLES = {"type": "array", "items": NUMS, "description": "[re, im] pairs"}


# what a write that needs the lease carries beside its own fields (backend.access.rights)
LEASED = {"epoch": {**INT, "description": "the lease the write is sent under"},
          "lease": {**STR, "description": "that lease's key, from the lease authority"}}


def _obj(props: dict[str, Any], required: tuple[str, ...] = (), extra: bool = True) -> dict[str, Any]:
    return {"type": "object", "properties": props, "required": list(required), "additionalProperties": extra}


def dataclass_schema(cls: type, required: bool = True) -> dict[str, Any]:
    """The JSON Schema of a configuration dataclass (nested ones as objects).

    ``required=False`` gives the schema of a patch: the same entries, each optional, no others.
    Weights (``Weights``: diagonal entries) are arrays of numbers; string tuples arrays of strings.
    """
    hints = typing.get_type_hints(cls)
    props: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        tp = hints[f.name]
        if dataclasses.is_dataclass(tp):
            props[f.name] = dataclass_schema(tp, required)
        elif tp is bool:
            props[f.name] = BOOL
        elif tp is int:
            props[f.name] = INT
        elif tp is float:
            props[f.name] = NUM
        elif tp is str:
            props[f.name] = STR
        elif tp is Weights or typing.get_origin(tp) is tuple:
            props[f.name] = STRS if typing.get_args(tp)[:1] == (str,) else NUMS
        else:
            raise TypeError(f"{cls.__name__}.{f.name}: no JSON Schema for {tp}")
    names = tuple(props) if required else ()
    return _obj(props, names, extra=False)


_OBSERVER = _obj({"outputs": STRS, "L": MATRIX, "poles": POLES})
GAIN_SCHEMAS = {"number": NUM, "matrix": MATRIX, "poles": POLES}   # by backend.control.modes' gain kinds
_DESIGNED = tuple(m for m in MODES if m.designed)
DESIGN = _obj({
    "rig": STR, "mode": STR, "estimator": STR, "dt": NUM, "K1": NUM, "K2": NUM, "K3": NUM,
    "params": _obj({k: NUM for k in HeliParams().derived()}),
    "rig_params": dataclass_schema(HeliParams),
    **{m.name: _obj({entry: GAIN_SCHEMAS[kind] for entry, kind in m.gains}) for m in _DESIGNED},
    "observer": _obj({"name": STR, "L": MATRIX, "poles": POLES, "full": _OBSERVER, "elev_travel": _OBSERVER,
                      "kalman": _OBSERVER, "custom": _OBSERVER}),
    "names": _obj({k: STRS for k in ("state", "outputs", "inputs", *(f"{m.name}_states" for m in MODES if m.states),
                                     "references")}),
    "closed_loop": _obj({k: POLES for k in ("poles", *sorted(m.name for m in _DESIGNED))}),   # as design_wire
})
STEP = _obj({"t": NUMS, "inputs": STRS, "outputs": STRS,
             "y": {"type": "array", "items": {"type": "array", "items": NUMS}, "description": "y[input][output][k]"}})


JSON_SCHEMAS: dict[str, dict[str, Any]] = {
    "Status": _obj({"seq": INT, "armed": BOOL, "faults": {"type": "array", "items": STR}, "mode": STR,
                    "estimator": STR, "deadman": BOOL, "rate_hz": NUM, "last_error": STR, "stopped": BOOL,
                    "at_rest": BOOL},
                   ("seq", "armed", "faults", "mode", "estimator")),
    "Health": _obj({k: NUM for k in ("period_ms", "rate_hz", "lateness_p50_ms", "lateness_p99_ms",
                                     "lateness_max_ms", "cost_p50_ms", "cost_p99_ms")}
                   | {"overruns": INT, "ticks": INT, "stalls": INT, "max_stall_ms": NUM,
                      "drops": {"type": "object", "properties": {}, "additionalProperties": INT},
                      "rejected": {"type": "object", "properties": {}, "additionalProperties": INT}},
                   ("period_ms", "overruns", "ticks")),
    "Event": _obj({"event": STR, "seq": INT, "error": STR, "command": STR, "count": INT, "late_ms": NUM,
                   "mode": STR, "estimator": STR}, ("event",)),
    "ConfigChanged": _obj({"version": INT, "applied_seq": INT, "patch": dataclass_schema(LabConfig, required=False),
                           "config": dataclass_schema(LabConfig), "design": DESIGN, "step": STEP},
                          ("version", "config")),
    "Joystick": _obj({"x": NUM, "y": NUM, "held": BOOL, "client": STR, **LEASED}, ()),
    "Reference": _obj({sig.name: {**NUM, "description": f"{sig.meaning} [{sig.unit}]"} for sig in REFERENCE}
                      | LEASED, ()),
    "Arm": _obj(LEASED, ()),
    "Kill": _obj({}, ()),
    "Manoeuvre": _obj({"name": STR, "client": STR, **LEASED}, ("name",)),
    "Lease": _obj({"rig": STR, "state": STR, "operator": STR, "group": STR, "epoch": INT, "time_left_s": NUM,
                   "queue": {"type": "array", "items": STR}, "ended_why": STR, "booked_group": STR,
                   "next_booking": NUM, "reason": STR}, ("state", "epoch")),
    "Encoders": _obj({"seq": INT, "t_ns": INT, "travel": INT, "pitch": INT, "elevation": INT},
                     ("seq", "t_ns", "travel", "pitch", "elevation"), extra=False),
    "Volts": _obj({"seq": INT, "vf": NUM, "vb": NUM}, ("seq", "vf", "vb"), extra=False),
    "ReplayStatus": _obj({"t": NUM, "duration": NUM, "paused": BOOL, "speed": NUM, "file": STR},
                         ("t", "duration", "paused", "speed")),
    "RecorderStatus": _obj({"recording": BOOL, "file": STR, "messages": INT,
                            "sessions": {"type": "array", "items": STR},
                            "error": _obj({"code": STR, "message": STR, "t": NUM}, ("code", "message"))},
                           ("recording",)),
    "AccessEvent": _obj({"user": STR, "rig": STR, "time": NUM, "action": STR,
                         "detail": {"type": "object", "properties": {}, "additionalProperties": True,
                                    "description": "what the action was about; free-form by action"}},
                        ("user", "rig", "time", "action", "detail")),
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


# key suffix after helilab/<rig>/ -> JSON schema name: the recording's channel table for JSON keys
_JSON_KEYS = {"status": "Status", "health": "Health", "event": "Event", "config/changed": "ConfigChanged",
              "cmd/joystick": "Joystick", "cmd/reference": "Reference", "cmd/arm": "Arm", "cmd/kill": "Kill",
              "cmd/manoeuvre": "Manoeuvre", "access/lease": "Lease", "access/event": "AccessEvent",
              "replay/status": "ReplayStatus", "record/status": "RecorderStatus"}


def json_spec(name: str, transform: Callable[[bytes], bytes] | None = None) -> ChannelSpec:
    return ChannelSpec(f"helilab/msg/{name}", "jsonschema", json.dumps(JSON_SCHEMAS[name]).encode(), "json",
                       transform)


def channel_spec(suffix: str) -> ChannelSpec | None:
    """The recording spec of a key suffix (``telemetry``, ``cmd/joystick``, ...); None: not recorded."""
    if suffix == "telemetry":
        return ChannelSpec(TELEMETRY_SCHEMA, "ros2msg", TELEMETRY_MSG.encode(), "cdr")
    if suffix == "camera/image":         # already foxglove.CompressedImage protobuf on the bus
        schema = image_schema()
        return ChannelSpec(schema.name, schema.encoding, bytes(schema.data), "protobuf")
    if suffix == "io/encoders":
        return json_spec("Encoders", _encoders_json)
    if suffix == "io/volts":
        return json_spec("Volts", _volts_json)
    if suffix in _JSON_KEYS:
        return json_spec(_JSON_KEYS[suffix])
    return None
