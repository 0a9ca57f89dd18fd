"""Leases enforced by the rig itself, and a whole lab recording its sessions under them.

A real lab under access control: the router, ``helilab backend --leases``, the lease authority
(``helilab access``), ``helilab record --service --leases``, and clients signed in as the console
and an observer. A command without the current lease's epoch and key changes nothing (the public
epoch alone neither); a recording starts and stops only with the lease's epoch and key, its metadata names the operator and the lease, its
``access/event`` channel holds the lease authority's audit entries, and the console lists and
downloads it. One lab for the module: each test starts with the rig free.
"""

from __future__ import annotations

import json
import time
from concurrent.futures import ThreadPoolExecutor

import pytest

from backend.access.acl import LabAccess
from backend.access.db import LabDB
from backend.access.service import access_keys
from backend.bus.keys import RigKeys
from backend.bus.record_files import fetch_file, list_files
from backend.bus.session import open_session
from backend.bus.telemetry import unpack_telemetry
from backend.recording.reader import ScanReport, scan
from tests.labproc import helilab, stop, wait_for
from tests.labproc import router as start_router

K = RigKeys("default")
AK = access_keys("default")


def ask(session, key: str, body: dict) -> dict:
    for reply in session.get(key, payload=json.dumps(body).encode(), timeout=10.0):
        return json.loads((reply.ok or reply.err).payload.to_bytes())
    raise TimeoutError(key)


def _on(seen: dict[str, list], name: str, decode=lambda b: json.loads(b)):
    return lambda s: seen[name].append(decode(s.payload.to_bytes()))


@pytest.fixture(scope="module")
def the_lab(tmp_path_factory, bus_tier):
    d = tmp_path_factory.mktemp("lab")
    access = LabAccess.create(d / "access.json", ["default"])
    db = LabDB(d / "lab.db")
    for name in ("ann", "bob"):
        db.add_user(name, "student", "g1", "", f"{name}'s password")
    db.add_user("tess", "ta", "", "", "tess's password")
    db.close()
    cfg = ("--lab-config", str(d / "access.json"))
    router, ep = start_router(*cfg)
    procs = [helilab("backend", "--connect", ep, "--leases", *cfg),
             helilab("access", "--rig", "default", "--connect", ep, "--lab-db", str(d / "lab.db"), *cfg),
             helilab("record", "--service", "--leases", "--connect", ep, "--out", str(d / "rec"), *cfg)]
    with open_session("client", connect=[ep], auth=access.credentials("console")) as console, \
            open_session("client", connect=[ep], auth=access.credentials("observer")) as observer:
        seen: dict[str, list] = {"tel": [], "event": [], "lease": [], "record": []}
        subs = [observer.declare_subscriber(K.telemetry, _on(seen, "tel", unpack_telemetry)),
                observer.declare_subscriber(K.event, _on(seen, "event")),
                observer.declare_subscriber(AK["lease"], _on(seen, "lease")),
                console.declare_subscriber(K.record_status, _on(seen, "record"))]
        try:                             # the backend designs everything first: slow on a busy machine
            wait_for(lambda: seen["tel"] and seen["lease"] and seen["record"], 150,
                     "telemetry, the lease authority and the recorder")
        except TimeoutError as exc:
            silent = [k for k in ("tel", "lease", "record") if not seen[k]]
            raise TimeoutError(f"{exc}: nothing on {silent}") from None
        yield console, seen, d
        for s in subs:
            s.undeclare()
    with ThreadPoolExecutor(len(procs)) as pool:         # the parts stop at once, the router last
        outs = list(pool.map(stop, procs)) + [stop(router)]
    for out in outs:
        assert "Traceback" not in out, out


@pytest.fixture
def lab(the_lab):
    """The module's lab with its rig free: a TA ends the lease a test before left, the rig lands."""
    console, seen, _ = the_lab
    tess = ask(console, AK["signin"], {"name": "tess", "password": "tess's password", "client": "reset"})
    ask(console, AK["request"], {"token": tess["token"], "do": "end"})
    wait_for(lambda: seen["lease"][-1]["state"] == "free" and not seen["tel"][-1].armed, 40, "a free rig, landed")
    return the_lab


def rejected_no_lease(seen, since: int) -> bool:
    return any(e.get("event") == "rejected" and e.get("code") == "no_lease" for e in seen["event"][since:])


