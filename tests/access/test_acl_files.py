"""The recorder's files under access control: the console lists and fetches, nobody else, and no impostor
answers in the recorder's place. A real ``helilab router --lab-config`` and a real recorder service."""

from __future__ import annotations

import json
import time

import pytest
import zenoh

from backend.access.acl import LabAccess
from backend.bus.keys import RigKeys
from backend.bus.messages import to_json
from backend.bus.record_files import fetch_file, files_key, list_files
from backend.bus.session import open_session
from backend.recording.service import RecorderService
from tests.labproc import router as start_router
from tests.labproc import stop, wait_for

K = RigKeys("default")


@pytest.fixture(scope="module")
def lab(tmp_path_factory, bus_tier):
    d = tmp_path_factory.mktemp("lab")
    access = LabAccess.create(d / "access.json", ["default"])
    router, endpoint = start_router("--lab-config", str(d / "access.json"))
    out = d / "recordings"
    with open_session("client", connect=[endpoint], auth=access.credentials("recorder")) as rs, \
            open_session("client", connect=[endpoint], auth=access.credentials("backend")) as be:
        svc = RecorderService(rs, "default", out, leases=False)
        svc.start()
        pub = be.declare_publisher(K.status)
        time.sleep(0.5)
        for i in range(20):
            pub.put(to_json({"seq": i, "armed": False, "faults": [], "mode": "lqr", "estimator": "full"}))
        wait_for(lambda: svc.recorder.messages >= 20, 10, "the backend's status recorded")
        svc.stop()
        pub.undeclare()
        yield access, endpoint, out
        svc.close()
    stop(router)


def session_as(lab, identity: str):
    access, endpoint, _ = lab
    return open_session("client", connect=[endpoint], auth=access.credentials(identity))


def test_the_console_lists_and_fetches_the_recordings(lab):
    _, _, out = lab
    path = next(out.glob("default-*.mcap"))
    with session_as(lab, "console") as co:
        files = list_files(co, "default")
        assert [f["name"] for f in files] == [path.name]
        assert fetch_file(co, "default", path.name, "mcap") == path.read_bytes()


@pytest.mark.parametrize("identity", ["observer", "plant", "backend", "access"])
def test_no_other_identity_may_ask_for_them(lab, identity):
    with session_as(lab, identity) as s:
        with pytest.raises(TimeoutError):
            list_files(s, "default", timeout=1.0)


@pytest.mark.parametrize("name", ["../access.json", "../../lab/access.json", "default-20261214-223000-123.mcap/../x"])
def test_the_recorder_refuses_a_traversal_name(lab, name):
    with session_as(lab, "console") as co:
        replies = list(co.get(files_key("default"), payload=to_json({"fetch": name, "format": "mcap"}), timeout=5.0))
    assert len(replies) == 1 and replies[0].ok is None
    assert json.loads(replies[0].err.payload.to_bytes())["error"]["code"] == "name"


@pytest.mark.parametrize("impostor", ["console", "backend", "observer"])
def test_only_the_recorder_may_answer_for_its_files(lab, impostor):
    """A queryable on record/files from another identity never reaches the console."""
    fake = {"files": [{"name": "default-20991231-000000-000.mcap", "size": 1, "start": 0.0, "duration_s": 0.0,
                       "operator": "mallory", "group": "", "epoch": -1, "faults": [], "recording": False}]}
    with session_as(lab, impostor) as im, session_as(lab, "console") as co:
        q = im.declare_queryable(files_key("default"), lambda query: query.reply(files_key("default"), to_json(fake)))
        time.sleep(0.5)
        replies = list(co.get(files_key("default"), payload=to_json({"list": {}}), timeout=3.0,
                              consolidation=zenoh.ConsolidationMode.NONE))     # every reply, not one per key
        q.undeclare()
    bodies = [r.ok.payload.to_bytes() for r in replies if r.ok is not None]
    assert len(bodies) == 1 and b"mallory" not in bodies[0]       # the real recorder's answer alone
