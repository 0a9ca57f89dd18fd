"""The lease authority over a real router with access control: sign-in, queue, lease hand-over."""

from __future__ import annotations

import json
import time

import pytest

from backend.access.acl import LabAccess
from backend.access.db import LabDB
from backend.access.service import access_keys
from backend.bus.keys import RigKeys
from backend.bus.session import open_session
from tests.labproc import helilab, stop, wait_for
from tests.labproc import router as start_router

K = RigKeys("default")
AK = access_keys("default")


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    d = tmp_path_factory.mktemp("lab")
    access = LabAccess.create(d / "access.json", ["default"])
    db = LabDB(d / "lab.db")
    db.add_user("ann", "student", "g1", "", "ann's password")
    db.add_user("bob", "student", "g2", "", "bob's password")
    db.add_user("tess", "ta", "", "", "tess's password")
    db.close()
    router, ep = start_router("--lab-config", str(d / "access.json"))
    svc = helilab("access", "--rig", "default", "--connect", ep, "--lab-config", str(d / "access.json"),
                  "--lab-db", str(d / "lab.db"), "--grace", "2")
    with open_session("client", connect=[ep], auth=access.credentials("console")) as console, \
            open_session("client", connect=[ep], auth=access.credentials("observer")) as observer:
        seen: dict[str, list] = {"lease": [], "manoeuvre": []}
        subs = [observer.declare_subscriber(AK["lease"], lambda s: seen["lease"].append(json.loads(s.payload.to_bytes()))),
                observer.declare_subscriber(K.manoeuvre, lambda s: seen["manoeuvre"].append(json.loads(s.payload.to_bytes())))]
        wait_for(lambda: seen["lease"], 30, "the lease authority")
        seen["ep"] = ep
        yield console, seen, d
        for s in subs:
            s.undeclare()
    out = stop(svc)
    stop(router)
    assert "Traceback" not in out, out


def ask(session, key: str, body: dict) -> dict:
    for reply in session.get(key, payload=json.dumps(body).encode(), timeout=5.0):
        return json.loads((reply.ok or reply.err).payload.to_bytes())
    raise TimeoutError(key)


def test_sign_in_says_the_same_for_a_wrong_name_and_a_wrong_password(lab):
    console, _, _ = lab
    wrong_pw = ask(console, AK["signin"], {"name": "ann", "password": "nope nope", "client": "t1"})
    wrong_name = ask(console, AK["signin"], {"name": "zoe", "password": "nope nope", "client": "t1"})
    assert wrong_pw == wrong_name == {"ok": False, "error": {"code": "signin", "field": "",
                                                             "message": "wrong name or password"}}
    for bad in (b"not json", b"[" * 100_000, json.dumps({"name": "x" * 10_000}).encode()):
        got = None
        for reply in console.get(AK["signin"], payload=bad, timeout=5.0):
            got = json.loads((reply.ok or reply.err).payload.to_bytes())
        assert got and got["ok"] is False and got["error"]["code"] in ("malformed", "signin")


