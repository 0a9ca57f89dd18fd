"""Fault injection over real processes: each case of the hardening issue, replayed over Zenoh.

One lab (router, ``helilab backend --plant zenoh`` and ``helilab plant``) serves the module.
Every case asserts that the loop is alive, that the volts stayed finite and within the rig's
limits, and the documented error or fault; where a configuration was tried, that the design
did not change.
"""

from __future__ import annotations

import math
import os
import signal
import struct
import threading
import time
from pathlib import Path

import pytest

from backend.bus import keys
from backend.control.faults import F_KILLED, F_PLANT_FAULT, F_STALLED
from plant.io.codec import pack_encoders, pack_volts, unpack_volts
from tests.labproc import Lab, wait_for

K = keys.RigKeys("default")
HUGE_INT = b"1" + b"0" * 400
V_MAX = 5.0


def loop_process(backend_pid: int) -> int:
    """The loop process among ``helilab backend``'s children (Linux /proc): the one spawned to
    run the loop, not multiprocessing's resource tracker."""
    pids = []
    for task in Path(f"/proc/{backend_pid}/task").iterdir():
        pids += [int(t) for t in (task / "children").read_text().split()]
    loops = [p for p in pids if b"spawn_main" in Path(f"/proc/{p}/cmdline").read_bytes()]
    assert len(loops) == 1, pids
    return loops[0]


@pytest.fixture(scope="module")
def lab():
    lab = Lab("zenoh")
    volts: list[tuple[float, tuple[float, float]]] = []
    lock = threading.Lock()

    def on_volts(sample) -> None:
        with lock:
            seq, vf, vb = unpack_volts(sample.payload.to_bytes())
            volts.append((time.monotonic(), (vf, vb), seq))

    sub = lab.client.session.declare_subscriber(K.io_volts, on_volts)
    lab.volts, lab.volts_lock = volts, lock
    yield lab
    sub.undeclare()
    lab.close()


def alive_and_safe(lab, since: float = 0.0) -> None:
    """The backend runs, telemetry still ticks, and every volt since ``since`` was finite and within v_max."""
    assert lab.backend.poll() is None and lab.plant_proc.poll() is None
    seq = lab.client.latest().seq
    wait_for(lambda: lab.client.latest().seq > seq + 20, 5, "telemetry ticking")
    for t, tm in list(lab.client.telemetry):
        if t >= since:
            assert all(math.isfinite(v) and abs(v) <= V_MAX for v in tm.u)


def arm(lab, attempts: int = 20) -> None:
    """Arm, asking again should a loaded machine lose the command or stall the loop meanwhile."""
    for _ in range(attempts):
        lab.client.put(K.arm, {})
        try:
            wait_for(lambda: lab.client.latest().armed, 0.5, "armed")
            return
        except TimeoutError:
            continue
    raise AssertionError(f"not armed after {attempts} arms: {lab.client.status[-1]['faults']}")


def fly(lab, attempts: int = 10) -> None:
    """Arm and climb until volts flow (a loaded machine can stall the loop and latch it meanwhile)."""
    for _ in range(attempts):
        arm(lab)
        lab.client.hold(K.reference, {"edot_c": 0.2}, 0.4)
        with lab.volts_lock:
            flowing = any(v != (0.0, 0.0) for _, v, _ in lab.volts[-20:])
        if flowing and lab.client.latest().armed:
            return
    raise AssertionError(f"no flight after {attempts} arms: {lab.client.status[-1]['faults']}")


def config_now(lab) -> dict:
    ok, now = lab.client.query(K.config)
    assert ok
    return now


@pytest.mark.parametrize("key,payload,says", [
    (K.joystick, b'{"x": ' + HUGE_INT + b', "y": 0, "held": true}', "float range"),
    (K.joystick, b'{"x": ' + b"[" * 100_000 + b"]" * 100_000 + b', "y": 0, "held": true}', "exceeds"),
    (K.reference, b'{"p_c": ' + HUGE_INT + b'}', "float range"),
    (K.reference, b'{"p_c": ' + b"[" * 100_000 + b"]" * 100_000 + b'}', "exceeds"),
    (K.joystick, b'{"x": 0.1, "y": 0, "held": true, "pad": [' + b"0," * 1_000_000 + b'0]}', "exceeds"),
    (K.joystick, b'{"x": 0.5, "y": -0.5}', "'held' is required"),
], ids=["joystick-huge-int", "joystick-deep", "reference-huge-int", "reference-deep", "joystick-4MB",
        "joystick-no-held"])