def test_without_a_lease_nothing_but_kill_reaches_the_rig(lab):
    console, seen, _ = lab
    n = len(seen["event"])
    for _ in range(5):
        console.put(K.arm, b"{}")
        console.put(K.joystick, json.dumps({"x": 0.5, "y": -0.5, "held": True, "epoch": 999}).encode())
        time.sleep(0.05)
    wait_for(lambda: rejected_no_lease(seen, n), 5, "a no_lease rejection")
    time.sleep(0.3)
    assert not any(tm.armed for tm in seen["tel"][-200:])
    assert all(tm.u == (0.0, 0.0) for tm in seen["tel"][-200:])
    got = ask(console, K.config_set, {"set": {"lqr": {"q": [21, 10, 50]}}})
    assert got["ok"] is False and got["error"]["code"] == "no_lease"
    got = ask(console, K.config, {"set": {"lqr": {"q": [21, 10, 50]}}})       # config is a read only
    assert got["ok"] is False and got["error"]["code"] == "malformed"


def lease(console, token: str) -> dict:
    """The operator's key of the current lease, asked of the lease authority as the console does."""
    got = ask(console, AK["request"], {"token": token, "do": "lease_key"})
    assert got["ok"] is True, got
    return {"epoch": got["epoch"], "lease": got["lease_key"]}


def test_the_lease_holder_flies_and_a_stale_epoch_does_not(lab):
    console, seen, _ = lab
    ann = ask(console, AK["signin"], {"name": "ann", "password": "ann's password"})
    bob = ask(console, AK["signin"], {"name": "bob", "password": "bob's password"})
    epoch = ask(console, AK["request"], {"token": ann["token"], "do": "join"})["lease"]["epoch"]
    ask(console, AK["request"], {"token": bob["token"], "do": "join"})
    assert ask(console, AK["request"], {"token": bob["token"], "do": "lease_key"})["error"]["code"] == "role"
    anns = lease(console, ann["token"])
    assert anns["epoch"] == epoch
    time.sleep(1.0)          # the loop hears the lease (published at 2 Hz and on change)
    n = len(seen["event"])
    console.put(K.arm, json.dumps({"epoch": epoch}).encode())          # the public epoch is no credential
    wait_for(lambda: rejected_no_lease(seen, n), 5, "an arm with the epoch alone refused")
    assert not seen["tel"][-1].armed
    console.put(K.arm, json.dumps(anns).encode())
    wait_for(lambda: seen["tel"][-1].armed, 5, "armed by the lease holder")
    ok = ask(console, K.config_set, {"set": {"lqr": {"q": [21, 10, 50]}}, **anns})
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
    console.put(K.arm, json.dumps(anns).encode())                       # ann's old console
    console.put(K.arm, json.dumps({**anns, "epoch": seen["lease"][-1]["epoch"]}).encode())  # her key, bob's epoch
    wait_for(lambda: rejected_no_lease(seen, n), 5, "ann's old lease refused")
    time.sleep(0.3)
    assert not seen["tel"][-1].armed
    console.put(K.arm, json.dumps(lease(console, bob["token"])).encode())
    wait_for(lambda: seen["tel"][-1].armed, 5, "armed by bob")
    console.put(K.kill, b"{}")                                          # a kill needs no lease
    wait_for(lambda: not seen["tel"][-1].armed, 5, "killed without a lease")


