"""Leases enforced by the rig itself: a command without the current lease's epoch changes nothing.

A real lab under access control: the router, ``helilab backend --leases``, the lease authority
(``helilab access``) and clients signed in as the console and an observer.
"""

from __future__ import annotations

import json
import time

import pytest

from backend.access.acl import LabAccess
from backend.access.db import LabDB
from backend.access.service import access_keys
from backend.bus.keys import RigKeys
from backend.bus.session import open_session
from backend.bus.telemetry import unpack_telemetry
from tests.labproc import helilab, stop, wait_for
from tests.labproc import router as start_router

K = RigKeys("default")
AK = access_keys("default")


def ask(session, key: str, body: dict) -> dict:
    for reply in session.get(key, payload=json.dumps(body).encode(), timeout=10.0):
        return json.loads((reply.ok or reply.err).payload.to_bytes())
    raise TimeoutError(key)


@pytest.fixture(scope="module")
def lab(tmp_path_factory, bus_tier):
    d = tmp_path_factory.mktemp("lab")
    access = LabAccess.create(d / "access.json", ["default"])
    db = LabDB(d / "lab.db")
    for name in ("ann", "bob"):
        db.add_user(name, "student", "g1", "", f"{name}'s password")
    db.close()
    router, ep = start_router("--lab-config", str(d / "access.json"))
    backend = helilab("backend", "--connect", ep, "--lab-config", str(d / "access.json"), "--leases")
    svc = helilab("access", "--rig", "default", "--connect", ep, "--lab-config", str(d / "access.json"),
                  "--lab-db", str(d / "lab.db"))
    with open_session("client", connect=[ep], auth=access.credentials("console")) as console, \
            open_session("client", connect=[ep], auth=access.credentials("observer")) as observer:
        seen: dict[str, list] = {"tel": [], "event": [], "lease": []}
        subs = [observer.declare_subscriber(K.telemetry, lambda s: seen["tel"].append(unpack_telemetry(s.payload.to_bytes()))),
                observer.declare_subscriber(K.event, lambda s: seen["event"].append(json.loads(s.payload.to_bytes()))),
                observer.declare_subscriber(AK["lease"], lambda s: seen["lease"].append(json.loads(s.payload.to_bytes())))]
        wait_for(lambda: seen["tel"] and seen["lease"], 60, "telemetry and the lease authority")
        yield console, seen
        for s in subs:
            s.undeclare()
    for p in (svc, backend, router):
        out = stop(p)
        assert "Traceback" not in out, out


def rejected_no_lease(seen, since: int) -> bool:
    return any(e.get("event") == "rejected" and e.get("code") == "no_lease" for e in seen["event"][since:])


def test_without_a_lease_nothing_but_kill_reaches_the_rig(lab):
    console, seen = lab
    n = len(seen["event"])
    for _ in range(5):
        console.put(K.arm, b"{}")
        console.put(K.joystick, json.dumps({"x": 0.5, "y": -0.5, "held": True, "epoch": 999}).encode())
        time.sleep(0.05)
    wait_for(lambda: rejected_no_lease(seen, n), 5, "a no_lease rejection")
    time.sleep(0.3)
    assert not any(tm.armed for tm in seen["tel"][-200:])
    assert all(tm.u == (0.0, 0.0) for tm in seen["tel"][-200:])
    got = ask(console, K.config, {"set": {"lqr": {"q": [21, 10, 50]}}})
    assert got["ok"] is False and got["error"]["code"] == "no_lease"


def test_the_lease_holder_flies_and_a_stale_epoch_does_not(lab):
    console, seen = lab
    ann = ask(console, AK["signin"], {"name": "ann", "password": "ann's password"})
    bob = ask(console, AK["signin"], {"name": "bob", "password": "bob's password"})
    epoch = ask(console, AK["request"], {"token": ann["token"], "do": "join"})["lease"]["epoch"]
    ask(console, AK["request"], {"token": bob["token"], "do": "join"})
    time.sleep(1.0)          # the loop hears the lease (published at 2 Hz and on change)
    console.put(K.arm, json.dumps({"epoch": epoch}).encode())
    wait_for(lambda: seen["tel"][-1].armed, 5, "armed by the lease holder")
    ok = ask(console, K.config, {"set": {"lqr": {"q": [21, 10, 50]}}, "epoch": epoch})
    assert ok["ok"] is True
    n = len(seen["event"])
    console.put(K.arm, json.dumps({"epoch": epoch - 1}).encode())
    wait_for(lambda: rejected_no_lease(seen, n), 5, "the stale epoch refused")
    # ann leaves: the authority lands the rig (its own epoch), then bob gets a new lease
    ask(console, AK["request"], {"token": ann["token"], "do": "leave"})
    wait_for(lambda: seen["lease"][-1]["operator"] == "bob", 30, "bob's lease after the landing")
    assert not seen["tel"][-1].armed and seen["tel"][-1].u == (0.0, 0.0)
    assert any(e.get("event") == "manoeuvre" and e.get("name") == "land" for e in seen["event"])
    n = len(seen["event"])
    console.put(K.arm, json.dumps({"epoch": epoch}).encode())          # ann's old console
    wait_for(lambda: rejected_no_lease(seen, n), 5, "ann's old epoch refused")
    time.sleep(0.3)
    assert not seen["tel"][-1].armed
    new = seen["lease"][-1]["epoch"]
    console.put(K.arm, json.dumps({"epoch": new}).encode())
    wait_for(lambda: seen["tel"][-1].armed, 5, "armed by bob")
    console.put(K.kill, b"{}")                                          # a kill needs no lease
    wait_for(lambda: not seen["tel"][-1].armed, 5, "killed without a lease")
