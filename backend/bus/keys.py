"""Every Zenoh key expression helilab uses, in one place (lowercase, ``/``-separated, no leading slash).

A rig's keys are one :class:`RigKeys` object, built once from the rig's name:

============================  ==========  =========================  ==================================
key                           direction   encoding                   content
============================  ==========  =========================  ==================================
helilab/<rig>/telemetry       backend ->  application/cdr            every tick: :class:`Telemetry`
helilab/<rig>/telemetry/batch backend ->  application/cdr            every tick, 25 batches a second
helilab/<rig>/status          backend ->  application/json           10 Hz: armed, faults, mode, ...
helilab/<rig>/health          backend ->  application/json           1 Hz: period, lateness, overruns
helilab/<rig>/event           backend ->  application/json           faults raised, arm/kill, swaps
helilab/<rig>/config/changed  backend ->  application/json           each applied configuration
helilab/<rig>/cmd/joystick    -> backend  application/json           x, y in [-1, 1], held; heartbeat
helilab/<rig>/cmd/reference   -> backend  application/json           reference entries by name
helilab/<rig>/cmd/arm         -> backend  application/json           {} : clear latched faults, drive
helilab/<rig>/cmd/kill        -> backend  application/json           {} : 0 V, latched until arm
helilab/<rig>/config          queryable   application/json           get: the active configuration
helilab/<rig>/config/set      queryable   application/json           {"set": patch}: apply (the lease's)
helilab/<rig>/design          queryable   application/json           preview a patch, nothing applied
helilab/<rig>/calibration     queryable   application/json           the calibration wizard's requests
helilab/<rig>/alive           liveliness  -                          present while the loop runs
helilab/<rig>/io/encoders     plant ->    application/octet-stream   I/O protocol: counts out
helilab/<rig>/io/volts        -> plant    application/octet-stream   I/O protocol: volts in
helilab/<rig>/record/cmd      -> recorder application/json           {"start": true} / {"stop": true}
helilab/<rig>/record/status   recorder -> application/json           recording, file, sessions, error
helilab/<rig>/record/files    queryable   application/json           list recordings; fetch one in chunks
helilab/<rig>/replay/cmd      -> replay   application/json           {"pause"|"seek"|"speed": ..}
helilab/<rig>/replay/status   replay ->   application/json           t, duration, paused, speed
helilab/<rig>/access/lease    access ->   application/json           the lease: state, operator, epoch
helilab/<rig>/access/event    access ->   application/json           each audit entry: user, action, ...
helilab/<rig>/camera/*        camera ->   protobuf, json, liveliness image, status, alive (bus/camera)
helilab/lab/replay/start      queryable   application/json           the replay service: start a user's replay
helilab/lab/replay/stop       queryable   application/json           stop a user's replay
helilab/lab/replay/list       queryable   application/json           the replay slots and who holds each
============================  ==========  =========================  ==================================

The keys under ``helilab/lab/`` are the lab's own, no rig's: ``lab`` is no rig name
(:func:`check_rig` refuses it). :data:`LAB_SUFFIXES` tables them.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

ROOT = "helilab"
ALIVE_ANY = f"{ROOT}/*/alive"
_RIG_NAME = re.compile(r"^[a-z0-9][a-z0-9_\-]{0,62}$")

# attribute -> key suffix after helilab/<rig>/
SUFFIXES: dict[str, str] = {
    "telemetry": "telemetry", "telemetry_batch": "telemetry/batch", "status": "status", "health": "health", "event": "event",
    "config_changed": "config/changed", "joystick": "cmd/joystick", "reference": "cmd/reference",
    "arm": "cmd/arm", "kill": "cmd/kill", "manoeuvre": "cmd/manoeuvre", "commands": "cmd/*", "config": "config",
    "config_set": "config/set", "design": "design",
    "calibration": "calibration",
    "alive": "alive", "io_encoders": "io/encoders", "io_volts": "io/volts", "record_cmd": "record/cmd",
    "record_status": "record/status", "record_files": "record/files", "replay_cmd": "replay/cmd", "replay_status": "replay/status",
    "access_lease": "access/lease", "access_event": "access/event",
    "camera_image": "camera/image", "camera_status": "camera/status", "camera_alive": "camera/alive",
    "all": "**",
}


# keys that repeat what another key carries: a recording keeps the original alone
NOT_RECORDED = frozenset({"telemetry/batch"})

REPLAY_PREFIX = "replay-"       # a replayed recording's rig name starts so: the ACL lets replays use only these
LAB = "lab"                     # the chunk of the lab's own keys (helilab/lab/...): never a rig's name
# attribute -> key suffix after helilab/lab/: the replay service's queryables (backend.replays)
LAB_SUFFIXES: dict[str, str] = {"replay_start": "replay/start", "replay_stop": "replay/stop",
                                "replay_list": "replay/list"}


def check_rig(rig: str) -> str:
    """A rig name usable as one key chunk: lowercase letters, digits, ``_`` and ``-`` (at most 63)."""
    if not isinstance(rig, str) or not _RIG_NAME.match(rig):
        raise ValueError(f"rig name {rig!r} must be 1-63 lowercase letters, digits, '_' or '-'")
    if rig == LAB:
        raise ValueError(f"rig name {LAB!r} is taken by the lab's own keys ({ROOT}/{LAB}/...)")
    return rig


def lab_key(name: str) -> str:
    """The lab's own key of :data:`LAB_SUFFIXES` ``name``: ``lab_key("replay_start") == "helilab/lab/replay/start"``."""
    return f"{ROOT}/{LAB}/{LAB_SUFFIXES[name]}"


