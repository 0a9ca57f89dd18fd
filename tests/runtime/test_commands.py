"""Commands from outside: bounded parsing, the drain that survives anything, holders and the deadman."""

import json
import math

import numpy as np
import pytest

from backend.bus.commands import MAX_COMMAND_BYTES, Command, Rejected, parse_command
from backend.bus.messages import MessageError, from_json
from backend.control.config import LabConfig
from backend.control.pipeline import Pipeline
from backend.control.safety import CommandState, SoftLimits
from backend.control.signals import R_EDOTC, R_PC
from backend.runtime.loop import REFERENCE_RANGES, RealtimeLoop
from plant.io.sim_plant import SimPlant
from plant.sim.simulator import SimConfig
from tests.runtime.test_loop import Bus, FakeClock

HUGE_INT = b"1" + b"0" * 400           # beyond the float range as an integer


@pytest.mark.parametrize("kind,payload,says", [
    ("joystick", b'{"x": ' + HUGE_INT + b', "y": 0, "held": true}', "beyond the float range"),
    ("joystick", b'{"x": 1e400, "y": 0, "held": true}', "beyond the float range"),
    ("joystick", b'{"x": NaN, "y": 0, "held": true}', "not a finite number"),
    ("joystick", b'{"x": -Infinity, "y": 0, "held": true}', "not a finite number"),
    ("joystick", b'{"x": ' + b"[" * 100_000 + b"]" * 100_000 + b', "y": 0}', "exceeds 4096"),
    ("joystick", b'{"x": [[[[[0]]]]], "y": 0, "held": true}', "deeper than 4"),
    ("joystick", b'{"x": 0.1, "y": 0}', "'held' is required"),
    ("joystick", b'{"x": 0.1, "y": 0, "held": 1}', "'held' is required"),
    ("joystick", b'{"x": 0.1, "y": 0, "held": true, "pad": "' + b"z" * 5000 + b'"}', "exceeds 4096"),
    ("joystick", b'{"x": 2, "y": 0, "held": true}', "outside"),
    ("joystick", b'\xff\xfe', "not JSON"),
    ("joystick", b'[1, 2]', "JSON object"),
    ("reference", b'{"p_c": ' + HUGE_INT + b'}', "beyond the float range"),
    ("reference", b'{"p_c": ' + b"[" * 3000 + b"]" * 3000 + b'}', "exceeds 4096"),
    ("reference", b'{"p_c": [[[[[1]]]]]}', "deeper than 4"),
    ("reference", b'{"p_c": 5.0}', "outside"),
    ("reference", b'{"warp": 9}', "unknown entries"),
    ("reference", b'{}', "no entry"),
    ("warp", b'{}', "unknown command"),
    ("manoeuvre", b'{}', 'exactly {"name"'),
    ("manoeuvre", b'{"name": "loop"}', "must be one of"),
], ids=lambda v: f"{len(v)}B" if isinstance(v, bytes) else None)
def test_bad_commands_are_rejected_with_a_reason(kind, payload, says):
    cmd = parse_command(kind, payload, REFERENCE_RANGES)
    assert isinstance(cmd, Rejected) and says in cmd.error


def test_good_commands_parse_with_their_sender():
    cmd = parse_command("joystick", b'{"x": 0.5, "y": -1, "held": false, "client": "tab-2"}', REFERENCE_RANGES, "zid:3")
    assert cmd == Command("joystick", "zid:3/tab-2", 0.5, -1.0, False)
    cmd = parse_command("reference", b'{"p_c": 0.1, "edot_c": -0.2}', REFERENCE_RANGES)
    assert isinstance(cmd, Command) and cmd.entries == {"p_c": 0.1, "edot_c": -0.2}
    assert parse_command("arm", b"", REFERENCE_RANGES) == Command("arm")


def test_the_escape_character_does_not_hide_nesting():
    deep = b'{"s": "\\\\", "x": [[[[[1]]]]]}'        # a string ending in an escaped backslash
    assert "deeper" in parse_command("reference", deep, REFERENCE_RANGES).error
    flat = json.dumps({"client": "[[[[[[" * 3, "p_c": 0.1}).encode()   # brackets inside a string
    assert isinstance(parse_command("reference", flat, REFERENCE_RANGES), Command)


def test_queries_keep_non_finite_numbers_for_the_configuration_to_name():
    obj = from_json(b'{"set": {"q": [NaN, ' + HUGE_INT + b']}}', "config")
    assert math.isnan(obj["set"]["q"][0]) and obj["set"]["q"][1] == math.inf
    with pytest.raises(MessageError, match="exceeds 65536"):
        from_json(b'{"set": ' + b"[" * 100_000 + b"]" * 100_000 + b"}", "config")
    with pytest.raises(MessageError, match="deeper than 8"):
        from_json(b'{"set": ' + b"[" * 20_000 + b"]" * 20_000 + b"}", "config")


