"""The first flight as a student flies it, on a busy machine (two CPU-busy processes beside the
lab): sign in, Join queue, Arm, Take off, twelve drags up that each climb, W climbs while the
camera stays, Land, KILL, Arm again. The lab is its own ``helilab up``, the student new to it."""

from __future__ import annotations

import time

import pytest

from backend.bus import keys
from tests.app.conftest import Lab, add_user, open_console, wait_until
from tests.app.pilot import Finger, pad_on_screen, view_moved, view_pixels

PASSWORD = "a-first-flight-password"
TABLE_CORNER = {"x": 330, "y": 600, "width": 200, "height": 180}   # the table's front edge, below the rig


@pytest.fixture(scope="module")
def first_lab(tmp_path_factory, bus_tier):
    rec = tmp_path_factory.mktemp("first-flight-recordings")
    data = rec.parent / "first-flight-data"
    add_user(data, "ann", "student", PASSWORD, group="g1")
    lb = Lab(rec, data=data)
    yield lb
    lb.close()


def button(pg, name: str):
    return pg.get_by_role("button", name=name, exact=True)


def elevation(lab) -> float:
    return float(lab.client.latest().y[1])


def status(lab) -> dict:
    return lab.client.status[-1] if lab.client.status else {}


def drag(lab, pg, finger: Finger, pad: tuple[float, float, float], up: bool, until) -> None:
    """One drag of the pad up (or down) the screen, held until ``until()`` (at most 8 s)."""
    cx, cy, r = pad
    to = cy - 0.8 * r if up else cy + 0.8 * r
    finger.down(cx, cy)
    finger.move(cx, (cy + to) / 2)
    finger.move(cx, to)
    deadline = time.monotonic() + 8.0
    while not until() and time.monotonic() < deadline:
        finger.move(cx, to)                     # a held finger trembles: the page keeps proving it lives
        pg.wait_for_timeout(60)
    finger.up()
    pg.wait_for_timeout(600)                    # released: the rig holds its elevation


def climb_by_drag(lab, pg, finger: Finger, pad: tuple[float, float, float], hover: float) -> float:
    """A drag up, held until the rig has climbed 0.02 rad: the climb; then, if it is well above
    ``hover``, a drag down to near it, so twelve climbs stay below the rig's soft limit."""
    e0 = elevation(lab)
    drag(lab, pg, finger, pad, True, lambda: elevation(lab) > e0 + 0.02)
    climbed = elevation(lab) - e0
    if elevation(lab) > hover + 0.1:
        drag(lab, pg, finger, pad, False, lambda: elevation(lab) < hover + 0.05)
    return climbed


def test_the_first_flight_of_a_new_student_on_a_busy_machine(first_lab, browser, cpu_hogs):
    lab = first_lab
    pg = open_console(browser, lab.url, user="ann", password=PASSWORD, take=False, fresh=True)
    finger = Finger(pg, touch=False)
    try:
        button(pg, "Join queue").click()
        wait_until(lambda: lab.client.lease.get("operator") == "ann", 30, "ann's lease")
        button(pg, "Arm").click(timeout=30000)
        wait_until(lambda: status(lab).get("armed"), 20, "armed by ann's first Arm")
        button(pg, "Take off").click()
        wait_until(lambda: status(lab).get("manoeuvre") == "takeoff", 20, "the take-off")
        wait_until(lambda: status(lab).get("manoeuvre") == "" and elevation(lab) > -0.2, 90, "hovering")
        pad, hover = pad_on_screen(pg), elevation(lab)
        climbs = [climb_by_drag(lab, pg, finger, pad, hover) for _ in range(12)]
        assert all(c >= 0.015 for c in climbs), [round(c, 3) for c in climbs]
        # W climbs too, and the camera stays where it is: the table's edge is drawn where it was
        before, e0 = view_pixels(pg, TABLE_CORNER), elevation(lab)
        end = time.monotonic() + 3.0
        while time.monotonic() < end and elevation(lab) < e0 + 0.02:
            pg.keyboard.press("w")
            pg.wait_for_timeout(40)
        assert elevation(lab) > e0 + 0.01, "W did not climb"
        pg.wait_for_timeout(800)
        assert view_moved(before, view_pixels(pg, TABLE_CORNER)) < 0.02, "W moved the camera"
        button(pg, "Land").click()
        wait_until(lambda: not status(lab).get("armed") and status(lab).get("manoeuvre") == "", 120,
                   "landed and disarmed")
        assert elevation(lab) < -0.4
        button(pg, "KILL").click()
        wait_until(lambda: "killed" in status(lab).get("faults", []), 20, "KILL latched")
        button(pg, "Arm").click()
        wait_until(lambda: status(lab).get("armed"), 20, "armed again")
        lab.client.put(keys.RigKeys("default").kill, {})
    finally:
        finger.close()
        pg.context.close()
