"""A whole lab under access control records its sessions: ``helilab record --service --leases`` beside
``helilab backend --leases`` and ``helilab access``, driven by a console identity.

The recording starts and stops only with the lease's epoch, its metadata names the operator and the
lease, its ``access/event`` channel holds the lease authority's audit entries, and the console lists
and downloads it.
"""

from __future__ import annotations

import json
import time

import pytest

from backend.access.acl import LabAccess
from backend.access.db import LabDB
from backend.access.service import access_keys
from backend.bus.keys import RigKeys
from backend.bus.record_files import fetch_file, list_files
from backend.bus.session import open_session
from backend.recording.reader import ScanReport, scan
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
    db.add_user("ann", "student", "g1", "", "ann's password")
    db.add_user("tess", "ta", "", "", "tess's password")
    db.close()
    cfg = ("--lab-config", str(d / "access.json"))
    router, ep = start_router(*cfg)
    procs = [helilab("backend", "--connect", ep, "--leases", *cfg),
             helilab("access", "--rig", "default", "--connect", ep, "--lab-db", str(d / "lab.db"), *cfg),
             helilab("record", "--service", "--leases", "--connect", ep, "--out", str(d / "rec"), *cfg)]
    with open_session("client", connect=[ep], auth=access.credentials("console")) as console:
        seen: dict[str, list] = {"lease": [], "record": []}
        subs = [console.declare_subscriber(AK["lease"], lambda s: seen["lease"].append(json.loads(s.payload.to_bytes()))),
                console.declare_subscriber(K.record_status,
                                           lambda s: seen["record"].append(json.loads(s.payload.to_bytes())))]
        wait_for(lambda: seen["lease"] and seen["record"], 60, "the lease authority and the recorder")
        yield console, seen, d
        for s in subs:
            s.undeclare()
    for p in procs + [router]:
        out = stop(p)
        assert "Traceback" not in out, out


def test_a_session_is_recorded_under_its_lease(lab):
    console, seen, d = lab
    ann = ask(console, AK["signin"], {"name": "ann", "password": "ann's password", "client": "ann's tab"})
    epoch = ask(console, AK["request"], {"token": ann["token"], "do": "join"})["lease"]["epoch"]
    wait_for(lambda: seen["lease"][-1]["operator"] == "ann", 10, "ann's lease")
    time.sleep(1.0)                                  # the recorder hears the lease (2 Hz)
    n = len(seen["record"])
    for bad in ({"start": True}, {"start": True, "epoch": epoch + 1}):
        console.put(K.record_cmd, json.dumps(bad).encode())
        wait_for(lambda: any(st.get("error", {}).get("code") == "no_lease" for st in seen["record"][n:]), 10,
                 f"{bad} refused")
    assert not any(st["recording"] for st in seen["record"][n:])
    console.put(K.record_cmd, json.dumps({"start": True, "epoch": epoch}).encode())
    wait_for(lambda: seen["record"][-1]["recording"], 15, "recording under ann's lease")
    tess = ask(console, AK["signin"], {"name": "tess", "password": "tess's password", "client": "ta desk"})
    ask(console, AK["request"], {"token": tess["token"], "do": "extend", "seconds": 60})
    time.sleep(1.0)
    console.put(K.record_cmd, json.dumps({"stop": True, "epoch": epoch}).encode())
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
