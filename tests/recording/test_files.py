"""The recorder's sessions and files: the lease in the metadata, ``no_lease``, ``access/event``, downloads.

A real :class:`RecorderService` on an in-process bus; the test's own session plays the lease
authority, the rig's status and the console.
"""

from __future__ import annotations

import io
import json
import os
import time
import zipfile

import pytest

from backend.bus.keys import RigKeys
from backend.bus.messages import to_json
from backend.bus.record_files import CHUNK_BYTES, RecordFilesError, fetch_file, files_key, list_files
from backend.recording.reader import ScanReport, scan
from backend.recording.service import RecorderService
from tests.labproc import pair, wait_for

jsonschema = pytest.importorskip("jsonschema", reason="the test extra installs jsonschema")
K = RigKeys("default")


@pytest.fixture(scope="module")
def bus():
    """The test's client session, on an in-process peer (no router process: none is under test)."""
    with pair() as (_, s, _):
        yield s


class Rig:
    """The recorder under test and what the bus says back to it."""

    def __init__(self, session, out, leases: bool) -> None:
        self.s = session
        self.svc = RecorderService(session, "default", out, leases=leases)
        self.status: list[dict] = []
        self._sub = session.declare_subscriber(K.record_status, lambda x: self.status.append(json.loads(x.payload.to_bytes())))
        time.sleep(0.3)

    def lease(self, operator: str, epoch: int, state: str = "leased", group: str = "g1") -> None:
        self.s.put(K.access_lease, to_json({"state": state, "operator": operator, "group": group, "epoch": epoch,
                                           "time_left_s": 600.0, "queue": []}))
        wait_for(lambda: self.svc.lease is not None and self.svc.lease["epoch"] == epoch, 5, "the lease heard")

    def cmd(self, obj: dict) -> None:
        self.s.put(K.record_cmd, to_json(obj))

    def close(self) -> None:
        self._sub.undeclare()
        self.svc.stop()
        self.svc.close()


@pytest.fixture
def rig(bus, tmp_path):
    r = Rig(bus, tmp_path, leases=True)
    yield r
    r.close()


def refused(rig: Rig, code: str, since: int) -> bool:
    return any(st.get("error", {}).get("code") == code for st in rig.status[since:])


def test_a_recording_carries_its_lease_and_the_access_events(rig, tmp_path):
    n = len(rig.status)
    rig.cmd({"start": True})                                   # no lease at all yet
    wait_for(lambda: refused(rig, "no_lease", n), 5, "no_lease without a lease")
    rig.lease("ann", 3)
    for bad in ({"start": True}, {"start": True, "epoch": 2}, {"start": True, "epoch": True}):
        n = len(rig.status)
        rig.cmd(bad)
        wait_for(lambda: refused(rig, "no_lease", n), 5, f"no_lease for {bad}")
    assert rig.svc.recorder is None and not list(tmp_path.glob("*.mcap"))
    n = len(rig.status)
    rig.cmd({"start": "yes", "epoch": 3})
    wait_for(lambda: refused(rig, "malformed", n), 5, "a malformed command named")
    rig.cmd({"start": True, "epoch": 3})
    wait_for(lambda: rig.svc.recorder is not None, 5, "recording under ann's lease")
    listed = list_files(rig.s, "default")
    assert listed[-1]["recording"] is True and listed[-1]["operator"] == "ann"
    with pytest.raises(RecordFilesError) as err:
        fetch_file(rig.s, "default", listed[-1]["name"], "mcap")
    assert err.value.code == "busy"
    event = {"user": "ann", "rig": "default", "time": time.time(), "action": "armed", "detail": {"epoch": 3}}
    rig.s.put(K.access_event, to_json(event))
    rig.s.put(K.status, to_json({"seq": 1, "armed": True, "faults": ["killed"], "mode": "lqr", "estimator": "full"}))
    wait_for(lambda: rig.svc.recorder.messages >= 3, 5, "the messages recorded")
    rig.cmd({"stop": True, "epoch": 3})
    wait_for(lambda: rig.svc.recorder is None, 5, "stopped by the lease holder")
    path = next(tmp_path.glob("default-*.mcap"))
    report = ScanReport()
    recs = list(scan(path, report))
    meta = report.metadata["helilab"]
    assert (meta["operator"], meta["group"], meta["lease_epoch"]) == ("ann", "g1", "3")
    assert json.loads(report.metadata["helilab.end"]["faults"]) == ["killed"]
    ev = [r for r in recs if r.topic == K.access_event]
    assert len(ev) == 1 and ev[0].schema_name == "helilab/msg/AccessEvent" and json.loads(ev[0].data) == event
    jsonschema.validate(json.loads(ev[0].data), json.loads(ev[0].schema_data))
    info = list_files(rig.s, "default")[-1]
    assert info["name"] == path.name and info["size"] == path.stat().st_size and not info["recording"]
    assert (info["operator"], info["group"], info["epoch"], info["faults"]) == ("ann", "g1", 3, ["killed"])
    assert abs(info["start"] - time.time()) < 60 and info["duration_s"] > 0


