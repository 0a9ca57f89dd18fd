"""Take-off and landing through the loop: the command, its checks, status and events.

The first tests drive :class:`RealtimeLoop` tick by tick on the simulated plant (no clock, no
bus); the last one sends its commands over Zenoh to the backend's bus objects, in this process.
"""

import json

import numpy as np
import pytest

from backend.bus.messages import MessageError, parse_manoeuvre
from backend.bus.telemetry import unpack_telemetry
from backend.control.faults import F_DEADMAN
from backend.control.manoeuvres import NAMES
from backend.control.pipeline import Pipeline
from backend.runtime.loop import RealtimeLoop
from plant.io.sim_plant import SimPlant
from plant.signals import Y_E
from plant.sim.simulator import SimConfig
from tests.runtime.inproc import InprocLoop, wait_for

RIG = "default"


class Bus:
    def __init__(self) -> None:
        self.events, self.telemetry_count, self.last = [], 0, b""

    def telemetry(self, payload: bytes) -> None:
        self.telemetry_count += 1
        self.last = payload

    def status(self, obj) -> None:
        pass

    def health(self, obj) -> None:
        pass

    def event(self, obj) -> None:
        self.events.append(obj)


@pytest.fixture
def loop(rig, default_design):
    d = default_design
    lp = RealtimeLoop(SimPlant(rig, d.dt, SimConfig()), Pipeline(d), Bus(), d.dt, spin_s=0.0)
    lp.k = 0
    return lp


def ticks(lp, seconds):
    for _ in range(int(round(seconds / lp.dt))):
        lp.tick(lp.k * lp.dt)
        lp.k += 1


def send(lp, kind, payload: bytes):
    lp.submit(kind, payload)
    ticks(lp, lp.dt)


@pytest.mark.parametrize("payload,why", [
    (b"", "exactly"),                                       # {} has no name
    (b"[]", "JSON object"),
    (b'{"name": "takeoff"', "not JSON"),
    (b'{"name": "TAKEOFF"}', "one of"),
    (b'{"name": 3}', "one of"),
    (b'{"name": ["land"]}', "one of"),
    (b'{"name": "land", "rate": 0.5}', "exactly"),
    (b'{"name": "' + b"a" * 400 + b'"}', "bytes"),
    (b"[" * 100000, "bytes"),                               # nesting never reaches the decoder
    (b"\xff\xfe", "not JSON"),
])
def test_bad_manoeuvre_payloads_are_rejected_with_their_reason(loop, payload, why):
    with pytest.raises(MessageError, match=why):
        parse_manoeuvre(payload, NAMES)
    loop.pipe.arm()
    send(loop, "manoeuvre", payload)
    ev = loop.bus.events[-1]
    assert ev["event"] == "rejected" and ev["command"] == "manoeuvre" and why in ev["error"]
    assert loop.status()["manoeuvre"] == "" and loop.status()["last_error"] == ev["error"]
    ticks(loop, 0.1)
    assert loop.pipe.armed                                   # still flying on what it had


@pytest.mark.parametrize("name", ["takeoff", "land"])
def test_a_manoeuvre_needs_the_rig_armed(loop, name):
    send(loop, "manoeuvre", json.dumps({"name": name}).encode())
    ev = loop.bus.events[-1]
    assert ev["event"] == "rejected" and "armed" in ev["error"]
    assert loop.status()["manoeuvre"] == "" and not loop.pipe.armed


def test_the_deadman_is_a_fault_only_while_armed(loop):
    """Nobody heard for a second: disarmed, no telemetry bit and no status fault (a free rig on its
    table is not faulty); armed, the deadman holds hover and says so."""
    ticks(loop, 1.0)
    assert loop.deadman and not loop.pipe.armed
    assert not unpack_telemetry(loop.bus.last).flags & F_DEADMAN
    assert "deadman" not in loop.status()["faults"] and not loop.status()["deadman"]
    loop.pipe.arm()
    ticks(loop, 1.0)
    assert unpack_telemetry(loop.bus.last).flags & F_DEADMAN
    assert "deadman" in loop.status()["faults"] and loop.status()["deadman"]


