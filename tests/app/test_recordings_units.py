"""The recorder's file names a browser's user may see (:class:`app.web.recordings.OwnNames`): a
student only those of their own leases, staff and an open console all, without a bus."""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from app.web import recordings
from app.web.recordings import OwnNames
from app.web.roles import Account

ALICE = Account("alice", "student", "g1", "tok-a")
TESS = Account("tess", "ta", "", "tok-t")
A1, B1, A2 = (f"default-20261215-10000{i}-000.mcap" for i in range(3))
LISTING = [{"name": A1, "operator": "alice"}, {"name": B1, "operator": "bob"}]


class Pool:
    """Runs what is submitted when told to (the console's pool, one step at a time)."""

    def __init__(self) -> None:
        self.queued: list = []

    def submit(self, fn, *args) -> None:
        self.queued.append((fn, args))

    def run(self) -> None:
        while self.queued:
            fn, args = self.queued.pop(0)
            fn(*args)


@pytest.fixture
def asked(monkeypatch) -> list:
    calls: list = []

    def list_files(session, rig, timeout=5.0):
        calls.append(rig)
        return [dict(f) for f in LISTING] + ([{"name": A2, "operator": "alice"}] if len(calls) > 1 else [])

    monkeypatch.setattr(recordings, "record_files", SimpleNamespace(list_files=list_files))
    return calls


def test_a_student_sees_only_the_names_of_their_own_leases(asked):
    pool = Pool()
    own = OwnNames(SimpleNamespace(session=None, rig="default"), pool, ALICE)
    assert own.visible([A1, B1]) == []                 # nothing known yet: nothing shown
    assert own.visible([A1, B1]) == [] and len(pool.queued) == 1     # one request at a time
    pool.run()
    assert own.visible([A1, B1]) == [A1] and asked == ["default"]
    assert not pool.queued                             # the same names: not asked again
    assert own.visible([A1, B1, A2]) == [A1]           # a new name: asked again, shown once listed
    pool.run()
    assert own.visible([A1, B1, A2]) == [A1, A2] and len(asked) == 2


@pytest.mark.parametrize("account", [TESS, None])
def test_staff_and_an_open_console_see_every_name_without_asking(asked, account):
    pool = Pool()
    assert OwnNames(SimpleNamespace(session=None, rig="default"), pool, account).visible([A1, B1, 3]) == [A1, B1]
    assert not pool.queued and not asked


def test_a_failed_listing_shows_nothing_and_is_asked_again(monkeypatch):
    def refuse(session, rig, timeout=5.0):
        raise TimeoutError("no recorder")

    monkeypatch.setattr(recordings, "record_files", SimpleNamespace(list_files=refuse))
    pool = Pool()
    own = OwnNames(SimpleNamespace(session=None, rig="default"), pool, ALICE)
    own.visible([A1])
    pool.run()
    assert own.visible([A1]) == [] and len(pool.queued) == 1