def test_a_new_operator_ends_the_last_ones_recording(rig, tmp_path):
    rig.lease("ann", 5)
    rig.cmd({"start": True, "epoch": 5})
    wait_for(lambda: rig.svc.recorder is not None, 5, "recording")
    rig.lease("ann", 6, state="landing")
    time.sleep(0.3)
    assert rig.svc.recorder is not None                        # the landing is part of ann's session
    rig.lease("bob", 7, group="g2")
    wait_for(lambda: rig.svc.recorder is None, 5, "ann's recording ended at bob's grant")
    assert [f["operator"] for f in list_files(rig.s, "default")] == ["ann"]


def test_downloads_as_mcap_zip_of_csv_and_mat(bus, tmp_path, bus_tier):      # exports run as children
    rig = Rig(bus, tmp_path, leases=False)
    try:
        rig.cmd({"start": True})
        wait_for(lambda: rig.svc.recorder is not None, 5, "recording on an open bus")
        for i in range(300):
            rig.s.put(K.status, to_json({"seq": i, "armed": False, "faults": [], "mode": "lqr", "estimator": "full",
                                         "pad": os.urandom(5000).hex()}))      # incompressible: a file over 1 MiB
        wait_for(lambda: rig.svc.recorder.messages >= 300, 10, "the statuses recorded")
        rig.cmd({"stop": True})
        wait_for(lambda: rig.svc.recorder is None, 5, "stopped")
    finally:
        rig.close()
    again = Rig(bus, tmp_path, leases=False)        # a recorder started later serves the same files
    try:
        path = next(tmp_path.glob("default-*.mcap"))
        assert path.stat().st_size > CHUNK_BYTES
        assert fetch_file(bus, "default", path.name, "mcap") == path.read_bytes()
        with zipfile.ZipFile(io.BytesIO(fetch_file(bus, "default", path.name, "csv", timeout=120))) as zf:
            assert "status.csv" in zf.namelist()
            rows = zf.read("status.csv").decode().splitlines()
        assert rows[0].startswith("t,") and len(rows) == 301
        scipy_io = pytest.importorskip("scipy.io")
        mat = scipy_io.loadmat(io.BytesIO(fetch_file(bus, "default", path.name, "mat", timeout=120)))
        assert mat["status"]["seq"][0, 0].size == 300
        made = {c: c.stat().st_mtime_ns for c in (tmp_path / ".exports").glob("*.*[pt]")}     # .zip, .mat
        jobs = set(map(id, again.svc.files._jobs.values()))
        fetch_file(bus, "default", path.name, "mat")           # cached: no second export
        assert set(map(id, again.svc.files._jobs.values())) <= jobs
        assert {c: c.stat().st_mtime_ns for c in made} == made and len(made) == 2
    finally:
        again.close()


def raw_fetch(session, body: dict) -> tuple[bool, dict]:
    for reply in session.get(files_key("default"), payload=to_json(body), timeout=5.0):
        if reply.ok is not None:
            return True, json.loads(reply.ok.attachment.to_bytes()) if reply.ok.attachment else {}
        return False, json.loads(reply.err.payload.to_bytes())["error"]
    raise TimeoutError


@pytest.mark.parametrize("body,code", [
    ({"fetch": "../secret-20261214-223000-123.mcap", "format": "mcap"}, "name"),
    ({"fetch": "../../etc/passwd", "format": "mcap"}, "name"),
    ({"fetch": "default-20261214-223000-123.mcap/../../x", "format": "mcap"}, "name"),
    ({"fetch": "default-20261214-223000-999.mcap", "format": "mcap"}, "name"),        # no such file
    ({"fetch": "default-20261214-223000-777.mcap", "format": "mcap"}, "name"),        # a link out of the folder
    ({"fetch": "default-20261214-223000-123.mcap", "format": "xlsx"}, "format"),
    ({"fetch": "default-20261214-223000-123.mcap", "format": "mcap", "offset": -1}, "malformed"),
    ({"fetch": "default-20261214-223000-123.mcap", "format": "mcap", "offset": 10**9}, "malformed"),
    ({"fetch": ["a"], "format": "mcap"}, "name"),
    ({"nothing": 1}, "malformed"),
])
def test_the_recorder_refuses_names_not_its_own(bus, tmp_path, body, code):
    (tmp_path / "sub").mkdir()
    secret = tmp_path.parent / "secret-20261214-223000-123.mcap"
    secret.write_bytes(b"not for download")
    (tmp_path / "default-20261214-223000-123.mcap").write_bytes(b"\x89MCAP0\r\n")
    (tmp_path / "default-20261214-223000-777.mcap").symlink_to(secret)
    rig = Rig(bus, tmp_path, leases=False)
    try:
        ok, got = raw_fetch(bus, body)
        assert not ok and got["code"] == code, got
        assert [f["name"] for f in list_files(bus, "default")] == []    # the stub is no recording; the link is no file
    finally:
        rig.close()


def test_an_export_that_fails_says_why(bus, tmp_path, bus_tier):
    name = "default-20261214-223000-123.mcap"
    (tmp_path / name).write_bytes(b"a file that only has a recording's name")
    rig = Rig(bus, tmp_path, leases=False)
    try:
        with pytest.raises(RecordFilesError) as err:
            fetch_file(bus, "default", name, "csv", timeout=60)
        assert err.value.code == "export" and name in str(err.value)
        assert not any(p.suffix == ".zip" for p in (tmp_path / ".exports").iterdir())
    finally:
        rig.close()
