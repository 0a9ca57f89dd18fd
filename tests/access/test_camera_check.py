"""The hand-over's check of a rig with a camera: no grant while its camera is not running. In
process, on the in-process bus pair, the camera's liveliness token declared by the test."""

from __future__ import annotations

import json
from collections.abc import Iterator

import pytest

from backend.access.db import LabDB
from backend.access.service import AccessService
from tests.access.conftest import FakeClock
from tests.access.test_lease_authority import AT_REST, FLYING, POLICY, RIGS, SECRET, Authority
from tests.labproc import wait_for


@pytest.fixture
def authority(bus_pair, tmp_path) -> Iterator[Authority]:
    peer, client = bus_pair
    rig = f"camera{next(RIGS)}"
    clock, wall = FakeClock(5000.0), FakeClock(1_800_000_000.0)
    db = LabDB(tmp_path / "lab.db", clock=wall)
    for name in ("ann", "bob"):
        db.add_user(name, "student", "g1", "", f"{name}'s password")
    a = Authority(None, db, client, clock, wall, rig)          # type: ignore[arg-type]  (the service next)
    sub = client.declare_subscriber(a.ak["lease"], lambda s: a.heard["lease"].append(json.loads(s.payload.to_bytes())))
    a.svc = AccessService(peer, db, [rig], SECRET, POLICY, clock=clock, wall=wall, cameras=[rig, "not-a-rig-here"])
    a.svc.rig_status(rig, dict(AT_REST))
    a.svc.tick()
    try:
        yield a
    finally:
        a.svc.close()
        sub.undeclare()
        db.close()


def test_no_grant_while_the_rigs_camera_is_not_running(authority):
    a = authority
    assert set(a.svc.cameras) == {a.rig}                       # a camera of a rig it does not serve: ignored
    ann = a.signin("ann")["token"]
    got = a.request(ann, "join")["lease"]
    assert got["state"] == "checking" and got["reason"] == "the rig's camera is not running", got
    camera = a.client.liveliness().declare_token(a.keys.camera_alive)
    try:
        wait_for(lambda: a.svc.cameras[a.rig], 5, "the camera's token seen")
        a.later(0.5)
        assert a.view()["state"] == "leased" and a.view()["operator"] == "ann"
        bob = a.signin("bob")["token"]
        a.request(bob, "join")
        a.says(FLYING)
        camera.undeclare()
        camera = None
        wait_for(lambda: not a.svc.cameras[a.rig], 5, "the camera's token gone")
        a.request(ann, "leave")
        a.says(AT_REST)                                        # landed, at rest: only the camera is missing
        a.later(0.5)
        assert a.view()["state"] == "checking" and a.view()["reason"] == "the rig's camera is not running"
        a.later(POLICY.check_s + 1)
        assert a.view()["state"] == "quarantined" and a.view()["operator"] == ""
    finally:
        if camera is not None:
            camera.undeclare()
