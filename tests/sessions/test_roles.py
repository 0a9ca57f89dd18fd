"""Roles in real browsers on one rig: an operator who flies, a spectator who sees it move and can
do nothing (not even by forging a GUI message), a TA who kills and ends a lease; the lease moving
to the next in the queue after the operator's page closes and the rig has landed; idle kick-out
and expiry on a shortened slot. The lab is its own ``helilab up`` with short leases."""

from __future__ import annotations

import re
import time

import pytest

from backend.bus import keys
from tests.app.conftest import Lab, RawPage, add_user, open_console, wait_until

PASSWORD = "a-test-password"
SLOT_MIN, IDLE_S, GRACE_S = 0.5, 20.0, 4.0       # 30 s slots (the TA extends alice's), 20 s idle limit
K = keys.RigKeys("default")
MOTOR_CONTROLS = ("Arm", "Take off", "Land", "Apply", "Record", "Release")


@pytest.fixture(scope="module")
def short_lab(tmp_path_factory, bus_tier):
    rec = tmp_path_factory.mktemp("roles-recordings")
    data = rec.parent / "roles-data"
    for name, role in (("alice", "student"), ("bob", "student"), ("tess", "ta")):
        add_user(data, name, role, PASSWORD, group="g1")
    lb = Lab(rec, "--slot", str(SLOT_MIN), "--idle", str(IDLE_S), "--grace", str(GRACE_S), data=data)
    yield lb
    lb.close()


@pytest.fixture(scope="module")
def pages(short_lab, browser):
    out = {name: open_console(browser, short_lab.url, user=name, password=PASSWORD, take=False)
           for name in ("bob", "tess")}
    out["alice"] = open_console(browser, short_lab.url, user="alice", password=PASSWORD)   # last: idle from now
    yield out
    for pg in out.values():
        if not pg.is_closed():
            pg.context.close()


def button(pg, name: str):
    return pg.get_by_role("button", name=name, exact=True)


def kill_button(pg):
    """KILL, whatever it says of the motors ("KILL", or "KILL (motors on)" while the rig is armed)."""
    return pg.get_by_role("button", name=re.compile(r"^KILL( \(motors on\))?$"))


def lease(lab) -> dict:
    return dict(lab.client.lease)


def elevation(lab) -> float:
    return float(lab.client.latest().y[1])