@pytest.fixture
def loop(rig, default_design):
    d = default_design
    clk = FakeClock()
    return RealtimeLoop(SimPlant(rig, d.dt, SimConfig()), Pipeline(d), Bus(), d.dt, spin_s=0.0,
                        clock=clk.clock, sleep=clk.sleep)


def test_a_command_that_raises_is_rejected_and_the_loop_flies_on(loop):
    def explode(*a, **k):
        raise OverflowError("boom")

    loop.commands.on_reference = explode
    loop.submit("reference", b'{"p_c": 0.1}')
    loop.submit("joystick", b'{"x": 0.2, "y": 0, "held": true}')
    loop.run(duration=0.05)
    assert loop.rejected == {"reference": 1} and "OverflowError" in loop.last_error
    assert loop.commands.joystick == (0.2, 0.0)           # the next command still applied
    assert loop.seq == 25


def test_rejections_are_aggregated_into_one_event_per_command_per_100ms(loop):
    loop.run(duration=0.01)                                 # a first tick
    for k in range(500):                                    # a flood over 0.5 s of loop time
        for _ in range(10):
            loop.submit("joystick", b'{"x": 7, "y": 0, "held": true}')
        loop.submit("reference", b'{"warp": 1}')
        loop.tick(0.01 + k * 0.001)
    events = [e for e in loop.bus.events if e["event"] == "rejected"]
    by_kind = {kind: [e for e in events if e["command"] == kind] for kind in ("joystick", "reference")}
    assert 5 <= len(by_kind["joystick"]) <= 6 and 5 <= len(by_kind["reference"]) <= 6
    assert sum(e["count"] for e in by_kind["joystick"]) + loop._pending.get("joystick", (0,))[0] == 5000
    assert loop.rejected == {"joystick": 5000, "reference": 500}
    health = loop.health(1.0)
    assert health["rejected"]["joystick"] == 5000 and health["drops"]["cmd/joystick"] == 5000


def test_a_kill_is_never_lost_in_a_flood(loop):
    loop.pipe.arm()
    for _ in range(5000):
        loop.submit("joystick", b'{"x": 7}')
    loop.submit("kill", b"{}")
    loop.tick(0.0)
    assert not loop.pipe.armed and any(e["event"] == "killed" for e in loop.bus.events)


# --- holders and the deadman ------------------------------------------------------------
def _ref(cs, now, rig):
    return cs.reference(now, LabConfig(), SoftLimits.of(rig), 0.0)


def test_another_senders_heartbeat_never_zeroes_a_held_stick(rig):
    cs = CommandState(deadman_s=0.5)
    cs.on_joystick(0.0, -0.8, True, 1.0, sender="operator")
    for k in range(10):
        cs.on_joystick(0.0, 0.0, False, 1.0 + 0.02 * k, sender="spectator")
    r, dead = _ref(cs, 1.2, rig)
    assert not dead and r[R_EDOTC] > 0.2
    cs.on_joystick(0.0, 0.0, False, 1.25, sender="operator")          # the holder's own release
    r, dead = _ref(cs, 1.3, rig)
    assert not dead and r[R_EDOTC] == 0.0


def test_a_heartbeat_never_cancels_an_explicit_reference(rig):
    cs = CommandState(deadman_s=0.5)
    cs.on_reference({"p_c": 0.2}, 1.0, sender="script")
    cs.on_joystick(0.0, 0.0, False, 1.1, sender="console")
    cs.on_joystick(0.0, 0.0, False, 1.1, sender="script")           # even its own heartbeat
    assert _ref(cs, 1.2, rig)[0][R_PC] == pytest.approx(0.2)
    cs.on_joystick(-0.5, 0.0, True, 1.3, sender="console")          # a held stick: the most recent holder wins
    assert _ref(cs, 1.35, rig)[0][R_PC] < 0


def test_a_silent_holder_loses_the_stick_while_others_keep_the_deadman_quiet(rig):
    cs = CommandState(deadman_s=0.5)
    cs.on_joystick(0.0, -0.8, True, 1.0, sender="frozen")
    for k in range(40):
        cs.on_joystick(0.0, 0.0, False, 1.0 + 0.05 * k, sender="other")
    r, dead = _ref(cs, 1.25, rig)
    assert not dead and r[R_EDOTC] > 0.2                  # still held 0.25 s after its last message
    r, dead = _ref(cs, 1.35, rig)
    assert not dead and np.all(r == 0) and cs.holder is None      # 0.35 s: released
    cs.on_reference({"p_c": 0.2}, 2.0, sender="script")            # a reference lasts the deadman time
    assert _ref(cs, 2.45, rig)[0][R_PC] == pytest.approx(0.2)
    assert _ref(cs, 2.55, rig)[0][R_PC] == 0.0
    r, dead = _ref(cs, 3.5, rig)          # and nobody heard for 0.5 s: the deadman
    assert dead
