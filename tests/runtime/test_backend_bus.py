"""The backend as its users meet it: separate processes, real Zenoh sessions on loopback.

One lab (router and ``helilab backend`` on the simulated plant) serves the module; the plant
process's tests have a lab of their own with ``helilab plant``. The configuration service's and
the loop's rules for bad input (refused configurations, malformed commands, the kill latch) are
judged in this process against the backend's own bus objects (:mod:`tests.runtime.inproc`).
"""

import math
import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from backend.bus import keys
from backend.control.faults import F_DEADMAN, F_KILLED, F_PLANT_TIMEOUT
from plant.io.codec import pack_volts, unpack_volts
from tests.labproc import Lab
from tests.runtime.inproc import ticking, wait_for

RIG = "default"


@pytest.fixture(scope="module")
def lab(bus_tier):
    lab = Lab("sim")
    yield lab
    lab.close()




def until_latest(c, cond, timeout: float = 3.0) -> None:
    """Wait until the latest telemetry sample satisfies ``cond`` (at most ``timeout`` s), and assert it."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and not cond(c.latest()):
        time.sleep(0.01)
    assert cond(c.latest())


def arm_and_wait(c):
    c.put(keys.RigKeys(RIG).arm, {})
    until_latest(c, lambda tm: tm.armed)


def loop_process(backend_pid: int) -> int:
    """The pid of the backend's loop process (its one child started by multiprocessing)."""
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
            cmdline = (stat.parent / "cmdline").read_bytes()
        except OSError:
            continue
        if int(fields[1]) == backend_pid and b"multiprocessing" in cmdline:
            return int(stat.parent.name)
    raise AssertionError(f"backend {backend_pid} has no loop process")


def tcp_sockets(pid: int) -> set[str]:
    """The TCP sockets among ``pid``'s open files (inodes found in the kernel's TCP tables)."""
    mine = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            target = os.readlink(fd)
        except OSError:
            continue
        if target.startswith("socket:["):
            mine.add(target[8:-1])
    tcp = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        with open(table) as f:
            next(f)
            tcp |= {line.split()[9] for line in f}
    return mine & tcp


def test_the_loop_process_holds_no_bus_connection(lab):
    """The loop process has neither a Zenoh session nor Zenoh loaded; its service has both, and
    everything the loop publishes still reaches the bus."""
    service = lab.backend.pid
    loop = loop_process(service)
    assert b"zenoh" not in Path(f"/proc/{loop}/maps").read_bytes()
    assert tcp_sockets(loop) == set()
    assert b"zenoh" in Path(f"/proc/{service}/maps").read_bytes() and tcp_sockets(service)
    n0 = len(lab.client.telemetry)
    time.sleep(0.5)
    assert len(lab.client.telemetry) > n0 + 100 and lab.client.status and lab.client.health


def test_telemetry_streams_at_the_loop_rate(lab):
    c = lab.client
    n0, t0 = len(c.telemetry), time.monotonic()
    time.sleep(1.0)
    rate = (len(c.telemetry) - n0) / (time.monotonic() - t0)
    assert 400 < rate < 600
    # Telemetry is published with congestion control "drop": the loop never waits for a slow
    # subscriber, so on a loaded machine a sample may be lost. What must hold is order (no
    # sample twice, none out of turn) and that losses are rare.
    steps = np.diff([tm.seq for _, tm in list(c.telemetry)[-400:]])
    assert np.all(steps >= 1)
    assert np.count_nonzero(steps > 1) <= 4
    assert c.status[-1]["mode"] == "lqr_i"


def test_deadman_reports_without_heartbeat_while_armed(lab):
    c = lab.client
    c.put(keys.RigKeys(RIG).kill, {})
    until_latest(c, lambda tm: not tm.armed)
    time.sleep(0.7)                                   # disarmed and nobody heard: nothing is held
    assert not c.latest().flags & F_DEADMAN and "deadman" not in c.status[-1]["faults"]
    arm_and_wait(c)
    time.sleep(0.7)
    assert c.latest().flags & F_DEADMAN
    assert "deadman" in c.status[-1]["faults"] and c.status[-1]["deadman"]


