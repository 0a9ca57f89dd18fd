"""The hand-over's check of a rig with a camera: no grant while its camera is not running. In
process, on the in-process bus pair, the camera's liveliness token declared by the test."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from tests.access.authority import AT_REST, FLYING, POLICY, Authority, running
from tests.labproc import wait_for


@pytest.fixture
def authority(bus_pair, tmp_path) -> Iterator[Authority]:
    users = (("ann", "student", "g1"), ("bob", "student", "g1"))
    with running(bus_pair, tmp_path / "lab.db", "camera", users, hears=("lease",), wait_free=False,
                 cameras=lambda rig: [rig, "not-a-rig-here"]) as a:
        yield a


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