def test_a_session_is_recorded_under_its_lease(lab):
    console, seen, d = lab
    ann = ask(console, AK["signin"], {"name": "ann", "password": "ann's password", "client": "ann's tab"})
    epoch = ask(console, AK["request"], {"token": ann["token"], "do": "join"})["lease"]["epoch"]
    wait_for(lambda: seen["lease"][-1]["operator"] == "ann", 10, "ann's lease")
    time.sleep(1.0)                                  # the recorder hears the lease (2 Hz)
    first = len(seen["record"])
    for bad in ({"start": True}, {"start": True, "epoch": epoch + 1}, {"start": True, "epoch": epoch}):
        n = len(seen["record"])
        console.put(K.record_cmd, json.dumps(bad).encode())
        wait_for(lambda: any(st.get("error", {}).get("code") == "no_lease" for st in seen["record"][n:]), 10,
                 f"{bad} refused")
    assert not any(st["recording"] for st in seen["record"][first:])
    anns = lease(console, ann["token"])
    console.put(K.record_cmd, json.dumps({"start": True, **anns}).encode())
    wait_for(lambda: seen["record"][-1]["recording"], 15, "recording under ann's lease")
    tess = ask(console, AK["signin"], {"name": "tess", "password": "tess's password", "client": "ta desk"})
    ask(console, AK["request"], {"token": tess["token"], "do": "extend", "seconds": 60})
    time.sleep(1.0)
    console.put(K.record_cmd, json.dumps({"stop": True, **anns}).encode())
    wait_for(lambda: not seen["record"][-1]["recording"], 15, "stopped")
    info = list_files(console, "default")[-1]
    assert (info["operator"], info["group"], info["epoch"], info["recording"]) == ("ann", "g1", epoch, False)
    data = fetch_file(console, "default", info["name"], "mcap")
    path = d / "recording.mcap"
    path.write_bytes(data)
    report = ScanReport()
    events = [json.loads(r.data) for r in scan(path, report) if r.topic == K.access_event]
    assert report.metadata["helilab"]["operator"] == "ann" and report.metadata["helilab"]["lease_epoch"] == str(epoch)
    actions = [(e["user"], e["action"]) for e in events]
    assert ("tess", "signed_in") in actions and ("tess", "lease_extended") in actions
    assert ("ann", "recording_started") in actions                       # written while it recorded
    audit = [(e["user"], e["action"]) for e in LabDB(d / "lab.db").audit_entries(rig="default")]
    assert ("ann", "recording_started") in audit and ("ann", "recording_stopped") in audit


def test_sign_in_join_arm_fly_leave_and_the_next_operator_under_load(lab, cpu_hogs):
    """The whole hand-over beside two CPU-busy processes: ann signs in, joins, arms and takes off;
    bob is queued; ann leaves in the air: the rig lands, is checked at rest, and only then is bob
    granted, whose first Arm arms it."""
    console, seen, _ = lab
    ann = ask(console, AK["signin"], {"name": "ann", "password": "ann's password", "client": "ann's tab"})
    bob = ask(console, AK["signin"], {"name": "bob", "password": "bob's password", "client": "bob's tab"})
    assert ann["ok"] and bob["ok"]
    for token in (ann["token"], bob["token"]):
        ask(console, AK["request"], {"token": token, "do": "browsers", "count": 1, "source": "t", "seq": 1})
    epoch = ask(console, AK["request"], {"token": ann["token"], "do": "join", "present": True})["lease"]["epoch"]
    ask(console, AK["request"], {"token": bob["token"], "do": "join", "present": True})
    wait_for(lambda: seen["lease"][-1]["operator"] == "ann", 10, "ann's lease published")
    anns = lease(console, ann["token"])
    assert anns["epoch"] == epoch
    console.put(K.arm, json.dumps(anns).encode())
    wait_for(lambda: seen["tel"][-1].armed, 10, "armed by ann")
    console.put(K.manoeuvre, json.dumps({"name": "takeoff", **anns}).encode())
    wait_for(lambda: seen["tel"][-1].y[1] > -0.35, 60, "ann's rig in the air (10 deg above its table)")
    n = len(seen["lease"])
    ask(console, AK["request"], {"token": ann["token"], "do": "leave"})
    wait_for(lambda: seen["lease"][-1]["operator"] == "bob" and seen["lease"][-1]["state"] == "leased", 90,
             "bob's lease after the landing and the check")
    states = [v["state"] for v in seen["lease"][n:]]
    assert "landing" in states                                          # never handed over in the air
    assert all(v["operator"] != "bob" for v in seen["lease"][n:] if v["state"] != "leased")
    granted = next(i for i, v in enumerate(seen["lease"][n:]) if v["operator"] == "bob" and v["state"] == "leased")
    assert all(v["state"] in ("landing", "checking", "leased") for v in seen["lease"][n:n + granted])
    assert not seen["tel"][-1].armed
    bobs = lease(console, bob["token"])
    assert bobs["epoch"] == seen["lease"][-1]["epoch"] and bobs["lease"] != anns["lease"]
    console.put(K.arm, json.dumps(bobs).encode())                      # bob's first Arm
    wait_for(lambda: seen["tel"][-1].armed, 10, "armed by bob")
    console.put(K.kill, b"{}")
    audit = [e["action"] for e in LabDB(lab[2] / "lab.db").audit_entries(rig="default")]
    for step in ("lease_ended", "rig_checked", "lease_granted"):
        assert step in audit