def test_takeoff_through_the_loop_shows_in_status_and_telemetry_and_a_kill_cancels(loop):
    loop.pipe.arm()
    ticks(loop, 0.1)
    assert loop.status()["limits"] == ["table"]
    send(loop, "manoeuvre", b'{"name": "takeoff"}')
    assert loop.bus.events[-1] == {"event": "manoeuvre", "name": "takeoff", "state": "started",
                                   "seq": loop.seq - 1}
    ticks(loop, 2.0)
    assert loop.status()["manoeuvre"] == "takeoff" and loop.deadman     # nobody heard: climbs on
    assert loop.status()["limits"] == ["takeoff"]       # off the table, the pitch authority ramping
    assert loop.r[1] > 0.0 and loop.y[Y_E] > loop.plant.params.e_min    # edot_c > 0: lifting
    send(loop, "kill", b"{}")
    ticks(loop, 0.01)
    assert loop.status()["manoeuvre"] == ""
    assert loop.bus.events[-1]["state"] == "cancelled" and loop.bus.events[-1]["by"] == "disarmed"


def test_joystick_input_cancels_a_takeoff(loop):
    loop.pipe.arm()
    send(loop, "manoeuvre", b'{"name": "takeoff"}')
    ticks(loop, 1.0)
    send(loop, "joystick", b'{"x": 0.0, "y": 0.0, "held": false}')     # a heartbeat: no input
    assert loop.status()["manoeuvre"] == "takeoff"
    send(loop, "joystick", b'{"x": 0.0, "y": -0.5, "held": true}')
    assert loop.status()["manoeuvre"] == ""
    assert loop.bus.events[-1]["by"] == "operator"



def test_takeoff_and_land_over_the_bus(rig, pair, default_design):
    """Arm, take off (no joystick: the deadman holds), reach hover, land, disarmed at 0 V: the
    commands, status and events over Zenoh through the backend's bus objects, the loop on its
    own clock in this process."""
    lab = InprocLoop(default_design, *pair)
    try:
        k = lab.keys
        wait_for(lambda: lab.bus.telemetry_log, 20, "the first tick")
        lab.put(k.arm, {})
        wait_for(lambda: lab.latest().armed, 20, "armed")
        lab.put(k.manoeuvre, {"name": "takeoff"})
        wait_for(lambda: lab.bus.status_log[-1].get("manoeuvre") == "takeoff", 20, "takeoff in status")
        wait_for(lambda: any(e.get("state") == "done" and e.get("name") == "takeoff" for e in lab.bus.events),
                 300, "hover")
        tm = lab.latest()
        assert abs(tm.y[Y_E]) < np.radians(2.5) and tm.armed
        assert max(abs(t.y[0]) for _, t in lab.bus.telemetry_log) < 0.8 * rig.pitch_limit
        lab.put(k.manoeuvre, {"name": "land"})
        wait_for(lambda: any(e.get("state") == "done" and e.get("name") == "land" for e in lab.bus.events),
                 300, "landed")
        wait_for(lambda: not lab.latest().armed, 20, "disarmed")
        seq_off = lab.latest().seq
        wait_for(lambda: lab.latest().seq > seq_off + 50, 20, "telemetry after the disarm")
        last = [t for _, t in list(lab.bus.telemetry_log) if t.seq >= seq_off]
        assert len(last) > 50
        assert all(not t.armed and t.u[0] == 0.0 and t.u[1] == 0.0 for t in last)
        assert all(t.y[Y_E] == pytest.approx(rig.e_min, abs=np.radians(0.2)) for t in last)
        wait_for(lambda: lab.bus.status_log[-1].get("manoeuvre") == "" and not lab.bus.status_log[-1]["armed"],
                 20, "status")
        assert not lab.bus.status_log[-1]["faults"] or lab.bus.status_log[-1]["faults"] == ["deadman"]
    finally:
        lab.close()


def test_status_says_at_rest_on_the_table_and_not_once_the_arm_lifts(loop):
    ticks(loop, 0.2)
    assert loop.status()["at_rest"] is True                  # the arm starts on its table stop
    loop.pipe.arm()
    send(loop, "manoeuvre", b'{"name": "takeoff"}')
    ticks(loop, 4.0)
    assert loop.y[Y_E] > loop.plant.params.e_min + np.radians(3.0)
    assert loop.status()["at_rest"] is False
