"""The table of rights, the grants derived from it, the router's rules derived from those, the
access control page's copy of the table, and the lab file's lease secret. No process: the rules as data."""

from __future__ import annotations

import json
import re

import pytest

from backend.access import rights
from backend.access.acl import (
    GRANTS,
    IDENTITIES,
    WATCHED_TOKENS,
    Grants,
    LabAccess,
    StaleAccessFile,
    access_control,
)
from backend.access.rights import RIGHTS, Right, derive_grants, markdown, unknown_keys
from tests.docs.texts import page

BLOCK = re.compile(r"<!-- rights:[^\n]*-->\n(.*?)<!-- end of rights -->\n", re.DOTALL)
# what each identity may do, written out once by hand: the table must derive exactly this
# (the lab's rights before configuration writes had a key of their own, and config/set; since the
# loop's service measures the calibration from shared memory, the backend hears no telemetry, and who
# follows a rig rather than records it hears the batches)
EXPECTED = {
    "backend": Grants(put=("telemetry", "telemetry/batch", "status", "health", "event", "config/changed", "io/volts"),
                      receive=("cmd/*", "io/encoders", "access/lease"),
                      answer=("config", "config/set", "design", "calibration"), token=("alive",)),
    "plant": Grants(put=("io/encoders",), receive=("io/volts",)),
    "console": Grants(put=("cmd/*", "record/cmd", "replay/cmd"), receive=("**",),
                      ask=("config", "config/set", "design", "calibration", "access/signin", "access/request",
                           "record/files"), watch=True),
    "recorder": Grants(put=("record/status",), receive=("**",), ask=("config",), answer=("record/files",), watch=True),
    "access": Grants(put=("access/lease", "access/event", "cmd/manoeuvre", "cmd/kill"),
                     receive=("status", "record/status"), answer=("access/signin", "access/request"), watch=True),
    "replay": Grants(put=("telemetry", "telemetry/batch", "status", "health", "event", "config/changed", "replay/status", "camera/image"),
                     receive=("replay/cmd",), answer=("config", "config/set", "design"), token=("alive",)),
    "observer": Grants(receive=("**",), ask=("config", "design"), watch=True),
    "camera": Grants(put=("camera/image", "camera/status"), receive=("telemetry/batch",), token=("camera/alive",)),
    "lobby": Grants(put=("cmd/kill",), receive=("telemetry/batch", "health", "access/lease", "access/event"),
                    ask=("access/signin", "access/request", "record/files"), watch=True,
                    lab_ask=("replay/start", "replay/stop", "replay/list")),
    "replays": Grants(ask=("access/request", "record/files"), lab_answer=("replay/start", "replay/stop", "replay/list")),
}


def as_sets(g: Grants) -> dict:
    return {f: (set(v) if isinstance(v, tuple) else v) for f, v in vars(g).items()}


@pytest.mark.parametrize("identity", IDENTITIES)
def test_each_identitys_grants_are_derived_from_the_table(identity):
    assert as_sets(GRANTS[identity]) == as_sets(EXPECTED[identity])
    assert set(WATCHED_TOKENS) == {"alive", "camera/alive"}


def test_every_row_names_a_known_key_kind_and_identity():
    assert unknown_keys() == []
    assert len({(r.key, r.lab) for r in RIGHTS}) == len(RIGHTS)          # one row per key
    with pytest.raises(ValueError, match="nobody"):
        derive_grants(RIGHTS + (Right("telemetry", "put", ("nobody",), ()),))
    assert unknown_keys((Right("cmd/fly", "put", ("console",), ()),)) == ["cmd/fly"]


def test_writes_that_change_the_rig_are_the_consoles_and_need_the_lease():
    by_key = {r.key: r for r in RIGHTS if not r.lab}
    for key in ("config/set", "calibration"):
        assert by_key[key].writers == ("console",) and by_key[key].lease
    needs = {r.key for r in RIGHTS if r.lease}
    assert needs == {"cmd/joystick", "cmd/reference", "cmd/arm", "cmd/manoeuvre", "config/set", "calibration",
                     "record/cmd"}
    assert not by_key["cmd/kill"].lease and not by_key["config"].lease and not by_key["design"].lease


def test_a_new_row_changes_the_grants_and_the_routers_rules():
    """The ACL follows the table: a row added there reaches the router's rules, nothing else needed."""
    extra = RIGHTS + (Right("cmd/hover", "put", ("console",), ("backend", "console", "recorder", "observer")),)
    grants = derive_grants(extra)
    assert grants["console"].put[0] == "cmd/*" and grants["backend"].receive.count("cmd/*") == 1
    unheard = derive_grants(RIGHTS + (Right("cmd/hover", "put", ("console",), ("console", "recorder", "observer")),))
    assert "cmd/*" not in unheard["backend"].receive and "cmd/arm" in unheard["backend"].receive
    assert "cmd/hover" not in unheard["backend"].receive and unheard["console"].receive == ("**",)


def _rule_keys(acl: dict, identity: str, name: str) -> set[str]:
    rule = [r for r in acl["rules"] if r["id"] == f"{identity}_{name}"]
    return set(rule[0]["key_exprs"]) if rule else set()


def test_the_routers_rules_let_only_the_console_ask_a_change():
    acl = access_control(("default",))
    for who in IDENTITIES:
        asks = _rule_keys(acl, who, "ask")
        assert ("helilab/default/config/set" in asks) is (who == "console"), who
        assert ("helilab/default/calibration" in asks) is (who == "console"), who
    assert "helilab/default/config" in _rule_keys(acl, "observer", "ask")
    assert "helilab/default/config" in _rule_keys(acl, "recorder", "ask")
    assert _rule_keys(acl, "backend", "answer") >= {"helilab/default/config", "helilab/default/config/set"}
    assert "helilab/default/config/set" not in _rule_keys(acl, "replay", "answer")
    assert {p["subjects"][0] for p in acl["policies"]} == {f"as_{i}" for i in IDENTITIES}


def test_the_access_control_pages_table_is_the_one_the_table_prints(capsys):
    found = BLOCK.search(page("admins/access-control.md"))
    assert found, "the access control page lost its rights block"
    assert found.group(1) == markdown(), "the access control page's rights differ: paste python -m backend.access.rights"
    assert "| `config/set` | query | ask: console | answer: backend, replay | yes |" in found.group(1)


def test_the_lab_file_holds_a_lease_secret_and_an_older_one_is_stale(tmp_path):
    lab = LabAccess.create(tmp_path / "access.json", ["default"])
    assert len(lab.lease_secret) >= 32 and lab.lease_secret not in repr(lab)
    assert LabAccess.load(lab.path).lease_secret == lab.lease_secret
    assert LabAccess.create(tmp_path / "other.json", ["default"]).lease_secret != lab.lease_secret
    old = json.loads(lab.path.read_text())
    del old["lease_secret"]
    lab.path.write_text(json.dumps(old))
    with pytest.raises(StaleAccessFile, match="lease secret") as err:
        LabAccess.load(lab.path)
    assert err.value.rigs == ("default",)


def test_the_lease_key_is_the_one_the_bus_makes():
    from backend.bus.commands import lease_key

    assert rights.lease_key is lease_key and len(lease_key("s", "default", 3)) == 32