def test_reference_and_joystick_move_the_closed_loop(lab):
    c = lab.client
    arm_and_wait(c)
    e0 = c.latest().y[1]
    c.hold(keys.RigKeys(RIG).reference, {"p_c": 0.0, "edot_c": 0.3}, 2.0)     # climb off the table
    tm = c.latest()
    assert tm.r[1] == pytest.approx(0.3) and not tm.flags & F_DEADMAN
    assert tm.y[1] > e0 + 0.2
    c.hold(keys.RigKeys(RIG).joystick, {"x": 0.6, "y": 0.0, "held": True}, 1.5)   # push right: p_c > 0
    tm = c.latest()
    assert tm.r[0] > 0.2 and tm.y[0] > 0.1


@pytest.mark.parametrize("payload,code,field", [
    (b'{"set": {"lqr": {"q": [NaN, 10, 50]}}}', "non_finite", "lqr.q"),
    ({"set": {"lqr_i": {"r": [0.1, -3.0]}}}, "r_not_pd", "lqr_i.r"),
    ({"set": {"estimator": "custom", "observer": {"custom_outputs": ["e", "p"]}}}, "unobservable",
     "observer.custom_outputs"),
    ({"set": {"lqr": {"q": [1, 2]}}}, "shape", "lqr.q"),
    ({"set": {"mode": "autopilot"}}, "config", "mode"),
    (b"{not json", "malformed", ""),
    ({"set": [1, 2]}, "config", "set"),
])
def test_bad_configuration_is_rejected_while_the_loop_flies(lp, payload, code, field):
    ok0, before = lp.query(lp.keys.config)
    seq0 = lp.latest().seq
    ok, reply = lp.query(lp.keys.config_set, payload)
    assert not ok and reply["ok"] is False
    assert reply["error"]["code"] == code and reply["error"]["field"] == field
    assert reply["error"]["message"]
    ok2, after = lp.query(lp.keys.config)
    assert ok0 and ok2 and after["design"]["lqr_i"]["K"] == before["design"]["lqr_i"]["K"]
    assert after["version"] == before["version"]
    wait_for(lambda: lp.latest().seq > seq0 + 20, 20, "still ticking")


def test_good_configuration_is_applied_with_new_gains(lab):
    c = lab.client
    ok, reply = c.query(keys.RigKeys(RIG).config_set, {"set": {"lqr_i": {"q": [20, 10, 100, 10, 100]}}})
    assert ok, reply
    K = np.array(reply["design"]["lqr_i"]["K"])
    assert K[1, 0] > 4.4              # heavier pitch weight, larger pitch gain
    assert reply["applied_seq"] > 0
    ok, reply = c.query(keys.RigKeys(RIG).config_set, {"set": {"mode": "lqr", "estimator": "full"}})
    assert ok and reply["config"]["mode"] == "lqr"
    time.sleep(0.2)
    tm = c.latest()
    assert (tm.mode, tm.estimator) == ("lqr", "full")
    ok, prev = c.query(keys.RigKeys(RIG).design, {"preview": {"lqr": {"r": [1.0, 1.0]}}})
    assert ok and prev["step"]["inputs"] == ["p_c", "edot_c"]
    ok, now = c.query(keys.RigKeys(RIG).config)
    assert now["config"]["lqr"]["r"] == [0.1, 1.0]     # a preview changes nothing


def test_kill_is_latched_until_arm(lp):
    lp.put(lp.keys.kill, {})
    wait_for(lambda: lp.latest().flags & F_KILLED, 20, "killed")
    first = lp.latest().seq
    lp.hold(lp.keys.joystick, {"x": 0.0, "y": -1.0, "held": True}, 1.0)
    # every tick since the kill showed, through a second of full stick: no voltage, killed, disarmed
    since = [tm for _, tm in list(lp.bus.telemetry_log) if tm.seq >= first]
    assert len(since) > 250, len(since)
    bad = [(tm.seq, tm.u, tm.flags, tm.armed) for tm in since if tm.u != (0.0, 0.0) or not tm.flags & F_KILLED or tm.armed]
    assert not bad, bad[:5]
    lp.put(lp.keys.arm, {})
    wait_for(lambda: lp.latest().armed, 20, "armed")
    lp.hold(lp.keys.joystick, {"x": 0.0, "y": -1.0, "held": True}, 0.3)
    assert any(v != 0.0 for v in lp.latest().u)