@dataclass(frozen=True)
class RigKeys:
    """All keys of one rig; ``RigKeys("default").telemetry == "helilab/default/telemetry"``."""

    rig: str
    telemetry: str = field(init=False)
    telemetry_batch: str = field(init=False)   # the same ticks, batched: for who follows the rig
    status: str = field(init=False)
    health: str = field(init=False)
    event: str = field(init=False)
    config_changed: str = field(init=False)
    joystick: str = field(init=False)
    reference: str = field(init=False)
    arm: str = field(init=False)
    kill: str = field(init=False)
    manoeuvre: str = field(init=False)     # scripted take-off and landing
    commands: str = field(init=False)      # cmd/*: every command key (the intake refuses unknown ones)
    config: str = field(init=False)
    config_set: str = field(init=False)    # configuration writes: the lease holder's alone
    design: str = field(init=False)
    calibration: str = field(init=False)
    alive: str = field(init=False)
    io_encoders: str = field(init=False)
    io_volts: str = field(init=False)
    record_cmd: str = field(init=False)
    record_status: str = field(init=False)
    record_files: str = field(init=False)  # the recorder's files: list, fetch (backend.bus.record_files)
    replay_cmd: str = field(init=False)
    replay_status: str = field(init=False)
    access_lease: str = field(init=False)  # the lease authority's lease
    access_event: str = field(init=False)  # every audit entry the lease authority writes
    camera_image: str = field(init=False)  # the camera's frames (backend/bus/camera.py)
    camera_status: str = field(init=False)
    camera_alive: str = field(init=False)
    all: str = field(init=False)           # everything of the rig (the recorder's subscription)

    def __post_init__(self) -> None:
        check_rig(self.rig)
        for attr, sfx in SUFFIXES.items():
            object.__setattr__(self, attr, f"{ROOT}/{self.rig}/{sfx}")

    def key(self, suffix: str) -> str:
        """The rig's key with ``suffix`` (e.g. a recorded channel's suffix when replaying)."""
        return f"{ROOT}/{self.rig}/{suffix}"


def rig_of(key: str) -> str:
    """The rig chunk of a helilab key."""
    parts = key.split("/")
    if len(parts) < 3 or parts[0] != ROOT:
        raise ValueError(f"not a helilab key: {key!r}")
    return parts[1]


def suffix(key: str) -> str:
    """The part of a helilab key after ``helilab/<rig>/``."""
    rig_of(key)
    return key.split("/", 2)[2]


def rig_key(name: str) -> str:
    """A rig file's ``name`` as its key chunk on the bus: lowercased and checked."""
    return check_rig(name.lower())