def test_a_lease_is_granted_queued_and_handed_over_after_a_landing(lab):
    console, seen, d = lab
    ann = ask(console, AK["signin"], {"name": "ann", "password": "ann's password", "client": "t2"})
    bob = ask(console, AK["signin"], {"name": "bob", "password": "bob's password", "client": "t3"})
    assert ann["ok"] and bob["ok"] and ann["user"]["role"] == "student"
    assert ask(console, AK["signin"], {"resume": ann["token"]})["user"]["name"] == "ann"    # a reload
    got = ask(console, AK["request"], {"token": ann["token"], "do": "join"})
    assert got["lease"]["operator"] == "ann" and got["lease"]["state"] == "leased"
    epoch = got["lease"]["epoch"]
    got = ask(console, AK["request"], {"token": bob["token"], "do": "join"})
    assert got["place"] == 1 and got["lease"]["queue"] == ["bob"]
    assert ask(console, AK["request"], {"token": bob["token"], "do": "end"})["error"]["code"] == "role"
    n = len(seen["manoeuvre"])
    ask(console, AK["request"], {"token": ann["token"], "do": "leave"})
    wait_for(lambda: len(seen["manoeuvre"]) > n, 5, "the landing")
    assert seen["manoeuvre"][-1]["name"] == "land"
    # no backend reports the rig armed: the landing is done at once, and bob is next
    wait_for(lambda: seen["lease"][-1]["operator"] == "bob", 5, "bob's lease")
    assert seen["lease"][-1]["epoch"] > epoch + 1
    ask(console, AK["signin"], {"signout": bob["token"]})
    assert ask(console, AK["request"], {"token": bob["token"], "do": "leave"})["error"]["code"] == "token"
    actions = [e["action"] for e in LabDB(d / "lab.db").audit_entries(rig="default")]
    for a in ("signed_in", "lease_granted", "lease_ended", "signed_out"):
        assert a in actions


def test_the_operator_going_away_ends_the_lease_after_the_grace_period(lab):
    console, seen, _ = lab
    tess = ask(console, AK["signin"], {"name": "tess", "password": "tess's password", "client": "t4"})
    ask(console, AK["request"], {"token": tess["token"], "do": "end"})          # whoever holds it
    wait_for(lambda: seen["lease"][-1]["state"] == "free", 10, "a free rig")
    ask(console, AK["request"], {"token": tess["token"], "do": "browsers", "count": 1})   # her page, as a console says
    ask(console, AK["request"], {"token": tess["token"], "do": "join"})
    wait_for(lambda: seen["lease"][-1]["operator"] == "tess", 5, "tess's lease")
    ask(console, AK["request"], {"token": tess["token"], "do": "browsers", "count": 0})
    t0 = time.monotonic()
    wait_for(lambda: seen["lease"][-1]["state"] != "leased", 10, "the grace period to end the lease")
    assert time.monotonic() - t0 >= 1.0 and seen["lease"][-1]["ended_why"] == "operator left"
    assert ask(console, AK["request"], {"token": tess["token"], "do": "browsers", "count": "x"})["ok"] is False


def test_every_audit_entry_is_published_and_recordings_are_audited(lab):
    console, seen, d = lab
    access = LabAccess.load(d / "access.json")
    events: list[dict] = []
    with open_session("client", connect=[seen["ep"]], auth=access.credentials("recorder")) as rec:
        sub = rec.declare_subscriber(AK["event"], lambda s: events.append(json.loads(s.payload.to_bytes())))
        time.sleep(0.4)
        got = ask(console, AK["signin"], {"name": "ann", "password": "ann's password", "client": "t9"})
        wait_for(lambda: any(e["action"] == "signed_in" and e["detail"].get("client") == "t9" for e in events), 5,
                 "the sign-in published")
        ask(console, AK["request"], {"token": got["token"], "do": "join"})
        for recording, name in ((True, "default-20261214-230000-000.mcap"), (False, "")):
            for _ in range(3):
                rec.put(K.record_status, json.dumps({"recording": recording, "file": name, "messages": 1}).encode())
                time.sleep(0.1)
        wait_for(lambda: any(e["action"] == "recording_stopped" for e in events), 5, "the recording's end audited")
        sub.undeclare()
    mine = [e for e in events if e["action"].startswith("recording_")]
    assert [e["action"] for e in mine] == ["recording_started", "recording_stopped"]    # once each, not per status
    assert all(e["detail"]["file"] == "default-20261214-230000-000.mcap" and e["rig"] == "default" for e in mine)
    db_actions = [(e["user"], e["action"]) for e in LabDB(d / "lab.db").audit_entries(rig="default")]
    for e in events:                                   # what was published is what was written
        assert (e["user"], e["action"]) in db_actions
    assert all(set(e) == {"user", "rig", "time", "action", "detail"} for e in events)
