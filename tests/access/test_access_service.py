"""The lease authority as the lab runs it: ``helilab access`` over a real router with access control,
each rule that ends a lease once in real time (a slot's end, idle, an unclaimed grant, the grace
period), on a lab whose limits are seconds long. What each rule does to the queue, the landing and
the audit trail is proved on a fake clock in ``test_lease_authority.py``.
"""

from __future__ import annotations

import contextlib
import json
import threading
import time

import pytest

from backend.access.acl import LabAccess
from backend.access.db import LabDB
from backend.access.service import access_keys
from backend.bus.keys import RigKeys
from backend.bus.session import open_session
from tests.labproc import ask, helilab, stop, wait_for
from tests.labproc import router as start_router

AK = access_keys("default")
# idle well before the slot's end; the claim and grace tests give input, so idle never ends theirs
SLOT_S, IDLE_S, GRACE_S, CLAIM_S = 4.5, 2.0, 1.0, 1.0


@pytest.fixture(scope="module")
def lab(tmp_path_factory, bus_tier):
    d = tmp_path_factory.mktemp("lab")
    access = LabAccess.create(d / "access.json", ["default"])
    db = LabDB(d / "lab.db")
    for name in ("ann", "bob", "cid", "dan"):
        db.add_user(name, "student", "g1", "", f"{name}'s password")
    db.add_user("tess", "ta", "", "", "tess's password")
    db.close()
    router, ep = start_router("--lab-config", str(d / "access.json"))
    svc = helilab("access", "--rig", "default", "--connect", ep, "--lab-config", str(d / "access.json"),
                  "--lab-db", str(d / "lab.db"), "--slot", str(SLOT_S / 60), "--idle", str(IDLE_S),
                  "--grace", str(GRACE_S), "--claim", str(CLAIM_S))
    with open_session("client", connect=[ep], auth=access.credentials("console")) as console, \
            open_session("client", connect=[ep], auth=access.credentials("observer")) as observer, \
            open_session("client", connect=[ep], auth=access.credentials("backend")) as rig, \
            at_rest(rig):                    # no backend here: the rig's status, at rest, as its loop would say
        seen: list[dict] = []
        sub = observer.declare_subscriber(AK["lease"], lambda s: seen.append(json.loads(s.payload.to_bytes())))
        wait_for(lambda: seen, 30, "the lease authority")
        tess = ask(console, AK["signin"], {"name": "tess", "password": "tess's password"})["token"]
        yield Lab(console, seen, tess)
        sub.undeclare()
    out = stop(svc)
    stop(router)
    assert "Traceback" not in out, out


@contextlib.contextmanager
def at_rest(session):
    """A rig's status at rest on the table, 10 Hz, while the block runs: the authority grants only then."""
    stop = threading.Event()
    body = json.dumps({"armed": False, "manoeuvre": "", "faults": [], "at_rest": True}).encode()

    def run() -> None:
        while not stop.wait(0.1):
            session.put(RigKeys("default").status, body)

    t = threading.Thread(target=run, daemon=True)
    t.start()
    try:
        yield
    finally:
        stop.set()
        t.join(2)


class Lab:
    def __init__(self, console, seen: list[dict], tess: str) -> None:
        self.console, self.seen, self.tess = console, seen, tess

    def request(self, token: str, do: str, **extra) -> dict:
        return ask(self.console, AK["request"], {"token": token, "do": do, **extra})

    def grant(self, name: str, console_open: bool = True) -> tuple[str, float]:
        """``name`` signs in (their page open, or not) and is granted the free rig: (token, when)."""
        token = ask(self.console, AK["signin"], {"name": name, "password": f"{name}'s password"})["token"]
        if console_open:
            self.request(token, "browsers", count=1)
        n, t0 = len(self.seen), time.monotonic()
        assert self.request(token, "join")["lease"]["operator"] == name
        wait_for(lambda: any(v["operator"] == name for v in self.seen[n:]), 5, f"{name}'s lease published")
        return token, t0

    def ended(self, why: str, within: float, flying: str = "") -> None:
        """Wait until the lease has ended, ``why`` said; meanwhile the user of token ``flying`` gives input."""
        deadline = time.monotonic() + within
        while not (self.seen[-1]["state"] != "leased" and self.seen[-1]["ended_why"] == why):
            if time.monotonic() > deadline:
                raise TimeoutError(f"timed out waiting for the lease to end ({why}): {self.seen[-1]}")
            if flying:
                self.request(flying, "input")
            time.sleep(0.1)


@pytest.fixture
def free(lab) -> Lab:
    """The lab's one rig free at the start of each test: a TA ends whoever's lease is left."""
    lab.request(lab.tess, "end")
    wait_for(lambda: lab.seen[-1]["state"] == "free", 10, "a free rig")
    return lab


def test_a_lease_ends_when_its_slot_does(free):
    token, t0 = free.grant("ann")
    free.ended("expired", SLOT_S + 10, flying=token)        # she flies on: only the slot can end it
    assert time.monotonic() - t0 >= SLOT_S - 0.5


def test_a_lease_without_input_ends_after_the_idle_limit(free):
    _, t0 = free.grant("bob")
    free.ended("idle", IDLE_S + 10)
    assert time.monotonic() - t0 >= IDLE_S - 0.5


def test_a_grant_to_a_user_with_no_console_open_ends_unclaimed(free):
    token, t0 = free.grant("cid", console_open=False)
    free.ended("not claimed", CLAIM_S + 10, flying=token)
    assert time.monotonic() - t0 >= CLAIM_S - 0.5


def test_the_operator_going_away_ends_the_lease_after_the_grace_period(free):
    token, _ = free.grant("dan")
    free.request(token, "browsers", count=0)
    t0 = time.monotonic()
    free.ended("operator left", GRACE_S + 10, flying=token)
    assert time.monotonic() - t0 >= GRACE_S - 0.5
