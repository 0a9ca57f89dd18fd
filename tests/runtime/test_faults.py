"""Fault injection: each case of the hardening issue, replayed against the loop in this process.

The loop flies on its own fake clock (:mod:`tests.runtime.inproc`) with the backend's Zenoh bus
objects on an in-process Zenoh pair, so the command path (Zenoh's queue, the size check, the
parser, the drain) is the backend's. Every case asserts that the loop is alive, that the volts
stayed finite and within the rig's limits, and the documented error or fault; where a
configuration was tried, that the design did not change. What needs the processes themselves
(a plant process killed, SIGTERM, the bridge's process, a stopped loop process on the HIL
board) is in test_backend_bus.py and test_hil_backend.py.
"""

from __future__ import annotations

import json
import threading
import time
from types import SimpleNamespace

import pytest

from backend.bus import keys
from backend.control.faults import F_KILLED, F_PLANT_FAULT, F_STALLED
from backend.runtime.intake import PER_PUMP
from backend.runtime.loop import COMMANDS_PER_TICK
from plant.encoders import angles_to_counts
from plant.io import zenoh_plant
from plant.io.codec import BridgeGate, pack_encoders, unpack_volts
from plant.io.zenoh_plant import ZenohPlant
from plant.sim.simulator import SimConfig, Simulator
from tests.runtime.inproc import InprocLoop, finite_within, ticking, wait_for

HUGE_INT = b"1" + b"0" * 400
V_MAX = 5.0




def alive_and_safe(lab: InprocLoop, since: float = 0.0) -> None:
    """The loop runs, telemetry still ticks, and every volt since loop time ``since`` was finite and within v_max."""
    ticking(lab)
    finite_within(lab, since, V_MAX)


def fly(lab: InprocLoop) -> None:
    """Arm and climb until volts flow."""
    lab.put(lab.keys.arm, {})
    wait_for(lambda: lab.latest().armed, 20, "armed")
    lab.hold(lab.keys.reference, {"edot_c": 0.2}, 0.4)
    assert lab.latest().armed and any(v != (0.0, 0.0) for _, v, _ in lab.writes[-20:])


def config_now(lab: InprocLoop) -> dict:
    ok, now = lab.query(lab.keys.config)
    assert ok
    return now


@pytest.mark.parametrize("kind,payload,says", [
    ("joystick", b'{"x": ' + HUGE_INT + b', "y": 0, "held": true}', "float range"),
    ("joystick", b'{"x": ' + b"[" * 100_000 + b"]" * 100_000 + b', "y": 0, "held": true}', "exceeds"),
    ("reference", b'{"p_c": ' + HUGE_INT + b'}', "float range"),
    ("reference", b'{"p_c": ' + b"[" * 100_000 + b"]" * 100_000 + b'}', "exceeds"),
    ("joystick", b'{"x": 0.1, "y": 0, "held": true, "pad": [' + b"0," * 1_000_000 + b'0]}', "exceeds"),
    ("joystick", b'{"x": 0.5, "y": -0.5}', "'held' is required"),
    ("kill", b'{"client": ' + HUGE_INT + b'}', "float range"),      # it kills all the same
], ids=["joystick-huge-int", "joystick-deep", "reference-huge-int", "reference-deep", "joystick-4MB",
        "joystick-no-held", "kill-huge-int"])
def test_a_hostile_command_is_rejected_and_the_loop_flies_on(lp, kind, payload, says):
    t0 = lp.t
    if says == "exceeds":
        says = f"payload of {len(payload)} bytes exceeds"
    seen = lambda text: text.startswith(f"{kind}:") and says in text      # noqa: E731
    lp.put(getattr(lp.keys, kind), payload)
    wait_for(lambda: any(e.get("event") == "rejected" and seen(e.get("error", "")) for e in lp.bus.events)
             and seen(lp.bus.status_log[-1]["last_error"]), 20,
             lambda: f"the rejection ({list(lp.bus.events)[-3:]}, {lp.bus.status_log[-1]['last_error']!r}, "
                     f"{len(lp.bus.status_log)} statuses, loop t {lp.t:.2f} from {t0:.2f})")
    if kind == "kill":                                     # a kill's payload never stops the kill
        wait_for(lambda: lp.latest().flags & F_KILLED, 20, "the kill latched")
    alive_and_safe(lp, t0)