def fly_up(pg, seconds: float, key: str = "w") -> None:
    """Hold W (full climb) as a person holds a key: repeated presses (S: full descent)."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        pg.keyboard.press(key)
        pg.wait_for_timeout(40)


def give_input(lab, pg, key: str = "s", timeout: float = 30.0) -> None:
    """Operator input the lease authority counts: ``key`` held until a held stick reached the bus
    (the console sends one only while the page proves it is alive, which a busy machine's page
    does late: a short press may send none, and the lease goes idle)."""
    t0, deadline = time.monotonic(), time.monotonic() + timeout
    while not any(m.get("held") for m in lab.spy.since("cmd/joystick", t0)):
        assert time.monotonic() < deadline, f"no held stick reached the bus in {timeout} s"
        fly_up(pg, 0.5, key)


def climb(lab, pg, by: float, timeout: float) -> None:
    """Hold W until the elevation has risen ``by`` [rad]: on a busy machine the page's key
    repeats reach the console in bursts, so the climb takes longer than on a quiet one."""
    e0, deadline = elevation(lab), time.monotonic() + timeout
    while elevation(lab) <= e0 + by:
        assert time.monotonic() < deadline, f"the rig did not climb ({elevation(lab):.3f} from {e0:.3f} rad)"
        fly_up(pg, 1.0)


def test_operator_flies_spectator_watches_without_controls_and_the_ta_has_its_panel(short_lab, pages):
    alice, bob, tess = pages["alice"], pages["bob"], pages["tess"]
    assert lease(short_lab)["operator"] == "alice"
    # the TA gives alice more than the short slot, from the TA panel
    left = lease(short_lab)["time_left_s"]
    tess.get_by_role("button", name="Extend 5 min", exact=True).click()
    wait_until(lambda: lease(short_lab)["time_left_s"] > left + 200, 10, "alice's lease extended by 5 min")
    for name in MOTOR_CONTROLS:
        assert button(bob, name).count() == 0, f"the spectator has {name}"
    assert kill_button(bob).count() == 0, "the spectator has KILL"
    assert button(bob, "Join queue").count() == 1
    assert "flown by alice" in bob.locator(".helilab-lease").inner_text()
    assert tess.get_by_text("Teaching assistant").count() and kill_button(tess).count() == 1
    assert button(tess, "Arm").count() == 0
    # alice flies: Arm, then climb on the keys; the commands carry her lease's epoch
    t0 = time.monotonic()
    button(alice, "Arm").click()
    wait_until(lambda: short_lab.client.status and short_lab.client.status[-1].get("armed"), 10, "armed")
    latest = bob.locator(".helilab-latest").nth(1)          # the elevation plot's latest values
    before = latest.inner_text()
    climb(short_lab, alice, 0.05, 30)
    wait_until(lambda: latest.inner_text() != before, 5, "the spectator's plots following the rig")
    held = [m for m in short_lab.spy.since("cmd/joystick", t0) if m["held"]]
    assert held and all(m.get("epoch") == lease(short_lab)["epoch"] for m in held)
    arms = short_lab.spy.since("cmd/arm", t0)
    assert len(arms) == 1 and arms[0]["epoch"] == lease(short_lab)["epoch"]


def test_a_forged_arm_from_a_spectator_page_changes_nothing_on_the_bus(short_lab, pages):
    give_input(short_lab, pages["alice"])   # input: alice's lease outlasts this test's seconds within the idle limit
    raw = RawPage(short_lab.url)
    try:
        raw.sign_in("bob", PASSWORD)
        assert raw.find("GuiButtonMessage", "Arm") is None, "a spectator's page was sent Arm"
        with raw._lock:
            got = list(raw.messages)
        buttons = [m["uuid"] for m in got if m.get("type") == "GuiButtonMessage"
                   and (m.get("props") or {}).get("label") not in ("Sign out", "Join queue", "Leave queue")]
        t0 = time.monotonic()
        for _ in range(3):              # a click on each button it has, and on ids it was never sent
            for uuid in buttons + ["Arm", "arm", "0" * 32]:
                raw.set_value(uuid, True)
            time.sleep(0.2)
        time.sleep(2.0)
        assert short_lab.spy.since("cmd/arm", t0) == [], "a spectator's forged Arm reached the bus"
        beats = [m for m in short_lab.spy.since("cmd/joystick", t0) if m.get("epoch") != lease(short_lab)["epoch"]]
        assert beats == [], "a joystick message under another epoch (a spectator's heartbeat)"
    finally:
        raw.close()


def test_the_operator_leaving_lands_the_rig_and_the_next_in_the_queue_flies(short_lab, pages, cpu_hogs):
    """The hand-over as a class meets it, on a busy machine (two CPU-busy processes beside the lab):
    alice flies and closes her tab, the rig lands and is checked, bob's page gets Arm and his first
    Arm arms the rig."""
    alice, bob = pages["alice"], pages["bob"]
    give_input(short_lab, alice)
    button(bob, "Join queue").click()
    wait_until(lambda: "bob" in lease(short_lab).get("queue", []), 30, "bob queued")    # beside the CPU-busy ones
    wait_until(lambda: "you are number 1" in bob.locator(".helilab-lease").inner_text(), 30, "bob's place shown")
    epoch = lease(short_lab)["epoch"]
    give_input(short_lab, alice)        # she flies until she closes the tab: leaving, not idle, ends it
    alice.context.close()
    t_closed = time.monotonic()
    time.sleep(GRACE_S / 2)
    assert lease(short_lab)["operator"] == "alice" and lease(short_lab)["state"] == "leased", "ended before grace"
    wait_until(lambda: lease(short_lab)["state"] != "leased", GRACE_S + 5, "the lease to end after the grace period")
    assert time.monotonic() - t_closed >= GRACE_S - 0.5
    assert lease(short_lab)["ended_why"] == "operator left"
    short_lab.spy.wait("cmd/manoeuvre", lambda m: m["name"] == "land", t_closed, 5)
    wait_until(lambda: not short_lab.client.status[-1].get("armed"), 40, "the rig landed and disarmed")
    assert elevation(short_lab) < -0.4, "disarmed in the air"
    wait_until(lambda: lease(short_lab)["operator"] == "bob", 10, "bob's lease")
    assert lease(short_lab)["epoch"] > epoch
    button(bob, "Arm").wait_for(timeout=30000)             # the page follows the lease (a busy machine: slowly)
    assert button(bob, "Join queue").count() == 0
    t0 = time.monotonic()
    button(bob, "Arm").click()                              # bob's first Arm arms, with his lease's key
    short_lab.spy.wait("cmd/arm", lambda m: m.get("epoch") == lease(short_lab)["epoch"] and m.get("lease"), t0, 10)
    wait_until(lambda: short_lab.client.status[-1].get("armed"), 10, "the rig armed by bob's first Arm")
    short_lab.client.put(K.kill, {})
    wait_until(lambda: not short_lab.client.status[-1].get("armed"), 10, "killed again")
    # the forged page of the same user now flies: what decides is the role, not the page
    raw = RawPage(short_lab.url)
    try:
        raw.sign_in("bob", PASSWORD)
        wait_until(lambda: raw.find("GuiButtonMessage", "Arm") is not None, 20, "Arm on the operator's forged page")
        t0 = time.monotonic()
        raw.set_value(raw.find("GuiButtonMessage", "Arm")["uuid"], True)
        short_lab.spy.wait("cmd/arm", lambda m: m.get("epoch") == lease(short_lab)["epoch"], t0, 5)
    finally:
        raw.close()


def test_the_ta_kills_and_ends_the_lease(short_lab, pages):
    bob, tess = pages["bob"], pages["tess"]
    assert lease(short_lab)["operator"] == "bob"
    give_input(short_lab, bob)                      # input: bob's lease is not idle while the TA acts
    left = lease(short_lab)["time_left_s"]          # the short slot outlasts this test: the TA extends it
    tess.get_by_role("button", name="Extend 5 min", exact=True).click()
    wait_until(lambda: lease(short_lab)["time_left_s"] > left + 200, 10, "bob's lease extended by 5 min")
    t0 = time.monotonic()
    kill_button(tess).click()                       # the rig is armed (bob's forged page armed it)
    short_lab.spy.wait("cmd/kill", lambda m: True, t0, 5)
    wait_until(lambda: any(e.get("event") == "killed" for e in list(short_lab.client.events)[-20:]), 5, "killed")
    give_input(short_lab, bob)                      # still his, still not idle: only the TA's End ends it
    assert lease(short_lab)["operator"] == "bob", lease(short_lab)
    tess.get_by_role("button", name="End", exact=True).click()
    wait_until(lambda: lease(short_lab)["state"] != "leased", 10, "the lease ended")
    assert lease(short_lab)["ended_why"] == "ended by tess"
    button(bob, "Join queue").wait_for(timeout=10000)
    assert button(bob, "Arm").count() == 0
    # Extend on a rig nobody holds says so (it extended nothing), and the lease stays free
    tess.get_by_role("button", name="Extend 5 min", exact=True).click()
    tess.get_by_text("there is no lease to extend").wait_for(timeout=10000)
    assert lease(short_lab)["state"] != "leased"
    tess.get_by_role("button", name="Refresh audit trail").click()
    tess.locator(".helilab-audit").get_by_text("lease_ended").first.wait_for(timeout=10000)


def test_idle_kick_out_and_expiry_on_a_short_slot(short_lab, pages):
    bob = pages["bob"]
    wait_until(lambda: lease(short_lab)["state"] == "free", 40, "the rig free")
    button(bob, "Join queue").click()
    button(bob, "Arm").wait_for(timeout=15000)
    t_grant = time.monotonic()
    wait_until(lambda: lease(short_lab)["state"] != "leased", IDLE_S + 10, "the idle lease to end")
    assert time.monotonic() - t_grant >= IDLE_S - 3 and lease(short_lab)["ended_why"] == "idle"
    button(bob, "Join queue").wait_for(timeout=40000)
    button(bob, "Join queue").click()
    button(bob, "Arm").wait_for(timeout=40000)
    t_grant = time.monotonic()
    while lease(short_lab)["state"] == "leased" and time.monotonic() - t_grant < SLOT_MIN * 60 + 10:
        fly_up(bob, 0.3, "s")                 # input (the stick down, the rig on its table), so only
        time.sleep(2.0)                       # the slot can end it; keys, as no notice covers them
    assert lease(short_lab)["ended_why"] == "expired", lease(short_lab)
    assert time.monotonic() - t_grant >= SLOT_MIN * 60 - 4