def test_a_hostile_command_is_rejected_and_the_loop_flies_on(lab, key, payload, says):
    t0 = time.monotonic()
    c = lab.client
    kind = key.rsplit("/", 1)[-1]
    if says == "exceeds":
        says = f"payload of {len(payload)} bytes exceeds"
    seen = lambda text: text.startswith(f"{kind}:") and says in text      # noqa: E731
    c.put(key, payload)
    # the rejected event, or (should the bus drop that one message) the status's last error
    wait_for(lambda: any(e.get("event") == "rejected" and seen(e.get("error", "")) for e in list(c.events)[-5:])
             or seen(c.status[-1]["last_error"]), 5,
             f"the rejection ({[e for e in list(c.events)[-3:]]}, {c.status[-1]['last_error']!r})")
    alive_and_safe(lab, t0)


def test_a_flood_of_invalid_commands_is_aggregated_and_the_loop_keeps_its_rate(lab):
    c = lab.client
    stop = threading.Event()
    sent = [0, 0]

    def flood(i: int) -> None:
        pub = c.session.declare_publisher(K.joystick)
        while not stop.is_set():
            pub.put(b'{"x": 9, "y": 0, "held": true}')
            sent[i] += 1
            if sent[i] % 20 == 0:
                time.sleep(0.002)             # at most 10 kHz a client
        pub.undeclare()

    n_events = len(c.events)
    seq0, t0 = c.latest().seq, time.monotonic()
    threads = [threading.Thread(target=flood, args=(i,)) for i in range(2)]
    for th in threads:
        th.start()
    time.sleep(2.0)
    stop.set()
    for th in threads:
        th.join()
    elapsed = time.monotonic() - t0
    ticks = c.latest().seq - seq0
    rejected = [e for e in list(c.events)[n_events:] if e.get("event") == "rejected"]
    assert sum(sent) > 2000
    # the loop keeps ticking; how close to every tick is the benchmark's figure (bench_faults.py),
    # a shared 2-core machine running the flooders too cannot promise it in a test
    assert ticks > 0.5 * 500 * elapsed
    assert len(rejected) <= elapsed / 0.1 + 3               # one event per 100 ms, not one per message
    assert sum(e["count"] for e in rejected) > 0.5 * sum(sent)
    counted = sum(e["count"] for e in rejected)
    wait_for(lambda: c.health[-1]["rejected"].get("joystick", 0) >= counted, 5, "health counting the rejections")
    h = c.health[-1]
    assert h["drops"]["cmd/joystick"] >= h["rejected"]["joystick"] - 10
    alive_and_safe(lab, t0)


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
def test_bad_configuration_is_refused_and_nothing_changes(lab, patch, code, field):
    before = config_now(lab)
    ok, reply = lab.client.query(K.config, patch)
    assert not ok and reply["error"]["code"] == code and reply["error"]["field"] == field, reply
    after = config_now(lab)
    assert after["config"] == before["config"] and after["version"] == before["version"]
    ok, prev = lab.client.query(K.design, {"preview": {}})     # the other queryable answers too
    assert ok
    assert not lab.client.latest().flags & 1                    # no non_finite latched
    alive_and_safe(lab)


def test_complex_observer_poles_fly(lab):
    poles = [[-20, 5], [-20, -5], -30, -35, -40, -45]
    ok, reply = lab.client.query(K.config, {"set": {"estimator": "full", "observer": {"poles_full": poles}}})
    assert ok, reply
    ok, reply = lab.client.query(K.config, {"set": {"estimator": "derivative", "observer": {"poles_full": []}}})
    assert ok


def _heartbeats_against_a_held_stick(lab) -> tuple[list, list, float, bool]:
    """One try: fly clear of the table, then hold the stick and a reference against heartbeats.

    Returns the p_c seen while the stick was held, while the reference was, the start time and
    whether the rig flew the whole window (no latched fault from a starved plant or loop)."""
    c = lab.client
    fly(lab)
    # clear of the table and past the take-off ramp, so p_c reaches the controller as commanded
    c.hold(K.reference, {"edot_c": 0.2, "client": "script"}, 2.5)
    stop = threading.Event()

    def heartbeats() -> None:
        while not stop.is_set():
            c.put(K.joystick, {"x": 0.0, "y": 0.0, "held": False, "client": "spectator"})
            time.sleep(0.02)

    th = threading.Thread(target=heartbeats)
    th.start()
    try:
        t0 = time.monotonic()
        c.hold(K.joystick, {"x": 0.6, "y": 0.0, "held": True, "client": "operator"}, 1.5)
        c.hold(K.reference, {"p_c": 0.2, "client": "script"}, 1.0)
        t1 = time.monotonic()
    finally:
        stop.set()
        th.join()
    window = [tm for t, tm in list(c.telemetry) if t0 - 2.5 < t < t1]
    flew = bool(window) and all(tm.armed for tm in window)
    held = [tm.r[0] for t, tm in list(c.telemetry) if t0 + 0.3 < t < t0 + 1.5]
    ref = [tm.r[0] for t, tm in list(c.telemetry) if t0 + 1.8 < t < t1]
    return held, ref, t0, flew


