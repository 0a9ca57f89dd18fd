"""One index of every session: the lab database's table, who sees what, and the index following the bus.

The index's handlers are fed what the bus would carry (the same JSON), through a stand-in for a
Zenoh session that hands each subscriber's callback to the test; a real lab over the bus is in
``test_lab_up.py``.
"""

from __future__ import annotations

import json
from types import SimpleNamespace

import pytest

from backend.access.db import LabDB
from backend.access.fields import FieldError
from backend.access.index import SILENT_S, SessionIndex, file_start
from backend.bus.keys import RigKeys
from backend.lab.files import local_file_facts

F1 = "rig1-20261214-101010-001.mcap"


class FakeSession:
    def __init__(self) -> None:
        self.callbacks: dict[str, object] = {}

    def declare_subscriber(self, key, callback):
        self.callbacks[key] = callback
        return SimpleNamespace(undeclare=lambda: None)

    def put(self, key: str, body) -> None:
        data = body if isinstance(body, bytes) else json.dumps(body).encode()
        self.callbacks[key](SimpleNamespace(payload=SimpleNamespace(to_bytes=lambda: data)))


@pytest.fixture
def db(tmp_path):
    d = LabDB(tmp_path / "lab.db")
    yield d
    d.close()


class Clock:
    def __init__(self) -> None:
        self.t = 1_800_000_000.0

    def __call__(self) -> float:
        return self.t


def test_the_migration_adds_the_index_to_an_existing_database(tmp_path):
    import sqlite3

    path = tmp_path / "old.db"
    d = LabDB(path)
    d.add_user("ann", "student")
    d._db.execute("DROP TABLE recordings")
    d._db.execute("PRAGMA user_version = 2")
    d.close()
    again = LabDB(path)
    assert again.version == 3 and again.user("ann") is not None
    again.index_recording("rig1", F1, 1.0)
    assert sqlite3.connect(path).execute("SELECT COUNT(*) FROM recordings").fetchone()[0] == 1
    again.close()


def test_students_see_their_own_sessions_and_teaching_assistants_all(db):
    db.index_recording("rig1", F1, 10.0, operator="ann", group="g1", epoch=3, duration_s=12.5, size=4096,
                       messages=6000, faults=["killed", "deadman"])
    db.index_recording("rig2", "rig2-20261214-111111-002.mcap", 20.0, operator="bob", group="g2")
    db.index_recording("rig2", "rig2-20261214-121212-003.mcap", 30.0)          # nobody's lease
    ann = db.recordings({"name": "ann", "role": "student"})
    assert [r["file"] for r in ann] == [F1]
    assert ann[0] == {"rig": "rig1", "file": F1, "operator": "ann", "grp": "g1", "epoch": 3, "start": 10.0,
                           "duration_s": 12.5, "size": 4096, "messages": 6000, "faults": ["deadman", "killed"]}
    assert [r["operator"] for r in db.recordings({"name": "tess", "role": "ta"})] == ["", "bob", "ann"]
    assert len(db.recordings({"name": "root", "role": "admin"}, rig="rig2")) == 2
    assert db.recordings({"name": "", "role": "student"}) == []
    assert db.recordings({"role": "student"}) == []


def test_a_later_fact_completes_a_row_and_never_erases_one(db):
    db.index_recording("rig1", F1, 10.0, operator="ann", duration_s=5.0)
    db.index_recording("rig1", F1, 10.0, size=100)
    db.index_recording("rig1", F1, 10.0, operator="", duration_s=None)
    (row,) = db.recordings({"role": "ta", "name": "t"})
    assert (row["operator"], row["duration_s"], row["size"]) == ("ann", 5.0, 100)


@pytest.mark.parametrize("kw,field", [
    ({"file": "../../etc/passwd"}, "file"),
    ({"file": "rig1-x.mcap"}, "file"),
    ({"file": "rig2-20261214-101010-001.mcap"}, "file"),            # another rig's file
    ({"file": F1 + "'; DROP TABLE recordings; --"}, "file"),
    ({"rig": "rig1'; --"}, "rig"),
    ({"file": F1 + "\n"}, "file"),
    ({"operator": "ann\n"}, "operator"),
    ({"faults": ["killed\n"]}, "faults"),
    ({"operator": "x" * 10_000}, "operator"),
    ({"group": "g'; DELETE FROM users; --"}, "group"),
    ({"start": float("nan")}, "start"),
    ({"duration_s": -1.0}, "duration_s"),
    ({"duration_s": float("inf")}, "duration_s"),
    ({"size": 1.5}, "size"),
    ({"size": True}, "size"),
    ({"epoch": "3"}, "epoch"),
    ({"faults": ["x" * 100]}, "faults"),
    ({"faults": ["killed"] * 17}, "faults"),
    ({"faults": "killed"}, "faults"),
])
def test_hostile_index_rows_are_refused_and_nothing_is_written(db, kw, field):
    args = {"rig": "rig1", "file": F1, "start": 10.0, **kw}
    with pytest.raises(FieldError) as exc:
        db.index_recording(args.pop("rig"), args.pop("file"), args.pop("start"), **args)
    assert exc.value.field == field
    assert db.recordings({"role": "ta", "name": "t"}) == []
    assert db.users() == []