def test_malformed_commands_are_reported_not_fatal(lp):
    lp.put(lp.keys.joystick, b'{"x": 7, "y": 0}')
    lp.put(lp.keys.reference, {"warp": 9})
    rejected = lambda what: any(what in e["error"] for e in lp.bus.events if e.get("event") == "rejected")  # noqa: E731
    wait_for(lambda: rejected("joystick") and rejected("warp"), 20, "both rejections")
    ticking(lp)


def test_sigterm_stops_at_zero_volts(lab):
    """The module's last test: the backend stops."""
    c = lab.client
    arm_and_wait(c)
    c.hold(keys.RigKeys(RIG).reference, {"edot_c": 0.3}, 0.5)
    lab.backend.send_signal(signal.SIGTERM)
    lab.backend.wait(10)
    time.sleep(0.2)
    assert c.status[-1].get("stopped") is True and c.status[-1]["armed"] is False
    assert lab.backend.returncode == 0


@pytest.fixture(scope="module")
def plant_lab(bus_tier):
    """Router, ``helilab backend --plant zenoh`` and ``helilab plant``: the plant in a process of its own."""
    lab = Lab("zenoh")
    yield lab
    lab.close()


def test_the_plant_bridge_survives_non_finite_and_excessive_volts(plant_lab):
    c = plant_lab.client
    k = keys.RigKeys(RIG)
    for _ in range(40):            # a session just opened may not yet know the backend's subscribers
        c.put(k.kill, {})
        deadline = time.monotonic() + 0.5
        while time.monotonic() < deadline and not c.latest().flags & F_KILLED:
            time.sleep(0.02)
        if c.latest().flags & F_KILLED:
            break
    pub = c.session.declare_publisher(k.io_volts)
    try:
        for n in range(100):
            pub.put(pack_volts(10_000 + n, *[(math.nan, 1.0), (math.inf, -math.inf), (24.0, -24.0)][n % 3]))
            pub.put(b"\x00" * 5)                               # and a packet that does not decode
            time.sleep(0.002)
    finally:
        pub.undeclare()
    counts = []
    sub = c.session.declare_subscriber(k.io_encoders, lambda sample: counts.append(time.monotonic()))
    time.sleep(0.5)
    sub.undeclare()
    assert plant_lab.plant_proc.poll() is None and len(counts) > 100       # the bridge still samples
    assert c.latest().flags & F_KILLED


def test_plant_process_killed_puts_the_backend_at_zero_volts(plant_lab):
    """The plant module's last test: the plant process dies."""
    c = plant_lab.client
    arm_and_wait(c)
    c.hold(keys.RigKeys(RIG).reference, {"edot_c": 0.3}, 1.0)
    assert any(v != 0.0 for v in c.latest().u)
    plant_lab.plant_proc.send_signal(signal.SIGKILL)
    t_kill = time.monotonic()
    c.hold(keys.RigKeys(RIG).reference, {"edot_c": 0.3}, 0.5)
    after = [(t, tm) for t, tm in list(c.telemetry) if t > t_kill]
    faulted = [t for t, tm in after if tm.flags & F_PLANT_TIMEOUT and tm.u == (0.0, 0.0)]
    assert faulted, "no plant timeout seen"
    assert faulted[0] - t_kill < 0.05 + 0.1      # the 50 ms timeout plus bus slack
    assert all(tm.u == (0.0, 0.0) for t, tm in after if t > faulted[0])


def test_the_service_killed_stops_the_loop_at_zero_volts(bus_tier):
    """The service dies (SIGKILL, no clean-up): its end of the control pipe closes, and the loop
    process, flying on its own, puts 0 V on the motors and stops."""
    lab = Lab("zenoh")
    try:
        c = lab.client
        volts: list[tuple[float, float]] = []
        sub = c.session.declare_subscriber(keys.RigKeys(RIG).io_volts,
                                           lambda s: volts.append(unpack_volts(s.payload.to_bytes())[1:]))
        arm_and_wait(c)
        c.hold(keys.RigKeys(RIG).reference, {"edot_c": 0.3}, 1.0)
        assert any(v != 0.0 for v in c.latest().u)
        loop = loop_process(lab.backend.pid)
        lab.backend.send_signal(signal.SIGKILL)
        deadline = time.monotonic() + 10
        while Path(f"/proc/{loop}").exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.3)
        sub.undeclare()
        assert not Path(f"/proc/{loop}").exists(), "the loop process outlived its service"
        assert volts and volts[-1] == (0.0, 0.0) and any(v != (0.0, 0.0) for v in volts)
    finally:
        lab.close()