def test_a_flood_of_invalid_commands_is_aggregated_and_the_loop_keeps_its_rate(lp):
    """Two clients flood invalid joysticks at 5 kHz each: the service's intake handles a bounded
    number a pump (Zenoh's queue drops the rest, no Python runs for them), the loop takes at most
    its budget a tick, rejections arrive counted and aggregated, and a kill and an arm still pass."""
    stop = threading.Event()
    sent = [0, 0]
    taken: list[int] = []
    take = lp.loop.command_source

    def counted(accept, budget: int) -> None:          # what the loop took from its ring, a tick
        n = [0]

        def one(*a, **kw) -> None:
            n[0] += 1
            accept(*a, **kw)

        take(one, budget)
        taken.append(n[0])

    lp.loop.command_source = counted
    seq0, t0, pumps0 = lp.latest().seq, lp.t, lp.intake.pumps

    def flood(i: int) -> None:
        pub = lp.client.declare_publisher(lp.keys.joystick)
        while not stop.is_set():
            if sent[i] >= 10 * (lp.latest().seq - seq0 + 1):      # 10 a loop tick a client: 5 kHz each
                time.sleep(0.0005)
                continue
            pub.put(b'{"x": 9, "y": 0, "held": true}')
            sent[i] += 1
        pub.undeclare()

    threads = [threading.Thread(target=flood, args=(i,)) for i in range(2)]
    for th in threads:
        th.start()
    wait_for(lambda: sum(sent) > 2000 and lp.t - t0 > 0.5, 60, "the flood")
    lp.put(lp.keys.kill, {})                                # in the middle of it
    wait_for(lambda: lp.latest().flags & F_KILLED, 20, "the kill through the flood")
    lp.put(lp.keys.arm, {})
    wait_for(lambda: lp.latest().armed, 20, "the arm through the flood")
    wait_for(lambda: sum(sent) > 4000 and lp.t - t0 > 1.0, 60, "the flood")
    stop.set()
    for th in threads:
        th.join()
    wait_for(lambda: sum(n for n in taken[-100:]) == 0 and len(taken) > 100, 20, "the queue drained")
    elapsed = lp.t - t0
    ticks = lp.latest().seq - seq0
    rejected = [e for e in lp.bus.events if e.get("event") == "rejected" and e["seq"] > seq0]
    counted_n = sum(e["count"] for e in rejected)
    pumps = lp.intake.pumps - pumps0
    assert sum(sent) > 2000
    # on its own clock every tick ran, each taking at most the drain's budget from the ring: what
    # keeps the rate in real time (how close to every tick is the benchmark's figure)
    assert ticks > 0.5 * 500 * elapsed and lp.loop.stats.overruns == 0
    assert max(taken) <= COMMANDS_PER_TICK
    assert len(rejected) <= elapsed / 0.1 + 3               # one event per 100 ms, not one per message
    # the intake's work is bounded by its pumps, not by the flood
    assert 0 < counted_n <= min(sum(sent), PER_PUMP["joystick"] * (pumps + 2))
    wait_for(lambda: lp.bus.health_log[-1]["rejected"].get("joystick", 0) >= counted_n, 20,
             "health counting the rejections")
    h = lp.bus.health_log[-1]
    assert h["drops"]["cmd/joystick"] >= h["rejected"]["joystick"] - 10
    alive_and_safe(lp, t0)


@pytest.mark.parametrize("patch,code,field", [
    (b'{"set": {"joystick": {"pitch_max": NaN}}}', "non_finite", "joystick.pitch_max"),
    (b'{"set": {"joystick": {"edot_max": Infinity}}}', "non_finite", "joystick.edot_max"),
    (b'{"set": {"feedforward": {"k_y": NaN}}}', "non_finite", "feedforward.k_y"),
    (b'{"set": {"pd": {"pitch_ref_limit": Infinity}}}', "non_finite", "pd.pitch_ref_limit"),
    (b'{"set": {"joystick": {"dead_zone": -1}}}', "config", "joystick.dead_zone"),
    (b'{"set": {"estimator": "full", "observer": {"poles_full": [[-20, 5], [-20, -4], -30, -35, -40, -45]}}}',
     "pole_conjugate", "observer.poles_full"),
    (b'{"set": ' + b"[" * 100_000 + b"]" * 100_000 + b"}", "malformed", ""),
], ids=["pitch_max-nan", "edot_max-inf", "k_y-nan", "pitch_ref_limit-inf", "dead_zone-negative",
        "poles-no-conjugate", "patch-100000-deep"])
