"""The link guard lands a rig flying under a lease once the lease authority has been silent for the grace
period, and only then; the router ids of a lab network are ids Zenoh takes."""

from __future__ import annotations

import json
from types import SimpleNamespace

import pytest
import zenoh

from backend.access.acl import LabAccess, link_settings, router_zid
from backend.bus.commands import lease_key
from backend.bus.keys import RigKeys
from backend.lab.guard import ORDER_EVERY_S, LinkGuard

K = RigKeys("rig1")


class Bus:
    def __init__(self) -> None:
        self.callbacks, self.sent = {}, []

    def declare_subscriber(self, key, callback):
        self.callbacks[key] = callback
        return SimpleNamespace(undeclare=lambda: None)

    def feed(self, key: str, body: dict | bytes) -> None:
        data = body if isinstance(body, bytes) else json.dumps(body).encode()
        self.callbacks[key](SimpleNamespace(payload=SimpleNamespace(to_bytes=lambda: data)))

    def put(self, key: str, data: bytes) -> None:
        self.sent.append((key, json.loads(data)))


SECRET = "the lab file's lease secret"


class Clock:
    t = 100.0

    def __call__(self) -> float:
        return self.t


def flying(lease_state: str = "leased", armed: bool = True):
    bus, clock = Bus(), Clock()
    guard = LinkGuard(bus, bus, ["rig1"], grace_s=10.0, clock=clock, lease_secret=SECRET)
    bus.feed(K.key("access/lease"), {"state": lease_state, "operator": "ann", "epoch": 4})
    bus.feed(K.status, {"armed": armed, "manoeuvre": ""})
    return bus, clock, guard


def test_a_silent_authority_lands_a_leased_rig_after_the_grace_period_once_a_second():
    bus, clock, guard = flying()
    clock.t += 9.5
    assert guard.tick() == [] and bus.sent == []
    clock.t += 1.0
    assert guard.tick() == ["rig1"]
    assert bus.sent == [(K.manoeuvre, {"name": "land", "epoch": 4, "lease": lease_key(SECRET, "rig1", 4)})]
    clock.t += ORDER_EVERY_S / 2
    assert guard.tick() == []
    clock.t += ORDER_EVERY_S
    assert guard.tick() == ["rig1"]                   # not landing yet: again
    bus.feed(K.status, {"armed": True, "manoeuvre": "land"})
    clock.t += 5
    assert guard.tick() == []                         # landing: nothing more to order
    bus.feed(K.status, {"armed": False, "manoeuvre": ""})
    clock.t += 5
    assert guard.tick() == []                         # landed


@pytest.mark.parametrize("lease_state,armed", [("free", True), ("landing", True), ("leased", False)])
def test_no_landing_without_a_lease_or_on_the_table(lease_state, armed):
    bus, clock, guard = flying(lease_state, armed)
    clock.t += 60
    assert guard.tick() == [] and bus.sent == []


def test_a_lease_heard_again_keeps_the_rig_flying():
    bus, clock, guard = flying()
    for _ in range(30):
        clock.t += 1.0
        bus.feed(K.key("access/lease"), {"state": "leased", "operator": "ann", "epoch": 4})
        assert guard.tick() == []


@pytest.mark.parametrize("payload", [b"nonsense", b"{" * 50, json.dumps({"state": "leased", "epoch": "4"}).encode(),
                                     b"x" * 100_000])
def test_a_malformed_lease_message_is_no_word_from_the_authority(payload):
    """(and a malformed status changes nothing the guard knows)"""
    bus, clock, guard = flying()
    if not payload.startswith(b'{"'):
        bus.feed(K.status, payload)
    for _ in range(11):
        clock.t += 1.0
        bus.feed(K.key("access/lease"), payload)
    assert guard.tick() == ["rig1"]


@pytest.mark.parametrize("seed", range(64))
def test_router_ids_are_ids_zenoh_takes(tmp_path, seed):
    lab = LabAccess.create(tmp_path / f"a{seed}.json", ["rig1"])
    for host in ("lobby", "pc1", f"host{seed}"):
        zid = router_zid(lab, host)
        assert zid and zid[0] != "0" and len(zid) <= 32 and int(zid, 16) > 0
        conf = zenoh.Config()
        conf.insert_json5("id", json.dumps(zid))        # raises on an id Zenoh refuses
    assert router_zid(lab, "pc1") != router_zid(lab, "pc2")


def test_link_settings_let_only_the_lab_routers_pass_the_labs_keys(tmp_path):
    lab = LabAccess.create(tmp_path / "access.json", ["rig1", "rig2"])
    s = link_settings(lab, "pc1", ["lobby"])
    users = (tmp_path / "access.routers.users").read_text().splitlines()
    assert f"router:{lab.router_password}" in users and len(users) == len(lab.passwords) + 1
    assert (tmp_path / "access.routers.users").stat().st_mode & 0o777 == 0o600
    assert s["transport/auth/usrpwd"]["user"] == "router" and s["id"] == router_zid(lab, "pc1")
    acl = s["access_control"]
    assert acl["default_permission"] == "deny"
    rule = next(r for r in acl["rules"] if r["id"] == "router_link")
    assert rule["key_exprs"] == ["helilab/rig1/**", "helilab/rig2/**", "helilab/replay-$*/**", "helilab/lab/**"]
    subj = {x["id"]: x for x in acl["subjects"]}
    assert subj["as_router"] == {"id": "as_router", "usernames": ["router"]}
    assert subj["as_dialled_router"]["zids"] == [router_zid(lab, "lobby")]
    assert "as_dialled_router" not in {x["id"] for x in link_settings(lab, "lobby")["access_control"]["subjects"]}
