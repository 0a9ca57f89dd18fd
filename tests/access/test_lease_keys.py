"""The lease authority gives the key of a lease to its operator alone, and lands a rig with the key
of the landing's epoch. In process, on the in-process bus pair, with clocks the tests move."""

from __future__ import annotations

import json
from collections.abc import Iterator

import pytest

from backend.access.rights import lease_key
from tests.access.authority import FLYING, Authority, running
from tests.labproc import wait_for

LEASE_SECRET = "the lab file's lease secret"


@pytest.fixture
def authority(bus_pair, tmp_path) -> Iterator[Authority]:
    users = (("ann", "student", "g1"), ("bob", "student", "g1"), ("tess", "ta", "g1"))
    with running(bus_pair, tmp_path / "lab.db", "keys", users, hears=("lease", "manoeuvre"),
                 lease_secret=LEASE_SECRET) as a:
        yield a


def test_only_the_operator_gets_the_key_of_the_lease(authority):
    a = authority
    ann, bob, tess = (a.signin(n)["token"] for n in ("ann", "bob", "tess"))
    assert a.request(ann, "lease_key")["error"]["code"] == "no_lease"          # a free rig: no lease at all
    epoch = a.request(ann, "join")["lease"]["epoch"]
    a.request(bob, "join")
    got = a.request(ann, "lease_key")
    assert got == {"ok": True, "epoch": epoch, "lease_key": lease_key(LEASE_SECRET, a.rig, epoch)}
    for other in (bob, tess):                                  # queued, or a TA not holding the lease
        assert a.request(other, "lease_key")["error"]["code"] == "role"
    assert a.request("forged", "lease_key")["error"]["code"] == "token"
    assert lease_key(LEASE_SECRET, a.rig, epoch) not in json.dumps(a.heard["lease"])   # never published


def test_the_landing_carries_the_key_of_its_own_epoch_and_the_old_key_is_void(authority):
    a = authority
    ann, bob = a.signin("ann")["token"], a.signin("bob")["token"]
    epoch = a.request(ann, "join")["lease"]["epoch"]
    a.request(bob, "join")
    a.says(FLYING)
    a.request(ann, "leave")
    wait_for(lambda: a.heard["manoeuvre"], 5, "the landing")
    land = a.heard["manoeuvre"][-1]
    assert land["name"] == "land" and land["epoch"] > epoch
    assert land["lease"] == lease_key(LEASE_SECRET, a.rig, land["epoch"]) != lease_key(LEASE_SECRET, a.rig, epoch)
    assert a.request(ann, "lease_key")["error"]["code"] == "no_lease"           # landing: nobody's key