def test_bad_configuration_is_refused_and_nothing_changes(lp, patch, code, field):
    before = config_now(lp)
    ok, reply = lp.query(lp.keys.config_set, patch)
    assert not ok and reply["error"]["code"] == code and reply["error"]["field"] == field, reply
    after = config_now(lp)
    assert after["config"] == before["config"] and after["version"] == before["version"]
    ok, prev = lp.query(lp.keys.design, {"preview": {}})     # the other queryable answers too
    assert ok
    assert not lp.latest().flags & 1                         # no non_finite latched
    alive_and_safe(lp)


def test_complex_observer_poles_fly(lp):
    poles = [[-20, 5], [-20, -5], -30, -35, -40, -45]
    ok, reply = lp.query(lp.keys.config_set, {"set": {"estimator": "full", "observer": {"poles_full": poles}}})
    assert ok, reply
    wait_for(lambda: lp.latest().estimator == "full", 20, "the full observer flying")
    ok, reply = lp.query(lp.keys.config_set, {"set": {"estimator": "derivative", "observer": {"poles_full": []}}})
    assert ok
    alive_and_safe(lp)


def schedule(lp: InprocLoop, kind: str, obj: dict, start: float, end: float, every: float = 0.02) -> None:
    """Submit ``obj`` every ``every`` s of loop time in [start, end), from the loop's thread."""
    data, due = json.dumps(obj).encode(), [start]

    def each(t: float) -> None:
        if due[0] <= t < end:
            lp.loop.submit(kind, data)
            due[0] += every

    lp.each_tick.append(each)


def test_a_second_clients_heartbeats_never_zero_the_held_stick(lp):
    lp.put(lp.keys.arm, {})
    wait_for(lambda: lp.latest().armed, 20, "armed")
    t_arm = lp.t + 0.1
    # clear of the table and past the take-off ramp, so p_c reaches the controller as commanded
    schedule(lp, "reference", {"edot_c": 0.2, "client": "script"}, t_arm, t_arm + 2.5)
    t0 = t_arm + 2.5
    schedule(lp, "joystick", {"x": 0.0, "y": 0.0, "held": False, "client": "spectator"}, t_arm, t0 + 2.5, 0.02)
    schedule(lp, "joystick", {"x": 0.6, "y": 0.0, "held": True, "client": "operator"}, t0 + 0.01, t0 + 1.5)
    schedule(lp, "reference", {"p_c": 0.2, "client": "script"}, t0 + 1.5, t0 + 2.5)
    t1 = t0 + 2.5
    wait_for(lambda: lp.t > t1 + 0.1, 120, "the scripted window")
    window = [tm for t, tm in list(lp.bus.telemetry_log) if t_arm < t < t1]
    assert window and all(tm.armed for tm in window)
    # p_c from x = 0.6, then the script's 0.2: heartbeats zeroing them would leave about half the ticks
    held = [tm.r[0] for t, tm in list(lp.bus.telemetry_log) if t0 + 0.3 < t < t0 + 1.5]
    ref = [tm.r[0] for t, tm in list(lp.bus.telemetry_log) if t0 + 1.8 < t < t1]
    assert len(held) > 100 and sum(r > 0.2 for r in held) > 0.9 * len(held)
    assert len(ref) > 100 and sum(r == pytest.approx(0.2, abs=1e-6) for r in ref) > 0.9 * len(ref)
    alive_and_safe(lp, t0)


def test_a_stopped_loop_never_restarts_the_motors_by_itself(lp):
    fly(lp)
    schedule(lp, "reference", {"edot_c": 0.2}, lp.t, lp.t + 1e9)     # the operator keeps asking
    with lp.stopped(2.0):                                            # as SIGSTOP for 2 s
        for _ in range(20):                                          # ... and over the bus meanwhile
            lp.put(lp.keys.reference, {"edot_c": 0.2})
            time.sleep(0.01)
    t_cont = lp.t
    wait_for(lambda: lp.t > t_cont + 3.0, 60, "a second after waking")
    after = [(s, v) for t, v, s in list(lp.writes) if t >= t_cont]
    # on waking the loop's first write is 0 V (the stall latch); nothing it writes later is non-zero
    first_zero = min(s for s, v in after if v == (0.0, 0.0))
    assert len(after) > 100
    assert after[0][1] == (0.0, 0.0)
    assert all(s < first_zero for s, v in after if v != (0.0, 0.0)), after[:5]
    assert "stalled" in lp.bus.status_log[-1]["faults"]
    assert lp.latest().flags & F_STALLED and not lp.latest().armed
    fly(lp)                                                          # an explicit Arm flies again
    wait_for(lambda: lp.bus.health_log[-1]["stalls"] >= 1, 60, "the stall in health")
    assert lp.bus.health_log[-1]["max_stall_ms"] > 1500
    alive_and_safe(lp, t_cont)