def test_file_names_carry_their_start_time():
    assert file_start(F1) == pytest.approx(1797243010.001)
    assert file_start("a-b-20261214-101010-251-2.mcap") == pytest.approx(1797243010.251)
    with pytest.raises(ValueError):
        file_start("rig1.mcap")


def _index(db, tmp_path, clock):
    s = FakeSession()
    rec = tmp_path / "recordings"
    (rec / "rig1").mkdir(parents=True)
    (rec / "rig1" / F1).write_bytes(b"\0" * 777)
    return s, SessionIndex(s, db, ["rig1", "rig2"], facts=local_file_facts(rec), clock=clock)


def test_a_session_is_indexed_with_its_lease_faults_duration_and_size(db, tmp_path):
    clock = Clock()
    s, index = _index(db, tmp_path, clock)
    k = RigKeys("rig1")
    s.put(k.key("access/lease"), {"state": "leased", "operator": "ann", "group": "g1", "epoch": 7})
    s.put(k.record_status, {"recording": True, "file": F1, "messages": 10, "sessions": []})
    s.put(k.status, {"faults": ["deadman"], "armed": True})
    clock.t += 30.0
    s.put(k.status, {"faults": ["killed"], "armed": False})
    s.put(k.record_status, {"recording": True, "file": F1, "messages": 900, "sessions": []})
    assert db.recordings({"role": "ta", "name": "t"}) == []              # not before it ends
    s.put(k.key("access/lease"), {"state": "free", "operator": "", "group": "", "epoch": 8})
    clock.t += 0.5
    s.put(k.record_status, {"recording": False, "file": "", "messages": 950, "sessions": [F1]})
    (row,) = db.recordings({"name": "ann", "role": "student"})
    assert (row["operator"], row["grp"], row["epoch"]) == ("ann", "g1", 7)     # the lease it started under
    assert row["faults"] == ["deadman", "killed"] and row["messages"] == 950
    assert row["duration_s"] == pytest.approx(30.0) and row["size"] == 777
    assert row["start"] == pytest.approx(file_start(F1))
    assert db.recordings({"name": "ann", "role": "student"}, rig="rig2") == []


def test_a_recorder_gone_silent_closes_its_session_and_listed_files_are_caught_up(db, tmp_path):
    clock = Clock()
    s, index = _index(db, tmp_path, clock)
    k2 = RigKeys("rig2")
    f2 = "rig2-20261214-090000-000.mcap"
    s.put(k2.record_status, {"recording": True, "file": "rig2-20261214-100000-000.mcap", "messages": 1,
                             "sessions": [f2, "../x.mcap", 3]})
    assert [r["file"] for r in db.recordings({"role": "ta", "name": "t"})] == [f2]    # caught up, the bad ones not
    index.tick()
    assert len(db.recordings({"role": "ta", "name": "t"})) == 1
    clock.t += SILENT_S + 1
    index.tick()
    assert len(db.recordings({"role": "ta", "name": "t"})) == 2


@pytest.mark.parametrize("key,payload", [
    ("record_status", b"not json"),
    ("record_status", b"{" * 100 + b"}" * 100),
    ("record_status", json.dumps({"recording": "yes", "file": F1}).encode()),
    ("record_status", json.dumps({"recording": True, "file": "../../" + F1}).encode()),
    ("record_status", b'{"recording": true, "file": "x", "messages": NaN}'),
    ("record_status", b"x" * 100_000),
    ("status", json.dumps({"faults": ["x"] * 1000}).encode()),
    ("lease", json.dumps({"operator": "x" * 5000}).encode()),
])
def test_hostile_payloads_are_dropped_and_the_index_goes_on(db, tmp_path, key, payload):
    clock = Clock()
    s, index = _index(db, tmp_path, clock)
    k = RigKeys("rig1")
    target = {"record_status": k.record_status, "status": k.status, "lease": k.key("access/lease")}[key]
    s.put(target, payload)
    s.put(k.record_status, {"recording": True, "file": F1, "messages": 1, "sessions": []})
    s.put(k.record_status, {"recording": False, "file": "", "messages": 2, "sessions": [F1]})
    rows = db.recordings({"role": "ta", "name": "t"})
    assert [r["file"] for r in rows] == [F1]
    assert index.dropped >= (0 if key == "record_status" and b"../" in payload else 1)


def test_local_facts_never_leave_the_recordings_folder(tmp_path):
    (tmp_path / "rec").mkdir()
    (tmp_path / "secret.mcap").write_bytes(b"x")
    facts = local_file_facts(tmp_path / "rec")
    assert facts("..", "secret.mcap") == {}
    assert facts("rig1", "../secret.mcap") == {}
    assert facts("rig1", F1) == {}