def test_a_second_clients_heartbeats_never_zero_the_held_stick(lab):
    for _ in range(3):      # a plant timeout on a starved machine disarms the rig: not what is tested here
        held, ref, t0, flew = _heartbeats_against_a_held_stick(lab)
        if flew:
            break
    assert flew, "the rig never flew a whole window (plant timeouts or stalls on this machine)"
    # p_c from x = 0.6, then the script's 0.2: heartbeats zeroing them would leave about half the
    # ticks; a loaded machine delaying this test's own sends by 0.3 s releases a few
    assert len(held) > 100 and sum(r > 0.2 for r in held) > 0.9 * len(held)
    assert len(ref) > 100 and sum(r == pytest.approx(0.2, abs=1e-6) for r in ref) > 0.9 * len(ref)
    alive_and_safe(lab, t0)


def test_a_stopped_loop_never_restarts_the_motors_by_itself(lab):
    c = lab.client
    fly(lab)
    loop_pid = loop_process(lab.backend.pid)
    os.kill(loop_pid, signal.SIGSTOP)
    try:
        c.hold(K.reference, {"edot_c": 0.2}, 2.0)            # the operator keeps asking meanwhile
    finally:
        os.kill(loop_pid, signal.SIGCONT)
    t_cont = time.monotonic()
    c.hold(K.reference, {"edot_c": 0.2}, 1.0)
    with lab.volts_lock:
        after = [(s, v) for t, v, s in lab.volts if t > t_cont]
    # On waking, the loop's first write is 0 V (the stall latch); every later write has a higher
    # seq. Packets it put just before it was stopped can still be in the transport's queue and
    # arrive after SIGCONT: they carry lower seqs, and the bridge ignores them (after its
    # watchdog it resumes only from 0 V). Nothing written after waking is non-zero.
    first_zero = min(s for s, v in after if v == (0.0, 0.0))
    assert len(after) > 100
    assert all(s < first_zero for s, v in after if v != (0.0, 0.0)), after[:5]
    wait_for(lambda: "stalled" in c.status[-1]["faults"], 5, "the stall in status")
    assert c.latest().flags & F_STALLED and not c.latest().armed
    fly(lab)                                                   # an explicit Arm flies again
    time.sleep(1.1)
    assert c.health[-1]["stalls"] >= 1 and c.health[-1]["max_stall_ms"] > 1500
    alive_and_safe(lab, t_cont)


@pytest.mark.parametrize("case", ["out_of_range", "second_publisher"])
def test_implausible_encoder_counts_latch_a_plant_fault(lab, case):
    c = lab.client
    fly(lab)
    pub = c.session.declare_publisher(K.io_encoders)
    t0 = time.monotonic()
    try:
        for k in range(250):                                   # 0.5 s at 500 Hz
            if case == "out_of_range":
                pub.put(pack_encoders(2**31 - 1 - k, 0, (2**31 - 1, -2**31, 2**31 - 1)))
            else:
                pub.put(pack_encoders(k, 0, (0, 150 * (k % 2), 0)))
            c.put(K.reference, {"edot_c": 0.3})
            time.sleep(0.002)
    finally:
        pub.undeclare()
    wait_for(lambda: c.latest().flags & F_PLANT_FAULT, 5, "plant_fault latched")
    tm = c.latest()
    assert not tm.armed and tm.u == (0.0, 0.0)
    assert abs(tm.y[0]) < 1.0                                  # no 3e6 rad pitch ever used
    assert all(abs(t.y[0]) < 1.0 for t0_, t in list(c.telemetry) if t0_ > t0)
    time.sleep(1.1)
    assert c.health[-1]["drops"].get("io/encoders", 0) > 0
    fly(lab)                                                   # the intruder gone, Arm flies again
    alive_and_safe(lab, t0)


def test_the_plant_bridge_survives_non_finite_and_excessive_volts(lab):
    c = lab.client
    c.put(K.kill, {})
    pub = c.session.declare_publisher(K.io_volts)
    try:
        for k in range(100):
            pub.put(pack_volts(10_000 + k, *[(math.nan, 1.0), (math.inf, -math.inf), (24.0, -24.0)][k % 3]))
            pub.put(b"\x00" * 5)                               # and a packet that does not decode
            time.sleep(0.002)
    finally:
        pub.undeclare()
    counts = []
    sub = c.session.declare_subscriber(K.io_encoders, lambda sample: counts.append(time.monotonic()))
    time.sleep(0.5)
    sub.undeclare()
    assert lab.plant_proc.poll() is None and len(counts) > 100       # the bridge still samples
    assert c.latest().flags & F_KILLED
