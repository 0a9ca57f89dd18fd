"""Every Zenoh key expression helilab uses, in one place (lowercase, ``/``-separated, no leading slash).

==========================  ==========  =========================  ==================================
key                         direction   encoding                   content
==========================  ==========  =========================  ==================================
helilab/<rig>/telemetry     backend ->  application/cdr            every tick: :class:`Telemetry`
helilab/<rig>/status        backend ->  application/json           10 Hz: armed, faults, mode, ...
helilab/<rig>/health        backend ->  application/json           1 Hz: period, lateness, overruns
helilab/<rig>/event         backend ->  application/json           faults raised, arm/kill, swaps
helilab/<rig>/config/changed backend -> application/json           each applied configuration
helilab/<rig>/cmd/joystick  -> backend  application/json           x, y in [-1, 1], held; heartbeat
helilab/<rig>/cmd/reference -> backend  application/json           reference entries by name
helilab/<rig>/cmd/arm       -> backend  application/json           {} : clear latched faults, drive
helilab/<rig>/cmd/kill      -> backend  application/json           {} : 0 V, latched until arm
helilab/<rig>/config        queryable   application/json           get; payload {"set": patch}
helilab/<rig>/design        queryable   application/json           preview a patch, nothing applied
helilab/<rig>/alive         liveliness  -                          present while the loop runs
helilab/<rig>/io/encoders   plant ->    application/octet-stream   I/O protocol: counts out
helilab/<rig>/io/volts      -> plant    application/octet-stream   I/O protocol: volts in
helilab/<rig>/record/cmd    -> recorder application/json           {"start": true} / {"stop": true}
helilab/<rig>/record/status recorder -> application/json           recording, file, sessions
helilab/<rig>/replay/cmd    -> replay   application/json           {"pause"|"seek"|"speed": ..}
helilab/<rig>/replay/status replay ->   application/json           t, duration, paused, speed
==========================  ==========  =========================  ==================================
"""

from __future__ import annotations

import re

ROOT = "helilab"
_RIG_NAME = re.compile(r"^[a-z0-9][a-z0-9_\-]*$")


def check_rig(rig: str) -> str:
    """A rig name usable as one key chunk: lowercase letters, digits, ``_`` and ``-``."""
    if not _RIG_NAME.match(rig):
        raise ValueError(f"rig name {rig!r} must be lowercase letters, digits, '_' or '-'")
    return rig


def _k(rig: str, *parts: str) -> str:
    return "/".join((ROOT, check_rig(rig), *parts))


def telemetry(rig: str) -> str:
    return _k(rig, "telemetry")


def status(rig: str) -> str:
    return _k(rig, "status")


def health(rig: str) -> str:
    return _k(rig, "health")


def event(rig: str) -> str:
    return _k(rig, "event")


def config_changed(rig: str) -> str:
    return _k(rig, "config", "changed")


def joystick(rig: str) -> str:
    return _k(rig, "cmd", "joystick")


def reference(rig: str) -> str:
    return _k(rig, "cmd", "reference")


def arm(rig: str) -> str:
    return _k(rig, "cmd", "arm")


def kill(rig: str) -> str:
    return _k(rig, "cmd", "kill")


def commands(rig: str) -> str:
    """All command keys of a rig (one subscriber in the loop)."""
    return _k(rig, "cmd", "*")


def config(rig: str) -> str:
    return _k(rig, "config")


def design(rig: str) -> str:
    return _k(rig, "design")


def alive(rig: str) -> str:
    return _k(rig, "alive")


def io_encoders(rig: str) -> str:
    return _k(rig, "io", "encoders")


def io_volts(rig: str) -> str:
    return _k(rig, "io", "volts")


def record_cmd(rig: str) -> str:
    return _k(rig, "record", "cmd")


def record_status(rig: str) -> str:
    return _k(rig, "record", "status")


def replay_cmd(rig: str) -> str:
    return _k(rig, "replay", "cmd")


def replay_status(rig: str) -> str:
    return _k(rig, "replay", "status")


def suffix(key: str) -> str:
    """The part of a helilab key after ``helilab/<rig>/``."""
    rig_of(key)
    return key.split("/", 2)[2]


def all_of(rig: str) -> str:
    """Everything a rig publishes and receives (for the recorder)."""
    return _k(rig, "**")


ALIVE_ANY = f"{ROOT}/*/alive"


def rig_of(key: str) -> str:
    """The rig chunk of a helilab key."""
    parts = key.split("/")
    if len(parts) < 3 or parts[0] != ROOT:
        raise ValueError(f"not a helilab key: {key!r}")
    return parts[1]