class LockstepBridge:
    """``helilab plant``'s rules in the loop's time: counts out each tick, volts in through the gate.

    Each tick's counts are put on the bus and the loop waits until its plant heard them, so a
    loaded machine delays the loop's time, never the counts' freshness."""

    def __init__(self, lp_box: list, params, session, k: keys.RigKeys) -> None:
        self.box, self.params = lp_box, params
        self.sim = Simulator(params, 0.002, SimConfig())
        self.gate = BridgeGate(params.v_max, 0.1)
        self.pub = session.declare_publisher(k.io_encoders)
        self.sub = session.declare_subscriber(k.io_volts, self.on_volts)
        self.k = 0
        self.sent = b""                  # this tick's packet
        self.heard = False               # ... reached the loop's plant

    def on_volts(self, sample) -> None:
        seq, vf, vb = unpack_volts(sample.payload.to_bytes())
        self.gate.receive(seq, vf, vb, self.box[0].t)

    def tick(self, t: float) -> None:
        counts = angles_to_counts(self.sim.measure(), self.params)
        self.heard, self.sent = False, pack_encoders(self.k, int(self.sim.t * 1e9), tuple(int(c) for c in counts))
        self.pub.put(self.sent)
        deadline = time.monotonic() + 1.0           # a lost sample: the loop reads the one before, a tick old
        while not self.heard and time.monotonic() < deadline:
            time.sleep(0.0002)
        self.sim.step(list(self.gate.output(t)))
        self.k += 1

    def close(self) -> None:
        self.sub.undeclare()
        self.pub.undeclare()


@pytest.mark.parametrize("case", ["out_of_range", "second_publisher"])
def test_implausible_encoder_counts_latch_a_plant_fault(pair, default_design, monkeypatch, case):
    peer, client = pair
    box: list = []
    monkeypatch.setattr(zenoh_plant, "time", SimpleNamespace(monotonic=lambda: box[0].t))   # the loop's time
    rig = default_design.params
    k = keys.RigKeys(f"enc-{case}")
    plant = ZenohPlant(rig, peer, k.io_encoders, k.io_volts, 0.05)
    bridge = LockstepBridge(box, rig, client, k)
    on_encoders = plant._on_encoders

    def heard(sample) -> None:                     # which of the bridge's samples reached the plant
        on_encoders(sample)
        if sample.payload.to_bytes() == bridge.sent:
            bridge.heard = True

    plant._on_encoders = heard
    box.append(SimpleNamespace(t=100.0))
    plant.activate()                                # subscribed, and the bridge's samples reach it, before the loop
    wait_for(lambda: bridge.tick(100.0) or bridge.heard, 60, "the bridge's counts at the plant")
    lab = InprocLoop(default_design, peer, client, plant=plant)
    box[0] = lab
    lab.each_tick.insert(0, bridge.tick)
    try:
        wait_for(lambda: lab.bus.telemetry_log, 20, "the first tick")
        fly(lab)
        pub = client.declare_publisher(k.io_encoders)
        t0 = lab.t
        try:
            for n in range(250):
                if case == "out_of_range":
                    pub.put(pack_encoders(2**31 - 1 - n, 0, (2**31 - 1, -2**31, 2**31 - 1)))
                else:
                    pub.put(pack_encoders(n, 0, (0, 150 * (n % 2), 0)))
                lab.loop.submit("reference", b'{"edot_c": 0.3}')
                time.sleep(0.002)
        finally:
            pub.undeclare()
        wait_for(lambda: lab.latest().flags & F_PLANT_FAULT, 20, "plant_fault latched")
        tm = lab.latest()
        assert not tm.armed and tm.u == (0.0, 0.0)
        assert abs(tm.y[0]) < 1.0                                  # no 3e6 rad pitch ever used
        assert all(abs(t.y[0]) < 1.0 for t in lab.telemetry_since(t0))
        wait_for(lambda: lab.bus.health_log[-1]["drops"].get("io/encoders", 0) > 0, 60, "the drops in health")
        fly(lab)                                                   # the intruder gone, Arm flies again
        alive_and_safe(lab, t0)
    finally:
        lab.close()
        bridge.close()
